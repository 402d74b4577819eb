"""RecordWriter and read_records: counts, failures, flushing by time, torn lines, cleaning."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import NOMINAL

from rta_sdk import Arbiter, Observation
from rta_sdk._config import config_from_mapping
from rta_sdk._errors import RtaError
from rta_sdk._records import RecordWriter, json_safe, read_records, record_line
from rta_sdk.testing import FakeClock


def typed(t: float, **kw: object) -> Observation:
    args: dict[str, object] = {"t_s": t, "speed_mps": 3.0, "features": dict(NOMINAL)}
    args.update(kw)
    return Observation(**args)  # type: ignore[arg-type]


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_full_disk_never_raises_from_close_and_does_not_mask_the_callers_error() -> None:
    c = config_from_mapping({"surrogate": {"kind": "table"}, "records": {"path": "/dev/full"}})
    with pytest.raises(KeyError, match="callers own"), Arbiter(c, clock=FakeClock()) as a:
        d = a.step(typed(0.0))
        assert d.controller == "performant"
        raise KeyError("callers own")
    assert a.closed and a.fault_counts["record-write-failed"] >= 1
    w = a._records
    assert w is not None and w.closed and w.count == 0 and w.failed >= 1
    a.close()  # idempotent


def test_writer_counts_only_records_that_reached_the_file(tmp_path: Path) -> None:
    w = RecordWriter(tmp_path / "r.jsonl")
    for i in range(3):
        w.write({"i": i})
    w.close()
    assert (w.count, w.pending, w.failed) == (3, 0, 0)
    w2 = RecordWriter(tmp_path / "r.jsonl", mode="w")
    w2.write({"i": np.float32(1.5), "n": np.int64(3), "x": object(), "f": math.inf})
    w2.close()
    (rec,) = read_records(tmp_path / "r.jsonl")
    assert rec["i"] == 1.5 and rec["n"] == 3 and rec["f"] == "inf" and rec["x"].startswith("<")


def test_torn_last_line_is_skipped_but_bad_middle_lines_raise(tmp_path: Path) -> None:
    p = tmp_path / "r.jsonl"
    p.write_text('{"a": 1}\n{"b": 2}\n{"c": 3, "d"')
    assert [r for r in read_records(p)] == [{"a": 1}, {"b": 2}]
    p.write_text('{"a": 1}\n{"b": \n{"c": 3}\n')
    with pytest.raises(RtaError, match=":2: not a JSON record"):
        list(read_records(p))


def test_interval_flush_is_driven_by_time(tmp_path: Path) -> None:
    p = tmp_path / "r.jsonl"
    w = RecordWriter(p, flush="interval", flush_interval_ms=50.0)
    w.write({"one": 1})
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and w.count == 0:
        time.sleep(0.02)
    assert p.read_text() == '{"one":1}\n' and w.count == 1  # flushed while still open
    w.close()


@pytest.mark.slow
def test_sigkill_after_a_quiet_period_loses_nothing_with_interval_flush(tmp_path: Path) -> None:
    p = tmp_path / "r.jsonl"
    code = textwrap.dedent(f"""
        import time
        from rta_sdk._records import RecordWriter
        w = RecordWriter({str(p)!r}, flush="interval", flush_interval_ms=200.0)
        w.write({{"step": 1}})
        print("written", flush=True)
        time.sleep(30)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "written"
    time.sleep(1.0)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert list(read_records(p)) == [{"step": 1}]


def test_writer_to_a_stream_and_misuse() -> None:
    buf = io.StringIO()
    w = RecordWriter(buf)
    w.write({"a": 1})
    assert json.loads(buf.getvalue()) == {"a": 1} and w.count == 1
    w.close()
    with pytest.raises(RtaError, match="closed"):
        w.write({"a": 2})
    for bad in ({"flush": "sometimes"}, {"flush_interval_ms": 0.0}, {"mode": "x"}):
        with pytest.raises(ValueError):
            RecordWriter(io.StringIO(), **bad)  # type: ignore[arg-type]
    with pytest.raises(RtaError, match="cannot open"):
        RecordWriter("/nonexistent-dir/r.jsonl")


def test_mode_w_truncates_and_mode_a_appends(tmp_path: Path) -> None:
    p = tmp_path / "r.jsonl"
    for mode, n in (("a", 1), ("a", 2), ("w", 1)):
        with RecordWriter(p, mode=mode) as w:
            w.write({"m": mode})
        assert len(list(read_records(p))) == n


