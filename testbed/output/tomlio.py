"""TOML input files (campaigns, parameter files): read as the command line reads any user file,
bounded and as UTF-8, and the line of each key for one-line errors (tomllib gives none)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from testbed.output.csvio import MAX_FILE_BYTES, InputError, read_bounded


def read_toml(path: Path) -> tuple[str, dict]:
    """(the text, the document) of a TOML file; an InputError naming it when it is too large,
    unreadable, not UTF-8, not TOML or nested too deep for the parser."""
    raw = read_bounded(path, MAX_FILE_BYTES)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a UTF-8 text file") from None
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:  # arrays or tables nested thousands deep: no campaign or set is
        raise InputError(f"{path}: nested too deep to read (arrays or inline tables within "
                         "each other, thousands deep)") from None


class KeyLines:
    """Line numbers of keys in a TOML file's text (tomllib gives none), and one-line errors
    that name the file, the line and the key."""

    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.lines = text.splitlines()

    def line(self, key: str, table: str = "", index: int = 0) -> int | None:
        """The line of ``key`` in ``table`` ("" the top level; ``index``: which [[table]])."""
        current, idx, count = "", 0, {}
        pat = re.compile(r'^\s*["\']?' + re.escape(key) + r'["\']?\s*=')
        for n, raw in enumerate(self.lines, 1):
            s = raw.strip()
            arr = re.match(r"^\[\[\s*([^\]]+?)\s*\]\]", s)
            tab = None if arr else re.match(r"^\[\s*([^\]]+?)\s*\]", s)
            if arr:
                current = arr.group(1)
                idx = count[current] = count.get(current, -1) + 1
            elif tab:
                current, idx = tab.group(1), 0
            elif current == table and idx == index and pat.match(raw):
                return n
        return None

    def error(self, key: str, message: str, table: str = "", index: int = 0) -> InputError:
        n = self.line(key, table, index)
        if n is None and table:
            n = self.line(table.split(".")[0])
        name = f"{table}.{key}" if table and key else (key or table)
        at = f"{self.path}:{n}" if n else str(self.path)
        return InputError(f"{at}: {name}: {message}")


__all__ = ["KeyLines", "read_toml"]
