"""The README's campaign: examples/robustness.toml swept, its main figure and its table.

    python scripts/robustness_sweep.py --out DIR      (the campaign folder in DIR; nothing tracked)
    python scripts/robustness_sweep.py --write        (also docs/figures/sweep-tyre-stiffness.png
                                                       and the block in README.md)

One `testbed sweep examples/robustness.toml` on the local cluster (one worker per core); the
table is each controller's max e_y against the tyre stiffness, median and worst over the
cells at that value, read from the campaign's results.csv.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

from testbed.output.provenance import made_on, require_pinned

REPO = Path(__file__).resolve().parents[1]
CAMPAIGN = REPO / "examples" / "robustness.toml"
MARK = "scripts/robustness_sweep.py"
FIGURE = REPO / "docs" / "figures" / "sweep-tyre-stiffness.png"


def table(results: Path) -> tuple[list[str], dict]:
    with open(results, newline="") as f:
        rows = list(csv.DictReader(f))
    values = sorted({float(r["tyre_stiffness"]) for r in rows})
    names = list(dict.fromkeys(r["controller"] for r in rows))
    lines = ["| max e_y (cm), median (worst) over the cells | "
             + " | ".join(f"×{v:g}" for v in values) + " |",
             "|---" * (len(values) + 1) + "|"]
    worst = {}
    for n in names:
        cells = []
        for v in values:
            ey = [100.0 * float(r["e_y_max_m"]) for r in rows
                  if r["controller"] == n and float(r["tyre_stiffness"]) == v
                  and r["e_y_max_m"] != ""]
            cells.append(f"{statistics.median(ey):.2f} ({max(ey):.2f})" if ey else "-")
            worst[(n, v)] = max(ey, default=float("nan"))
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    done = sum(r["status"] == "completed" for r in rows)
    return lines, {"rows": len(rows), "completed": done, "worst": worst}


def main(argv: list[str] | None = None) -> int:
    from testbed.output.docblocks import output_options

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    output_options(ap, "docs/figures/sweep-tyre-stiffness.png and README.md's block")
    args = ap.parse_args(argv)
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        require_pinned("scripts/robustness_sweep.py --write")
    from testbed.cli.commands import main as testbed
    from testbed.output.docblocks import replace_block

    with tempfile.TemporaryDirectory() as tmp:
        out = (Path(tmp) if args.write else args.out) / "robustness"
        with contextlib.redirect_stdout(io.StringIO()):
            code = testbed(["sweep", str(CAMPAIGN), "--out", str(out)])
        if code not in (0, 1):  # 1: a cell lost a controller, which the table shows
            print(f"robustness_sweep: testbed sweep exited {code}", file=sys.stderr)
            return 1
        lines, facts = table(out / "results.csv")
        session = json.loads((out / "sessions.json").read_text())[-1]
        cells = session["cells"]
        head = (f"{cells} cells, {facts['rows']} runs, {session['wall_s']:.0f} s of wall time "
                f"with {session['workers']} workers on {made_on()} (start-up included); "
                f"{facts['completed']} of {facts['rows']} runs completed. The report's main "
                "figure, `figures/by_tyre_stiffness.png`:")
        body = "\n".join([
            head, "",
            "![max e_y, max e_psi and solve time against the tyre stiffness]"
            "(docs/figures/sweep-tyre-stiffness.png)", "", *lines])
        print(body)
        if args.write:
            shutil.copy(out / "figures" / "by_tyre_stiffness.png", FIGURE)
            replace_block(REPO / "README.md", MARK, body, append=False)
            print(f"wrote {FIGURE} and README.md", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