def test_clean_is_strict_json_for_anything() -> None:
    class Hostile:
        def __repr__(self) -> str:
            raise RuntimeError("repr")

    nested: list = []
    cur = nested
    for _ in range(40):
        cur.append([])
        cur = cur[0]
    out = json_safe(
        {
            "nan": math.nan,
            1: -math.inf,
            "h": Hostile(),
            "deep": nested,
            "e": __import__("rta_sdk").Verdict.CRITICAL,
            "b": np.bool_(True),
        }
    )
    text = json.dumps(out, allow_nan=False)
    assert '"nan": "nan"' in text and '"1": "-inf"' in text and "<Hostile>" in text
    assert "nested too deeply" in text and out["e"] == 2


def test_a_failing_flush_is_counted_not_raised_by_flush(tmp_path: Path) -> None:
    class Full(io.StringIO):
        def flush(self) -> None:
            raise OSError(28, "No space left on device")

    w = RecordWriter(Full(), flush="interval", flush_interval_ms=10_000.0)
    w.write({"a": 1})
    w.flush()
    assert (w.count, w.pending, w.failed) == (0, 0, 1) and "No space" in (w.error or "")
    w.close()


def test_build_record_is_exactly_the_documented_format() -> None:
    from rta_sdk._kinematics import EgoState, TrackedObject
    from rta_sdk._records import RECORD_VERSION, build_record
    from rta_sdk._types import (
        Assessment,
        ControlAction,
        Decision,
        EventKind,
        PlannerAdvice,
        Reason,
        Scores,
        SwitchKind,
        Verdict,
    )

    d = Decision(
        t_s=1.5,
        controller="safety",
        switched=True,
        reason=Reason.CRITICAL_ALARM,
        events=(EventKind.MONITOR,),
        switch_kind=SwitchKind.FORWARD,
        shadow=None,
        control_action=ControlAction(5.0, 3.0),
        scores=(Scores(0.5, 0.1), Scores(0.3, 0.0, False)),
        planner=PlannerAdvice(0, True, 500, 1.23456, "iterations", (2.5, 2.0), (400, 100), "numba"),
        switches=1,
        fault=False,
        detail="monitor occ: CRITICAL",
    )
    o = Observation(
        1.5, 4.0, {"a": 1.0}, {}, {"speed": 20.0}, 2, 10.0,
        EgoState(1.0, 2.0, 0.5, target_lane=-1, path=((1.0, 2.0), (3.0, 4.0))),
        (TrackedObject("7", 10.0, 2.0, 0.0, 3.0, lane=0),),
    ).checked()
    rec = build_record(
        d,
        step=7,
        latency_us=12.3456,
        observation=o,
        verdicts={"occ": Assessment(Verdict.CRITICAL, -0.1, "dark"), "m": Assessment(Verdict.OK)},
        fault_classes={"occ": "intermittent"},
        checks={"rss": Assessment(Verdict.CRITICAL, -2.5, "too close")},
        controllers=("performant", "safety"),
        config_sha256="c" * 64,
        model="m" * 64,
        source="step",
    )
    assert RECORD_VERSION == 3
    assert rec == {
        "v": 3,
        "t_s": 1.5,
        "step": 7,
        "source": "step",
        "events": ["monitor"],
        "controller": "safety",
        "shadow": None,
        "switched": True,
        "switch_kind": "forward",
        "reason": "critical-alarm",
        "fault": False,
        "detail": "monitor occ: CRITICAL",
        "switches": 1,
        "latency_us": 12.35,
        "speed_mps": 4.0,
        "features": {"a": 1.0},
        "input_ages_ms": {"speed": 20.0},
        "segment": 2,
        "monitors": {
            "occ": {
                "verdict": "CRITICAL",
                "margin": -0.1,
                "detail": "dark",
                "fault_class": "intermittent",
            },
            "m": {"verdict": "OK", "margin": 0.0, "detail": ""},
        },
        "checks": {"rss": {"verdict": "CRITICAL", "margin": -2.5, "detail": "too close"}},
        "ego": {
            "x_m": 1.0, "y_m": 2.0, "heading_rad": 0.5, "length_m": 4.5, "width_m": 1.8,
            "yaw_rate_rps": 0.0, "lane_heading_rad": None, "target_lane": -1,
            "path": [[1.0, 2.0], [3.0, 4.0]],
        },
        "objects": [{
            "id": "7", "x_m": 10.0, "y_m": 2.0, "heading_rad": 0.0, "speed_mps": 3.0,
            "length_m": 4.5, "width_m": 1.8, "yaw_rate_rps": 0.0, "kind": "vehicle", "lane": 0,
        }],
        "scores": [
            {"controller": "performant", "performance": 0.5, "collision": 0.1, "in_domain": True},
            {"controller": "safety", "performance": 0.3, "collision": 0.0, "in_domain": False},
        ],
        "planner": {
            "controller": 0,
            "done": True,
            "iterations": 500,
            "elapsed_ms": 1.235,
            "stopped": "iterations",
            "q": [2.5, 2.0],
            "visits": [400, 100],
            "kernel": "numba",
        },
        "control_action": {
            "speed_cap_mps": 5.0, "decel_request_mps2": 3.0, "brake_mps2": None,
            "hold_lane": False,
        },
        "config_sha256": "c" * 64,
        "model": "m" * 64,
    }
    bare = build_record(
        Decision(0.0, "performant", False, Reason.KEEP),
        step=0,
        latency_us=0.0,
        observation=None,
        verdicts={},
        fault_classes={},
        controllers=("performant", "safety"),
        config_sha256="",
        model=None,
    )
    assert bare["speed_mps"] is None and bare["features"] is None and bare["segment"] is None
    assert bare["planner"] is None and bare["control_action"] is None and bare["scores"] == []
    assert bare["input_ages_ms"] is None and bare["source"] == "step"
    assert bare["checks"] == {} and bare["ego"] is None and bare["objects"] is None


