"""The LPV MPC wing: the paper's controller (section 4), from its prediction to its QP.

Rooms, one line each:

- :mod:`mpc.lpv.controller`: the LPV MPC step (eqs. 15-23), ``LPVMPC``.
- :mod:`mpc.lpv.prediction`: the LPV prediction model (Euler or ZOH), condensed (eqs. 11-14).
- :mod:`mpc.lpv.qp_build`: the condensed QP and its cost (eqs. 18-21), compiled (mpc.kernels).
- :mod:`mpc.lpv.terminal`: terminal cost and set from LMIs, checked (section 4).

The QP is solved by the backends of :mod:`mpc.qp`.
"""
