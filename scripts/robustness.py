"""A car the controllers do not know: the model-error campaign against issue 27's goals.

    python scripts/robustness.py --out results/model-error            (run it; the tables)
    python scripts/robustness.py --out results/model-error --write    (also the docs)

It runs ``testbed sweep examples/model_error.toml --out DIR`` (which resumes, so a second call
only reads the records): every built-in scenario and six full laps of real circuits at 1:15,
each on the nominal car and on nine cars that differ from the controllers' model one way at a
time, with lpv, nmpc, lqr and pure pursuit in lockstep on `sav`. ``--perturb`` changes the
plant alone: the controllers know the nominal identified model and the sensors, and the
compensation estimates the tyres and the steering delay online (mpc.compensation.compensator). Each
perturbed cell is held, controller by controller, to its goal against the same controller's
nominal run on the same reference (its max e_y):

- tyre x0.8 and x1.2, mass x1.3 and x0.7: at most max(1.5 x nominal, nominal + 0.5 cm);
- tyre x0.6 and x1.4: completed, at most 2.5 x nominal;
- extra delay 0.3 s: completed, at most 3 x nominal; 0.15 s: the windowed change of w_delta at
  most 0.5 rad/s;
- (a ratio goal and the comparisons below hold above a floor of 1 mm, the regression's: a
  nominal error of 0.1 mm makes any ratio meaningless);
- friction x0.5: completed (every reference here asks less than 70 % of that grip);
- the LPV MPC's max e_y at most 1.1 x the LQR's and 1.1 x the NMPC's in every cell (or within
  1 mm of them);
- in every perturbed cell that completes, the chatter goals: the per-period change of w_delta
  at most 0.5 rad/s and of a at most 0.15 m/s^2 (2 s windowed RMS), or, where the reference
  itself asks more, 1.5 x the same controller's on the `ideal` plant (run here for those),
  or 1.5 x what the perturbed car's own steady steering asks along the reference's time law
  (testbed.grip's ``w_change_rms_max_radps``), where that is more: the kinematic car needs no
  understeer angle, the identified one does.

A miss is put down to the steering when the car's perturbation takes the reference, near
where the run had its max e_y (from 2 s of the reference's time before that point to 1 s
after it, the MPCs' preview: the summary's ``lateral_error_m.at_s_m``), to at least 90 % of
the tightest steady turn this car holds at the reference's speed (testbed.grip.steering_share,
measured on the perturbed plant itself: testbed.plant.steady_map; a delay leaves the car's
steady turns as they are), to the friction circle when
the reference asks more than 80 % of the plant's grip (``grip``), and a chatter miss to the
reference when the nominal run misses the same goal. Each other miss of the LPV MPC is run
again with an oracle in the estimate's place (``DIR/oracles.json`` keeps them): with a
wrong car, the plant's true tyre scales (for a mass, the scales the estimate ends the run
with) from the first period the estimate learns from in which the car answered the steering
(the wheel moved or the car yawed; the compensation's ``tyres_known``), so what is left was set
before the car's first answer to the steering, which no estimate can know
sooner; with a delay, the delay known from the start. Where the tyres' oracle misses the goal
it runs once more with the same scales from the first step (``tyres_known_from_start``). A
miss the oracle still misses, with no more error than the online run, is put down to the
car's first answer (the information the car gives: the oracle from the start meets the goal),
to the car known (it misses even so: the controller knowing the car), or, for a delay, to
more than its estimate, or, where the best open-loop start found on the plant itself (the car
and the reference known: testbed.best_start, over the steering's whole delay and 0.5 s after
it) misses the goal too, to the start; one the oracle meets, to the estimate, except for a
delay whose oracle from the car's first answer (the true delay from the moment the nominal
car's wheel would have answered the first steering, ``delay_known_s``: no controller can tell
a longer delay sooner) still misses it: that miss was set before the car's first answer, by commands
that the nominal car and this one would have had alike; where the oracle does worse
than the estimate it bounds nothing, and the list says so, unless from the start it does
worse too: then to the model (its structure, with the car's own scales, fails where the
estimate's scales absorb part of it). No limit is an excuse where another controller meets
its own goals in the same cell (the count by kind leaves those out). A noise study follows:
the estimates and max e_y on `paper` at noise 1, 2 and 4, three seeds each.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import json
import statistics
from pathlib import Path

from testbed.cli.commands import main as testbed
from testbed.grip import STEER_WARN_SHARE
from testbed.output.docblocks import replace_block
from testbed.output.provenance import made_on, require_pinned

REPO = Path(__file__).resolve().parents[1]
CAMPAIGN = REPO / "examples" / "model_error.toml"
MARK = "scripts/robustness.py"
FIGURE = REPO / "docs" / "figures" / "model-error.png"
CONTROLLERS = ("lpv", "nmpc", "lqr", "pure-pursuit")
CHATTER_W, CHATTER_A = 0.5, 0.15
# Out of steering: a perturbation of the car (its tyres, its mass) takes the reference to at
# least testbed.grip's warning share (90 %) of the tightest steady turn the car holds at the
# reference's speed, near the run's max e_y (below). (Measured on this campaign: no cell falls
# between 84 and 98 %; from 98 % up every controller missed its e_y goal in every cell but
# `hairpin` tyres x0.8, where the two MPCs met it. A delay leaves the car's steady turns
# alone: its cells share their nominal run's share, at which the nominal run met its own.)
# Where a miss is (issue 27): the steering share is read on the reference near the run's max
# e_y, from BEFORE_S before it (the turn whose shortfall the error builds over; the car runs
# wide after the tightest point) to AHEAD_S after (the MPCs' preview, 10 periods: a controller
# may leave the line early for a turn ahead). Read over the whole lap, MoscowRaceway tyres x0.8
# was put down to a 90 % turn at s = 262 m, while its max e_y is at a 65 % kink at 165 m.
BEFORE_S, AHEAD_S = 2.0, 1.0
# The drive at its limit before a miss's max e_y (summary.json's lateral_error_m
# drive_limited_s): said from a control period of it on. There the outer rear motor's torque
# falls short and the car yaws up to 9 % less than the compensation's model
# (tests/test_plant.py): a limit of the car, but one a speed loop that knew the drive's
# torque-speed line could keep off, so the listing says it and counts no miss by it.
DRIVE_NOTE_S = 0.1
# Errors are compared above the regression's floor of 1 mm (testbed.regression.FLOORS: about
# what the plant's sensors and 10 Hz resolve): on a reference where a controller's nominal max
# e_y is 0.1 mm (IMS), a ratio says nothing.
FLOOR_M = 0.001
# The best start's search window after the steering's whole delay (s): the commands of the
# delay's wait and of half a second after it (testbed.best_start).
START_AFTER_S = 0.5
NOISE, SEEDS = (1.0, 2.0, 4.0), (0, 1, 2)
# Each perturbation: its label and goal (the ratio to nominal it may reach, whether it must
# complete, whether the chatter goal of 0.15 s applies).
GOALS = {
    "tyre_stiffness=0.8": ("tyre ×0.8", "minor"), "tyre_stiffness=1.2": ("tyre ×1.2", "minor"),
    "mass=1.3": ("mass ×1.3", "minor"), "mass=0.7": ("mass ×0.7", "minor"),
    "tyre_stiffness=0.6": ("tyre ×0.6", 2.5), "tyre_stiffness=1.4": ("tyre ×1.4", 2.5),
    "delay_s=0.15": ("delay +0.15 s", None), "delay_s=0.3": ("delay +0.3 s", 3.0),
    "friction=0.5": ("friction ×0.5", None),
}


def limit_m(goal, nominal_m: float) -> float:
    if goal == "minor":
        return max(1.5 * nominal_m, nominal_m + 0.005)
    # The ratio against the nominal run or the floor, whichever is more: as the tables show it.
    return float("inf") if goal is None else goal * max(nominal_m, FLOOR_M)


def goal_text(goal) -> str:
    if goal == "minor":
        return "≤ max(1.5×, +0.5 cm)"
    return "completes" if goal is None else f"completes, ≤ {goal:g}×"


def load(out: Path) -> dict:
    """{(reference, perturbation): {"controllers": {name: summary}, "experiment": ...}}."""
    from testbed.sweep.report import load as load_campaign

    cells, records, _ = load_campaign(out)
    by_hash = {c["hash"]: c for c in cells["cells"]}
    res = {}
    for rec in records:
        cell = by_hash.get(rec.get("hash"))
        if cell is None or rec.get("status") != "done":
            continue
        f = cell["factors"]
        # A reference file's factor is its path and options; its short label is its name.
        ref = cells.get("labels", {}).get("reference", {}).get(f["reference"], f["reference"])
        res[(ref, f["perturbation"])] = {"controllers": rec["controllers"],
                                         "experiment": cell["experiment"]}
    return res


def ey(c: dict) -> float:
    v = c["lateral_error_m"]["max"]
    return float("nan") if v is None else float(v)


def share_near(exp: dict, c: dict) -> float:
    """The largest share of the tightest steady turn the perturbed car holds that the cell's
    reference asks near where controller run ``c`` had its max e_y (testbed.grip.steering_share):
    from :data:`BEFORE_S` of the reference's time before that point to :data:`AHEAD_S` after."""
    at = c["lateral_error_m"].get("at_s_m")
    if at is None:
        raise SystemExit("robustness.py: the campaign's records do not say where each max e_y "
                         "was (summary.json's lateral_error_m.at_s_m): run it into a fresh "
                         "--out folder")
    return _share_near(json.dumps(exp, sort_keys=True), round(float(at), 3))


