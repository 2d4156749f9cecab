"""One fault-matrix run: each `--perturb` fault alone and all together, `lpv` and `nmpc`.

    python scripts/fault_matrix.py [--scenario lane-change]    (print the table)
    python scripts/fault_matrix.py --write                     (and put it in docs/robustness.md)

Prints a Markdown table of each controller's status, lateral error, steering chatter (the
largest 2 s RMS of the per-period change of w_delta, testbed.smoothness; the chatter goal is
0.5 rad/s) and solver failures per fault; the runs' own output goes to stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
from pathlib import Path

from testbed.output.provenance import made_on, require_pinned

REPO = Path(__file__).resolve().parents[1]
OWNER = "scripts/fault_matrix.py"
FAULTS = ["none", "mass=1.5", "inertia=2", "tyre_stiffness=0.5", "friction=0.3", "patch=0.2",
          "delay_s=0.1", "noise=1", "offset_m=0.08", "solver_max_iter=3"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="lane-change", help="built-in scenario to perturb")
    ap.add_argument("--write", action="store_true",
                    help="put the table into docs/robustness.md (its fault-matrix block)")
    args = ap.parse_args(argv)
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        require_pinned("scripts/fault_matrix.py --write")
    from testbed.cli.commands import main as cli
    from testbed.output.docblocks import replace_block

    faults = [*FAULTS, ",".join(FAULTS[1:])]
    lines = [f"One fault-matrix run (`python scripts/fault_matrix.py`), on `{args.scenario}` "
             "with the `sav` plant and seed 0; each row is `testbed run --perturb FAULT "
             "--controllers lpv,nmpc`:", "",
             "| fault | lpv: status, e_y rms / max (cm), Δw (rad/s), solver failures | nmpc: "
             "status, e_y rms / max (cm), Δw (rad/s), solver failures |", "|---|---|---|"]
    with tempfile.TemporaryDirectory() as tmp:
        for i, f in enumerate(faults):
            out = Path(tmp) / str(i)
            argv = ["run", "--scenario", args.scenario, "--controllers", "lpv,nmpc", "--out",
                    str(out), "--no-replay", "--no-plots"]
            if f != "none":
                argv += ["--perturb", f]
            with contextlib.redirect_stdout(sys.stderr):
                cli(argv)
            s = json.loads((out / "summary.json").read_text())
            cells = []
            for n in ("lpv", "nmpc"):
                c = s["controllers"][n]
                e = c["lateral_error_m"]
                dw = (c.get("command_smoothness") or {}).get("w_change_rms_max_radps")
                cell = (f"{c['status']}, {100 * e['rms']:.2f} / {100 * e['max']:.2f}, "
                        f"{'-' if dw is None else f'{dw:.2f}'}, {c['solver_failures']}")
                if c.get("error"):
                    cell += f" ({c['error']})"
                cells.append(cell)
            label = "all of the above" if i == len(faults) - 1 else f"`{f}`"
            lines.append(f"| {label} | {cells[0]} | {cells[1]} |")
    lines += ["", f"Made by `python scripts/fault_matrix.py --write` on {made_on()}."]
    text = "\n".join(lines)
    print(text)
    if args.write:
        replace_block(REPO / "docs" / "robustness.md", OWNER, text, append=False)
        print("wrote docs/robustness.md", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
