"""Draw every built-in scenario (path, curvature, speed, steering demand) into a folder.

    python scripts/plot_scenarios.py --out DIR     (figures into DIR)
    python scripts/plot_scenarios.py --write       (docs/figures/scenario-*.png)

Prints one line per scenario with its length, duration and feasibility figures.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    from testbed.output.docblocks import output_options

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    output_options(ap, "docs/figures/scenario-*.png")
    args = ap.parse_args(argv)
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        from testbed.output.provenance import require_pinned

        require_pinned("scripts/plot_scenarios.py --write")
    from mpc.reference.feasibility import check_feasibility
    from testbed.figures.plots import plot_reference
    from testbed.references.scenarios import SCENARIOS

    out = REPO / "docs" / "figures" if args.write else args.out
    print(f"{'scenario':12s} {'length_m':>8s} {'dur_s':>6s} {'kappa_max':>9s} {'v_range':>11s} "
          f"{'a_lat_max':>9s} {'delta_max':>9s} {'delta_id':>8s}")
    for name, sc in SCENARIOS.items():
        t = sc.trajectory()
        rep = check_feasibility(t)
        plot_reference(t, rep, out / f"scenario-{name}.png", title=f"{name}: {sc.description}")
        k = max(abs(rep.kappa_range_1pm[0]), abs(rep.kappa_range_1pm[1]))
        v0, v1 = rep.speed_range_mps
        print(f"{name:12s} {t.total_length_m:8.1f} {t.duration_s:6.1f} {k:9.2f} "
              f"{v0:5.2f}-{v1:4.2f} {rep.max_lateral_accel_mps2:9.2f} "
              f"{rep.max_steering_rad:9.2f} {rep.max_identified_steering_rad:8.2f}"
              f"{'' if rep.feasible else '  INFEASIBLE'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
