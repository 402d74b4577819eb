"""Decision records: one JSON object per line, flushed so that nothing is lost.

:func:`build_record` turns a decision and what the step saw into a record (a pure function).
:class:`RecordWriter` appends records to a JSON Lines file and flushes after every record
(``flush="every"``), or at most ``flush_interval_ms`` after a record was written
(``flush="interval"``, driven by a timer thread, so a quiet period never leaves records in
the buffer), and always on :meth:`~RecordWriter.close`, on ``__exit__`` and at interpreter
exit. A write or flush that fails (a full disk) is counted and logged, never raised at the
arbiter; :meth:`~RecordWriter.close` never raises, and always closes the file.
:func:`read_records` reads a file back; a torn last line (a crash in the middle of a write)
is skipped with a warning, anything else that is not a record raises with its line number.
"""

from __future__ import annotations

import atexit
import enum
import json
import logging
import math
import numbers
import os
import threading
import weakref
from collections import deque
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from ._clock import SYSTEM_CLOCK, Clock
from ._errors import RtaError
from ._types import Assessment, Decision, Observation

RECORD_VERSION = 3  # 3: checks, ego, objects; brake_mps2 and hold_lane in control_action
RETAIN_BYTES = 8 << 20  # records kept in memory while the disk refuses them (own files)
DRAIN_LINES = 256  # records per write call when the queue is drained
DRAIN_BYTES = 1 << 16  # flush="interval": the queue is written out when it holds this much
TIMER_JOIN_S = 1.0  # how long close() waits for the interval timer thread to end
log = logging.getLogger("rta_sdk")

_open_writers: weakref.WeakSet[RecordWriter] = weakref.WeakSet()


def _close_all() -> None:
    for w in list(_open_writers):
        w.close()


atexit.register(_close_all)


MAX_DEPTH = 16  # containers nested deeper are written as "<nested too deeply>"


def json_safe(value: Any, depth: int = 0) -> Any:
    """A strict-JSON copy of ``value``: non-finite floats as strings, numpy scalars as
    numbers, enums by value, anything unknown by its (shortened) repr.

    The exact built-in types a record is made of are dispatched first (a record is written
    every step: the generic checks below cost more than the rest of the step); anything
    else goes through :func:`json_safe_any`, with the same result."""
    t = type(value)
    if t is float:
        return value if math.isfinite(value) else repr(value)
    if t is str or t is int or t is bool or value is None:
        return value
    if depth <= MAX_DEPTH:
        if t is dict:
            return {k if type(k) is str else str(k): json_safe(v, depth + 1)
                    for k, v in value.items()}
        if t is list or t is tuple:
            return [json_safe(v, depth + 1) for v in value]
    return json_safe_any(value, depth)


_STRICT = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode


def record_line(record: Any) -> str:
    """One record as a line of strict JSON. The C encoder first (a record of plain types,
    the SDK's own: about half the cost of the walk below); whatever it refuses (a non-finite
    float, a type it does not know, a cycle, nesting past the interpreter's limit) goes
    through :func:`json_safe`. The two agree on records of plain types with string keys
    nested at most :data:`MAX_DEPTH` deep (tests/test_records.py); deeper plain records are
    written whole, and bool / None keys are spelled as JSON spells them."""
    try:
        return _STRICT(record) + "\n"
    except (ValueError, TypeError, RecursionError):
        return json.dumps(json_safe(record), separators=(",", ":"), allow_nan=False) + "\n"