@functools.cache
def _share_near(exp_json: str, at_s_m: float) -> float:
    from testbed.experiment import Experiment, prepare
    from testbed.grip import steering_share
    from testbed.perturb import Perturbation
    from testbed.plant.steady_map import steady_map

    exp = json.loads(exp_json)
    traj = prepare(Experiment.from_dict(exp), build=False).trajectory
    pert = Perturbation(**exp["perturb"])
    steady = steady_map(exp["plant"], pert if pert.any else None)
    t = float(traj.time_at(at_s_m))
    lo, hi = (float(traj.s_at_time(max(t - BEFORE_S, 0.0))),
              float(traj.s_at_time(t + AHEAD_S)))
    return steering_share(traj, steady, lo, hi)[0]


def demands(exp: dict) -> tuple[float, float, float]:
    """The shares of the plant's grip and of its steering the cell's reference asks, and the
    change of steering rate its steady steering asks (rad/s, testbed.grip, for the perturbed
    plant)."""
    return _demands(json.dumps(exp, sort_keys=True))


@functools.cache
def _demands(exp_json: str) -> tuple[float, float, float]:
    from testbed.experiment import Experiment, prepare

    setup = prepare(Experiment.from_dict(json.loads(exp_json)), build=False)
    return (setup.grip["share"], setup.steering["share"] or 0.0,
            setup.steering["w_change_rms_max_radps"] or 0.0)


