"""Are two result folders the same run? Every controller's CSV compared byte for byte with
the timing columns left out (solve_time_ms, step_time_ms, step_cpu_ms: the only ones a machine
changes).

    python scripts/compare_runs.py RUN_A RUN_B [RUN_A2 RUN_B2 ...]

Used to check that a refactoring leaves runs bit-identical: run the same `testbed run` before
and after, then compare. Exit 0 if every pair matches, 1 otherwise (the first differing line
of each file is printed).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from testbed.results import compare_runs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path, metavar="RUN",
                    help="pairs of result folders: A B [A2 B2 ...]")
    args = ap.parse_args(argv)
    if len(args.dirs) % 2:
        ap.error("give the folders in pairs")
    bad = 0
    for a, b in zip(args.dirs[::2], args.dirs[1::2], strict=True):
        diffs = compare_runs(a, b)
        print(f"{a} vs {b}: {'identical' if not diffs else 'DIFFERENT'}")
        for d in diffs:
            print(f"  {d}")
        bad += bool(diffs)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
