"""The NMPC wing: the benchmark on the Cartesian kinematic model (eq. 2, section 5).

Rooms, one line each:

- :mod:`mpc.nmpc.ipopt`: the NMPC benchmark, CasADi + IPOPT, ``NMPC``.
- :mod:`mpc.nmpc.rti`: a real-time-iteration NMPC, one Gauss-Newton SQP step per period.
"""
