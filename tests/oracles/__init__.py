"""The tests' oracles: readable twins of the package's compiled kernels.

Where a compiled kernel runs, it is the package's only implementation of its equation; its
plain numpy (or plain Python) twin lives here, and the tests hold kernel == oracle at the
tolerances they state. Nothing in the package imports these modules.

- ``compensation``: the single-track model, its prediction and the estimators' updates
  (mpc.compensation.single_track, mpc.compensation.compensation_compiled);
- ``reference``: a reference's tables evaluated (mpc.reference.tables_compiled, behind
  Trajectory.sample, heading, s_at_time and speed_curvature);
- ``projection``: the Frenet projection (mpc.reference.project_compiled, behind Trajectory.project);
- ``lpv_qp``: the ZOH model (mpc.models.lpv_zoh), the horizon (mpc.reference.horizon_compiled) and
  the QP build (mpc.lpv.qp_build), and a controller built with them (``OracleLPVMPC``);
- ``terminal``: the terminal certificate's check one point at a time (mpc.lpv.terminal.verify);
- ``plant``: the tyre forces and the low level (testbed.plant.tyres_compiled,
  lowlevel_compiled), and a plant stepped with them (``OraclePlant``).
"""