def test_read_records_skips_blank_lines_and_names_non_objects(tmp_path: Path) -> None:
    p = tmp_path / "r.jsonl"
    p.write_text('\n{"a": 1}\n\n  \n{"b": 2}\n')
    assert list(read_records(p)) == [{"a": 1}, {"b": 2}]
    p.write_text('{"a": 1}\n[1, 2]\n')
    with pytest.raises(RtaError, match=r"r\.jsonl:2: not a JSON object"):
        list(read_records(p))
    p.write_text('{"a": 1}\n{"b": \n')  # a bad last line that ended with its newline: not torn
    with pytest.raises(RtaError, match=r":2: not a JSON record"):
        list(read_records(p))


def test_a_failing_write_is_counted_logged_once_and_raised(caplog) -> None:
    class Broken(io.StringIO):
        def write(self, s: str) -> int:
            raise OSError(28, "No space left on device")

    w = RecordWriter(Broken())
    with caplog.at_level("WARNING", logger="rta_sdk"):
        for _ in range(2):
            with pytest.raises(OSError):
                w.write({"a": 1})
    assert (
        w.failed == 2 and w.count == 0 and w.error == "OSError: [Errno 28] No space left on device"
    )
    assert caplog.text.count("decision records to <stream> are failing (OSError") == 1


def test_close_flushes_stops_the_timer_and_survives_a_failing_close(tmp_path: Path) -> None:
    w = RecordWriter(tmp_path / "r.jsonl", flush="interval", flush_interval_ms=60_000.0)
    w.write({"a": 1})
    timer = w._timer
    assert timer is not None and timer.is_alive() and w.pending == 1
    w.close()
    assert not timer.is_alive() and (w.count, w.pending) == (1, 0) and w.closed
    w.flush()  # a flush after close does nothing
    w.close()

    class BadClose(RecordWriter):
        pass

    w2 = BadClose(tmp_path / "r2.jsonl", flush="interval", flush_interval_ms=60_000.0)
    w2.write({"a": 1})

    class FailingFile:  # a disk that refuses everything, then the close
        def write(self, data: memoryview) -> int:
            raise OSError(5, "I/O error")

        def close(self) -> None:
            raise OSError(5, "I/O error on close")

    assert w2._sink is not None
    w2._sink.close()
    w2._sink = FailingFile()  # type: ignore[assignment]
    w2.close()
    assert w2.closed and w2.failed == 1 and w2.pending == 0 and w2.count == 0


def test_interpreter_exit_closes_open_writers(tmp_path: Path) -> None:
    from rta_sdk import _records as records

    w = RecordWriter(tmp_path / "r.jsonl", flush="interval", flush_interval_ms=60_000.0)
    w.write({"a": 1})
    records._close_all()
    assert w.closed and list(read_records(tmp_path / "r.jsonl")) == [{"a": 1}]


