"""The references wing: where the testbed's references come from.

Rooms, one line each:

- :mod:`testbed.references.scenarios`: the built-in scenarios.
- :mod:`testbed.references.circuits`: real circuit segments and other references no one here
  tuned for.
- :mod:`testbed.references.from_file`: reading a reference file (``--trajectory``).
- :mod:`testbed.references.options`: the options that shape a reference (speed profile, caps).
"""
