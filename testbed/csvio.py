"""Reading and writing the testbed's CSV files, with errors that name the file and line."""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

MAX_FILE_BYTES = 50 * 1024 * 1024
MAX_ROWS = 500_000


class InputError(ValueError):
    """Bad user input: the message is one line naming the file, line or field."""


def read_rows(path: Path) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """Header names (lower case, stripped, a leading '#' allowed) and (line number, cells) rows.

    Blank lines and later '#' comment lines are skipped. Refuses a missing file, a folder, a
    file over MAX_FILE_BYTES or MAX_ROWS rows, and text that is not UTF-8.
    """
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a CSV file")
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise InputError(f"{path}: {size} bytes is more than the {MAX_FILE_BYTES} accepted")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a UTF-8 text file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror})") from None
    header: list[str] | None = None
    rows: list[tuple[int, list[str]]] = []
    for lineno, line in enumerate(io.StringIO(text), start=1):
        stripped = line.strip()
        if not stripped:
            continue
        if header is None:
            cells = next(csv.reader([stripped.lstrip("#").strip()]))
            header = [c.strip().lower() for c in cells]
            continue
        if stripped.startswith("#"):
            continue
        rows.append((lineno, [c.strip() for c in next(csv.reader([stripped]))]))
        if len(rows) > MAX_ROWS:
            raise InputError(f"{path}: more than {MAX_ROWS} data rows")
    if header is None:
        raise InputError(f"{path}: empty file (a header line is needed)")
    return header, rows


def numeric_columns(
    path: Path,
    header: list[str],
    rows: list[tuple[int, list[str]]],
    wanted: Sequence[str],
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The named columns as float arrays, each cell checked; also the rows' line numbers."""
    if not rows:
        raise InputError(f"{path}: header only, no data rows")
    idx = {c: header.index(c) for c in wanted}
    out = {c: np.empty(len(rows)) for c in wanted}
    for k, (lineno, cells) in enumerate(rows):
        if len(cells) != len(header):
            raise InputError(
                f"{path}:{lineno}: {len(cells)} cells where the header has {len(header)}"
            )
        for c in wanted:
            cell = cells[idx[c]]
            try:
                val = float(cell)
            except ValueError:
                raise InputError(f"{path}:{lineno}: {c} is not a number: {cell!r}") from None
            if not math.isfinite(val):
                raise InputError(f"{path}:{lineno}: {c} is not finite: {cell!r}")
            out[c][k] = val
    return out, np.array([ln for ln, _ in rows])


def write_csv_atomic(path: Path, header: Sequence[str], rows: Iterable[Sequence[float]]) -> None:
    """Write a CSV next to ``path`` and rename it into place, so no half-written file remains."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([f"{x:.9g}" if isinstance(x, float) else x for x in r])
    os.replace(tmp, path)
