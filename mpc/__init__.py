"""Integrated longitudinal/lateral LPV MPC for trajectory tracking (and its NMPC benchmark).

Pure numerics: this package never imports ``mujoco``, ``testbed`` or matplotlib and does no
file I/O. Modules:

- :mod:`mpc.vehicle`: identified parameters and actuator limits of the GIPSA-lab scaled car.
- :mod:`mpc.reference`: reference trajectories (eq. 1), arc length, C2 curvature, time law,
  Frenet projection (eqs. 3-4).
- :mod:`mpc.feasibility`: checks a reference against the car's limits (Assumption 1) and lowers
  its speed profile to make it feasible.
"""
