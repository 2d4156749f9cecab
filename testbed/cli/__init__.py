"""The command-line wing: ``testbed`` and its commands.

Rooms, one line each:

- :mod:`testbed.cli.commands`: the parser and the commands, the only reader of argv.
- :mod:`testbed.cli.run`: ``testbed run`` and its result folder.
- :mod:`testbed.cli.plot`: ``testbed plot``, a result folder's figures drawn again.
- :mod:`testbed.cli.bench`: ``testbed bench``, controllers timed on the same states.
- :mod:`testbed.cli.figure_workers`: a run's figures drawn by two helper processes started
  with it (docs/testbed.md says what they save).
- :mod:`testbed.cli.entry`: the console script.
- :mod:`testbed.cli.__main__`: ``python -m testbed.cli``, the same without its wrapper.
"""
