"""Real circuits, a stop-and-go law and a hairpin: `lpv` and `nmpc` on the `sav` plant.

    python scripts/circuits.py --out results/circuits            (every reference; the table)
    python scripts/circuits.py --only Monza,stop-and-go --out DIR (some of them)
    python scripts/circuits.py --out DIR --write                  (also into BENCHMARKS.md)

Each reference is written as the CSV a user would give and run with `testbed run`, exactly as
printed in the table's footnote: a 1:15 segment of 120 m of every TUMFTM circuit's centre line
with `--speed-profile --speed 1.8 --safety 0.7` (at most 1.8 m/s, lateral acceleration within
2.8 m/s^2, braking into the corners), the rest-to-rest stop-and-go law of
testbed/references/circuits.py, and a hairpin of 0.5 m radius braked into from 1.8 m/s. The table
gives each controller's status, e_y RMS and max, max |e_psi| beside the identified car's rear-slip
floor, the LPV/NMPC max-e_y ratio, solve medians and solver failures.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from pathlib import Path

import numpy as np

from mpc.reference.feasibility import demand
from testbed.cli.commands import main as testbed
from testbed.output.docblocks import replace_block
from testbed.output.provenance import made_on, require_pinned
from testbed.references import circuits
from testbed.references.from_file import load_reference

CIRCUIT_OPTIONS = ["--speed-profile", "--speed", "1.8", "--safety", "0.7"]
EXTRA = ("stop-and-go", "hairpin")
# BENCHMARKS.md keeps this section as this script's block (testbed.output.docblocks;
# scripts/benchmarks_report.py keeps every such block when it rewrites the rest).
OWNER = "scripts/circuits.py"
REPO = Path(__file__).resolve().parents[1]
HEADING = "## Real circuits, stop-and-go, hairpin"


def reference_file(name: str, folder: Path) -> tuple[Path, list[str]]:
    """Write the reference ``name`` into ``folder``; its file and the options it runs with."""
    if name == "stop-and-go":
        t, x, y = circuits.stop_and_go()
        return circuits.write_csv(folder / "stop-and-go.csv", {"t_s": t, "x_m": x, "y_m": y}), []
    if name == "hairpin":
        x, y = circuits.hairpin()
        return circuits.write_csv(folder / "hairpin.csv", {"x_m": x, "y_m": y}), CIRCUIT_OPTIONS
    x, y = circuits.circuit_segment(name)
    return circuits.write_csv(folder / f"{name}.csv", {"x_m": x, "y_m": y}), CIRCUIT_OPTIONS


def run_one(name: str, out: Path) -> dict:
    """Run one reference through `testbed run`; its summary and its heading floor."""
    folder = out / name
    csv, opts = reference_file(name, out / "references")
    argv = ["run", "--trajectory", str(csv), *opts, "--controllers", "lpv,nmpc",
            "--out", str(folder), "--overwrite", "--no-replay", "--no-plots"]
    with contextlib.redirect_stdout(io.StringIO()):
        code = testbed(argv)
    summary = json.loads((folder / "summary.json").read_text())
    flags = {"speed_profile": "--speed-profile" in opts, "speed_mps": 1.8 if opts else None,
             "safety": 0.7 if opts else 0.97}
    ref = load_reference(csv, **flags).trajectory
    floor = float(np.abs(demand(ref).rear_slip_rad).max())
    return {"name": name, "exit": code, "summary": summary, "floor_rad": floor,
            "command": "testbed " + " ".join(argv[:3] + opts + argv[3:5]),
            "length_m": ref.total_length_m, "v_range": (float(ref.v.min()), float(ref.v.max()))}


def table(rows: list[dict]) -> str:
    lines = ["| reference | length (m) | v_r (m/s) | status, LPV / NMPC | e_y RMS (cm) | "
             "e_y max (cm) | max e_y, LPV / NMPC | e_ψ max (rad) | rear-slip floor (rad) | "
             "solve median (ms, wall) | solver failures |", "|" + "---|" * 11]
    for r in rows:
        c = r["summary"]["controllers"]
        lp, nm = c["lpv"], c["nmpc"]
        ey = [x["lateral_error_m"] for x in (lp, nm)]
        ratio = ey[0]["max"] / ey[1]["max"] if ey[1]["max"] else float("nan")
        lines.append(
            f"| {r['name']} | {r['length_m']:.1f} | {r['v_range'][0]:.2f}-{r['v_range'][1]:.2f} | "
            f"{lp['status']} / {nm['status']} | {100 * ey[0]['rms']:.2f} / "
            f"{100 * ey[1]['rms']:.2f} | {100 * ey[0]['max']:.2f} / {100 * ey[1]['max']:.2f} | "
            f"{ratio:.2f} | {lp['heading_error_rad']['max']:.3f} / "
            f"{nm['heading_error_rad']['max']:.3f} | {r['floor_rad']:.3f} | "
            f"{lp['solve_time_ms']['median']:.3f} / {nm['solve_time_ms']['median']:.2f} | "
            f"{lp['solver_failures']} / {nm['solver_failures']} |")
    return "\n".join(lines)


def write_benchmarks(text: str) -> None:
    replace_block(REPO / "BENCHMARKS.md", OWNER, f"{HEADING}\n\n{text}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for the references and runs")
    ap.add_argument("--only", default=None, metavar="LIST",
                    help="comma-separated names (circuits, stop-and-go, hairpin)")
    ap.add_argument("--write", action="store_true", help="put the table into BENCHMARKS.md")
    args = ap.parse_args(argv)
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        require_pinned("scripts/circuits.py --write")
    names = [*circuits.circuit_names(), *EXTRA]
    if args.only:
        wanted = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = sorted(set(wanted) - set(names))
        if unknown:
            ap.error(f"unknown reference(s) {', '.join(unknown)}; choose from {', '.join(names)}")
        names = wanted
    rows = []
    for name in names:
        r = run_one(name, args.out)
        c = r["summary"]["controllers"]
        print(f"{name:14s} exit {r['exit']}  " + "  ".join(
            f"{k} {v['status']} e_y max {100 * v['lateral_error_m']['max']:.2f} cm, "
            f"{v['solver_failures']} failures" for k, v in c.items()), flush=True)
        rows.append(r)
    text = table(rows)
    text += ("\n\nEach row is `testbed run --trajectory FILE [options] --controllers lpv,nmpc` on "
             "the `sav` plant; circuits and the hairpin with `" + " ".join(CIRCUIT_OPTIONS)
             + "`, the stop-and-go law as time stamps. Made by `python scripts/circuits.py` on "
             + made_on() + ".")
    print(text)
    if args.write:
        write_benchmarks(text)
        print("wrote BENCHMARKS.md")
    return 0 if all(r["exit"] == 0 for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
