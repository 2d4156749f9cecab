"""The campaign wing: ``testbed sweep``.

Rooms, one line each:

- :mod:`testbed.sweep.campaign`: a campaign file (TOML) and the cells it expands to.
- :mod:`testbed.sweep.engine`: a campaign's cells run on Dask, recorded one by one, resumable.
- :mod:`testbed.sweep.report`: a campaign's results.csv and report, from its records.
"""
