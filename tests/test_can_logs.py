"""rta's own candump and CSV readers give the frames python-can's readers give."""

from __future__ import annotations

import pytest

can = pytest.importorskip("can")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from rta_sdk.integrations.can.logs import LogFile  # noqa: E402


@st.composite
def messages(draw):
    out = []
    t = 1_600_000_000.0
    for _ in range(draw(st.integers(1, 40))):
        t += draw(st.floats(0.0, 0.5))
        ext = draw(st.booleans())
        fid = draw(st.integers(0, 0x1FFFFFFF if ext else 0x7FF))
        kind = draw(st.sampled_from(["data", "data", "data", "remote", "error", "fd"]))
        if kind == "fd":
            data = draw(
                st.binary(min_size=0, max_size=64).filter(
                    lambda b: len(b) in (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
                )
            )
            m = can.Message(
                timestamp=t, arbitration_id=fid, is_extended_id=ext, is_fd=True, data=data
            )
        elif kind == "remote":
            m = can.Message(
                timestamp=t,
                arbitration_id=fid,
                is_extended_id=ext,
                is_remote_frame=True,
                dlc=draw(st.integers(0, 8)),
            )
        elif kind == "error":
            m = can.Message(timestamp=t, is_error_frame=True)
        else:
            m = can.Message(
                timestamp=t,
                arbitration_id=fid,
                is_extended_id=ext,
                data=draw(st.binary(max_size=8)),
            )
        out.append(m)
    return out


def frames_of_python_can(path):
    return [
        (m.timestamp, m.arbitration_id, bytes(m.data), m.is_error_frame, m.is_remote_frame)
        for m in can.LogReader(str(path))
    ]


@settings(max_examples=60, deadline=None)
@given(messages(), st.sampled_from(["x.log", "x.csv", "x.log.gz"]))
def test_same_frames_as_python_can(tmp_path_factory, msgs, name) -> None:
    path = tmp_path_factory.mktemp("logs") / name
    with can.Logger(str(path)) as w:
        for m in msgs:
            w.on_message_received(m)
    ours = [(t, i, bytes(d), e, r) for t, i, d, e, r in LogFile(path).frames()]
    ref = frames_of_python_can(path)
    assert ours == ref


def test_blf_gz_reads_like_blf(tmp_path) -> None:
    import gzip

    msgs = [
        can.Message(
            timestamp=1.0 + i * 0.01, arbitration_id=0x100 + i % 5, data=bytes([i % 256] * 8)
        )
        for i in range(300)
    ]
    with can.Logger(str(tmp_path / "x.blf")) as w:
        for m in msgs:
            w.on_message_received(m)
    (tmp_path / "x.blf.gz").write_bytes(gzip.compress((tmp_path / "x.blf").read_bytes()))
    plain = list(LogFile(tmp_path / "x.blf").frames())
    packed = list(LogFile(tmp_path / "x.blf.gz").frames())
    assert packed == plain and len(plain) == 300
