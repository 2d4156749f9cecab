"""The QP wing: one problem shape, three solvers.

Rooms, one line each:

- :mod:`mpc.qp.backends`: the QP record and its backends (DAQP, OSQP, Clarabel), setup once,
  update, warm start, solve.
- :mod:`mpc.qp.qp_kernels`: the backends' bookkeeping loops (DAQP's rows, cuts, checks),
  compiled (mpc.kernels).
"""
