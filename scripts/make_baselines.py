"""Regenerate the tracking-error regression baselines (tests/baselines/tracking.json).

    python scripts/make_baselines.py            (regenerate, then print the table)
    python scripts/make_baselines.py --table    (print the stored baselines' table only)

Runs every built-in scenario on the `sav` plant with `lpv`, `lpv-clarabel`, `nmpc` and
`nmpc-noexpand`, and stores, for `lpv` and `nmpc`, each metric with its band. A band is three
times the spread across the variants that solve the same problem, with floors. Run it after
an intended change of the parameters, the plant or the scenarios, and say why in the commit.
"""

from __future__ import annotations

import json
import sys
import time

from testbed.regression import BASELINE_FILE, make_baselines


def table(doc: dict) -> str:
    """The baselines as a Markdown table (docs/tuning.md): lpv / nmpc in each cell."""
    rows = ["| scenario | status | e_y RMS (cm) | e_y max (cm) | max e_y, LPV / NMPC | "
            "e_ψ max (rad) | heading floor (rad) |", "|---|---|---|---|---|---|---|"]
    for name, entry in doc["scenarios"].items():
        lb, nb = entry["lpv"]["baseline"], entry["nmpc"]["baseline"]
        rows.append(
            f"| {name} | {lb['status']} / {nb['status']} | {100 * lb['e_y_rms']:.2f} / "
            f"{100 * nb['e_y_rms']:.2f} | {100 * lb['e_y_max']:.2f} / {100 * nb['e_y_max']:.2f} | "
            f"{lb['e_y_max'] / nb['e_y_max']:.2f} | {lb['e_psi_max']:.3f} / "
            f"{nb['e_psi_max']:.3f} | {doc['heading_floor_rad'][name]:.3f} |")
    return "\n".join(rows)


def main() -> int:
    if sys.argv[1:] == ["--table"]:
        print(table(json.loads(BASELINE_FILE.read_text())))
        return 0
    t0 = time.perf_counter()
    doc = make_baselines()
    BASELINE_FILE.parent.mkdir(parents=True, exist_ok=True)
    BASELINE_FILE.write_text(json.dumps(doc, indent=1) + "\n")
    for name, entry in doc["scenarios"].items():
        for c, e in entry.items():
            b = e["baseline"]
            print(f"{name:12s} {c:5s} {b['status']:9s} e_y rms {100 * b['e_y_rms']:.2f} "
                  f"+-{100 * e['band']['e_y_rms']:.2f} cm, max {100 * b['e_y_max']:.2f} cm; "
                  f"e_psi max {b['e_psi_max']:.3f} +-{e['band']['e_psi_max']:.3f} rad")
    print(f"wrote {BASELINE_FILE} in {time.perf_counter() - t0:.0f} s\n")
    print(table(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
