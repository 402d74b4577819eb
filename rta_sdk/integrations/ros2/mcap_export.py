"""Decision records as MCAP (extra ``mcap``), to scrub a drive in Foxglove.

Each record (``rta_sdk._records``, format v2) becomes one message on each of these channels,
JSON-encoded with a JSON Schema (MCAP's ``json`` message encoding, which Foxglove reads
without any extension), at log time ``start_ns + t_s`` [ns]:

===================  ===========================================================
``/rta/controller``  the controller in charge: ``controller``, its ``rung`` on the
                     ladder (0 the most performant), ``shadow``, ``switched``,
                     ``reason`` (Foxglove's State Transitions panel)
``/rta/decision``    the whole record (Raw Messages panel)
``/rta/verdicts``    per monitor ``{verdict, level, margin, detail}``; level 0-3 for
                     OK, WARNING, CRITICAL, UNKNOWN (plot it)
``/rta/scores``      per controller ``{performance, collision, in_domain}``, from the
                     surrogate (empty when the step had none)
``/rta/inputs``      speed, the scene features, the age of every input
``/rta/camera``      the camera frame of each step, where the source has one (``rta
                     sim demo --mcap``): ``foxglove.CompressedImage`` (PNG, base64 in
                     JSON), for Foxglove's Image panel
===================  ===========================================================

A Foxglove layout over these channels ships with the package (:func:`layout_json`; ``rta
records layout --out FILE`` writes it). The export is
pure: records in, MCAP out; :func:`export_file` reads a JSON Lines file with
:func:`rta_sdk._records.read_records`, :class:`McapRecordSink` takes the lines of a
:class:`~rta_sdk._records.RecordWriter` as they are written (``RecordWriter(sink)``), so a
simulation or a replay can write MCAP directly. A record the export cannot place (no finite
``t_s``, no ``controller``) is skipped and counted, never a crash.
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from rta_sdk import MissingExtraError, RtaError
from rta_sdk.adapters import json_safe, read_records

LEVELS = {"OK": 0, "WARNING": 1, "CRITICAL": 2, "UNKNOWN": 3}
PROFILE = ""  # no ROS profile: the channels are JSON

_NUM = {"type": ["number", "null"]}
_STR = {"type": ["string", "null"]}
SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    "/rta/controller": (
        "rta.Controller",
        {
            "type": "object",
            "title": "The controller in charge",
            "properties": {
                "t_s": {"type": "number", "description": "arbiter time [s]"},
                "controller": {"type": "string"},
                "rung": {"type": "integer", "description": "0: the most performant"},
                "shadow": _STR,
                "switched": {"type": "boolean"},
                "reason": {"type": "string"},
            },
        },
    ),
    "/rta/decision": (
        "rta.DecisionRecord",
        {
            "type": "object",
            "title": "A decision record (rta_sdk._records, format v2)",
            "properties": {
                "v": {"type": "integer"},
                "t_s": {"type": "number"},
                "step": {"type": "integer"},
                "events": {"type": "array", "items": {"type": "string"}},
                "controller": {"type": "string"},
                "shadow": _STR,
                "switched": {"type": "boolean"},
                "reason": {"type": "string"},
                "fault": {"type": "boolean"},
                "detail": {"type": "string"},
            },
            "additionalProperties": True,
        },
    ),
    "/rta/verdicts": (
        "rta.Verdicts",
        {
            "type": "object",
            "title": "Monitor verdicts",
            "properties": {
                "t_s": {"type": "number"},
                "monitors": {
                    "type": "object",
                    "additionalProperties": {
                        "type": "object",
                        "properties": {
                            "verdict": {"type": "string"},
                            "level": {"type": "integer", "description": "OK 0 ... UNKNOWN 3"},
                            "margin": _NUM,
                            "detail": _STR,
                        },
                    },
                },
            },
        },
    ),
    "/rta/scores": (
        "rta.Scores",
        {
            "type": "object",
            "title": "Surrogate scores per controller",
            "properties": {
                "t_s": {"type": "number"},
                "scores": {
                    "type": "object",
                    "additionalProperties": {
                        "type": "object",
                        "properties": {
                            "performance": _NUM,
                            "collision": _NUM,
                            "in_domain": {"type": ["boolean", "null"]},
                        },
                    },
                },
            },
        },
    ),
    "/rta/inputs": (
        "rta.Inputs",
        {
            "type": "object",
            "title": "What the step saw",
            "properties": {
                "t_s": {"type": "number"},
                "speed_mps": _NUM,
                "features": {"type": ["object", "null"]},
                "input_ages_ms": {"type": ["object", "null"]},
                "segment": {"type": ["integer", "null"]},
            },
        },
    ),
}
CHANNELS = tuple(SCHEMAS)
# camera frames, where the source has them (the testbed's rta sim demo): Foxglove's
# CompressedImage in its JSON form (bytes as base64), one topic per camera
IMAGE_SCHEMA = (
    "foxglove.CompressedImage",
    {
        "type": "object",
        "title": "foxglove.CompressedImage",
        "properties": {
            "timestamp": {
                "type": "object",
                "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
            },
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": {"type": "string"},
        },
    },
)
IMAGE_FORMATS = ("png", "jpeg", "webp")


@dataclass(slots=True)
class ExportSummary:
    """What an export wrote: records read and written, messages per channel, skips."""

    records: int = 0
    written: int = 0
    skipped: int = 0
    messages: dict[str, int] = field(default_factory=lambda: dict.fromkeys(CHANNELS, 0))
    problems: list[str] = field(default_factory=list)  # the first skips, with why
    span_s: tuple[float, float] | None = None
    decimated: int = 0  # quiet records left out by ``every`` (not problems)
    images_skipped: int = 0  # camera frames without a finite time or in another format


def notable(record: Mapping[str, Any]) -> bool:
    """A record with an event, a switch, a fault, a control action or a shadow: never
    decimated."""
    return bool(record.get("events") or record.get("switched") or record.get("fault")
                or record.get("control_action") or record.get("shadow"))


class McapExport:
    """Write records to an MCAP stream; :meth:`close` finishes the file (its index and
    summary). ``start_ns``: the log time of ``t_s = 0`` [ns since the epoch]."""

    def __init__(self, stream: IO[bytes], *, start_ns: int = 0, library: str = "rta-sdk") -> None:
        try:
            from mcap.writer import CompressionType, Writer
        except ImportError as exc:
            raise MissingExtraError("mcap", "mcap") from exc
        if start_ns < 0:
            raise RtaError(f"start_ns must be >= 0, got {start_ns}")
        self.start_ns = start_ns
        self.summary = ExportSummary()
        self._ladder: list[str] = []
        # Any: the mcap library is typed in part (finish() is not), and may be absent for mypy
        self._writer: Any = Writer(stream, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=library)
        self._channels: dict[str, int] = {}
        for topic, (name, schema) in SCHEMAS.items():
            sid = self._writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        self._meta: dict[str, str] = {}
        self._closed = False
        self._image_schema: int | None = None

    def add_image(self, t_s: float, data: bytes, *, topic: str = "/rta/camera",
                  frame_id: str = "camera", fmt: str = "png") -> bool:
        """One camera frame (already compressed: ``fmt`` png, jpeg or webp) at ``t_s`` on
        ``topic`` as foxglove.CompressedImage; False (and counted) for a frame without a
        finite time or with another format."""
        s = self.summary
        if not (isinstance(t_s, (int, float)) and math.isfinite(t_s) and t_s >= -self.start_ns
                / 1e9) or fmt not in IMAGE_FORMATS or not isinstance(data, (bytes, bytearray)):
            s.images_skipped += 1
            return False
        if topic not in self._channels:
            if self._image_schema is None:
                name, schema = IMAGE_SCHEMA
                self._image_schema = self._writer.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=self._image_schema)
        log_ns = self.start_ns + round(t_s * 1e9)
        body = {"timestamp": {"sec": log_ns // 1_000_000_000, "nsec": log_ns % 1_000_000_000},
                "frame_id": frame_id, "data": base64.b64encode(bytes(data)).decode("ascii"),
                "format": fmt}
        self._writer.add_message(self._channels[topic], log_time=log_ns,
                                 data=json.dumps(body, separators=(",", ":")).encode(),
                                 publish_time=log_ns)
        s.messages[topic] = s.messages.get(topic, 0) + 1
        return True

    def add(self, record: Mapping[str, Any]) -> bool:
        """Write one record on every channel; False (and counted) when it is skipped."""
        s = self.summary
        s.records += 1
        why = _unplaceable(record)
        if why:
            s.skipped += 1
            if len(s.problems) < 20:
                s.problems.append(f"record {s.records}: {why}")
            return False
        t = float(record["t_s"])
        log_ns = self.start_ns + round(t * 1e9)
        ctl = str(record["controller"])
        scores = record.get("scores") or []
        order = [str(x.get("controller")) for x in scores if isinstance(x, Mapping)]
        if order and len(order) >= len(self._ladder):
            self._ladder = order  # the scores list the ladder in order
        if ctl not in self._ladder:
            self._ladder.append(ctl)
        for k in ("config_sha256", "model"):
            if record.get(k) and k not in self._meta:
                self._meta[k] = str(record[k])
        mons = record.get("monitors") or {}
        msgs = {
            "/rta/controller": {
                "t_s": t,
                "controller": ctl,
                "rung": self._ladder.index(ctl),
                "shadow": record.get("shadow"),
                "switched": bool(record.get("switched", False)),
                "reason": str(record.get("reason", "")),
            },
            "/rta/decision": dict(record),
            "/rta/verdicts": {
                "t_s": t,
                "monitors": {
                    str(n): {
                        "verdict": v.get("verdict"),
                        "level": LEVELS.get(str(v.get("verdict")), 3),
                        "margin": v.get("margin"),
                        "detail": v.get("detail"),
                    }
                    for n, v in mons.items()
                    if isinstance(v, Mapping)
                }
                if isinstance(mons, Mapping)
                else {},
            },
            "/rta/scores": {
                "t_s": t,
                "scores": {
                    str(x.get("controller")): {
                        "performance": x.get("performance"),
                        "collision": x.get("collision"),
                        "in_domain": x.get("in_domain"),
                    }
                    for x in scores
                    if isinstance(x, Mapping)
                },
            },
            "/rta/inputs": {
                "t_s": t,
                "speed_mps": record.get("speed_mps"),
                "features": record.get("features"),
                "input_ages_ms": record.get("input_ages_ms"),
                "segment": record.get("segment"),
            },
        }
        seq = s.written
        for topic, body in msgs.items():
            data = json.dumps(json_safe(body), separators=(",", ":"), allow_nan=False).encode()
            self._writer.add_message(
                self._channels[topic],
                log_time=log_ns,
                data=data,
                publish_time=log_ns,
                sequence=seq & 0xFFFFFFFF,
            )
            s.messages[topic] += 1
        s.written += 1
        lo, hi = s.span_s if s.span_s else (t, t)
        s.span_s = (min(lo, t), max(hi, t))
        return True

    def close(self) -> ExportSummary:
        """Finish the file (idempotent). The stream stays open: it is the caller's."""
        if not self._closed:
            self._closed = True
            meta = {**self._meta, "ladder": ",".join(self._ladder)}
            self._writer.add_metadata("rta", meta)
            self._writer.finish()
        return self.summary

    def __enter__(self) -> McapExport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _unplaceable(record: Mapping[str, Any]) -> str | None:
    if not isinstance(record, Mapping):
        return f"not an object ({type(record).__name__})"
    t = record.get("t_s")
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
        return f"t_s {str(t)[:40]!r} is not a finite number"
    if t < 0 or t > 1e9:
        return f"t_s {t:g} outside [0, 1e9] s"
    if not isinstance(record.get("controller"), str):
        return "no controller"
    return None