class IdealChatter:
    """The chatter goal where a reference asks more: 1.5 x the controller's own on `ideal`
    (its nominal run there, made on demand and kept), or 1.5 x the change of steering rate
    the perturbed car's own steady steering asks along the reference, where that is more (the
    kinematic car of `ideal` needs no understeer angle: on `gipsa-track` its controllers
    command 0.47 rad/s, while the identified car's steady steering alone asks 0.83)."""

    def __init__(self) -> None:
        self.cache: dict[str, dict] = {}

    def limits(self, exp: dict, name: str) -> tuple[float, float]:
        from testbed.experiment import Experiment, run_experiment
        from testbed.runner import summarize

        key = json.dumps({k: exp[k] for k in ("scenario", "trajectory", "reference_options")},
                         sort_keys=True)
        if key not in self.cache:
            e = Experiment.from_dict({**exp, "plant": "ideal", "perturb": {}})
            _, runs = run_experiment(e)
            self.cache[key] = {n: summarize(r)["command_smoothness"] for n, r in runs.items()}
        sm = self.cache[key][name]
        asked = demands(exp)[2]
        return (max(CHATTER_A, 1.5 * (sm["a_change_rms_max_mps2"] or 0.0)),
                max(CHATTER_W, 1.5 * max(sm["w_change_rms_max_radps"] or 0.0, asked)))


