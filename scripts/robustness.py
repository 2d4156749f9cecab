"""A car the controllers do not know: model errors against issue 13's goals, both controllers.

    python scripts/robustness.py --out results/robustness            (the tables)
    python scripts/robustness.py --out DIR --write                   (also into the docs)

Every cell is one `testbed run --scenario S --perturb FAULT --controllers lpv,nmpc` on the `sav`
plant: `--perturb` changes the plant alone, so each cell measures what a wrong model costs. The
controllers know only the nominal identified model and the sensors; the compensation estimates
the tyres' stiffness online (mpc.compensation). Each cell is held to the goals:
- faults of about 20 % (tyre stiffness 0.8 and 1.2, mass and yaw inertia 1.3, 30 ms of extra
  actuator delay, friction 0.7): max e_y at most 1.5 times the nominal run's, or within 0.5 cm
  of it, whichever is larger;
- tyre stiffness 0.6 and 1.4: completed, max e_y at most 3 times the nominal run's;
- the LPV MPC's max e_y at most 1.1 times the NMPC's;
- the commands' smoothness (testbed.smoothness) within the chatter goals: the per-period change
  of w_delta at most 0.5 rad/s and of a at most 0.15 m/s^2 (2 s windowed RMS), or where the
  reference itself demands more, at most 1.5 times the same controller's value on `ideal`.
A noise study follows: the stiffness estimate's final value and spread over seeds at each noise
level, on `paper`.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import statistics
from pathlib import Path

from testbed.cli import main as testbed
from testbed.docblocks import replace_block
from testbed.provenance import made_on, require_pinned

SCENARIOS = ("paper", "gipsa-track", "chicane")
MINOR = {"tyre_stiffness=0.8": "tyre ×0.8", "tyre_stiffness=1.2": "tyre ×1.2",
         "mass=1.3": "mass ×1.3", "inertia=1.3": "inertia ×1.3", "delay_s=0.03": "delay +30 ms",
         "friction=0.7": "friction ×0.7"}
MAJOR = {"tyre_stiffness=0.6": "tyre ×0.6", "tyre_stiffness=1.4": "tyre ×1.4"}
NOISE = (1.0, 2.0, 4.0)
SEEDS = (0, 1, 2)
CHATTER_W, CHATTER_A = 0.5, 0.15
MARK = "scripts/robustness.py"
REPO = Path(__file__).resolve().parents[1]


def run(out: Path, scenario: str, perturb: str | None, plant: str = "sav",
        seed: int = 0) -> dict:
    folder = out / f"{scenario}-{plant}-{perturb or 'nominal'}-{seed}".replace("=", "")
    argv = ["run", "--scenario", scenario, "--controllers", "lpv,nmpc", "--plant", plant,
            "--out", str(folder), "--overwrite", "--no-plots", "--no-replay", "--seed", str(seed)]
    if perturb:
        argv += ["--perturb", perturb]
    with contextlib.redirect_stdout(io.StringIO()):
        testbed(argv)
    return json.loads((folder / "summary.json").read_text())


def ey(c: dict) -> float:
    return c["lateral_error_m"]["max"] or float("nan")


def chatter_goal(ideal: dict, name: str) -> tuple[float, float]:
    sm = ideal["controllers"][name]["command_smoothness"]
    return (max(CHATTER_A, 1.5 * sm["a_change_rms_max_mps2"]),
            max(CHATTER_W, 1.5 * sm["w_change_rms_max_radps"]))


def cell(summary: dict, nominal: dict, ideal: dict, major: bool) -> tuple[str, list[str]]:
    """The cell's text and what misses a goal."""
    cs = summary["controllers"]
    misses = []
    parts = []
    for name in ("lpv", "nmpc"):
        c, n = cs[name], nominal["controllers"][name]
        limit = 3.0 * ey(n) if major else max(1.5 * ey(n), ey(n) + 0.005)
        sm = c["command_smoothness"]
        ga, gw = chatter_goal(ideal, name)
        if c["status"] != "completed":
            misses.append(f"{name} {c['status']}")
        if ey(c) > limit:
            misses.append(f"{name} e_y {100 * ey(c):.2f} > {100 * limit:.2f} cm")
        if (sm["w_change_rms_max_radps"] or 0) > gw or (sm["a_change_rms_max_mps2"] or 0) > ga:
            misses.append(f"{name} chatter")
        parts.append(f"{100 * ey(c):.2f}")
    ratio = ey(cs["lpv"]) / ey(cs["nmpc"])
    if ratio > 1.1:
        misses.append(f"LPV/NMPC {ratio:.2f}")
    th = cs["lpv"].get("estimates", {}).get("stiffness_scale")
    text = " / ".join(parts) + f" ({ratio:.2f})" + (f", θ̂ {th:.2f}" if th else "")
    return text + (" ✗" if misses else " ✓"), misses


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for the runs")
    ap.add_argument("--write", action="store_true",
                    help="put the tables into BENCHMARKS.md and docs/robustness.md")
    args = ap.parse_args(argv)
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        require_pinned("scripts/robustness.py --write")
    faults = {**MINOR, **MAJOR}
    lines = ["Max e_y (cm), LPV / NMPC, their ratio, and the LPV MPC's final stiffness estimate "
             "θ̂ (1 is the identified tyres; the nominal car reads about 1.1, the differential's "
             "yaw moment); ✓ every goal met, ✗ see the notes.", "",
             "| fault | " + " | ".join(SCENARIOS) + " |", "|---|" + "---|" * len(SCENARIOS)]
    notes = []
    nominal = {s: run(args.out, s, None) for s in SCENARIOS}
    ideal = {s: run(args.out, s, None, plant="ideal") for s in SCENARIOS}
    row = ["nominal"]
    for s in SCENARIOS:
        text, misses = cell(nominal[s], nominal[s], ideal[s], False)
        row.append(text)
        notes += [f"nominal, {s}: {m}" for m in misses]
    lines.append("| " + " | ".join(row) + " |")
    for key, label in faults.items():
        row = [label]
        for s in SCENARIOS:
            summary = run(args.out, s, key)
            text, misses = cell(summary, nominal[s], ideal[s], key in MAJOR)
            row.append(text)
            notes += [f"{label}, {s}: {m}" for m in misses]
        lines.append("| " + " | ".join(row) + " |")
        print(lines[-1], flush=True)
    lines += ["", "Missed goals: " + ("; ".join(notes) if notes else "none") + ".", "",
              "Noise (`--perturb noise=N`, `paper`, seeds " + ", ".join(map(str, SEEDS))
              + "): the LPV MPC's stiffness estimate θ̂ and steering-delay estimate at the end "
              "(mean ± half the spread over seeds) and max e_y (cm), LPV / NMPC.", "",
              "| noise | θ̂ | steering delay (s) | max e_y (cm) |", "|---|---|---|---|"]
    for level in (0.0, *NOISE):
        th, dl, e_l, e_n = [], [], [], []
        for seed in SEEDS:
            summ = run(args.out, "paper", f"noise={level:g}" if level else None, seed=seed)
            cs = summ["controllers"]
            est = cs["lpv"].get("estimates", {})
            th.append(est.get("stiffness_scale", float("nan")))
            dl.append(est.get("steer_delay_s", float("nan")))
            e_l.append(100 * ey(cs["lpv"]))
            e_n.append(100 * ey(cs["nmpc"]))
        lines.append(f"| {level:g} | {statistics.mean(th):.3f} ± {(max(th) - min(th)) / 2:.3f} | "
                     f"{statistics.mean(dl):.3f} ± {(max(dl) - min(dl)) / 2:.3f} | "
                     f"{max(e_l):.2f} / {max(e_n):.2f} |")
        print(lines[-1], flush=True)
    text = "\n".join(lines)
    print(text)
    if args.write:
        body = (f"## A car the controllers do not know\n\nMade by `python {MARK}` on "
                f"{made_on()}; every cell "
                f"is `testbed run --scenario S --perturb FAULT --controllers lpv,nmpc` on the "
                f"`sav` plant.\n\n{text}")
        for doc in (REPO / "BENCHMARKS.md", REPO / "docs" / "robustness.md"):
            replace_block(doc, MARK, body)
        print("wrote BENCHMARKS.md and docs/robustness.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
