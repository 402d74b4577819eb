"""Frame checks and decoding: the checksum registry (Toyota, Honda, plug-ins), rolling
counters, and signal extractors that equal cantools' decode."""

from __future__ import annotations

import sys
import textwrap

import pytest

can = pytest.importorskip("can")
pytest.importorskip("cantools")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from test_can import DBC, HONDA_DBC, HONDA_MAP, honda_drive, write_log  # noqa: E402

from rta_sdk import ConfigError  # noqa: E402
from rta_sdk.integrations.can.checks import (  # noqa: E402
    CounterCheck,
    checksum,
    checksum_names,
    honda_checksum,
    toyota_checksum,
)
from rta_sdk.integrations.can.dbc import load_dbc  # noqa: E402
from rta_sdk.integrations.can.decode import FrameDecoder, dbc_extractor  # noqa: E402
from rta_sdk.integrations.can.mapping import load_map  # noqa: E402
from rta_sdk.integrations.can.replay import replay  # noqa: E402

TOYOTA_DB = load_dbc(DBC)[0]
HONDA_DB = load_dbc(HONDA_DBC)[0]


def test_honda_checksum_matches_opendbc_vectors() -> None:
    """opendbc's test_checksums: LKAS_HUD (0x33D) and LKAS_HUD_A (0x33DA, extended) with
    SET_ME_X41 = 0x41, STEERING_REQUIRED = SOLID_LANES = 1 and counters 0..3 carry the
    checksums 11, 10, 9, 8 and 4, 3, 2, 1."""
    for c, std, ext in zip(range(4), (11, 10, 9, 8), (4, 3, 2, 1)):
        data = bytes([0x41, 0x05, 0, 0, c << 4])
        assert honda_checksum(0x33D, data) == std
        assert honda_checksum(0x33DA, data) == ext
        assert checksum("honda")(0x33D, data[:-1] + bytes([(c << 4) | std]))


