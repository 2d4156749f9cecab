"""The figures wing: plots and replays of a run.

Rooms, one line each:

- :mod:`testbed.figures.plots`: the figures (matplotlib, Agg).
- :mod:`testbed.figures.replay`: meshcat replays, standalone HTML or served on loopback (its
  player in ``replay_assets/``).
- :mod:`testbed.figures.screenshot`: headless Chromium screenshots of a replay.
"""
