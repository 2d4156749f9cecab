"""The `testbed` console script: Ctrl-C while the command line is still loading stops it with
one line and exit 1, like Ctrl-C at any other time (never a KeyboardInterrupt traceback)."""

from __future__ import annotations

import sys


def main() -> int:
    try:
        from testbed.cli import main as cli_main

        return cli_main()
    except KeyboardInterrupt:
        print("testbed: interrupted", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
