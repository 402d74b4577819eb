"""Opening CAN logs for replay: format by file name, clear errors, damage found and counted.

Formats (``.gz`` compressed too, for the text formats and BLF):

- candump ``.log`` (``candump -L``) and python-can's ``.csv``: read here, line by line, so that
  a line that is not a frame is skipped and counted instead of ending the replay (python-can's
  readers stop at the first bad line); both give the same frames as python-can's readers;
- ``.asc``, ``.trc``, ``.blf``, ``.mf4``: python-can's readers (MF4 needs asammdf: extra
  ``mf4``). A python-can reader's warnings about lines it could not parse are counted as
  skipped lines, not printed.

A BLF file's header carries the file's size and its object count: a file shorter than its
header says is reported as truncated, with how much is missing, after its frames are read.

:class:`LogError` is raised for a log that cannot be replayed at all: missing, a directory,
unreadable, empty, an unknown format, not of the format its name says.
"""

from __future__ import annotations

import base64
import gc
import gzip
import logging
import re
import struct
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from rta_sdk import RtaError

FORMATS = {
    ".log": "candump",
    ".csv": "csv",
    ".asc": "asc",
    ".trc": "trc",
    ".blf": "blf",
    ".mf4": "mf4",
}
SUPPORTED = (*FORMATS, *(f"{s}.gz" for s in FORMATS if s != ".mf4"))
_BLF_HEADER = struct.Struct("<4sLBBBBBBBBQQLL8H8H")
_CAN_ERR_FLAG = 0x20000000
_CAN_ERR_BUSERROR = 0x00000080
_MAX_EXAMPLES = 5

Frame = tuple[float, int, bytes, bool, bool]
"""(timestamp [s], arbitration id, data, is an error frame, is a remote frame)"""


def _ignore_unraisable(unraisable: Any) -> None:
    return None


class LogError(RtaError, ValueError):
    """A log that cannot be replayed at all (the message names the file and why)."""


def log_suffix(p: Path) -> str:
    """``.log``, ``.blf``, ... or ``.log.gz`` for a compressed one (any number of dots)."""
    sfx = [s.lower() for s in p.suffixes]
    if sfx and sfx[-1] == ".gz":
        return "".join(sfx[-2:])
    return sfx[-1] if sfx else ""


class _Captured(logging.Handler):
    """Collects python-can's reader warnings (lines it could not parse) while we read."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.messages: list[str] = []
        self.count = 0

    def emit(self, record: logging.LogRecord) -> None:
        # warnings, and the TRC reader's lines of a type it does not know (logged as info)
        if record.levelno < logging.WARNING and "Unsupported type" not in record.msg:
            return
        self.count += 1
        if len(self.messages) < _MAX_EXAMPLES:
            self.messages.append(record.getMessage()[:200])


_ASC_TIME = re.compile(r"^\d+\.\d+$")
_ASC_ID = re.compile(r"^[0-9A-Fa-f]{1,8}x?$")
_ASC_META = ("date ", "base ", "internal events", "no internal events", "begin triggerblock",
             "end triggerblock", "version ")


def _asc_unexplained(line: str) -> bool:
    """Whether a line python-can's ASC reader passed over without a frame is damage rather
    than a header, a comment or another kind of event (statistics, J1939 transport, chip
    status: those start with a timestamp and a word after the channel)."""
    s = line.strip()
    if not s or s.startswith("//") or s.lower().startswith(_ASC_META):
        return False
    tok = s.split()
    if not _ASC_TIME.match(tok[0]) or len(tok) == 1:
        return True  # no timestamp, or nothing but one (a line cut short)
    if not tok[1].isdigit():
        return False  # another kind of event ("CAN 1 Status", ...)
    if len(tok) == 2:
        return True  # "<t> <channel>": cut short
    # "<t> <channel> <hex id> ...": a CAN frame line that did not make a frame (cut short,
    # damaged); "<t> <channel> <word> ..." is another kind of event
    return bool(_ASC_ID.match(tok[2]))


class _Lines:
    """A text stream that remembers the lines read since :meth:`take` (which lines python-
    can's ASC reader passed over without a frame: it says nothing about them)."""

    def __init__(self, fh: Any) -> None:
        self._fh = fh
        self._pending: list[tuple[int, str]] = []
        self.n = 0
        self.last = "\n"

    def __iter__(self) -> _Lines:
        return self

    def __next__(self) -> str:
        line = next(self._fh)
        self.n += 1
        self._pending.append((self.n, line))
        self.last = line
        return str(line)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._fh, name)

    def take(self) -> list[tuple[int, str]]:
        out, self._pending = self._pending, []
        return out


