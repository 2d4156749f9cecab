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

        return cli_main()
    except KeyboardInterrupt:
        print("testbed: interrupted", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
