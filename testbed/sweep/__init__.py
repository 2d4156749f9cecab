"""The campaign wing: ``testbed sweep``.

Rooms, one line each:

- :mod:`testbed.sweep.campaign`: a campaign file (TOML) and the cells it expands to.
- :mod:`testbed.sweep.engine`: a campaign's cells run on Dask, recorded one by one, resumable.
- :mod:`testbed.sweep.cluster`: the Dask client: a private local cluster or a running one.
- :mod:`testbed.sweep.watchdog`: when to give up on a cluster, and which cell ran too long.
- :mod:`testbed.sweep.records`: which records prove themselves, and which are stale.
- :mod:`testbed.sweep.identity`: the code a record was made by (a hash of the sources).
- :mod:`testbed.sweep.report`: a campaign's results.csv and report, from its records.
"""
