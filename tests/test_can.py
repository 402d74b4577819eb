from __future__ import annotations

import gzip
import json
import time
from pathlib import Path

import pytest

can = pytest.importorskip("can")
pytest.importorskip("cantools")

from rta_sdk import Arbiter, ConfigError  # noqa: E402
from rta_sdk.cli import main  # noqa: E402
from rta_sdk.config import config_from_mapping  # noqa: E402
from rta_sdk.integrations.can.dbc import DbcError, load_dbc  # noqa: E402
from rta_sdk.integrations.can.decode import toyota_checksum  # noqa: E402
from rta_sdk.integrations.can.gateway import CanGateway  # noqa: E402
from rta_sdk.integrations.can.mapping import arbiter_config, load_map  # noqa: E402
from rta_sdk.integrations.can.replay import replay  # noqa: E402
from rta_sdk.records import read_records  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "rta_sdk" / "integrations" / "can" / "data"
MAP = DATA / "toyota_speed.toml"
DBC = DATA / "toyota_nodsu_pt_generated.dbc"


def speed_frame(t: float, kmh: float, good: bool = True) -> can.Message:
    raw = round(kmh / 0.01)
    data = bytearray(8)
    data[5], data[6] = raw >> 8, raw & 0xFF
    data[4] = 0x34
    data[7] = toyota_checksum(0xB4, bytes(data)) if good else 0x00
    return can.Message(timestamp=t, arbitration_id=0xB4, data=bytes(data), is_extended_id=False)


def wheel_frame(t: float, fid: int, kmh: float) -> can.Message:
    raw = round(kmh / 0.01).to_bytes(2, "big")
    return can.Message(
        timestamp=t, arbitration_id=fid, data=raw + raw + b"\x11\x00", is_extended_id=False
    )


def drive(
    n: int = 400,
    t0: float = 1_600_000_000.0,
    stop_speed_at: float | None = None,
    bad_checksums: int = 0,
):
    msgs = []
    for i in range(n):
        t = t0 + i * 0.01
        v = min(40.0, i * 0.2)
        if stop_speed_at is None or i * 0.01 < stop_speed_at:
            msgs.append(speed_frame(t, v, good=i >= bad_checksums))
        msgs.append(wheel_frame(t + 0.001, 0xB0, v))
        msgs.append(wheel_frame(t + 0.002, 0xB2, v))
        if i % 10 == 0:
            msgs.append(
                can.Message(
                    timestamp=t + 0.003, arbitration_id=0x7FF, data=b"\x01", is_extended_id=False
                )
            )
    return msgs


def write_log(path: Path, msgs) -> Path:
    with can.Logger(str(path)) as w:
        for m in msgs:
            w.on_message_received(m)
    return path


@pytest.fixture(scope="module")
def db():
    return load_dbc(DBC)[0]


@pytest.fixture(scope="module")
def smap():
    return load_map(MAP)


FORMATS = [
    "drive.asc",
    "drive.blf",
    "drive.log",
    "drive.csv",
    "drive.trc",
    "drive.log.gz",
    "drive.asc.gz",
]


@pytest.mark.parametrize("name", FORMATS)
def test_replay_every_format(tmp_path, name, smap, db) -> None:
    log = write_log(tmp_path / name, drive())
    rep = replay(log, smap, db, records=tmp_path / "r.jsonl")
    assert not rep.partial, rep.problems
    assert rep.frames["decoded"] == 1200 and rep.frames["unknown_frames"] == 40
    assert rep.frames["unknown_ids"] == {"0x7FF": 40}
    assert rep.steps == 80 and rep.time_under_s


def test_replay_is_deterministic_and_same_across_formats(tmp_path, smap, db) -> None:
    msgs = drive()
    outs = []
    for name in ("a.log", "b.log", "c.blf"):
        rec = tmp_path / f"{name}.jsonl"
        replay(write_log(tmp_path / name, msgs), smap, db, records=rec)
        outs.append([(r["t_s"], r["controller"], r["reason"]) for r in read_records(rec)])
    assert outs[0] == outs[1] == outs[2] and outs[0]


def test_bad_checksums_rejected_and_counted(tmp_path, smap, db) -> None:
    rep = replay(write_log(tmp_path / "x.log", drive(bad_checksums=25)), smap, db)
    assert rep.frames["rejected"] == {"checksum": 25}