def json_safe_any(value: Any, depth: int = 0) -> Any:
    """:func:`json_safe` for any value (the reference: checks by abstract type)."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, enum.Enum):
        return json_safe(value.value, depth + 1)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        f = float(value)
        return f if math.isfinite(f) else repr(f)
    if depth > MAX_DEPTH:
        return "<nested too deeply>"
    if isinstance(value, Mapping):
        return {str(k): json_safe(v, depth + 1) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v, depth + 1) for v in value]
    try:
        return repr(value)[:200]
    except Exception:  # a hostile __repr__
        return f"<{type(value).__name__}>"


def build_record(
    d: Decision,
    *,
    step: int,
    latency_us: float,
    observation: Observation | None,
    verdicts: Mapping[str, Assessment],
    fault_classes: Mapping[str, str],
    checks: Mapping[str, Assessment] | None = None,
    controllers: Sequence[str],
    config_sha256: str,
    model: str | None,
    source: str = "step",
) -> dict[str, Any]:
    """The record of one decision (format version :data:`RECORD_VERSION`).

    ``monitors`` holds every verdict the step used: ``{verdict, margin, detail}`` and, for
    in-process monitors, their ``fault_class``; ``checks`` every safety check's verdict
    (the envelope's among them); ``ego`` and ``objects`` the kinematics the checks read.
    """
    obs = observation
    monitors: dict[str, dict[str, Any]] = {}
    for name, a in verdicts.items():
        m: dict[str, Any] = {"verdict": a.verdict.name, "margin": a.margin, "detail": a.detail}
        if name in fault_classes:
            m["fault_class"] = fault_classes[name]
        monitors[name] = m
    p = d.planner
    act = d.control_action
    return {
        "v": RECORD_VERSION,
        "t_s": d.t_s,
        "step": step,
        "source": source,
        "events": [e.value for e in d.events],
        "controller": d.controller,
        "shadow": d.shadow,
        "switched": d.switched,
        "switch_kind": d.switch_kind.value if d.switch_kind else None,
        "reason": d.reason.value,
        "fault": d.fault,
        "detail": d.detail,
        "switches": d.switches,
        "latency_us": round(latency_us, 2),
        "speed_mps": obs.speed_mps if obs else None,
        "features": dict(obs.features) if obs else None,
        "input_ages_ms": dict(obs.input_ages_ms) if obs else None,
        "segment": obs.segment if obs else None,
        "monitors": monitors,
        "checks": {
            name: {"verdict": c.verdict.name, "margin": c.margin, "detail": c.detail}
            for name, c in (checks or {}).items()
        },
        "ego": _ego(obs.ego) if obs is not None and obs.ego is not None else None,
        "objects": None if obs is None or obs.objects is None else [
            _object(o) for o in obs.objects
        ],
        "scores": [
            {
                "controller": c,
                "performance": s.performance,
                "collision": s.collision,
                "in_domain": s.in_domain,
            }
            for c, s in zip(controllers, d.scores)
        ],
        "planner": None
        if p is None
        else {
            "controller": p.controller,
            "done": p.done,
            "iterations": p.iterations,
            "elapsed_ms": round(p.elapsed_ms, 3),
            "stopped": p.stopped,
            "q": list(p.q_values),
            "visits": list(p.visits),
            "kernel": p.kernel,
        },
        "control_action": None
        if act is None
        else {
            "speed_cap_mps": act.speed_cap_mps,
            "decel_request_mps2": act.decel_request_mps2,
            "brake_mps2": act.brake_mps2,
            "hold_lane": act.hold_lane,
        },
        "config_sha256": config_sha256,
        "model": model,
    }


def _ego(e: Any) -> dict[str, Any]:
    out = {k: getattr(e, k) for k in ("x_m", "y_m", "heading_rad", "length_m", "width_m",
                                      "yaw_rate_rps", "lane_heading_rad", "target_lane")}
    out["path"] = None if e.path is None else [list(p) for p in e.path]
    return out


_OBJECT_FIELDS = ("id", "x_m", "y_m", "heading_rad", "speed_mps", "length_m", "width_m",
                  "yaw_rate_rps", "kind", "lane", "s_m", "d_m", "s_speed_mps", "d_speed_mps")


def _object(o: Any) -> dict[str, Any]:
    """A tracked object's fields, the unset optional ones left out."""
    return {k: v for k in _OBJECT_FIELDS if (v := getattr(o, k)) is not None}


class _FileSink:
    """A records file opened unbuffered: every ``write`` is one ``os.write`` whose byte count
    is known, so a write cut short by a full disk loses nothing the writer cannot resume."""

    def __init__(self, path: Path, mode: str) -> None:
        flags = os.O_WRONLY | os.O_CREAT | (os.O_APPEND if mode == "a" else os.O_TRUNC)
        self.fd = os.open(path, flags | getattr(os, "O_CLOEXEC", 0), 0o644)
        if mode == "w":  # appends from here on (one writer; the offset is the end)
            os.close(self.fd)
            self.fd = os.open(path, os.O_WRONLY | os.O_APPEND | getattr(os, "O_CLOEXEC", 0))

    def write(self, data: memoryview) -> int:
        return os.write(self.fd, data)

    def close(self) -> None:
        os.close(self.fd)


class RecordWriter:
    """Append decision records to a JSON Lines file (or any text stream).

    ``count`` is the number of records known to have reached the file (flushed),
    ``pending`` those not yet there, ``failed`` those lost.

    A file the writer opens itself (a path) is written without Python's buffering: a write
    the disk refuses (full, or an I/O error) keeps the records in memory, up to
    ``RETAIN_BYTES`` (the oldest beyond that are dropped and counted in ``failed``), and
    the next flush resumes where the file stopped, in the middle of a line if the disk took
    half of one. So ``count`` and ``failed`` are exact, and records written while the disk
    was full reach it once there is space again. A stream handed in (``IO[str]``, a sink)
    is written and flushed as it is; a record its ``write`` or ``flush`` refuses is lost
    and counted.
    """

    def __init__(
        self,
        path: str | Path | IO[str],
        *,
        flush: str = "every",
        flush_interval_ms: float = 1000.0,
        clock: Clock = SYSTEM_CLOCK,
        mode: str = "a",
    ) -> None:
        if flush not in ("every", "interval"):
            raise ValueError("flush must be 'every' or 'interval'")
        if not flush_interval_ms > 0:
            raise ValueError("flush_interval_ms must be > 0")
        if mode not in ("a", "w"):
            raise ValueError("mode must be 'a' (append) or 'w' (truncate)")
        self._own = not hasattr(path, "write")
        self.name = str(path) if self._own else getattr(path, "name", "<stream>")
        self._sink: _FileSink | None = None
        self._fh: IO[str] | None = None
        if self._own:
            try:
                self._sink = _FileSink(Path(path), mode)  # type: ignore[arg-type]
            except OSError as exc:
                raise RtaError(
                    f"{path}: cannot open the records file ({exc.strerror or exc})"
                ) from exc
        else:
            self._fh = path  # type: ignore[assignment]
        # the records not yet in the file (own files): encoded lines, oldest first, and how
        # many bytes of the first one the file already has
        self._lines: deque[bytes] = deque()
        self._bytes = 0
        self._head_done = 0
        self._failing = False
        self._every = flush == "every"
        # the interval timer runs on the host's time (``clock`` is accepted for symmetry
        # with the arbiter, and unused: records must reach the disk in real time)
        self.flush_interval_ms = flush_interval_ms
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self.count = 0
        self.pending = 0
        self.failed = 0
        self.error: str | None = None
        self.closed = False
        self._timer: threading.Thread | None = None
        if not self._every:
            self._timer = threading.Thread(
                target=self._flush_loop, name="rta-records-flush", daemon=True
            )
            self._timer.start()
        _open_writers.add(self)

    # -- writing --------------------------------------------------------------------------
    def write(self, record: Mapping[str, Any]) -> None:
        """Append one record. Raises RtaError on a closed writer. To a stream: OSError on a
        failed write (the record is then counted in ``failed``). To an own file: never an
        OSError; a record the disk refuses waits in memory (see the class)."""
        line = record_line(record)
        with self._lock:
            if self.closed:
                raise RtaError(f"{self.name}: record writer is closed")
            if self._sink is not None:
                self._keep(line.encode("utf-8"))
                if self._every or (self._bytes >= DRAIN_BYTES and not self._failing):
                    self._drain()
                return
            assert self._fh is not None
            try:
                self._fh.write(line)
            except OSError as exc:
                self._lost(1, exc)
                raise
            self.pending += 1
            if self._every:
                self._flush_stream(raise_errors=True)

    def flush(self) -> None:
        """Flush what is buffered (a failure is counted and logged, not raised)."""
        with self._lock:
            if not self.closed:
                self._flush_locked()

    def _flush_locked(self) -> None:
        if self._sink is not None:
            self._drain()
        else:
            self._flush_stream(raise_errors=False)

    def _keep(self, data: bytes) -> None:
        """Queue one encoded record; beyond ``RETAIN_BYTES`` the oldest whole ones go."""
        self._lines.append(data)
        self._bytes += len(data)
        self.pending += 1
        while self._bytes > RETAIN_BYTES and len(self._lines) > 1:
            # the first line stays while the file holds a part of it
            at = 1 if self._head_done else 0
            gone = self._lines[at]
            del self._lines[at]
            self._bytes -= len(gone)
            self.pending -= 1
            self._lost(1, OSError(f"more than {RETAIN_BYTES} bytes of records waiting"))

    def _drain(self) -> None:
        """Write the queued records to the file, as far as it takes them."""
        sink = self._sink
        assert sink is not None
        while self._lines:
            batch = [self._lines[i] for i in range(min(len(self._lines), DRAIN_LINES))]
            data = memoryview(b"".join(batch))
            done = self._head_done
            try:
                while done < len(data):
                    done += sink.write(data[done:])
            except OSError as exc:
                self._settle(batch, done)
                if not self._failing:
                    self._failing = True
                    self._note(exc, "are failing (records wait in memory)")
                self.error = f"{type(exc).__name__}: {exc}"
                return
            self._settle(batch, done)
        if self._failing:
            self._failing = False
            log.warning("decision records to %s are written again (%d lost in all)",
                        self.name, self.failed)

    def _settle(self, batch: list[bytes], done: int) -> None:
        """``done`` bytes of ``batch`` are in the file: its whole lines leave the queue."""
        whole = 0
        for line in batch:
            if done < len(line):
                break
            done -= len(line)
            whole += 1
        for _ in range(whole):
            self._bytes -= len(self._lines.popleft())
        self.count += whole
        self.pending -= whole
        self._head_done = done

    def _flush_stream(self, *, raise_errors: bool) -> None:
        if not self.pending:
            return
        assert self._fh is not None
        try:
            self._fh.flush()
        except (OSError, ValueError) as exc:
            self._lost(self.pending, exc)
            self.pending = 0
            if raise_errors:
                raise
            return
        self.count += self.pending
        self.pending = 0

    def _lost(self, n: int, exc: BaseException) -> None:
        self.failed += n
        first = self.error is None
        self.error = f"{type(exc).__name__}: {exc}"
        if first:
            self._note(exc, "are failing")

    def _note(self, exc: BaseException, what: str) -> None:
        log.warning("decision records to %s %s (%s: %s)", self.name, what,
                    type(exc).__name__, exc)

    def _flush_loop(self) -> None:
        while not self._wake.wait(self.flush_interval_ms / 1e3):
            self.flush()

    # -- closing --------------------------------------------------------------------------
    def close(self) -> None:
        """Flush and close. Never raises; a failure is in ``error`` and ``failed`` (records
        still waiting for the disk at close are lost; a part-written last line stays torn,
        which :func:`read_records` skips with a warning)."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            self._wake.set()
            try:
                self._flush_locked()
            finally:
                if self.pending and self._sink is not None:
                    self._lost(self.pending, OSError(self.error or "not written at close"))
                    self.pending = 0
                    self._lines.clear()
                    self._bytes = 0
                self._close_file()
        timer = self._timer
        if timer is not None and timer is not threading.current_thread():
            timer.join(timeout=TIMER_JOIN_S)

    def _close_file(self) -> None:
        try:
            if self._sink is not None:
                self._sink.close()
            elif self._own and self._fh is not None:
                self._fh.close()
        except (OSError, ValueError) as exc:
            self._lost(self.pending, exc)
            self.pending = 0
            self.error = f"{type(exc).__name__}: {exc}"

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
    """Yield each record of a JSON Lines file.

    A last line without its newline that does not parse is a torn write (the process died
    while writing it): it is skipped with a warning. Any other bad line raises RtaError with
    its line number.
    """
    with open(path, encoding="utf-8") as fh:
        lines = fh.readlines()
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            if n == len(lines) and not line.endswith("\n"):
                log.warning("%s:%d: torn last record skipped (%s)", path, n, exc.msg)
                return
            raise RtaError(f"{path}:{n}: not a JSON record ({exc.msg})") from exc
        if not isinstance(obj, dict):
            raise RtaError(f"{path}:{n}: not a JSON object")
        yield obj
