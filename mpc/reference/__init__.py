"""The reference wing: a reference's tables, how they are made, and what is read from them.

Rooms, one line each (nothing here imports the other wings of mpc):

- :mod:`mpc.reference.trajectory`: a reference's tables (eq. 1 along arc length) and the
  Frenet projection (eqs. 3-4).
- :mod:`mpc.reference.project_compiled`: that projection's search and Newton steps, compiled
  (mpc.kernels).
- :mod:`mpc.reference.tables_compiled`: the tables evaluated (Hermite interpolation, the time
  law and its inverse), compiled (mpc.kernels): what ``Trajectory`` and the horizon read.
- :mod:`mpc.reference.path_fit`: path points (and time stamps) to a reference's tables.
- :mod:`mpc.reference.smoothing`: the penalised quintic smoothing spline of path points.
- :mod:`mpc.reference.generators`: analytic references from straights, arcs and clothoid
  blends.
- :mod:`mpc.reference.horizon`: the reference over a prediction horizon (NMPC, RTI, gym).
- :mod:`mpc.reference.horizon_compiled`: the reference over the LPV MPC's horizon, compiled
  (mpc.kernels).
- :mod:`mpc.reference.feasibility`: a reference against the envelope (Assumption 1), speed
  profiles.
"""
