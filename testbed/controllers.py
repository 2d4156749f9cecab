"""The controller names the command line takes, and how each is built."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from mpc.params import TABLE1, InconsistentParametersError, MPCParams
from mpc.vehicle import SAV_ACTUATORS

if TYPE_CHECKING:
    from mpc.controller import Controller
    from mpc.reference import Trajectory

# The solvers are imported when a controller is built, not when the names are listed: the
# command line's parser (and `testbed --help`) reads this module.

# name -> (description, needs terminal ingredients, factory); a factory takes the reference,
# the parameters, the terminal ingredients and a solver iteration budget (None: the default).
_Factory = Callable[["Trajectory", MPCParams, object, "int | None"], "Controller"]


def _lpv(**kw) -> _Factory:
    def make(t, p, ing, max_iter):
        from mpc.lpv_mpc import LPVMPC

        opts = {"max_iter": max_iter} if max_iter is not None else None
        return LPVMPC(t, p, ing, backend_options=opts, **kw)

    return make


def _nmpc(**kw) -> _Factory:
    def make(t, p, ing, max_iter):
        from mpc.nmpc import NMPC  # CasADi is imported only when an NMPC is built

        return NMPC(t, p, **({"max_iter": max_iter} if max_iter is not None else {}), **kw)

    return make


def _rti() -> _Factory:
    def make(t, p, ing, max_iter):
        from mpc.nmpc_rti import NMPCRTI

        opts = {"max_iter": max_iter} if max_iter is not None else None
        return NMPCRTI(t, p, backend_options=opts)

    return make


CONTROLLERS: dict[str, tuple[str, bool, _Factory]] = {
    "lpv": ("LPV MPC, DAQP, exact terminal ellipsoid (default)", True, _lpv()),
    "lpv-daqp-polytope": ("LPV MPC, DAQP, terminal polytope", True,
                          _lpv(terminal_set="polytope", name="lpv-daqp-polytope")),
    "lpv-clarabel": ("LPV MPC, Clarabel, exact terminal ellipsoid", True,
                     _lpv(backend="clarabel")),
    "lpv-osqp": ("LPV MPC, OSQP, terminal polytope", True, _lpv(backend="osqp")),
    "lpv-resched": ("LPV MPC, DAQP, rescheduled once from the plan", True,
                    _lpv(reschedule=True, name="lpv-resched")),
    "nmpc": ("NMPC, CasADi + IPOPT, expand=True", False, _nmpc()),
    "nmpc-noexpand": ("NMPC, CasADi + IPOPT, expand=False", False, _nmpc(expand=False)),
    "nmpc-rti": ("NMPC, real-time iteration (Gauss-Newton SQP, DAQP)", False, _rti()),
}


def describe(name: str) -> str:
    """A controller's one-line description (its name if it has none)."""
    entry = CONTROLLERS.get(name)
    return entry[0] if entry else name


class UnbuiltController:
    """Stands in for a controller that could not be built (no terminal certificate, a solver
    that failed to load): the runner marks it ``failed`` with ``build_error`` before the first
    period and runs the others."""

    def __init__(self, name: str, error: str) -> None:
        self.name = name
        self.build_error = error

    def reset(self, state=None) -> None:
        pass

    def step(self, t_s, state):
        raise RuntimeError(self.build_error)


class UnknownControllerError(KeyError):
    def __str__(self) -> str:
        return str(self.args[0])


def parse_controllers(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UnknownControllerError("--controllers: give at least one controller")
    for n in names:
        if n not in CONTROLLERS:
            raise UnknownControllerError(
                f"--controllers: unknown controller {n!r}; choose from {', '.join(CONTROLLERS)}"
            )
    if len(set(names)) != len(names):
        raise UnknownControllerError(f"--controllers: a controller is named twice in {text!r}")
    return names


# What each plant preset gets around every controller (mpc.compensation): the `sav` car has the
# actuator delays (mpc.vehicle.SAV_ACTUATORS: 0.184 s steering + the servo's 65 ms lag, the
# drive's), the identified tyres' understeer and their lateral lag; `ideal` has none of them.
# The base delay was chosen by measurement (docs/tuning.md).
COMPENSATION = {"sav": {"delay_s": 0.28, "understeer": True, "tyre_lag": True,
                        "drive_delay_s": SAV_ACTUATORS.drive_delay_s,
                        "drive_tau_s": SAV_ACTUATORS.drive_tau_s,
                        "estimate_understeer": True, "estimate_delay": True}, "ideal": None}


def build_controllers(
    names: list[str], traj: Trajectory, params: MPCParams = TABLE1, plant: str | None = None,
    solver_max_iter: int | None = None, compensation: dict | None = None,
) -> dict[str, Controller]:
    """Build the named controllers; terminal ingredients are computed once (or cached).

    With ``plant`` ("sav" or "ideal"), each controller is wrapped in the compensation that
    plant calls for (:data:`COMPENSATION`), identically for every controller.
    ``compensation`` overrides some of those settings (a scan's delay, say).
    """
    from mpc.compensation import DelayUndersteerCompensator
    from mpc.terminal import TerminalSynthesisError
    from testbed.terminal_cache import load_certificate

    ing, no_certificate = None, ""
    if any(CONTROLLERS[n][1] for n in names):
        try:
            ing, _ = load_certificate(params)
        except TerminalSynthesisError as exc:
            no_certificate = f"no terminal certificate for parameters {params.name!r}: {exc}"
    comp = COMPENSATION.get(plant) if plant else None
    if comp and compensation:
        comp = {**comp, **compensation}
    out: dict[str, Controller] = {}
    for n in names:
        if CONTROLLERS[n][1] and no_certificate:
            out[n] = UnbuiltController(n, no_certificate)
            continue
        try:
            ctrl = CONTROLLERS[n][2](traj, params, ing, solver_max_iter)
        except InconsistentParametersError:
            raise  # the reference is outside the parameters' envelope: the user's input
        except Exception as exc:  # reported as the controller's failure; the others run
            out[n] = UnbuiltController(n, f"could not be built: {type(exc).__name__}: {exc}")
            continue
        ctrl.name = n
        if comp:
            ctrl = DelayUndersteerCompensator(
                ctrl, traj, ts=params.ts, delta_max_rad=params.delta_max_rad,
                w_max_radps=params.w_max_radps, **comp)
        out[n] = ctrl
    return out