def test_writer_defaults_names_and_messages(tmp_path: Path) -> None:
    p = tmp_path / "r.jsonl"
    w = RecordWriter(p)
    assert w.name == str(p) and w.closed is False and w.flush_interval_ms == 1000.0
    assert w._timer is None  # "every": no timer thread
    w.close()
    assert RecordWriter(io.StringIO()).name == "<stream>"

    class Named(io.StringIO):
        name = "bus.jsonl"

    assert RecordWriter(Named()).name == "bus.jsonl"
    for kwargs, message in (
        ({"flush": "sometimes"}, "^flush must be 'every' or 'interval'$"),
        ({"flush_interval_ms": 0.0}, "^flush_interval_ms must be > 0$"),
        ({"mode": "x"}, r"^mode must be 'a' \(append\) or 'w' \(truncate\)$"),
    ):
        with pytest.raises(ValueError, match=message):
            RecordWriter(io.StringIO(), **kwargs)  # type: ignore[arg-type]
    with pytest.raises(
        RtaError,
        match=r"^/nonexistent-dir/r\.jsonl: cannot open the records "
        r"file \(No such file or directory\)$",
    ):
        RecordWriter("/nonexistent-dir/r.jsonl")


def test_pending_counts_every_buffered_record_and_the_file_is_ascii(tmp_path: Path) -> None:
    p = tmp_path / "r.jsonl"
    w = RecordWriter(p, flush="interval", flush_interval_ms=60_000.0)
    for i in range(3):
        w.write({"i": i, "note": "Fahrbahn nass, 5 °C"})
    assert (w.pending, w.count) == (3, 0)
    w.close()
    assert (w.pending, w.count) == (0, 3)
    assert b"5 \\u00b0C" in p.read_bytes() and p.read_bytes().isascii()  # json escapes it
    assert next(read_records(p))["note"] == "Fahrbahn nass, 5 °C"


def test_clean_limits_depth_and_repr_exactly() -> None:
    def nest(depth: int) -> list:
        v: list = []
        for _ in range(depth):
            v = [v]
        return v

    def depth_of(v: object) -> int:
        d = 0
        while isinstance(v, list) and v:
            v, d = v[0], d + 1
        return d

    assert depth_of(json_safe(nest(17))) == 17  # 17 levels below the top are kept
    cut = json_safe(nest(30))
    assert depth_of(cut) == 17
    deep = cut
    for _ in range(17):
        deep = deep[0]
    assert deep == "<nested too deeply>"

    class Long:
        def __repr__(self) -> str:
            return "x" * 500

    assert json_safe(Long()) == "x" * 200
    from rta_sdk._types import Reason

    assert json_safe(Reason.KEEP) == "keep" and json_safe((1, 2.5)) == [1, 2.5]


def test_torn_last_line_warning_names_file_line_and_cause(tmp_path: Path, caplog) -> None:
    p = tmp_path / "r.jsonl"
    p.write_text('{"a": 1}\n{"b": ')
    with caplog.at_level("WARNING", logger="rta_sdk"):
        assert list(read_records(p)) == [{"a": 1}]
    assert f"{p}:2: torn last record skipped (Expecting value)" in caplog.text


def test_a_failing_close_records_why(tmp_path: Path) -> None:
    class Failing(io.StringIO):
        def flush(self) -> None:
            raise OSError(5, "I/O error")

    w = RecordWriter(Failing(), flush="interval", flush_interval_ms=60_000.0)
    w.write({"a": 1})
    w.close()
    assert w.error == "OSError: [Errno 5] I/O error" and w.failed == 1


# -- a disk that fills up and gets space back ---------------------------------------------
class FillingDisk:
    """Stands in for the records file's disk (a fake: a full disk cannot be made on every
    machine; the tmpfs test below is the real one): takes ``room`` bytes, then refuses
    with ENOSPC, taking part of a write first as a real disk does, until given room."""

    def __init__(self, room: int) -> None:
        self.data = bytearray()
        self.room = room

    def write(self, data: memoryview) -> int:
        if self.room <= 0:
            raise OSError(28, "No space left on device")
        n = min(len(data), self.room)
        self.data += bytes(data[:n])
        self.room -= n
        return n

    def close(self) -> None:
        pass


