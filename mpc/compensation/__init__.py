"""The compensation wing: delay and understeer compensation around any controller.

Rooms, one line each:

- :mod:`mpc.compensation.compensator`: the wrapper (``DelayUndersteerCompensator``), its delay
  and stiffness estimators.
- :mod:`mpc.compensation.single_track`: the identified single-track model it predicts and
  estimates with (tyres per axle, the rear differential), compiled (mpc.kernels).
- :mod:`mpc.compensation.compensation_compiled`: its inputs' and estimators' arithmetic,
  compiled (mpc.kernels).
"""
