"""One fault-matrix run: each `--perturb` fault alone and all together, `lpv` and `nmpc`.

    python scripts/fault_matrix.py [--scenario lane-change]

Prints a Markdown table of each controller's status, lateral error and solver failures per
fault (docs/robustness.md shows it).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from testbed.cli import main as cli

FAULTS = ["none", "mass=1.5", "inertia=2", "tyre_stiffness=0.5", "friction=0.3", "patch=0.2",
          "delay_s=0.1", "noise=1", "offset_m=0.08", "solver_max_iter=3"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="lane-change")
    args = ap.parse_args()
    faults = [*FAULTS, ",".join(FAULTS[1:])]
    print(f"`{args.scenario}` on the `sav` plant, seed 0, `testbed run --perturb FAULT`:\n")
    print("| fault | lpv: status, e_y rms / max (cm), solver failures | nmpc: status, e_y rms / "
          "max (cm), solver failures |")
    print("|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for i, f in enumerate(faults):
            out = Path(tmp) / str(i)
            argv = ["run", "--scenario", args.scenario, "--controllers", "lpv,nmpc", "--out",
                    str(out), "--no-replay", "--no-plots"]
            if f != "none":
                argv += ["--perturb", f]
            cli(argv)
            s = json.loads((out / "summary.json").read_text())
            cells = []
            for n in ("lpv", "nmpc"):
                c = s["controllers"][n]
                e = c["lateral_error_m"]
                cell = (f"{c['status']}, {100 * e['rms']:.2f} / {100 * e['max']:.2f}, "
                        f"{c['solver_failures']}")
                if c.get("error"):
                    cell += f" ({c['error']})"
                cells.append(cell)
            label = "all of the above" if i == len(faults) - 1 else f"`{f}`"
            print(f"| {label} | {cells[0]} | {cells[1]} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
