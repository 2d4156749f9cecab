"""The output wing: the files a run writes and reads, and what the console prints.

Rooms, one line each:

- :mod:`testbed.output.outdir`: claiming a result folder before the run.
- :mod:`testbed.output.livelog`: the CSVs written as the run goes.
- :mod:`testbed.output.atomic`: every file written whole or not at all.
- :mod:`testbed.output.csvio`: reading CSV and JSON files, with errors naming the file and line.
- :mod:`testbed.output.tomlio`: reading TOML files (campaigns, parameter files), and the line
  of each key.
- :mod:`testbed.output.provenance`: what a result was made with (machine, versions, the pinned
  set).
- :mod:`testbed.output.console`: what the commands print (the run table, the progress bar).
- :mod:`testbed.output.docblocks`: generated blocks in Markdown documents.
"""
