"""On-disk cache of terminal ingredients (``mpc`` does no file I/O; this is where it lives).

Files are ``<key>.json`` in ``$LPV_TESTBED_CACHE`` (default ``~/.cache/lpv-mpc-testbed``), where
the key hashes every input of the synthesis (:func:`mpc.terminal.inputs_key`): parameters,
parameter boxes, input room. A file that does not parse, or whose ingredients fail the check, is
recomputed, never trusted. Writes go to a temporary file and are renamed into place.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from mpc.params import MPCParams
from mpc.reference import Trajectory
from mpc.terminal import TerminalIngredients, inputs_key, synthesize, verify


def cache_dir() -> Path:
    return Path(os.environ.get("LPV_TESTBED_CACHE", Path.home() / ".cache" / "lpv-mpc-testbed"))


def load_or_synthesize(
    traj: Trajectory, params: MPCParams, recheck: bool = False
) -> tuple[TerminalIngredients, bool]:
    """The ingredients for (traj, params), and whether they came from the cache.

    With ``recheck`` a cached result is verified again (``testbed certify`` does).
    """
    key = inputs_key(traj, params)
    path = cache_dir() / f"terminal-{key}.json"
    if path.is_file():
        try:
            ing = TerminalIngredients.from_dict(json.loads(path.read_text()), params)
        except (OSError, ValueError, KeyError, TypeError):
            ing = None
        if ing is not None:
            if recheck:
                checks = verify(ing)
                ing = TerminalIngredients(**{**ing.__dict__, "checks": checks})
            if ing.checks.get("passed"):
                return ing, True
    ing = synthesize(traj, params)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(ing.to_dict()))
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only home: the cache is an optimisation, the result stands
    return ing, False
