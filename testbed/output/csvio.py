"""Reading and writing the testbed's CSV files, with errors that name the file and line."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import stat
from collections.abc import Sequence
from pathlib import Path

import numpy as np

MAX_FILE_BYTES = 50 * 1024 * 1024
MAX_ROWS = 500_000
MAX_LINE_CHARS = 100_000  # below the csv module's own 131,072-character field limit


class InputError(ValueError):
    """Bad user input: the message is one line naming the file, line or field."""


def read_bounded(path: Path, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``; an InputError naming the file
    otherwise (missing, a folder, a device or a pipe, too large, unreadable)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{path}: is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{path}: not a regular file (a device, a pipe or a socket)")
    if st.st_size > max_bytes:
        raise InputError(f"{path}: {st.st_size} bytes is more than the {max_bytes} accepted")
    try:
        with open(path, "rb") as f:
            raw = f.read(max_bytes + 1)  # the file may have grown since stat
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror})") from None
    if len(raw) > max_bytes:
        raise InputError(f"{path}: more than the {max_bytes} bytes accepted")
    return raw


def read_json(path: Path, max_bytes: int = 10_000_000):
    """A JSON file read with read_bounded's checks; an InputError if it is not JSON."""
    raw = read_bounded(path, max_bytes)
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None


def read_rows(path: Path) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """Header names (lower case, stripped, a leading '#' allowed) and (line number, cells) rows.

    Blank lines and later '#' comment lines are skipped. Refuses a missing file, a folder, a
    file that is not a regular file (a device such as /dev/zero, a pipe, even through a
    symbolic link: those have no size to check), a file over MAX_FILE_BYTES or MAX_ROWS rows,
    a cell over MAX_CELL_CHARS, and text that is not UTF-8. At most MAX_FILE_BYTES + 1 bytes
    are ever read.
    """
    raw = read_bounded(path, MAX_FILE_BYTES)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a UTF-8 text file") from None
    header: list[str] | None = None
    rows: list[tuple[int, list[str]]] = []
    # Universal newlines: a line ends at \n, \r\n or a lone \r (old Mac files).
    for lineno, line in enumerate(io.StringIO(text, newline=None), start=1):
        if len(line) > MAX_LINE_CHARS:
            raise InputError(f"{path}:{lineno}: a line of {len(line)} characters (at most "
                             f"{MAX_LINE_CHARS})")
        stripped = line.strip()
        if not stripped:
            continue
        if header is None:
            cells = _cells(path, lineno, stripped.lstrip("#").strip())
            header = [c.strip().lower() for c in cells]
            continue
        if stripped.startswith("#"):
            continue
        rows.append((lineno, [c.strip() for c in _cells(path, lineno, stripped)]))
        if len(rows) > MAX_ROWS:
            raise InputError(f"{path}: more than {MAX_ROWS} data rows")
    if header is None:
        raise InputError(f"{path}: empty file (a header line is needed)")
    return header, rows


def _cells(path: Path, lineno: int, line: str) -> list[str]:
    try:
        return next(csv.reader([line]))
    except csv.Error as exc:
        raise InputError(f"{path}:{lineno}: not a CSV line ({exc})") from None


def numeric_columns(
    path: Path,
    header: list[str],
    rows: list[tuple[int, list[str]]],
    wanted: Sequence[str],
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The named columns as float arrays, each cell checked; also the rows' line numbers."""
    if not rows:
        raise InputError(f"{path}: header only, no data rows")
    missing = [c for c in wanted if c not in header]
    if missing:
        raise InputError(f"{path}: no column {', '.join(missing)} (the header has "
                         f"{', '.join(header)[:200]})")
    idx = {c: header.index(c) for c in wanted}
    out = {c: np.empty(len(rows)) for c in wanted}
    for k, (lineno, cells) in enumerate(rows):
        if len(cells) != len(header):
            raise InputError(
                f"{path}:{lineno}: {len(cells)} cells where the header has {len(header)}"
            )
        for c in wanted:
            out[c][k] = checked_float(path, lineno, c, cells[idx[c]])
    return out, np.array([ln for ln, _ in rows])


# Beyond this a number in a file is no quantity of this testbed in SI units (a path is at most
# 20 km, a time at most 1e9 ms): a few of them summed overflow, and the JSON written from them
# could not be (issue 33: two 1e308 step times took `summarize` down).
MAX_MAGNITUDE = 1e15


def checked_float(path: Path, lineno: int, column: str, cell: str) -> float:
    """A file's numeric cell: a finite number within MAX_MAGNITUDE, or an InputError naming
    the file, the line and the column."""
    try:
        val = float(cell)
    except ValueError:
        raise InputError(f"{path}:{lineno}: {column} is not a number: {cell!r}") from None
    if not math.isfinite(val):
        raise InputError(f"{path}:{lineno}: {column} is not finite: {cell!r}")
    if abs(val) > MAX_MAGNITUDE:
        raise InputError(f"{path}:{lineno}: {column} {cell}: at most {MAX_MAGNITUDE:g} in "
                         "magnitude (no quantity of a run or a reference in SI units is more)")
    return val
