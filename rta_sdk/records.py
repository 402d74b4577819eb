"""Decision records: one JSON object per line, flushed so that nothing is lost.

:class:`RecordWriter` flushes after every record (``flush="every"``) or when
``flush_interval_ms`` has passed, and always on :meth:`close`, on ``__exit__`` (also when
the caller raised) and at interpreter exit. :func:`read_records` reads a file back,
reporting the line of anything that is not a record.
"""

from __future__ import annotations

import atexit
import json
import math
import threading
import weakref
from collections.abc import Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from .clock import SYSTEM_CLOCK, Clock
from .errors import RtaError

RECORD_VERSION = 1

_open_writers: weakref.WeakSet[RecordWriter] = weakref.WeakSet()


def _close_all() -> None:
    for w in list(_open_writers):
        w.close()


atexit.register(_close_all)


def _clean(value: Any) -> Any:
    """Make a value strict-JSON: non-finite floats become strings."""
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


class RecordWriter:
    """Append decision records to a JSON Lines file."""

    def __init__(
        self,
        path: str | Path | IO[str],
        *,
        flush: str = "every",
        flush_interval_ms: float = 1000.0,
        clock: Clock = SYSTEM_CLOCK,
    ) -> None:
        if flush not in ("every", "interval"):
            raise ValueError("flush must be 'every' or 'interval'")
        self._own = not hasattr(path, "write")
        if self._own:
            try:
                self._fh: IO[str] = open(
                    Path(path),  # type: ignore[arg-type]
                    "a",
                    encoding="utf-8",
                    buffering=1 << 16,
                )
            except OSError as exc:
                raise RtaError(
                    f"{path}: cannot open the records file ({exc.strerror or exc})"
                ) from exc
        else:
            self._fh = path  # type: ignore[assignment]
        self._every = flush == "every"
        self._interval_ns = int(flush_interval_ms * 1e6)
        self._clock = clock
        self._last_flush = clock.now_ns()
        self._lock = threading.Lock()
        self.count = 0
        self.closed = False
        _open_writers.add(self)

    def write(self, record: Mapping[str, Any]) -> None:
        line = json.dumps(_clean(record), separators=(",", ":"), allow_nan=False)
        with self._lock:
            if self.closed:
                raise RtaError("record writer is closed")
            self._fh.write(line + "\n")
            self.count += 1
            now = self._clock.now_ns()
            if self._every or now - self._last_flush >= self._interval_ns:
                self._fh.flush()
                self._last_flush = now

    def flush(self) -> None:
        with self._lock:
            if not self.closed:
                self._fh.flush()

    def close(self) -> None:
        with self._lock:
            if self.closed:
                return
            self.closed = True
            self._fh.flush()
            if self._own:
                self._fh.close()

    def __enter__(self) -> RecordWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def read_records(path: str | Path) -> Iterator[dict[str, Any]]:
    """Yield each record of a JSON Lines file. A bad line raises with its line number."""
    with open(path, encoding="utf-8") as fh:
        for n, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
            except json.JSONDecodeError as exc:
                raise RtaError(f"{path}:{n}: not a JSON record ({exc.msg})") from exc
            if not isinstance(obj, dict):
                raise RtaError(f"{path}:{n}: not a JSON object")
            yield obj