class LogFile:
    """One log, checked on opening; :meth:`frames` yields its frames once.

    After iterating: ``skipped_lines`` (with ``skipped_examples``) and ``problems``
    (truncation found from the BLF header).
    """

    def __init__(self, path: str | Path) -> None:
        p = Path(path)
        self.path = p
        if p.is_dir():
            raise LogError(f"{p}: is a directory, not a log file")
        if not p.exists():
            raise LogError(f"{p}: no such file")
        sfx = log_suffix(p)
        base = sfx[:-3] if sfx.endswith(".gz") else sfx
        if sfx not in SUPPORTED:
            raise LogError(
                f"{p}: unknown log format {sfx or '(no suffix)'!r}; supported: {list(SUPPORTED)}"
            )
        self.format = FORMATS[base]
        self.compressed = sfx.endswith(".gz")
        try:
            self.size = p.stat().st_size
            with open(p, "rb") as fh:
                head = fh.read(_BLF_HEADER.size)
        except OSError as exc:
            raise LogError(f"{p}: cannot read ({exc.strerror or exc})") from exc
        if self.size == 0:
            raise LogError(f"{p}: empty file (0 bytes), no {self.format} log")
        self.skipped_lines = 0
        self.skipped_examples: list[str] = []
        self.problems: list[str] = []
        self.frames_read = 0
        self._blf: tuple[int, int] | None = None  # file size, object count from the header
        if self.format == "blf" and not self.compressed:
            self._blf = self._blf_header(head)
        if self.format == "mf4":
            from rta_sdk.adapters import require_extra

            require_extra("asammdf", "mf4")

    def _blf_header(self, head: bytes) -> tuple[int, int]:
        if len(head) < _BLF_HEADER.size or head[:4] != b"LOGG":
            what = (
                "too short for a BLF header"
                if len(head) < _BLF_HEADER.size
                else ("no 'LOGG' signature")
            )
            raise LogError(f"{self.path}: not a BLF file ({what}; {self.size} bytes)")
        h = _BLF_HEADER.unpack(head)
        return int(h[10]), int(h[12])

    def _skip(self, lineno: int, line: str) -> None:
        self.skipped_lines += 1
        if len(self.skipped_examples) < _MAX_EXAMPLES:
            self.skipped_examples.append(f"line {lineno}: {line.strip()[:80]!r}")

    def _passed_over(self, lines: list[tuple[int, str]]) -> None:
        for lineno, line in lines:
            if _asc_unexplained(line):
                self._skip(lineno, line)

    def _text(self) -> IO[str]:
        if self.compressed:
            return gzip.open(self.path, "rt", encoding="utf-8", errors="replace")
        return open(self.path, encoding="utf-8", errors="replace")

    def frames(self) -> Iterator[Frame]:
        """The frames, once (one generator level: this is the replay's inner loop)."""
        fmt = self.format
        if fmt == "candump":
            return self._candump()
        if fmt == "csv":
            return self._csv()
        return self._python_can()

    # -- text formats read here ------------------------------------------------------------
    def _candump(self) -> Iterator[Frame]:
        """``(1436509052.249713) can0 123#DEADBEEF [R|T]``; ``##<flags>`` for CAN FD,
        ``R[dlc]`` for a remote frame; the same frames as python-can's CanutilsLogReader."""
        with self._text() as fh:
            for lineno, line in enumerate(fh, start=1):
                parts = line.split()
                if not parts:
                    continue
                try:
                    if len(parts) == 4:
                        if parts[3].lower() not in ("r", "t"):
                            raise ValueError
                    elif len(parts) != 3:
                        raise ValueError
                    ts_s, frame = parts[0], parts[2]
                    if ts_s[0] != "(" or ts_s[-1] != ")":
                        raise ValueError
                    ts = float(ts_s[1:-1])
                    i = frame.index("#")
                    id_s = frame[:i]
                    cid = int(id_s, 16)
                    data_s = frame[i + 1 :]
                    if data_s[:1] == "#":
                        int(data_s[1])  # the FD flags digit
                        data_s = data_s[2:]
                    remote = data_s[:1] in ("r", "R")
                    data = b"" if remote else bytes.fromhex(data_s)
                    if remote and len(data_s) > 1:
                        int(data_s[1:])
                except (ValueError, IndexError):
                    self._skip(lineno, line)
                    continue
                self.frames_read += 1
                if cid & _CAN_ERR_FLAG and cid & _CAN_ERR_BUSERROR:
                    yield ts, 0, b"", True, False
                else:
                    yield ts, cid & 0x1FFFFFFF, data, False, remote
        self._check_truncation()

    def _csv(self) -> Iterator[Frame]:
        """python-can's CSV: a header line, then
        ``timestamp,arbitration_id,extended,remote,error,dlc,data`` (data in base64)."""
        with self._text() as fh:
            header = True
            for lineno, line in enumerate(fh, start=1):
                if header:
                    header = False
                    continue
                if not line.strip():
                    continue
                try:
                    ts_s, id_s, _ext, remote, error, _dlc, data_s = line.split(",")
                    ts = float(ts_s)
                    cid = int(id_s, 16)
                    data = base64.b64decode(data_s.strip(), validate=True)
                except (ValueError, TypeError):
                    self._skip(lineno, line)
                    continue
                self.frames_read += 1
                yield ts, cid, data, error.strip() == "1", remote.strip() == "1"
        self._check_truncation()

    # -- python-can's readers --------------------------------------------------------------
    def _check_last_line(self) -> None:
        """A text log whose last line has no newline was cut short: its last frame may be
        partial (python-can's readers take what is there)."""
        try:
            with open(self.path, "rb") as fh:
                fh.seek(-1, 2)
                last = fh.read(1)
        except OSError:
            return
        if last not in (b"\n", b"\r"):
            self.problems.append(
                f"{self.path}: the last line has no newline: the file was cut short, its "
                "last frame may be partial"
            )

    def _open_reader(self) -> Any:
        """python-can's reader for the file. A file it cannot open is a LogError; a reader
        half-built by a library whose finaliser then fails (asammdf on a truncated MF4)
        does not print an "Exception ignored" traceback."""
        import can

        hook = sys.unraisablehook
        sys.unraisablehook = _ignore_unraisable
        try:
            try:
                return can.LogReader(str(self.path))
            except Exception as exc:
                why = f"{type(exc).__name__}: {str(exc)[:300]}"
                exc.__traceback__ = None
                del exc
            gc.collect()
            raise LogError(why)
        finally:
            sys.unraisablehook = hook

    def _python_can(self) -> Iterator[Frame]:
        import can

        cap = _Captured()
        logger = logging.getLogger("can")
        logger.addHandler(cap)
        level = logger.level
        if logger.getEffectiveLevel() > logging.INFO:
            logger.setLevel(logging.INFO)
        # asammdf logs what it cannot read of a damaged MF4 with its traceback through its
        # own handler: collected here instead (the user gets one line per problem)
        mdf_cap = _Captured()
        mdf = logging.getLogger("asammdf")
        mdf_saved = (list(mdf.handlers), mdf.propagate)
        mdf.handlers, mdf.propagate = [mdf_cap], False
        try:
            reader: Any
            if self.compressed:
                cls: Any = {
                    "asc": can.ASCReader,
                    "trc": can.TRCReader,
                    "blf": can.BLFReader,
                }[self.format]
                mode = "rb" if self.format == "blf" else "rt"
                reader = cls(gzip.open(self.path, mode))
            else:
                reader = self._open_reader()
            lines: _Lines | None = None
            if self.format == "asc":
                lines = reader.file = _Lines(reader.file)
            n = 0
            try:
                with reader:
                    for m in reader:
                        if lines is not None:
                            self._passed_over(lines.take()[:-1])
                            if not (m.is_fd or m.is_remote_frame or m.is_error_frame) and \
                                    m.dlc != len(m.data):
                                # a frame line cut inside its data: python-can keeps what
                                # is there under the line's DLC
                                self._skip(lines.n, f"DLC {m.dlc} with {len(m.data)} data "
                                           "bytes: " + lines.last)
                                continue
                        n += 1
                        yield (
                            m.timestamp,
                            m.arbitration_id,
                            m.data,
                            m.is_error_frame,
                            m.is_remote_frame,
                        )
            finally:
                self.frames_read = n
                if lines is not None:
                    self._passed_over(lines.take())
                    if n and not lines.last.endswith(("\n", "\r")) and self.compressed:
                        self.problems.append(
                            f"{self.path}: the last line has no newline: the file was cut "
                            "short, its last frame may be partial")
                self._check_truncation()
        finally:
            logger.removeHandler(cap)
            logger.setLevel(level)
            mdf.handlers, mdf.propagate = mdf_saved
            self.skipped_lines += cap.count
            self.skipped_examples += [f"python-can: {x}" for x in cap.messages]
            for msg in mdf_cap.messages:
                first = (msg.splitlines()[0] if msg else "an error").split("Traceback")[0]
                first = first.rstrip(": ") or "an error"
                self.problems.append(f"{self.path}: the MF4 reader (asammdf) reported: "
                                     f"{first[:160]}")
            if mdf_cap.count > len(mdf_cap.messages):
                self.problems.append(f"{self.path}: ... {mdf_cap.count} MF4 reader errors in all")

    def _check_truncation(self) -> None:
        text = self.format in ("candump", "csv", "asc", "trc") and not self.compressed
        if text and self.frames_read:
            self._check_last_line()
        if self._blf is None:
            return
        size, objects = self._blf
        if size and self.size < size:
            self.problems.append(
                f"{self.path}: truncated: {self.size} of the {size} bytes its BLF header "
                f"announces ({100 * (1 - self.size / size):.1f} % missing; "
                f"{self.frames_read} frames read of {objects} objects announced)"
            )
        elif not size and objects and self.frames_read < objects:
            self.problems.append(
                f"{self.path}: {self.frames_read} frames read of the {objects} objects its "
                "BLF header announces: truncated, or objects of other types"
            )