def _own_misses(c: dict, n: dict, goal, exp: dict, name: str, ideal: IdealChatter
                ) -> tuple[list[str], bool]:
    """A controller's misses of its own goals in a cell (completed, its e_y goal against its
    nominal run ``n``, the chatter goal), and whether its nominal run misses the chatter goal
    too."""
    misses = []
    if c["status"] != "completed":
        misses.append(c["status"])
    elif ey(c) > limit_m(goal, ey(n)):
        misses.append(f"{ey(c) / max(ey(n), FLOOR_M):.2f}× nominal")
    sm = c["command_smoothness"]
    w, a = sm["w_change_rms_max_radps"] or 0.0, sm["a_change_rms_max_mps2"] or 0.0
    nominal_chatters = False
    if c["status"] == "completed" and (w > CHATTER_W or a > CHATTER_A):
        ga, gw = ideal.limits(exp, name)
        if w > gw or a > ga:
            misses.append(f"chatter (Δw {w:.2f} rad/s, Δa {a:.2f} m/s²)")
            ns = n["command_smoothness"]
            nominal_chatters = ((ns["w_change_rms_max_radps"] or 0.0) > gw
                                or (ns["a_change_rms_max_mps2"] or 0.0) > ga)
    return misses, nominal_chatters


class Oracles:
    """The LPV MPC's run of a cell with an oracle in the estimate's place (module
    docstring), made on demand and kept in ``DIR/oracles.json`` (a second call reads it)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.cache: dict[str, float] = {}
        if path is not None and path.is_file():
            self.cache = json.loads(path.read_text())

    @staticmethod
    def changes(pert: str, c: dict) -> tuple[dict, str] | None:
        """The compensation's changes for the oracle of ``pert`` and what it knows; None
        where there is none (friction, which the controllers' model has no term for)."""
        from mpc.vehicle import SAV_ACTUATORS as A

        key, _, value = pert.partition("=")
        if key == "tyre_stiffness":
            return ({"tyres_known": [float(value)] * 2},
                    "its tyres known from the car's first answer on")
        if key == "mass":
            est = c.get("estimates") or {}
            if "stiffness_front" not in est:
                return None
            known = [est["stiffness_front"], est["stiffness_rear"]]
            return ({"tyres_known": known}, "the tyres it ends with known from the car's "
                                           "first answer on")
        if key == "delay_s":
            d = float(value)
            return ({"estimate_delay": False, "steer_delay_s": A.steer_delay_s + d,
                     "delay_s": A.steer_lag_s + d, "drive_delay_s": A.drive_delay_s + d},
                    "the delay known from the start")
        return None

    def best_start_m(self, exp: dict, window_s: float) -> float:
        """The max e_y of the best open-loop start found on the cell's plant over its first
        ``window_s`` (testbed.best_start: the car and the reference known)."""
        from testbed.best_start import best_start
        from testbed.experiment import Experiment, prepare

        key = json.dumps({"best_start_s": window_s, **exp}, sort_keys=True)
        if key not in self.cache:
            setup = prepare(Experiment.from_dict(exp), build=False)
            self.cache[key] = best_start(setup, window_s).e_y_max_m
            if self.path is not None:
                self.path.write_text(json.dumps(self.cache, indent=1, sort_keys=True))
        return self.cache[key]

    @staticmethod
    def delay_from_answer(pert: str) -> dict:
        """The compensation's changes for the delay's oracle from the car's first answer:
        the plant's steering delay in the estimate's place from the moment the nominal car's
        wheel would have answered the first steering (DelayEstimator's ``known``)."""
        from mpc.vehicle import SAV_ACTUATORS as A

        return {"delay_known_s": A.steer_delay_s + float(pert.partition("=")[2])}

    def max_e_y_m(self, exp: dict, changes: dict) -> float:
        from testbed.experiment import Experiment, run_experiment
        from testbed.runner import summarize

        e = {**exp, "controllers": ["lpv"],
             "compensation_changes": {**exp.get("compensation_changes", {}), **changes}}
        key = json.dumps(e, sort_keys=True)
        if key not in self.cache:
            _, runs = run_experiment(Experiment.from_dict(e))
            s = summarize(runs["lpv"])
            self.cache[key] = (float("inf") if s["status"] != "completed"
                               else float(s["lateral_error_m"]["max"]))
            if self.path is not None:
                self.path.write_text(json.dumps(self.cache, indent=1, sort_keys=True))
        return self.cache[key]


def evaluate(res: dict, oracles: Oracles | None = None) -> tuple[list[dict], list[str]]:
    """Every perturbed cell and controller against its goals: rows of (reference,
    perturbation, controller, ratio, misses), and the references."""
    refs = sorted({r for r, p in res if p == "nominal"})
    ideal = IdealChatter()
    oracles = oracles or Oracles(None)
    out = []
    for (ref, pert), cell in sorted(res.items()):
        if pert == "nominal" or pert not in GOALS or (ref, "nominal") not in res:
            continue
        goal = GOALS[pert][1]
        cs, nom = cell["controllers"], res[(ref, "nominal")]["controllers"]
        # Each controller's own goals first (completed, its e_y goal, the chatter goal): a
        # controller that meets them all in this cell disproves any limit put forward below.
        own = {name: _own_misses(cs[name], nom[name], goal, cell["experiment"], name, ideal)
               for name in CONTROLLERS if name in cs}
        for name, (misses, nominal_chatters) in own.items():
            c, n = cs[name], nom[name]
            ratio = ey(c) / max(ey(n), FLOOR_M)
            misses = list(misses)
            if name == "lpv":
                for other in ("lqr", "nmpc"):
                    if other in cs and ey(c) > max(1.1 * ey(cs[other]), ey(cs[other]) + FLOOR_M):
                        misses.append(f"{ey(c) / ey(cs[other]):.2f}× {other}")
            why = ""
            if misses:
                grip = demands(cell["experiment"])[0]
                # Where this run's max e_y was: a limit must hold there, not elsewhere on it.
                steer = share_near(cell["experiment"], c)
                nominal_steer = share_near(res[(ref, "nominal")]["experiment"], c)
                # The perturbed car's own authority: a delay or the sensors leave the car's
                # steady turns, and the share its nominal run drives at, as they are.
                if steer >= STEER_WARN_SHARE and steer > nominal_steer + 0.005:
                    why = (f"out of steering: the reference asks {steer:.0%} of the tightest "
                           "steady turn this car holds there")
                elif grip > 0.8:
                    why = "friction circle"
                elif nominal_chatters and len(misses) == 1:
                    why = "the nominal run chatters too"
            yardstick = limit_m(goal if goal is not None else "minor", ey(n))
            if (name == "lpv" and not why and goal is not None
                    and any(m.endswith("× nominal") for m in misses)
                    and (ch := Oracles.changes(pert, c)) is not None):
                # Which part of the e_y miss an estimate could have removed: the oracle's run,
                # held to the same goal.
                known_m = oracles.max_e_y_m(cell["experiment"], ch[0])
                # The tyres' oracle again from the first step, where the first does not meet
                # the goal: is what is left for want of knowing them before the car answers?
                start_m = (oracles.max_e_y_m(cell["experiment"],
                                             {**ch[0], "tyres_known_from_start": True})
                           if "tyres_known" in ch[0] and known_m > yardstick else None)
                start = ("" if start_m is None else
                         f"; known from the start, {100 * start_m:.2f} cm")
                if known_m > max(ey(c), yardstick):
                    # Knowing more did worse: the oracle bounds nothing here, unless known
                    # from the start it does worse too: then the model, with the car's own
                    # scales, is what fails (its structure, not what it knows).
                    if start_m is not None and start_m > max(ey(c), yardstick):
                        why = (f"the model: with {ch[1]}, {100 * known_m:.2f} cm{start}, "
                               "more than with its own estimate")
                    else:
                        why = ""
                        misses.append(f"with {ch[1]}, {100 * known_m:.2f} cm{start}: more, "
                                      "so no bound")
                elif known_m > yardstick and pert.startswith("delay"):
                    # Known from the start it still misses: is the start itself beyond reach?
                    # The best open-loop start found on this plant, over the steering's whole
                    # delay and START_AFTER_S after it (testbed.best_start).
                    window = START_AFTER_S + ch[0]["steer_delay_s"]
                    best_m = oracles.best_start_m(cell["experiment"], window)
                    known = f"with {ch[1]}, {100 * known_m:.2f} cm"
                    if best_m > yardstick:
                        why = (f"the start: {known}; the best start found on the plant, "
                               f"the car and the reference known, {100 * best_m:.2f} cm "
                               f"within the first {window:.1f} s")
                    else:
                        why = (f"more than the delay's estimate: {known}; the best start "
                               f"found, {100 * best_m:.2f} cm, meets the goal")
                elif known_m > yardstick and start_m is not None and start_m > yardstick:
                    # Known from the first step it still misses: not the knowledge's.
                    why = (f"the car known: with {ch[1]}, {100 * known_m:.2f} cm{start}, "
                           "still beyond the goal")
                elif known_m > yardstick:
                    why = (f"set before the car's first answer: with {ch[1]}, "
                           f"{100 * known_m:.2f} cm{start}, which meets the goal")
                elif pert.startswith("delay"):
                    # Known from the start it meets the goal. Known from the first moment the
                    # car can show it (the nominal car's wheel would have answered by then)?
                    answer_m = oracles.max_e_y_m(cell["experiment"],
                                                 Oracles.delay_from_answer(pert))
                    known = (f"with {ch[1]}, {100 * known_m:.2f} cm meets the goal; from the "
                             f"car's first answer, {100 * answer_m:.2f} cm")
                    if answer_m > max(ey(c), yardstick):
                        misses.append(f"{known}: more, so no bound")
                    elif answer_m > yardstick:
                        why = f"set before the car's first answer: {known}"
                    else:
                        why = f"the estimate: {known}, which meets it too"
                else:
                    why = (f"the estimate: with {ch[1]}, {100 * known_m:.2f} cm meets the "
                           "goal")
            # A limit is no excuse where another controller meets its own goals in the same
            # cell, with no more error than this one.
            better = [o for o in own if o != name and not own[o][0] and ey(cs[o]) <= ey(c)]
            out.append({"reference": ref, "perturbation": pert, "controller": name,
                        "ratio": ratio, "e_y_cm": 100 * ey(c), "nominal_cm": 100 * ey(n),
                        "of_goal": ey(c) / yardstick, "status": c["status"],
                        "misses": misses, "why": why, "better": better,
                        "drive_s": c["lateral_error_m"].get("drive_limited_s")})
    return out, refs


def tables(rows: list[dict], refs: list[str], res: dict) -> str:
    lines = ["Max e_y against the same controller's nominal run on the same reference (or 1 "
             "mm, where that is less): the median and (worst) ratio over the references; a cell "
             "that was lost counts as its ratio at the loss. In the last column, the cells "
             "where the LPV MPC misses a goal (its own, or 1.1× the LQR's or the NMPC's, or "
             "the chatter goal).", "",
             "| perturbation | goal | " + " | ".join(f"`{c}`" for c in CONTROLLERS)
             + " | `lpv` misses |", "|---|---|" + "---|" * (len(CONTROLLERS) + 1)]
    for pert, (label, goal) in GOALS.items():
        cells = []
        for name in CONTROLLERS:
            rs = [r["ratio"] for r in rows if r["perturbation"] == pert
                  and r["controller"] == name]
            lost = sum(1 for r in rows if r["perturbation"] == pert and r["controller"] == name
                       and r["status"] != "completed")
            cells.append("-" if not rs else f"{statistics.median(rs):.2f} ({max(rs):.2f})"
                         + (f", {lost} lost" if lost else ""))
        miss = [r for r in rows if r["perturbation"] == pert and r["controller"] == "lpv"
                and r["misses"]]
        lines.append(f"| {label} | {goal_text(goal)} | " + " | ".join(cells) + f" | "
                     f"{len(miss)} of {len(refs)} |")
    med = {c: 100 * statistics.median(ey(res[(r, "nominal")]["controllers"][c]) for r in refs)
           for c in CONTROLLERS}
    nominal = [f"`{c}` {m:.2f}" for c, m in med.items()]
    lines += ["", "Nominal max e_y (cm), median over the references: " + ", ".join(nominal)
              + ".", "", "Every missed goal of the LPV MPC (and why, where a limit explains it):",
              ""]
    for r in rows:
        if r["controller"] == "lpv" and r["misses"]:
            met = (f"; {', '.join(r['better'])} meet{'s' if len(r['better']) == 1 else ''} "
                   "its own goal there" if r["better"] else "")
            lines.append(f"- {GOALS[r['perturbation']][0]}, {r['reference']}: "
                         f"{r['e_y_cm']:.2f} cm against {r['nominal_cm']:.2f} nominal; "
                         + "; ".join(r["misses"]) + (f" ({r['why']})" if r["why"] else "")
                         + met + _drive_note(r))
    missed = [r for r in rows if r["controller"] == "lpv" and r["misses"]]
    if not missed:
        lines.append("- none")
    else:
        kinds = {"out of steering": 0, "friction circle": 0, "the nominal run chatters too": 0,
                 "the start": 0,
                 "set before the car's first answer": 0, "more than the delay's estimate": 0,
                 "the estimate": 0, "the car known": 0, "the model": 0}
        disproved = 0
        for r in missed:
            kind = next((k for k in kinds if r["why"].startswith(k)), None)
            if kind and r["better"]:
                disproved += 1  # another controller meets its own goals: no limit holds
            elif kind:
                kinds[kind] += 1
        told = [f"{k} {v}" for k, v in kinds.items() if v]
        rest = len(missed) - sum(kinds.values()) - disproved
        drive = sum(bool(_drive_note(r)) for r in missed)
        lines += ["", f"Of the {len(missed)}: " + ", ".join(told)
                  + (f", where another controller meets its own goals {disproved}"
                     if disproved else "") + (f", unexplained {rest}" if rest else "") + "."
                  + (f" In {drive} of them the drive was at its limit before the max (a "
                     "limit of the car the compensation's model does not have: it explains, "
                     "it is not counted as one)." if drive else "")]
    return "\n".join(lines)


def _drive_note(r: dict) -> str:
    """What the listing says of a miss whose run had its drive at the limit before the max:
    at least DRIVE_NOTE_S of a rear motor at its supply voltage in the 2 s before it."""
    s = r.get("drive_s")
    if s is None or s < DRIVE_NOTE_S:
        return ""
    return (f"; the drive at its limit for {s:.1f} s of the 2 s before it (a rear motor at its "
            "supply voltage: the car yaws less than the model then)")


def figure(rows: list[dict], path: Path) -> None:
    """Each cell's max e_y as a share of what its goal allows (1: the goal), per perturbation
    and controller; hollow: out of steering (near the run's max e_y, the reference asks at
    least 90 % of this car's steering)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    perts = list(GOALS)
    fig, ax = plt.subplots(figsize=(12, 4.8))
    colours = {"lpv": "C0", "nmpc": "C1", "lqr": "C2", "pure-pursuit": "C3"}
    for i, pert in enumerate(perts):
        for j, name in enumerate(CONTROLLERS):
            sel = [r for r in rows if r["perturbation"] == pert and r["controller"] == name]
            y = np.array([min(max(r["of_goal"], 0.05), 30.0) for r in sel])
            x = i + (j - 1.5) * 0.18 + np.linspace(-0.05, 0.05, len(sel))
            limited = np.array([r["why"].startswith("out of steering") for r in sel], dtype=bool)
            ax.scatter(x[~limited], y[~limited], s=14, color=colours[name], alpha=0.85,
                       label=name if i == 0 else None)
            ax.scatter(x[limited], y[limited], s=18, facecolors="none",
                       edgecolors=colours[name], alpha=0.85)
    ax.axhline(1.0, color="k", ls="--", lw=1)
    ax.set_yscale("log")
    ax.set_yticks([0.1, 0.2, 0.5, 1, 2, 5, 10, 20])
    ax.get_yaxis().set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    short = {"minor": "≤ 1.5× or +0.5 cm", None: "completes"}
    ax.set_xticks(range(len(perts)), [
        f"{GOALS[p][0]}\n{short.get(GOALS[p][1]) or f'≤ {GOALS[p][1]:g}×'}" for p in perts],
        fontsize=8)
    ax.set_ylabel("max e_y / what the goal allows")
    ax.set_title("A car the controllers do not know: each dot one reference; below the dashed "
                 "line the goal is met.\nHollow: out of steering near the run's max e_y (its "
                 "tyres or mass take the reference there to ≥ 90 % of the tightest steady turn "
                 "the car holds).\nWhere the goal is to complete, the yardstick is "
                 "max(1.5×, +0.5 cm) of the nominal max e_y.", fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(loc="upper left", ncols=4, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def noise_study(out: Path) -> str:
    lines = ["Noise (`--perturb noise=N`, `paper`, seeds " + ", ".join(map(str, SEEDS))
             + "): the LPV MPC's tyre estimate (geometric mean of the two axles) and steering "
             "delay at the end (mean ± half the spread over seeds) and max e_y (cm), LPV / NMPC, "
             "worst over seeds.", "", "| noise | θ̂ | steering delay (s) | max e_y (cm) |",
             "|---|---|---|---|"]
    for level in (0.0, *NOISE):
        th, dl, e_l, e_n = [], [], [], []
        for seed in SEEDS:
            folder = out / "noise" / f"paper-{level:g}-{seed}"
            argv = ["run", "--scenario", "paper", "--controllers", "lpv,nmpc", "--out",
                    str(folder), "--overwrite", "--no-plots", "--no-replay", "--seed", str(seed)]
            if level:
                argv += ["--perturb", f"noise={level:g}"]
            with contextlib.redirect_stdout(io.StringIO()):
                testbed(argv)
            cs = json.loads((folder / "summary.json").read_text())["controllers"]
            est = cs["lpv"].get("estimates", {})
            th.append(est.get("stiffness_scale", float("nan")))
            dl.append(est.get("steer_delay_s", float("nan")))
            e_l.append(100 * ey(cs["lpv"]))
            e_n.append(100 * ey(cs["nmpc"]))
        lines.append(f"| {level:g} | {statistics.mean(th):.3f} ± {(max(th) - min(th)) / 2:.3f} | "
                     f"{statistics.mean(dl):.3f} ± {(max(dl) - min(dl)) / 2:.3f} | "
                     f"{max(e_l):.2f} / {max(e_n):.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True,
                    help="the campaign's folder (resumed if it holds one)")
    ap.add_argument("--write", action="store_true",
                    help="put the tables into BENCHMARKS.md and docs/robustness.md and draw "
                         "docs/figures/model-error.png")
    ap.add_argument("--workers", type=int, default=None, help="the campaign's workers")
    args = ap.parse_args(argv)
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        require_pinned("scripts/robustness.py --write")
    sweep = ["sweep", str(CAMPAIGN), "--out", str(args.out)]
    if args.workers:
        sweep += ["--workers", str(args.workers)]
    code = testbed(sweep)  # resumes when the folder holds the campaign already
    if code not in (0, 1):
        return code
    res = load(args.out)
    rows, refs = evaluate(res, Oracles(args.out / "oracles.json"))
    text = tables(rows, refs, res) + "\n\n" + noise_study(args.out)
    print(text)
    figure(rows, FIGURE if args.write else args.out / "model-error.png")
    if args.write:
        body = (f"## A car the controllers do not know\n\nMade by `python {MARK} --out DIR "
                f"--write` on {made_on()}: the campaign `examples/model_error.toml` "
                f"(`testbed sweep`), {len(refs)} references × 10 cars × "
                f"{len(CONTROLLERS)} controllers on the `sav` plant. Its figure is "
                f"`docs/figures/model-error.png`.\n\n{text}")
        for doc in (REPO / "BENCHMARKS.md", REPO / "docs" / "robustness.md"):
            replace_block(doc, MARK, body)
        print("wrote BENCHMARKS.md, docs/robustness.md and docs/figures/model-error.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