@pytest.mark.parametrize("flush", ["every", "interval"])
def test_records_resume_after_a_full_disk_and_the_counts_are_exact(
    tmp_path: Path, flush: str, caplog
) -> None:
    w = RecordWriter(tmp_path / "r.jsonl", flush=flush, flush_interval_ms=60_000.0)
    assert w._sink is not None
    w._sink.close()
    disk = FillingDisk(room=1000)  # full in the middle of a line
    w._sink = disk  # type: ignore[assignment]
    with caplog.at_level("WARNING", logger="rta_sdk"):
        for i in range(100):
            w.write({"i": i, "pad": "x" * 40})
        w.flush()
        assert w.count + w.pending == 100 and w.failed == 0 and 0 < w.count < 100
        disk.room = 10**6  # space again
        for i in range(100, 150):
            w.write({"i": i, "pad": "x" * 40})
        w.close()
    assert (w.count, w.pending, w.failed) == (150, 0, 0)
    got = [json.loads(x)["i"] for x in disk.data.decode().splitlines()]
    assert got == list(range(150))  # in order, none torn, none twice
    assert "are failing" in caplog.text and "are written again (0 lost in all)" in caplog.text


def test_records_past_the_retention_limit_are_counted_lost_oldest_first(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from rta_sdk import _records as records

    monkeypatch.setattr(records, "RETAIN_BYTES", 4000)  # a few records
    c = config_from_mapping(
        {"surrogate": {"kind": "table"},
         "records": {"path": str(tmp_path / "r.jsonl"), "every_step": True}}
    )
    a = Arbiter(c, clock=FakeClock())
    w = a._records
    assert isinstance(w, RecordWriter) and w._sink is not None
    w._sink.close()
    disk = FillingDisk(room=0)
    w._sink = disk  # type: ignore[assignment]
    for i in range(20):
        a.step(typed(0.1 * i))
    lost = w.failed
    assert lost > 0 and w.pending + lost == 20 and w.count == 0
    assert a.fault_counts["record-write-failed"] == lost  # the arbiter counts what is lost
    disk.room = 10**6
    a.step(typed(2.0))
    a.close()
    steps = [json.loads(x)["step"] for x in disk.data.decode().splitlines()]
    assert len(steps) == 21 - w.failed and len(steps) > 1  # the retained ones, then step 21
    assert steps == sorted(steps) and steps[-1] == 21 and steps[0] == 1 + w.failed
    assert w.pending == 0 and a.fault_counts["record-write-failed"] == w.failed


@pytest.fixture
def small_disk(tmp_path: Path):
    """A real 256 KiB tmpfs (root and a kernel that allows the mount; else skipped)."""
    import shutil
    import subprocess

    mnt = tmp_path / "disk"
    mnt.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)],
                       capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode(errors='replace')}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_records_resume_on_a_real_disk_that_was_full(small_disk: Path) -> None:
    path = small_disk / "r.jsonl"
    w = RecordWriter(path)
    ballast = small_disk / "ballast"
    with open(ballast, "wb") as fh, contextlib.suppress(OSError):
        fh.write(b"x" * (300 << 10))  # the disk is full
    for i in range(2000):  # ~140 kB while full: all wait
        w.write({"i": i, "pad": "y" * 50})
    assert w.count == 0 and w.pending == 2000 and w.failed == 0
    ballast.unlink()
    for i in range(2000, 2050):
        w.write({"i": i, "pad": "y" * 50})
    w.close()
    assert (w.count, w.pending, w.failed) == (2050, 0, 0)
    assert [r["i"] for r in read_records(path)] == list(range(2050))


def _json_safe_by_abstract_type(value: object, depth: int = 0) -> object:
    """The record encoder as it was before its exact-type fast path (checks by abstract
    type only): the reference the fast path must agree with."""
    import enum
    import numbers
    from collections.abc import Mapping

    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, enum.Enum):
        return _json_safe_by_abstract_type(value.value, depth + 1)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        f = float(value)
        return f if math.isfinite(f) else repr(f)
    if depth > 16:
        return "<nested too deeply>"
    if isinstance(value, Mapping):
        return {str(k): _json_safe_by_abstract_type(v, depth + 1) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe_by_abstract_type(v, depth + 1) for v in value]
    try:
        return repr(value)[:200]
    except Exception:
        return f"<{type(value).__name__}>"


