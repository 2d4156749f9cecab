"""The `testbed` console script: Ctrl-C while the command line is still loading stops it with
one line and exit 1, like Ctrl-C at any other time (never a KeyboardInterrupt traceback)."""

from __future__ import annotations

import os
import sys


def main() -> int:
    # The testbed never renders through MuJoCo (its replays are meshcat's): without an OpenGL
    # backend `import mujoco` skips loading GLFW, 50 ms of every command's start measured. A
    # user's own MUJOCO_GL is kept.
    os.environ.setdefault("MUJOCO_GL", "disable")
    try:
        from testbed.cli.commands import main as cli_main

        code = cli_main()
    except KeyboardInterrupt:
        print("testbed: interrupted", file=sys.stderr)
        return 1
    _leave_stray_threads(code)
    return code


def _leave_stray_threads(code: int) -> None:
    """A thread that is not a daemon and still runs (a plug-in's, left behind) would keep the
    process alive after its work is done and written: say so, and exit without waiting for
    it."""
    import threading

    stray = [t.name for t in threading.enumerate()
             if t is not threading.main_thread() and not t.daemon and t.is_alive()]
    if stray:
        print(f"testbed: note: exiting without waiting for {len(stray)} thread(s) still running "
              f"({', '.join(stray[:5])}): left by a plug-in?", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
