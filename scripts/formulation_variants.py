"""Variants of the LPV MPC's formulation, beside the LQR and the NMPC, on cars it does not know.

They are run in lockstep with its unconstrained core (the LQR) and the NMPC, on the cells where
the LPV MPC trails them (issue 27).

    python scripts/formulation_variants.py                 (the default cells; a table)
    python scripts/formulation_variants.py --cells lemniscate:tyre_stiffness=1.4 paper

Each cell is a built-in scenario on the `sav` plant, perturbed or not (``scenario`` or
``scenario:key=value,...``, the keys of ``--perturb``). It is run once with every variant. Each
variant sits in the same delay and understeer compensation as the built-in controllers, so the
controllers know only the nominal model. The table gives each one's max e_y (cm) and its
windowed steering-rate change (rad/s, the smoothness goal's). The variants are:

- ``lpv``, ``lqr``, ``nmpc``: the built-in controllers;
- ``lpv box 0.15``: the soft error box on e_delta = delta - L kappa widened from 0.1 to 0.15 rad
  (re-certified). Eq. (24) ties that box to the reference's curvature: L kappa + e_max <= 0.7
  rad. A wider box therefore refuses tighter references, and 0.2 rad has no terminal
  certificate;
- ``lpv tan``, ``lqr tan``: the controller steers tan(delta) instead of delta. Eq. (10)'s yaw
  rate v delta / L is the small-angle form of eq. (5)'s v tan(delta) / L. In tan(delta) it is
  exact, and the command maps back as w = w' cos^2(delta). Its rate room is then
  3 cos^2(delta) rad/s, less than the car's in a tight turn;
- ``lpv no set``, ``lpv N=20``: without the terminal set, and with twice the horizon.

Nothing here changes the package. It is the measurement behind issue 27's note, kept so that
it can be repeated. It writes no file.
"""

from __future__ import annotations

import argparse
import math
import sys

DEFAULT_CELLS = (
    "hairpin:mass=0.7", "hairpin:tyre_stiffness=1.4", "circle:delay_s=0.3",
    "circle:tyre_stiffness=0.6", "lemniscate:mass=0.7", "lemniscate:tyre_stiffness=1.4",
    "lemniscate:tyre_stiffness=0.6", "gipsa-track:delay_s=0.15", "gipsa-track:mass=1.3",
    "paper", "gipsa-track", "hairpin", "lemniscate",
)
VARIANTS = ("lpv", "lqr", "nmpc", "lpv box 0.15", "lpv tan", "lqr tan", "lpv no set",
            "lpv N=20")


class TanSteering:
    """An inner controller that steers tan(delta): it is handed tan(delta) as the steering
    angle, and its rate command w' (of tan(delta)) is applied as w = w' cos^2(delta) (rad/s)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.name = getattr(inner, "name", "tan")
        if hasattr(inner, "tracker"):  # the compensator shares it
            self.tracker = inner.tracker

    def _state(self, state):
        from mpc.controller import State

        return State(state.x_m, state.y_m, state.psi_rad, state.v_mps, math.tan(state.delta_rad),
                     getattr(state, "yaw_rate_radps", None), getattr(state, "v_y_mps", None))

    def reset(self, state=None) -> None:
        self.inner.reset(None if state is None else self._state(state))

    def step(self, t_s, state):
        from mpc.controller import Command

        cmd, res = self.inner.step(t_s, self._state(state))
        return Command(cmd.a_mps2, cmd.w_delta_radps * math.cos(state.delta_rad) ** 2), res


def _variants(setup) -> dict:
    """The variants that are not built-in controllers, each in the compensation."""
    from mpc.baselines import LQRTracker
    from mpc.lpv.controller import LPVMPC
    from testbed.controllers import COMPENSATION, wrap
    from testbed.terminal_cache import load_certificate

    traj, p = setup.trajectory, setup.params
    ing = load_certificate(p)[0]
    box = p.with_(e_max=(*p.e_max[:3], 0.15), name=f"{p.name}-box0.15")
    n20 = p.with_(horizon=20, name=f"{p.name}-n20")
    inner = {
        "lpv box 0.15": lambda: LPVMPC(traj, box, load_certificate(box)[0]),
        "lpv tan": lambda: TanSteering(LPVMPC(traj, p, ing)),
        "lqr tan": lambda: TanSteering(LQRTracker(traj, p)),
        "lpv no set": lambda: LPVMPC(traj, p, ing, terminal_set="none"),
        "lpv N=20": lambda: LPVMPC(traj, n20, load_certificate(n20)[0]),
    }
    return {name: wrap(make(), traj, p, COMPENSATION["sav"]) for name, make in inner.items()}


def run_cell(cell: str) -> dict[str, tuple[str, float, float]]:
    """{variant: (status, max e_y in cm, windowed change of w_delta in rad/s)} of one cell."""
    from testbed.experiment import Experiment, prepare
    from testbed.perturb import parse

    scenario, _, perturb = cell.partition(":")
    exp = Experiment(scenario=scenario, controllers=("lpv", "lqr", "nmpc"),
                     perturb=parse(perturb).changes())
    setup = prepare(exp)
    setup.controllers.update(_variants(setup))
    runs = setup.runner().run()
    summary = setup.summary(runs, 0.0)["controllers"]
    out = {}
    for name in VARIANTS:
        c = summary[name]
        out[name] = (c["status"], 100.0 * c["lateral_error_m"]["max"],
                     (c.get("command_smoothness") or {}).get("w_change_rms_max_radps", math.nan))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", nargs="+", default=list(DEFAULT_CELLS), metavar="CELL",
                    help="scenario or scenario:key=value,... (default: the cells of issue "
                         "27's note)")
    args = ap.parse_args(argv)
    print("| cell | " + " | ".join(VARIANTS) + " |")
    print("|---|" + "---|" * len(VARIANTS))
    for cell in args.cells:
        res = run_cell(cell)
        row = [f"{e:.2f}, {w:.2f}" + ("" if st == "completed" else f" ({st})")
               for st, e, w in (res[v] for v in VARIANTS)]
        print(f"| {cell} | " + " | ".join(row) + " |", flush=True)
    print("\nEach entry: max e_y (cm), windowed change of w_delta (rad/s).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