def test_json_safe_fast_path_equals_the_abstract_type_reference() -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from rta_sdk._types import Reason, Verdict

    class Flt(float):
        pass

    class Key(str):
        pass

    scalars = st.one_of(
        st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True), st.text(max_size=5),
        st.sampled_from([Reason.KEEP, Verdict.CRITICAL, np.float32(1.5), np.int64(-3),
                         np.bool_(False), np.float64("nan"), Flt(2.0), Flt("inf"), Key("k"),
                         b"bytes", 1 + 2j, object]),
    )
    keys = st.one_of(st.text(max_size=3), st.integers(), st.sampled_from([Key("k"), 1.5, None]))
    values = st.recursive(
        scalars,
        lambda inner: st.one_of(
            st.lists(inner, max_size=3), st.lists(inner, max_size=3).map(tuple),
            st.dictionaries(keys, inner, max_size=3),
        ),
        max_leaves=40,
    )

    def nest(d: int) -> object:
        v: object = 1.0
        for i in range(d):
            v = [v] if i % 3 else {"k": (v,)}
        return v

    @settings(max_examples=400, deadline=None)
    @given(values)
    def check(v: object) -> None:
        ref = _json_safe_by_abstract_type(v)
        got = json_safe(v)
        assert json.dumps(got, sort_keys=False) == json.dumps(ref, sort_keys=False)

    check()
    for d in (15, 16, 17, 18, 40):  # the depth cut at the same level on either path
        assert json_safe(nest(d)) == _json_safe_by_abstract_type(nest(d))


def test_record_line_is_the_json_safe_line_wherever_the_c_encoder_takes_the_record() -> None:
    """The writer's fast path (the C encoder) and the json_safe walk write the same bytes for
    records of plain types with string keys, at most 16 deep; anything the encoder refuses
    (NaN, numpy's float32, enums of other types, bytes, a cycle, 100,000 levels) takes the
    walk, so the line is always strict JSON."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from rta_sdk._types import Reason, Verdict

    def ref(v: object) -> str:
        return json.dumps(json_safe(v), separators=(",", ":"), allow_nan=False) + "\n"

    plain = st.one_of(st.none(), st.booleans(), st.integers(), st.text(max_size=5),
                      st.floats(allow_nan=False, allow_infinity=False),
                      st.sampled_from([Reason.KEEP, Verdict.CRITICAL, np.float64(0.25)]))
    values = st.recursive(plain, lambda inner: st.one_of(
        st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=3), inner, max_size=3)),
        max_leaves=30)

    @settings(max_examples=300, deadline=None)
    @given(values)
    def same(v: object) -> None:
        assert record_line(v) == ref(v)

    same()
    cyc: list = [1.0]
    cyc.append(cyc)
    deep: list = []
    cur = deep
    for _ in range(100_000):
        cur.append([])
        cur = cur[0]
    for hostile in ({"x": math.nan}, {"x": np.float32(1.5)}, {"b": b"x"}, cyc, deep,
                    {"i": -math.inf, "ok": [1, 2]}):
        line = record_line(hostile)
        assert line == ref(hostile) and line.endswith("\n")
        json.loads(line)  # strict JSON


def test_the_arbiters_own_records_take_the_fast_path_and_match_the_walk() -> None:
    """Every record the arbiter builds (events, switches, faults, planner advice) is written
    by the C encoder, byte for byte what the json_safe walk gives."""
    import rta_sdk._records as records_mod
    from rta_sdk._types import Assessment, Verdict

    built: list[dict] = []

    class Keep:
        def write(self, record: dict) -> None:
            built.append(record)

        def close(self) -> None:
            pass

    a = Arbiter(config_from_mapping({"records": {"every_step": True}}), records=Keep(),
                clock=FakeClock())
    for i in range(40):
        f = dict(NOMINAL)
        f["precipitation"] = 10.0 + 50.0 * (i % 2)
        level = Verdict.CRITICAL if 10 <= i < 14 else Verdict.OK
        a.step(Observation(i * 0.05, 5.0, f, monitors={"cam": Assessment(level, 0.5, "x")}))
    assert len(built) == 40 and any(r["switched"] for r in built)
    assert any(r["planner"] for r in built) and any(r["fault"] is False for r in built)
    for rec in built:
        assert records_mod._STRICT(rec) + "\n" == json.dumps(
            json_safe(rec), separators=(",", ":"), allow_nan=False) + "\n"
