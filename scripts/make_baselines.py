"""Regenerate the tracking-error regression baselines (tests/baselines/tracking.json).

    python scripts/make_baselines.py --write    (regenerate, write, print the table)
    python scripts/make_baselines.py            (regenerate and print, write nothing)
    python scripts/make_baselines.py --table    (print the stored baselines' tables only)
    python scripts/make_baselines.py --docs     (the comparison block of docs/baselines.md)

Runs every built-in scenario on the `sav` plant with `lpv`, `lpv-clarabel`, `nmpc` and
`nmpc-noexpand` and the baselines (pure-pursuit, stanley, lqr), and stores, for `lpv`, `nmpc`
and each baseline, each metric with its band. A band is three
times the spread across the variants that solve the same problem, with floors. Run it after
an intended change of the parameters, the plant or the scenarios, and say why in the commit.
"""

from __future__ import annotations

import argparse
import json
import textwrap
import time

from testbed.output.atomic import write_text
from testbed.output.docblocks import replace_block
from testbed.output.provenance import made_on, require_pinned
from testbed.regression import BASELINE_FILE, CONTROLLERS, make_baselines

REPO = BASELINE_FILE.parents[2]
OWNER = "scripts/make_baselines.py"


def provenance(doc: dict) -> str:
    """Where the tables come from: the baselines' file, its date and what it was made on."""
    return (f"From tests/baselines/tracking.json ({doc['date']}, made on "
            f"{made_on(doc['environment'])}), which the regression tests hold; written by "
            f"`python {OWNER} --docs`.")


def paper_table(doc: dict) -> str:
    """README's table: the LPV MPC and the NMPC on `paper`, and the ratio of their max e_y
    there and over the built-in scenarios."""
    from testbed.references.scenarios import SCENARIOS

    cases = doc["scenarios"]
    lb, nb = cases["paper"]["lpv"]["baseline"], cases["paper"]["nmpc"]["baseline"]
    ratios = {n: cases[n]["lpv"]["baseline"]["e_y_max"] / cases[n]["nmpc"]["baseline"]["e_y_max"]
              for n in SCENARIOS}
    low = min(ratios, key=ratios.get)
    return "\n".join([
        "| | LPV MPC (`lpv`) | NMPC (`nmpc`) |", "|---|---|---|",
        f"| status | {lb['status']} | {nb['status']} |",
        f"| e_y RMS / max | {100 * lb['e_y_rms']:.2f} / {100 * lb['e_y_max']:.2f} cm | "
        f"{100 * nb['e_y_rms']:.2f} / {100 * nb['e_y_max']:.2f} cm |",
        f"| max \\|e_ψ\\| | {lb['e_psi_max']:.3f} rad | {nb['e_psi_max']:.3f} rad |",
        f"| Δa, Δw_δ (2 s RMS of the per-period change) | {lb['da_2s']:.3f} m/s², "
        f"{lb['dw_2s']:.2f} rad/s | {nb['da_2s']:.3f} m/s², {nb['dw_2s']:.2f} rad/s |",
        "",
        textwrap.fill(
            f"The LPV MPC's max |e_y| is {ratios['paper']:.2f} times the NMPC's here; on every "
            f"built-in scenario it is at most {max(ratios.values()):.2f} times the NMPC's, and "
            f"{ratios[low]:.2f} times on `{low}`.", 100),
        # One line: a machine's name and its versions must not be split.
        provenance(doc)])


def write_docs(doc: dict) -> None:
    """The stored baselines' tables into README.md, docs/tuning.md and docs/baselines.md."""
    body = (f"Max |e_y| in cm on the `sav` plant, the tuned parameters and the plant's "
            f"compensation around every controller; in brackets the ratio to `lpv`'s. "
            f"{provenance(doc)}\n\n" + baselines_table(doc))
    for path, text in ((REPO / "docs" / "baselines.md", body),
                       (REPO / "docs" / "tuning.md",
                        table(doc) + "\n\n" + provenance(doc)),
                       (REPO / "README.md", paper_table(doc))):
        replace_block(path, OWNER, text, append=False)
        print(f"wrote {path}")


