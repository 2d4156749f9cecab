"""A campaign's records (``runs/<hash>.json``): which prove themselves, which are stale.

A record is a cell's result only when it proves itself (:func:`record_problem`): it parses as a
JSON object named by its own hash, repeats its cell's experiment, and has a known status,
controller entries with their status and a finite wall time. Any other record is not a result:
the sweep names it and runs its cell again.

A record that proves itself is **stale** when the code that made it is not the code running
now (its ``code.source``, testbed.sweep.identity): a resumed campaign says how many, and reruns
them only when asked (``--rerun-stale``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from testbed.output.outdir import SWEEP_RECORDS as RUNS

RECORD_VERSION = 2  # 2: the record carries its code; a cell's hash no longer has the version


def _same_experiment(rec_exp: object, cell: dict) -> bool:
    """The record's experiment is its cell's. A reference file's path may differ (the campaign
    folder or checkout moved): the cell's hash covers the file's bytes, not where it was."""
    mine = cell["experiment"]
    if not isinstance(rec_exp, dict):
        return False
    if mine.get("trajectory") is not None and rec_exp.get("trajectory") is not None:
        return {**rec_exp, "trajectory": ""} == {**mine, "trajectory": ""}
    return rec_exp == mine


def record_problem(rec: object, stem: str, cell: dict | None) -> str | None:
    """Why a record cannot be trusted, or None: it must be a JSON object named by its own
    hash, of a cell of this campaign whose experiment it repeats, with a known status, each
    controller's entry an object with its status, and a finite wall time."""
    if not isinstance(rec, dict):
        return "not a JSON object"
    if rec.get("hash") != stem:
        return f"its hash {str(rec.get('hash'))[:20]!r} is not its name"
    if cell is None:
        return None  # a cell the campaign no longer has: not counted, not corrupt
    if not _same_experiment(rec.get("experiment"), cell):
        return "its experiment is not its cell's"
    if rec.get("status") not in ("done", "failed"):
        return f"status {str(rec.get('status'))[:20]!r}"
    ctrls = rec.get("controllers")
    if not isinstance(ctrls, dict) or not all(
            isinstance(c, dict) and isinstance(c.get("status"), str) for c in ctrls.values()):
        return "its controllers are not entries with a status"
    wall = rec.get("wall_s", 0.0)
    if isinstance(wall, bool) or not isinstance(wall, int | float) or not math.isfinite(wall):
        return f"wall_s {str(wall)[:20]!r} is not a number of seconds"
    return None


def iter_records(out: Path, cells: dict) -> Iterator[tuple[dict, Path, dict | None, str]]:
    """(cell, path, record or None, why not) for each cell of ``cells`` with a record file,
    in the campaign's order, one record in memory at a time: ``why`` is "" for a record that
    proves itself (:func:`record_problem`)."""
    for cell in cells["cells"]:
        p = out / RUNS / f"{cell['hash']}.json"
        try:
            raw = p.read_bytes()
        except FileNotFoundError:
            continue
        except OSError as exc:
            yield cell, p, None, f"unreadable ({type(exc).__name__})"
            continue
        try:
            rec = json.loads(raw)
        except ValueError as exc:
            yield cell, p, None, f"not JSON ({type(exc).__name__})"
            continue
        why = record_problem(rec, cell["hash"], cell)
        yield cell, p, (rec if why is None else None), why or ""


def read_records(out: Path, cells: dict) -> tuple[list[dict], list[tuple[Path, str]]]:
    """The records of ``out``'s cells that prove themselves (:func:`record_problem`), and the
    others with why. Files of cells the campaign no longer has are in neither."""
    good, bad = [], []
    for _, p, rec, why in iter_records(out, cells):
        if rec is not None:
            good.append(rec)
        else:
            bad.append((p, why))
    return good, bad


def record_source(rec: dict) -> str:
    """The ``code.source`` a record was made by ("" for a record without one)."""
    code = rec.get("code")
    return code.get("source", "") if isinstance(code, dict) else ""


def failed(rec: dict) -> bool:
    """Whether a record is of a cell that did not end well: its task failed, or a controller
    is not ``completed``."""
    return rec.get("status") != "done" or any(
        c.get("status") != "completed" for c in rec.get("controllers", {}).values())


@dataclass
class Inventory:
    """A campaign folder's records against the code running now, as light entries (hash,
    status, whether it failed): a campaign of 10,000 records is not held in memory."""

    current: list[dict] = field(default_factory=list)  # prove themselves, this code's
    stale: list[dict] = field(default_factory=list)    # prove themselves, other code's
    bad: list[tuple[Path, str]] = field(default_factory=list)


def inventory(out: Path, cells: dict, source: str) -> Inventory:
    inv = Inventory()
    for _, p, rec, why in iter_records(out, cells):
        if rec is None:
            inv.bad.append((p, why))
            continue
        entry = {"hash": rec["hash"], "status": rec["status"], "failed": failed(rec)}
        (inv.current if record_source(rec) == source else inv.stale).append(entry)
    return inv


__all__ = ["RECORD_VERSION", "Inventory", "failed", "inventory", "iter_records",
           "read_records", "record_problem", "record_source"]
