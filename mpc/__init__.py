"""Integrated longitudinal/lateral LPV MPC for trajectory tracking (and its NMPC benchmark).

Pure numerics: this package never imports ``mujoco``, ``testbed``, numba or matplotlib (tests/
test_hygiene.py imports it with them blocked), does no file I/O and starts no process: its
compiled kernels are declared here (:mod:`mpc.kernels`) and bound to machine code by the
testbed's loader (``testbed.kernels``).

The ground floor, one line each (no module here imports a wing, except the two at the end):

- :mod:`mpc.kernels`: what a compiled kernel is (record, signature, argument checks), the
  libraries they form, and the hook that binds them (plain Python when nothing does).
- :mod:`mpc.vehicle`: the car's identified parameters, actuator limits and actuator model.
- :mod:`mpc.params`: controller parameters: Table 1 and the tuned preset, with their checks.
- :mod:`mpc.models`: kinematic (eq. 2), Frenet (eq. 5) and LPV (eqs. 8-11) models, scaling.
- :mod:`mpc.envelope`: the car's operating envelope and the scheduling parameters' box.
- :mod:`mpc.controller`: the interface every controller follows, its typed results, fallbacks
  (what a plug-in imports).
- :mod:`mpc.frenet`: the Frenet tracker a control loop follows a car with (what a plug-in
  imports; it reads :mod:`mpc.reference`).
- :mod:`mpc.threads`: the numerical libraries' thread pools held to one thread (a run, a solve).
- :mod:`mpc.baselines`: the classic trackers beside the MPCs: pure pursuit, Stanley, an LQR on
  the LPV model and the MPC's cost (its unconstrained core).

The wings, each with its rooms listed in its own docstring:

- :mod:`mpc.reference`: a reference's tables, how they are made (paths, smoothing, analytic
  segments), the projection, the horizon and feasibility against the envelope.
- :mod:`mpc.lpv`: the LPV MPC (section 4): prediction, condensed QP, terminal ingredients.
- :mod:`mpc.qp`: the QP record and its backends (DAQP, OSQP, Clarabel).
- :mod:`mpc.nmpc`: the NMPC benchmark (CasADi + IPOPT) and its real-time-iteration variant.
- :mod:`mpc.compensation`: delay and understeer compensation around any controller.

Imports run one way: ground floor, then reference, then qp, lpv, nmpc and compensation.
"""
