"""Shared test helpers."""

from __future__ import annotations

from testbed.cli import main


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    """Run the `testbed` command line in-process: (exit code, stdout, stderr)."""
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse errors
        code = int(exc.code)
    out, err = capsys.readouterr()
    return code, out, err
