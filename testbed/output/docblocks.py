"""Generated blocks inside Markdown documents, owned by the script that measures them.

A block sits between ``<!-- begin: OWNER -->`` and ``<!-- end: OWNER -->`` (OWNER is the
script's path, e.g. ``scripts/circuits.py``). A script that rewrites a document replaces its
own block and keeps everyone else's, so that each figure in the docs comes from one command.
"""

from __future__ import annotations

import re
from pathlib import Path

from testbed.output.atomic import write_text

BLOCK = re.compile(r"<!-- begin: (\S+) -->.*?<!-- end: \1 -->", re.S)


def output_options(parser, tracked: str) -> None:
    """``--out DIR`` or ``--write`` (one of them required), for a script that writes figures
    into the tracked folder ``tracked`` only when told to."""
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", type=Path, metavar="DIR", help="folder for the figures")
    where.add_argument("--write", action="store_true", help=f"write {tracked}")


def marks(owner: str) -> tuple[str, str]:
    return f"<!-- begin: {owner} -->", f"<!-- end: {owner} -->"


def block(owner: str, body: str) -> str:
    """``body`` between the owner's marks."""
    begin, end = marks(owner)
    return f"{begin}\n{body.strip()}\n{end}"


def replace_block(path: Path, owner: str, body: str, append: bool = True) -> None:
    """Put ``body`` into the owner's block of the document at ``path`` (appended at the end if
    the document has none and ``append``; otherwise a ValueError)."""
    begin, end = marks(owner)
    doc = path.read_text(encoding="utf-8")
    new = block(owner, body)
    pattern = re.escape(begin) + ".*?" + re.escape(end)
    if re.search(pattern, doc, re.S):
        doc = re.sub(pattern, lambda _: new, doc, flags=re.S)
    elif append:
        doc = doc.rstrip() + "\n\n" + new + "\n"
    else:
        raise ValueError(f"{path}: no block {begin}")
    write_text(path, doc)


def blocks(text: str) -> list[str]:
    """Every owned block in ``text``, marks included, in order."""
    return [m.group(0) for m in BLOCK.finditer(text)]


__all__ = ["block", "blocks", "marks", "output_options", "replace_block"]