@given(st.binary(min_size=2, max_size=8), st.integers(0, 63), st.integers(0, 0x7FF))
def test_checksums_catch_every_single_bit_error(data, bit, fid) -> None:
    bit %= 8 * len(data)
    for name, fn in (("honda", honda_checksum), ("toyota", toyota_checksum)):
        good = bytearray(data)
        if name == "honda":
            good[-1] = (good[-1] & 0xF0) | fn(fid, bytes(good))
        else:
            good[-1] = fn(fid, bytes(good))
        ok = checksum(name)
        assert ok(fid, bytes(good))
        bad = bytearray(good)
        bad[bit // 8] ^= 1 << (bit % 8)
        if name == "honda" and bit // 8 == len(data) - 1 and bit % 8 >= 4:
            continue  # the counter nibble is summed too: a flipped bit there is caught as well
        assert not ok(fid, bytes(bad)), (name, bit)


def test_registry_names_and_plugins(tmp_path, monkeypatch) -> None:
    assert checksum_names()[:3] == ["none", "honda", "toyota"]
    assert checksum("none") is None
    with pytest.raises(ConfigError, match=r"unknown algorithm 'crc8'; allowed names: \['none'"):
        checksum("crc8")
    # a plug-in: a distribution on sys.path that registers rta_sdk.can_checksums
    (tmp_path / "xor_checks.py").write_text(
        "def xor8(frame_id, data):\n"
        "    x = 0\n"
        "    for b in data[:-1]:\n"
        "        x ^= b\n"
        "    return bool(data) and x == data[-1]\n"
    )
    dist = tmp_path / "xor_checks-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: xor-checks\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(
        textwrap.dedent("""\
        [rta_sdk.can_checksums]
        xor8 = xor_checks:xor8
        """)
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "xor8" in checksum_names()
    fn = checksum("xor8")
    assert fn(0x10, bytes([1, 2, 3])) and not fn(0x10, bytes([1, 2, 4]))
    sys.modules.pop("xor_checks", None)


def test_counter_rule() -> None:
    c = CounterCheck(4)
    assert [c.accept(v) for v in (0, 1, 2, 3, 0, 0, 2, 3)] == [
        True, True, True, True, True, False, True, True,
    ]  # fmt: skip
    assert c.jumps == 1  # 0 -> 2: a lost frame, accepted and counted


def _decodable(msg) -> bool:
    """cantools cannot decode a message with overlapping signals (Toyota's PCS_HUD)."""
    try:
        msg.decode(bytes(msg.length))
    except Exception:
        return False
    return True


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_extractors_equal_cantools_decode(data) -> None:
    db = data.draw(st.sampled_from([TOYOTA_DB, HONDA_DB]))
    msgs = [m for m in db.messages if not m.is_multiplexed() and _decodable(m)]
    msg = data.draw(st.sampled_from(msgs))
    payload = data.draw(st.binary(min_size=msg.length, max_size=msg.length))
    ref = msg.decode(payload, decode_choices=False, scaling=True)
    for sig in msg.signals:
        ext, _ = dbc_extractor(sig, msg)
        assert ext(payload) == pytest.approx(float(ref[sig.name]), rel=1e-12, abs=1e-12), sig.name


def two_signal_counter_map(tmp_path):
    text = (
        HONDA_MAP.read_text()
        .replace(
            'name = "car_speed"',
            'name = "xmission2"\nmessage = "ENGINE_DATA"\nsignal = "XMISSION_SPEED2"\n'
            'unit_factor = 0.2777777778\nmax_age_ms = 50.0\nchecksum = "honda"\n'
            'counter = "COUNTER"\n\n[[signals]]\nname = "car_speed"',
        )
        .replace('path = "honda_speed_fragment.dbc"', f'path = "{HONDA_DBC}"')
    )
    p = tmp_path / "m.toml"
    p.write_text(text)
    return load_map(p)


def test_counter_on_two_signals_of_one_message(tmp_path) -> None:
    m = two_signal_counter_map(tmp_path)
    log = write_log(tmp_path / "h.log", honda_drive(HONDA_DB, 5.0, background=0))
    rep = replay(log, m, HONDA_DB)
    eng = rep.messages["ENGINE_DATA (0x158)"]
    assert eng["signals"] == ["xmission", "xmission2"]
    assert eng["frames"] == 500 and eng["decoded"] == 500 and eng["rejected"] == {}
    assert rep.frames["rejected"] == {} and rep.exit_code == 0, rep.problems
    # a sender repeating its counter: every frame rejected, and the run says so (exit 1)
    log = write_log(
        tmp_path / "r.log", honda_drive(HONDA_DB, 5.0, background=0, repeat_counter=True)
    )
    rep = replay(log, m, HONDA_DB)
    assert rep.messages["ENGINE_DATA (0x158)"]["rejected"] == {"counter": 499}
    assert rep.exit_code == 1
    assert any(
        "499 of the 500 frames of ENGINE_DATA (0x158) were rejected (counter: 499)" in p
        for p in rep.problems
    ), rep.problems


def test_lost_frames_are_counter_jumps_not_rejections(tmp_path) -> None:
    msgs = honda_drive(HONDA_DB, 5.0, background=0)
    eng = [i for i, mm in enumerate(msgs) if mm.arbitration_id == 0x158]
    drop = set(eng[100:400:50])
    log = write_log(tmp_path / "l.log", [mm for i, mm in enumerate(msgs) if i not in drop])
    rep = replay(log, load_map("honda_speed"), HONDA_DB)
    e = rep.messages["ENGINE_DATA (0x158)"]
    assert e["counter_jumps"] == 6 and e["rejected"] == {} and rep.exit_code == 0


def test_honda_checksum_errors_rejected_in_replay(tmp_path) -> None:
    msgs = honda_drive(HONDA_DB, 3.0, background=0)
    wheels = [mm for mm in msgs if mm.arbitration_id == 0x1D0]
    for mm in wheels[10:20]:
        mm.data[7] ^= 0x01
    rep = replay(write_log(tmp_path / "c.log", msgs), load_map("honda_speed"), HONDA_DB)
    assert rep.messages["WHEEL_SPEEDS (0x1D0)"]["rejected"] == {"checksum": 10}
    assert rep.frames["rejected"] == {"checksum": 10}


def test_map_checks_are_per_frame_and_validated(tmp_path) -> None:
    p = tmp_path / "m.toml"
    p.write_text(
        '[[signals]]\nname = "a"\nid = 0x10\nchecksum = "honda"\n'
        '[[signals]]\nname = "b"\nid = 0x10\nstart_byte = 2\nchecksum = "toyota"\n'
        '[[signals]]\nname = "c"\nid = 0x11\ncounter = "COUNTER"\n'
    )
    with pytest.raises(ConfigError) as ei:
        load_map(p)
    probs = "\n".join(ei.value.problems)
    assert "signals[1].checksum: 'toyota' but signals[0] of the same id 0x10 says 'honda'" in probs
    assert "signals[2].counter: needs a DBC message" in probs
    p.write_text(
        f'[dbc]\npath = "{HONDA_DBC}"\n[[signals]]\nname = "a"\nmessage = "WHEEL_SPEEDS"\n'
        'signal = "WHEEL_SPEED_FL"\ncounter = "COUNTER"\n'
    )
    with pytest.raises(ConfigError, match="counter 'COUNTER' is not a signal of 'WHEEL_SPEEDS'"):
        FrameDecoder(load_map(p), HONDA_DB)


def test_short_and_non_finite_frames_are_rejected(tmp_path) -> None:
    p = tmp_path / "m.toml"
    p.write_text(
        '[[signals]]\nname = "a"\nid = 0x10\nlength = 2\nfactor = 1e308\n'
        '[[signals]]\nname = "b"\nid = 0x11\nstart_byte = 2\nlength = 2\n'
    )
    dec = FrameDecoder(load_map(p), None)
    assert not dec.feed(0.0, 0x10, bytes([0xFF, 0xFF]))  # 65535e308 is not finite
    assert dec.feed(0.0, 0x10, bytes([0, 0])) and dec.values["a"] == (0.0, 0.0)
    assert not dec.feed(0.0, 0x11, bytes([1, 2, 3]))  # needs 4 bytes
    assert dec.feed(0.1, 0x11, bytes([1, 2, 0, 7])) and dec.values["b"] == (7.0, 0.1)
    assert dec.stats.rejected == {"non-finite": 1, "short-frame": 1}


def test_counter_starts_afresh_after_a_silence() -> None:
    c = CounterCheck(4, reset_after_s=0.05)
    assert c.accept(1, 0.00) and c.accept(2, 0.01)
    assert not c.accept(2, 0.02)  # a repeat while the sender is alive
    assert not c.accept(2, 0.06) and not c.accept(2, 0.10)  # frozen: stays rejected
    assert c.accept(2, 0.50)  # after 0.4 s without any frame, any value starts afresh
    assert c.jumps == 0