def export_records(
    records: Iterable[Mapping[str, Any]], path: str | Path, *, start_ns: int = 0,
    every: int = 1, images: Iterable[tuple[float, bytes]] = (),
) -> ExportSummary:
    """Write ``records`` to the MCAP file ``path`` (replaced). ``every`` > 1 decimates: of
    the records without an event, switch, fault or control action (:func:`notable`) only
    every ``every``-th is written (counted in ``decimated``); the notable ones always are."""
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise RtaError(f"every must be an integer >= 1, got {every!r}")
    p = Path(path)
    try:
        fh = open(p, "wb")
    except OSError as exc:
        raise RtaError(f"{p}: cannot write the MCAP file ({exc.strerror or exc})") from exc
    with fh:
        ex = McapExport(fh, start_ns=start_ns)
        quiet = 0
        try:
            for r in records:
                if every > 1 and isinstance(r, Mapping) and not notable(r):
                    quiet += 1
                    if (quiet - 1) % every:
                        ex.summary.records += 1
                        ex.summary.decimated += 1
                        continue
                ex.add(r)
            for t_s, data in images:  # (t_s, PNG bytes): the camera on /rta/camera
                ex.add_image(t_s, data)
        finally:
            summary = ex.close()
    return summary


def export_file(
    records_path: str | Path, mcap_path: str | Path, *, start_ns: int = 0, every: int = 1,
    images: Iterable[tuple[float, bytes]] = (),
) -> ExportSummary:
    """A JSON Lines records file (``--records`` of rta demo, replay, the bridge) as MCAP.
    Raises RtaError for an unreadable file or a line that is not a record."""
    src = Path(records_path)
    if not src.is_file():
        raise RtaError(f"{src}: no such records file")
    return export_records(read_records(src), mcap_path, start_ns=start_ns, every=every,
                          images=images)


