"""Integrated longitudinal/lateral LPV MPC for trajectory tracking (and its NMPC benchmark).

Pure numerics: this package never imports ``mujoco``, ``testbed``, numba or matplotlib (tests/
test_hygiene.py imports it with them blocked), does no file I/O and starts no process: its
compiled kernels are declared here (:mod:`mpc.kernels`) and bound to machine code by the
testbed's loader (``testbed.kernels``). Modules, one line each:

- :mod:`mpc.vehicle`: the car's identified parameters, actuator limits and actuator model.
- :mod:`mpc.models`: kinematic (eq. 2), Frenet (eq. 5) and LPV (eqs. 8-11) models, scaling.
- :mod:`mpc.params`: controller parameters: Table 1 and the tuned preset, with their checks.
- :mod:`mpc.reference`: a reference's tables (eq. 1 along arc length) and the Frenet projection.
- :mod:`mpc.path_fit`: path points (and time stamps) to a reference's tables.
- :mod:`mpc.smoothing`: the penalised quintic smoothing spline of path points.
- :mod:`mpc.generators`: analytic references from straights, arcs and clothoid blends.
- :mod:`mpc.frenet`: the Frenet tracker a control loop follows a car with.
- :mod:`mpc.horizon`: the reference over a prediction horizon (LPV MPC and NMPC).
- :mod:`mpc.envelope`: the car's operating envelope and the scheduling parameters' box.
- :mod:`mpc.feasibility`: a reference against the envelope (Assumption 1), speed profiles.
- :mod:`mpc.controller`: the interface every controller follows, its typed results, fallbacks.
- :mod:`mpc.prediction`: the LPV prediction model (Euler or ZOH), condensed (eqs. 11-14).
- :mod:`mpc.terminal`: terminal cost and set from LMIs, checked (section 4).
- :mod:`mpc.qp`: the QP record and its backends (DAQP, OSQP, Clarabel).
- :mod:`mpc.qp_build`: the condensed QP and its cost, compiled (mpc.kernels).
- :mod:`mpc.project_compiled`: the projection onto the reference, compiled (mpc.kernels).
- :mod:`mpc.qp_kernels`: the QP backends' bookkeeping loops (DAQP's rows, cuts, checks),
  compiled (mpc.kernels).
- :mod:`mpc.horizon_compiled`: the reference over the LPV MPC's horizon, compiled (mpc.kernels).
- :mod:`mpc.lpv_mpc`: the LPV MPC step (eqs. 15-23).
- :mod:`mpc.nmpc`: the NMPC benchmark, CasADi + IPOPT (section 5).
- :mod:`mpc.nmpc_rti`: a real-time-iteration NMPC, one SQP step per period.
- :mod:`mpc.compensation`: delay and understeer compensation around any controller.
- :mod:`mpc.single_track`: the identified single-track model it predicts and estimates with
  (tyres per axle, the rear differential), compiled (mpc.kernels).
- :mod:`mpc.compensation_compiled`: its inputs' and estimators' arithmetic, compiled
  (mpc.kernels).
- :mod:`mpc.kernels`: what a compiled kernel is (record, signature, argument checks), the
  libraries they form, and the hook that binds them (plain Python when nothing does).
- :mod:`mpc.baselines`: the classic trackers beside the MPCs: pure pursuit, Stanley, an LQR on
  the LPV model and the MPC's cost (its unconstrained core).
"""
