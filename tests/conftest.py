"""Shared test helpers."""

from __future__ import annotations

from testbed.cli import main

# A subprocess that has not ended by then has hung: a guard against a test that never returns,
# far above any run's time on a loaded machine, never a measure of speed.
HANG_GUARD_S = 900


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    """Run the `testbed` command line in-process: (exit code, stdout, stderr)."""
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse errors
        code = int(exc.code)
    out, err = capsys.readouterr()
    return code, out, err