class McapRecordSink:
    """A text stream for :class:`~rta_sdk._records.RecordWriter`: every JSON line written
    becomes MCAP messages at once; :meth:`close` finishes the file. For a simulator or any
    loop that makes records (``Arbiter(cfg, records=RecordWriter(McapRecordSink(path)))``).
    """

    def __init__(self, path: str | Path, *, start_ns: int = 0) -> None:
        self.name = str(path)
        try:
            self._fh: IO[bytes] = open(path, "wb")
        except OSError as exc:
            raise RtaError(f"{path}: cannot write the MCAP file ({exc.strerror or exc})") from exc
        self._export = McapExport(self._fh, start_ns=start_ns)
        self._partial = ""
        self.closed = False

    @property
    def summary(self) -> ExportSummary:
        return self._export.summary

    def write(self, text: str) -> int:
        if self.closed:
            raise ValueError(f"{self.name}: MCAP sink is closed")
        buf = self._partial + text
        *lines, self._partial = buf.split("\n")
        for line in lines:
            if line.strip():
                try:
                    rec = json.loads(line)
                except ValueError as exc:
                    s = self._export.summary
                    s.records += 1
                    s.skipped += 1
                    s.problems.append(f"record {s.records}: not JSON ({exc})"[:200])
                    continue
                self._export.add(rec)
        return len(text)

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self._export.close()
        finally:
            self._fh.close()


def read_channels(path: str | Path) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """Read an exported file back with the mcap library: (log time [ns], message) per
    channel, in log-time order (what tests and ``rta records export --check`` use)."""
    try:
        from mcap.reader import make_reader
    except ImportError as exc:
        raise MissingExtraError("mcap", "mcap") from exc
    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    return out


LAYOUT_RESOURCE = "foxglove-layout.json"


def layout_json() -> str:
    """The Foxglove layout over the channels above (a package resource)."""
    from importlib import resources

    return resources.files(__package__).joinpath("data", LAYOUT_RESOURCE).read_text("utf-8")
