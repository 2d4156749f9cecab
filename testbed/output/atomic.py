"""Every file the testbed writes goes through here: written whole, or not at all.

A file is written to a temporary name beside it and renamed into place, so no reader ever sees
half a file. If writing fails (disk full, a read-only or vanished folder, a signal), the
temporary file is removed and a :class:`WriteError` names the file in one line; what was
written before stays.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any


class WriteError(OSError):
    """A file could not be written; the message is one line naming it."""


def _tmp_for(path: Path) -> Path:
    # The pid keeps two processes writing the same name (a shared cache) from sharing a tmp.
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def describe(exc: BaseException) -> str:
    return getattr(exc, "strerror", None) or type(exc).__name__


@contextlib.contextmanager
def atomic_open(path: Path, mode: str = "w", **kwargs: Any) -> Iterator[IO]:
    """Open a temporary file beside ``path``; rename it into place when the block ends."""
    path = Path(path)
    tmp = _tmp_for(path)
    done = False
    try:
        try:
            f = open(tmp, mode, **kwargs)
        except OSError as exc:
            raise WriteError(f"{path}: cannot write ({describe(exc)})") from None
        try:
            yield f
            f.flush()
        finally:
            f.close()
        os.replace(tmp, path)
        done = True
    except OSError as exc:
        if isinstance(exc, WriteError):
            raise
        raise WriteError(f"{path}: cannot write ({describe(exc)})") from None
    finally:
        if not done:
            with contextlib.suppress(OSError):
                tmp.unlink()


def write_text(path: Path, text: str) -> Path:
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write(text)
    return Path(path)


def _jsonable(x: Any) -> Any:
    """numpy scalars as the Python numbers they hold (a summary's statistics are numpy's)."""
    item = getattr(x, "item", None)
    if callable(item) and getattr(x, "shape", None) == ():
        return item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def write_json(path: Path, data: Any, default: Callable | None = _jsonable,
               allow_nan: bool = False, compact: bool = False) -> Path:
    """JSON with one-space indents, or on one line when ``compact`` (json's C encoder: about
    ten times as fast, for files written by the thousand); NaN refused unless ``allow_nan``
    (strict JSON readers reject it)."""
    if compact:
        text = json.dumps(data, separators=(",", ":"), allow_nan=allow_nan, default=default)
    else:
        text = json.dumps(data, indent=1, allow_nan=allow_nan, default=default)
    return write_text(path, text)


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    """Floats with 9 significant digits (enough to read back what was computed)."""
    with atomic_open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([f"{x:.9g}" if isinstance(x, float) else x for x in r])
    return Path(path)


def save_figure(fig, path: Path, **kwargs: Any) -> Path:
    """``fig.savefig`` through a temporary file (the format from ``path``'s suffix)."""
    fmt = Path(path).suffix.lstrip(".") or "png"
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format=fmt, **kwargs)
    return Path(path)


__all__ = ["WriteError", "atomic_open", "save_figure", "write_csv", "write_json",
           "write_text"]
