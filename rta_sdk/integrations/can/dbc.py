"""DBC loading with cantools: strict (refuse with the line and reason) or lenient.

Real-world DBCs are messy (the shared Toyota file has overlapping signals, the Hyundai file a
comment cantools cannot parse). The lenient load parses with ``strict=False`` and, on a syntax
error, drops the offending statement (from the reported line to its closing ``;``), records
the skip with its line and reason, and tries again.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rta_sdk import RtaError

_LINE = re.compile(r"line (\d+)")


class DbcError(RtaError, ValueError):
    """A DBC that cannot be loaded (strict mode: any problem)."""


@dataclass(frozen=True, slots=True)
class DbcSkip:
    line: int
    reason: str
    text: str


def load_dbc(
    path: str | Path, *, strict: bool = False, max_skips: int = 500
) -> tuple[Any, list[DbcSkip]]:
    import cantools

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise DbcError(f"{p}: cannot read ({exc.strerror or exc})") from exc
    if strict:
        try:
            return cantools.database.load_string(text, database_format="dbc", strict=True), []
        except Exception as exc:
            m = _LINE.search(str(exc))
            where = f"line {m.group(1)}" if m else "semantic check"
            raise DbcError(f"{p}: {where}: {exc}") from exc
    lines = text.splitlines()
    skips: list[DbcSkip] = []
    while True:
        try:
            db = cantools.database.load_string(
                "\n".join(lines), database_format="dbc", strict=False
            )
            return db, skips
        except Exception as exc:
            m = _LINE.search(str(exc))
            if not m or len(skips) >= max_skips:
                raise DbcError(f"{p}: cannot parse even leniently: {exc}") from exc
            n = int(m.group(1)) - 1
            end = n
            while end < len(lines) and not lines[end].rstrip().endswith(";"):
                end += 1
            skipped = "\n".join(lines[n : end + 1])
            skips.append(DbcSkip(n + 1, str(exc).split(":", 1)[-1].strip()[:200], skipped[:200]))
            # blank the statement but keep the line count, so later line numbers still match
            for i in range(n, min(end + 1, len(lines))):
                lines[i] = ""