def test_silent_speed_signal_goes_stale_and_fails_closed(tmp_path, smap, db) -> None:
    rec = tmp_path / "r.jsonl"
    rep = replay(write_log(tmp_path / "x.log", drive(stop_speed_at=2.0)), smap, db, records=rec)
    stale = [r for r in read_records(rec) if r["reason"] == "stale-input"]
    assert stale and stale[0]["controller"] == "safety"
    # within the signal's maximum age (100 ms) plus one step (50 ms)
    assert 2.0 < stale[0]["t_s"] <= 2.0 + 0.1 + 0.05 + 1e-6
    assert rep.faults.get("stale-input", 0) >= 1


def test_bad_input_clear_and_partial(tmp_path, smap, db, capsys) -> None:
    assert replay(tmp_path / "missing.log", smap, db).problems[0].endswith("no such file")
    (tmp_path / "x.xyz").write_text("hello")
    rep = replay(tmp_path / "x.xyz", smap, db)
    assert rep.partial and "unknown log format '.xyz'" in rep.problems[0]
    # truncated BLF
    blf = write_log(tmp_path / "t.blf", drive())
    data = blf.read_bytes()
    cut = tmp_path / "cut.blf"
    cut.write_bytes(data[: len(data) // 2])
    rep = replay(cut, smap, db)
    assert rep.frames["read"] > 0  # what came before the damage was processed
    # corrupt candump line in the middle
    log = write_log(tmp_path / "c.log", drive())
    lines = log.read_text().splitlines()
    lines.insert(300, "(garbage) can0 ZZZ#nothex")
    log.write_text("\n".join(lines) + "\n")
    rep = replay(log, smap, db)
    assert rep.partial and "stopped at frame 301" in rep.problems[0] and rep.frames["read"] == 300
    # timestamps going backwards are skipped and reported
    msgs = drive()
    msgs[500].timestamp -= 10.0
    rep = replay(write_log(tmp_path / "b.log", msgs), smap, db)
    assert rep.timestamps_backwards == 1 and "frame 501" in rep.first_backwards
    # a DBC/map that matches nothing in the log
    other = [can.Message(timestamp=1.0 + i, arbitration_id=0x123, data=b"\x00") for i in range(5)]
    rep = replay(write_log(tmp_path / "o.log", other), smap, db)
    assert any("none of the 5 frames matched the signal map" in p for p in rep.problems)
    # the CLI: non-zero exit, message, no traceback
    rc = main(["replay", str(tmp_path / "x.xyz"), "--map", str(MAP)])
    err = capsys.readouterr().err
    assert rc == 1 and "unknown log format" in err and "Traceback" not in err


def test_map_errors_name_the_key(tmp_path, db) -> None:
    bad = tmp_path / "m.toml"
    bad.write_text('[[signals]]\nname = "x"\nmessage = "NOPE"\nsignal = "S"\nrolee = "speed"\n')
    with pytest.raises(ConfigError, match=r"signals\[0\]\.rolee: unknown key"):
        load_map(bad)
    bad.write_text('[[signals]]\nname = "x"\nmessage = "NOPE"\nsignal = "S"\n')
    from rta_sdk.integrations.can.decode import FrameDecoder

    with pytest.raises(ConfigError, match="message 'NOPE' is not in the DBC"):
        FrameDecoder(load_map(bad), db)


def test_dbc_strict_and_lenient_on_shared_files(shared_data) -> None:
    toyota = shared_data / "can" / "dbc" / "toyota_nodsu_pt_generated.dbc"
    with pytest.raises(DbcError, match="overlapping in message PCS_HUD"):
        load_dbc(toyota, strict=True)
    db, skips = load_dbc(toyota)
    assert len(db.messages) == 60 and skips == []
    hyundai = shared_data / "can" / "dbc" / "hyundai_can_generated.dbc"
    with pytest.raises(DbcError, match="line 1659"):
        load_dbc(hyundai, strict=True)
    db, skips = load_dbc(hyundai)
    assert skips and skips[0].line == 1659 and "Invalid syntax" in skips[0].reason
    assert db.get_message_by_name("WHL_SPD11") is not None


def test_shared_real_logs_and_fixtures(shared_data, smap, db) -> None:
    rep = replay(shared_data / "can" / "real_vehicle" / "scion_xb_mphlog.log", smap, db)
    assert rep.frames["read"] == 8762 and rep.frames["decoded"] == 2301 and not rep.partial
    assert rep.frames["rejected"] == {}  # every SPEED checksum of the real log is valid
    fx = shared_data / "can" / "format_fixtures"
    for name in (
        "logfile.asc",
        "test_CanMessage.asc.gz",
        "test_CanMessage.blf",
        "test_CanMessage_V1_1.trc",
        "test_CanMessage_V2_1.trc",
        "test_CanErrorFrameExt.blf",
        "test_CanFdMessage64.asc",
        "issue_1256.asc",
    ):
        r = replay(fx / name, smap, db)
        assert r.frames.get("read", 0) > 0, (name, r.problems)


def test_live_gateway_forwards_only_controller_in_charge(smap, db) -> None:
    chan = f"rta-test-{time.monotonic_ns()}"
    with (
        can.Bus(interface="virtual", channel=chan + "in", receive_own_messages=False) as veh,
        can.Bus(interface="virtual", channel=chan + "in") as gw_in,
        can.Bus(interface="virtual", channel=chan + "out") as gw_out,
        can.Bus(interface="virtual", channel=chan + "out") as actuator,
    ):
        arb = Arbiter(
            arbiter_config(
                smap, config_from_mapping({"strategy": "simplex", "surrogate": {"kind": "table"}})
            )
        )
        gw = CanGateway(smap, db, arb, gw_in, gw_out)
        try:

            def send_round(v: float) -> None:
                veh.send(speed_frame(0, v))
                veh.send(wheel_frame(0, 0xB0, v))
                veh.send(wheel_frame(0, 0xB2, v))
                veh.send(can.Message(arbitration_id=0x2E4, data=b"\x01", is_extended_id=False))
                veh.send(can.Message(arbitration_id=0x2E5, data=b"\x02", is_extended_id=False))

            for _ in range(5):
                send_round(10.0)
                time.sleep(0.02)
                d = gw.poll()
            assert d.controller == "performant"
            got = []
            while (m := actuator.recv(timeout=0.05)) is not None:
                got.append(m.arbitration_id)
            assert got and set(got) == {0x2E4}
            assert gw.counts["suppressed:safety"] >= 4 and gw.counts["forwarded:performant"] >= 4
            # the speed signal goes silent: stale -> safety in charge, its frames forwarded
            for _ in range(8):
                veh.send(can.Message(arbitration_id=0x2E4, data=b"\x01", is_extended_id=False))
                veh.send(can.Message(arbitration_id=0x2E5, data=b"\x02", is_extended_id=False))
                time.sleep(0.03)
                d = gw.poll()
            assert d.controller == "safety" and arb.fault_counts["stale-input"] >= 1
            got = []
            while (m := actuator.recv(timeout=0.05)) is not None:
                got.append(m.arbitration_id)
            assert 0x2E5 in got
        finally:
            gw.close()


def test_live_gateway_silent_controller_goes_stale(smap, db) -> None:
    chan = f"rta-silent-{time.monotonic_ns()}"
    with (
        can.Bus(interface="virtual", channel=chan + "in") as veh,
        can.Bus(interface="virtual", channel=chan + "in") as gw_in,
        can.Bus(interface="virtual", channel=chan + "out") as gw_out,
    ):
        arb = Arbiter(
            arbiter_config(
                smap, config_from_mapping({"strategy": "simplex", "surrogate": {"kind": "table"}})
            )
        )
        gw = CanGateway(smap, db, arb, gw_in, gw_out, max_command_age_ms=100.0)
        try:

            def sensors() -> None:
                veh.send(speed_frame(0, 10.0))
                veh.send(wheel_frame(0, 0xB0, 10.0))
                veh.send(wheel_frame(0, 0xB2, 10.0))

            for _ in range(5):
                sensors()
                veh.send(can.Message(arbitration_id=0x2E4, data=b"\x01", is_extended_id=False))
                veh.send(can.Message(arbitration_id=0x2E5, data=b"\x02", is_extended_id=False))
                time.sleep(0.02)
                d = gw.poll()
            assert d.controller == "performant"
            # the performant controller falls silent; the sensors and the safety controller go on
            t0 = time.monotonic()
            while time.monotonic() - t0 < 0.5:
                sensors()
                veh.send(can.Message(arbitration_id=0x2E5, data=b"\x02", is_extended_id=False))
                time.sleep(0.02)
                d = gw.poll()
                if d.controller == "safety":
                    break
            took = time.monotonic() - t0
            assert d.controller == "safety" and d.reason.value == "critical-alarm"
            assert took < 0.1 + 0.1, took  # within its maximum age (+ a poll and slack)
        finally:
            gw.close()


def test_replay_cli_report(tmp_path, capsys) -> None:
    log = write_log(tmp_path / "d.log", drive())
    rc = main(
        [
            "replay",
            str(log),
            "--report",
            str(tmp_path / "rep"),
            "--records",
            str(tmp_path / "r.jsonl"),
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0 and "decoded 1200" in out
    s = json.loads((tmp_path / "rep.json").read_text())
    assert s["frames"]["decoded"] == 1200 and s["steps"] == 80
    assert gzip  # (gzip used implicitly by python-can's .gz writers)