def table(doc: dict) -> str:
    """The baselines as a Markdown table (docs/tuning.md): lpv / nmpc in each cell."""
    rows = ["| case | status | e_y RMS (cm) | e_y max (cm) | max e_y, LPV / NMPC | "
            "e_ψ max (rad) | heading floor (rad) | Δa, 2 s (m/s²) | Δw_δ, 2 s (rad/s) |",
            "|---|---|---|---|---|---|---|---|---|"]
    for name, entry in doc["scenarios"].items():
        lb, nb = entry["lpv"]["baseline"], entry["nmpc"]["baseline"]
        floor = doc["heading_floor_rad"].get(name)
        rows.append(
            f"| {name} | {lb['status']} / {nb['status']} | {100 * lb['e_y_rms']:.2f} / "
            f"{100 * nb['e_y_rms']:.2f} | {100 * lb['e_y_max']:.2f} / {100 * nb['e_y_max']:.2f} | "
            f"{lb['e_y_max'] / nb['e_y_max']:.2f} | {lb['e_psi_max']:.3f} / "
            f"{nb['e_psi_max']:.3f} | {'-' if floor is None else f'{floor:.3f}'} | "
            f"{lb['da_2s']:.3f} / {nb['da_2s']:.3f} | {lb['dw_2s']:.2f} / {nb['dw_2s']:.2f} |")
    return "\n".join(rows)


def baselines_table(doc: dict) -> str:
    """Max |e_y| of every held controller per case (docs/baselines.md): the classic baselines
    against the LPV MPC, with the ratio to its figure."""
    names = [c for c in CONTROLLERS if c not in ("lpv",)]
    rows = ["| case | `lpv` max e_y (cm) | " + " | ".join(f"`{c}`" for c in names) + " |",
            "|---|---|" + "---|" * len(names)]
    for case, entry in doc["scenarios"].items():
        lpv = entry["lpv"]["baseline"]
        cells = []
        for c in names:
            b = entry[c]["baseline"]
            if b["status"] != "completed":
                cells.append(f"**{b['status']}**")
            else:
                ratio = (f" ({b['e_y_max'] / lpv['e_y_max']:.2f}×)"
                         if lpv["status"] == "completed" else "")
                cells.append(f"{100 * b['e_y_max']:.2f}{ratio}")
        first = (f"{100 * lpv['e_y_max']:.2f}" if lpv["status"] == "completed"
                 else f"**{lpv['status']}**")
        rows.append(f"| {case} | {first} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", action="store_true",
                    help="print the stored baselines' table and exit (runs nothing)")
    ap.add_argument("--write", action="store_true",
                    help="write the regenerated baselines into tests/baselines/tracking.json")
    ap.add_argument("--docs", action="store_true",
                    help="write the stored baselines' comparison of every controller into "
                         "docs/baselines.md and exit (runs nothing)")
    args = ap.parse_args(argv)
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        require_pinned("scripts/make_baselines.py --write")
    if args.table:
        print(table(json.loads(BASELINE_FILE.read_text())))
        print()
        print(baselines_table(json.loads(BASELINE_FILE.read_text())))
        return 0
    if args.docs:
        write_docs(json.loads(BASELINE_FILE.read_text()))
        return 0
    t0 = time.perf_counter()
    doc = make_baselines()
    if args.write:
        BASELINE_FILE.parent.mkdir(parents=True, exist_ok=True)
        write_text(BASELINE_FILE, json.dumps(doc, indent=1) + "\n")
    for name, entry in doc["scenarios"].items():
        for c, e in entry.items():
            b = e["baseline"]
            print(f"{name:24s} {c:12s} {b['status']:9s} e_y rms {100 * b['e_y_rms']:.2f} "
                  f"+-{100 * e['band']['e_y_rms']:.2f} cm, max {100 * b['e_y_max']:.2f} cm; "
                  f"e_psi max {b['e_psi_max']:.3f} +-{e['band']['e_psi_max']:.3f} rad; "
                  f"dw {b['dw_2s']:.2f} +-{e['band']['dw_2s']:.2f} rad/s")
    what = f"wrote {BASELINE_FILE}" if args.write else "not written (pass --write)"
    print(f"{what}; {time.perf_counter() - t0:.0f} s\n")
    print(table(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
