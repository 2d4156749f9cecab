"""The paper's section 5 comparison on the `paper` scenario: figures 3 to 5 and a table.

    python scripts/paper_figures.py --out DIR     (figures into DIR; nothing tracked changes)
    python scripts/paper_figures.py --write       (docs/figures/paper and README.md's table)

It runs `testbed run --scenario paper --controllers lpv,nmpc` (sav plant, the testbed's
defaults), copies the figures and summary.json, and prints a Markdown table with the paper's
figures beside ours. The paper gives optimisation times as means; ours are means too, with the
medians beside them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OWNER = "scripts/paper_figures.py"


def main(argv: list[str] | None = None) -> int:
    from testbed.output.docblocks import output_options

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    output_options(ap, "docs/figures/paper and the table in README.md")
    args = ap.parse_args(argv)
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        from testbed.output.provenance import require_pinned

        require_pinned("scripts/paper_figures.py --write")
    from testbed.cli.commands import main as cli
    from testbed.output.docblocks import replace_block
    from testbed.output.provenance import environment, made_on

    out = REPO / "docs" / "figures" / "paper" if args.write else args.out
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        with contextlib.redirect_stdout(sys.stderr):  # the run's table; ours goes to stdout
            code = cli(["run", "--scenario", "paper", "--controllers", "lpv,nmpc", "--out",
                        str(run)])
        if code != 0:
            print(f"paper_figures: testbed run exited {code}", file=sys.stderr)
        s = json.loads((run / "summary.json").read_text())
        out.mkdir(parents=True, exist_ok=True)
        for f in (run / "figures").iterdir():
            shutil.copy(f, out / f.name)
        shutil.copy(run / "summary.json", out / "summary.json")
    c = s["controllers"]
    lpv, nm = c["lpv"], c["nmpc"]
    env = environment()
    rows = [
        ("mean optimisation time, LPV MPC (ms)", "4 (MOSEK)",
         f"{lpv['solve_time_ms']['mean']:.3f} (DAQP; median {lpv['solve_time_ms']['median']:.3f})"),
        ("mean optimisation time, CasADi NMPC (ms)", "28 (IPOPT)",
         f"{nm['solve_time_ms']['mean']:.2f} (IPOPT; median {nm['solve_time_ms']['median']:.2f})"),
        ("NMPC / LPV MPC optimisation time", "7",
         f"{nm['solve_time_ms']['mean'] / lpv['solve_time_ms']['mean']:.0f} (means), "
         f"{nm['solve_time_ms']['median'] / lpv['solve_time_ms']['median']:.0f} (medians)"),
        ("max \\|e_psi\\| (rad), LPV MPC / NMPC", "below 0.1 / below 0.1",
         f"{lpv['heading_error_rad']['max']:.3f} / {nm['heading_error_rad']['max']:.3f}"),
        ("max \\|e_y\\| (m), LPV MPC / NMPC", "slightly above NMPC / -",
         f"{lpv['lateral_error_m']['max']:.4f} / {nm['lateral_error_m']['max']:.4f}"),
        ("RMS e_y (m), LPV MPC / NMPC", "not given",
         f"{lpv['lateral_error_m']['rms']:.4f} / {nm['lateral_error_m']['rms']:.4f}"),
        ("solver failures, LPV MPC / NMPC", "not given",
         f"{lpv['solver_failures']} / {nm['solver_failures']}"),
    ]
    ld = s["load"]
    lines = [f"Made by `python scripts/paper_figures.py --write` on {made_on(env)}, at a "
             f"load average (1 min) of {ld['start'][0]:.2f} to {ld['end'][0]:.2f} on "
             f"{ld['cpus']} CPUs; optimisation times are wall time (in-process "
             "`time.perf_counter`); the figures are in `docs/figures/paper/`.", "",
             "| quantity | paper (section 5) | this testbed (`paper` scenario, `sav` plant) |",
             "|---|---|---|", *(f"| {r[0]} | {r[1]} | {r[2]} |" for r in rows)]
    text = "\n".join(lines)
    print(text)
    if args.write:
        replace_block(REPO / "README.md", OWNER, text, append=False)
        print(f"wrote {out} and README.md", file=sys.stderr)
    return 0 if code == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
