"""CAN replay: formats, determinism, checks, freshness, the command line. Helpers here
(synthetic Toyota and Honda drives written with python-can's writers) are shared by the other
test_can_* files and the benchmarks."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pytest

can = pytest.importorskip("can")
pytest.importorskip("cantools")

from rta_sdk import ConfigError  # noqa: E402
from rta_sdk._cli import main  # noqa: E402
from rta_sdk._records import read_records  # noqa: E402
from rta_sdk.integrations.can.dbc import load_dbc  # noqa: E402
from rta_sdk.integrations.can.mapping import load_map, resolve  # noqa: E402
from rta_sdk.integrations.can.replay import replay  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "rta_sdk" / "integrations" / "can" / "data"
MAP = DATA / "toyota_speed.toml"
DBC = DATA / "toyota_nodsu_pt_generated.dbc"
HONDA_MAP = DATA / "honda_speed.toml"
HONDA_DBC = DATA / "honda_speed_fragment.dbc"
KMH = 1 / 3.6


def has_asammdf() -> bool:
    try:
        import asammdf  # noqa: F401
    except ImportError:
        return False
    return True


# the synthetic Toyota and Honda drives are the package's sample builders (shared by the
# other test_can_* files and the benchmarks through these names)
from rta_sdk.integrations.can.samples import (  # noqa: E402, F401  (re-exported)
    honda_data,
    honda_drive,
    speed_frame,
    wheel_frame,
    write_log,
)
from rta_sdk.integrations.can.samples import toyota_drive as drive  # noqa: E402


def honda_db():
    return load_dbc(HONDA_DBC)[0]


@pytest.fixture(scope="module")
def db():
    return load_dbc(DBC)[0]


@pytest.fixture(scope="module")
def smap():
    return load_map(MAP)


@pytest.fixture(scope="module")
def hdb():
    return honda_db()


@pytest.fixture(scope="module")
def hmap():
    return load_map("honda_speed")


FORMATS = [
    "drive.asc",
    "drive.blf",
    "drive.log",
    "drive.csv",
    "drive.trc",
    "drive.log.gz",
    "drive.asc.gz",
    "drive.csv.gz",
    "my.drive.2024.log",
]


@pytest.mark.parametrize("name", FORMATS)
def test_replay_every_format(tmp_path, name, smap, db) -> None:
    log = write_log(tmp_path / name, drive())
    rep = replay(log, smap, db, records=tmp_path / "r.jsonl")
    assert rep.exit_code == 0, rep.problems
    assert rep.frames["decoded"] == 1200 and rep.frames["not_in_map_frames"] == 40
    assert rep.frames["not_in_map_ids"] == {"0x7FF": 40}
    assert rep.steps == 80 and rep.time_under_s


def test_replay_mf4(tmp_path, smap, db) -> None:
    if not has_asammdf():
        pytest.skip("needs asammdf (extra mf4)")
    rep = replay(write_log(tmp_path / "d.mf4", drive()), smap, db)
    assert rep.exit_code == 0 and rep.format == "mf4", rep.problems
    assert rep.frames["decoded"] == 1200 and rep.steps == 80


def test_replay_is_deterministic_and_same_across_formats(tmp_path, smap, db) -> None:
    msgs = drive()
    outs = []
    names = ["a.log", "b.log", "c.blf", "d.asc", "e.csv", "f.trc"]
    if has_asammdf():
        names.append("g.mf4")
    for name in names:
        rec = tmp_path / f"{name}.jsonl"
        replay(write_log(tmp_path / name, msgs), smap, db, records=rec)
        outs.append([(r["t_s"], r["controller"], r["reason"]) for r in read_records(rec)])
    assert outs[0] and all(o == outs[0] for o in outs), names


def test_step_times_carry_no_float_noise(tmp_path, hmap, hdb) -> None:
    rec = tmp_path / "r.jsonl"
    log = write_log(tmp_path / "h.log", honda_drive(hdb, 48.0, background=0, commands=False))
    rep = replay(log, hmap, hdb, records=rec)
    t = rep.timeline["t"]
    assert t[932] == 46.65 and repr(t[932]) == "46.65"
    assert all(repr(x) == repr(round(x, 2)) for x in t)
    assert all(repr(r["t_s"]) == repr(round(r["t_s"], 2)) for r in read_records(rec))
    assert all(repr(v) == repr(round(v, 2)) for v in rep.time_under_s.values())


def test_bad_checksums_rejected_and_counted(tmp_path, smap, db) -> None:
    rep = replay(write_log(tmp_path / "x.log", drive(bad_checksums=25)), smap, db)
    assert rep.frames["rejected"] == {"checksum": 25}
    assert rep.messages["SPEED (0xB4)"]["rejected"] == {"checksum": 25}
    assert rep.exit_code == 1  # 25 of 400 (6 %): more than 1 % of a message rejected
    assert "25 of the 400 frames of SPEED (0xB4) were rejected (checksum: 25)" in rep.problems[0]
    rep = replay(write_log(tmp_path / "y.log", drive(bad_checksums=3)), smap, db)
    assert rep.frames["rejected"] == {"checksum": 3} and rep.exit_code == 0  # under 1 %


def test_shared_real_logs_and_fixtures(shared_data, smap, db) -> None:
    rep = replay(shared_data / "can" / "real_vehicle" / "scion_xb_mphlog.log", smap, db)
    assert rep.frames["read"] == 8762 and rep.frames["decoded"] == 2301 and rep.exit_code == 0
    assert rep.frames["rejected"] == {}  # every SPEED checksum of the real log is valid
    # a steady or slow drive on five agreeing sources: no source is ever judged faulty
    assert all(s["verdicts"].get("WARNING", 0) <= 2 for s in rep.sources.values()), rep.sources
    fx = shared_data / "can" / "format_fixtures"
    for name in (
        "logfile.asc",
        "test_CanMessage.asc.gz",
        "test_CanMessage.blf",
        "test_CanMessage_V1_1.trc",
        "test_CanMessage_V2_1.trc",
        "test_CanErrorFrameExt.blf",
        "test_CanFdMessage.blf",
        "test_CanFdMessage64.asc",
        "issue_1256.asc",
    ):
        r = replay(fx / name, smap, db)
        assert r.frames.get("read", 0) > 0 and not r.input_error, (name, r.problems)
        assert not any("truncated" in p for p in r.problems), (name, r.problems)


def test_silent_speed_signal_goes_stale_and_fails_closed(tmp_path, smap, db) -> None:
    rec = tmp_path / "r.jsonl"
    rep = replay(write_log(tmp_path / "x.log", drive(stop_speed_at=2.0)), smap, db, records=rec)
    stale = [r for r in read_records(rec) if r["reason"] == "stale-input"]
    assert stale and stale[0]["controller"] == "safety"
    # within the signal's maximum age (100 ms) plus one step (50 ms)
    assert 2.0 < stale[0]["t_s"] <= 2.0 + 0.1 + 0.05 + 1e-6
    assert rep.faults.get("stale-input", 0) >= 1


def test_records_truncated_unless_appending(tmp_path, smap, db) -> None:
    log = write_log(tmp_path / "x.log", drive(stop_speed_at=2.0))
    rec = tmp_path / "r.jsonl"
    replay(log, smap, db, records=rec)
    once = len(list(read_records(rec)))
    replay(log, smap, db, records=rec)
    assert len(list(read_records(rec))) == once > 0
    replay(log, smap, db, records=rec, append_records=True)
    assert len(list(read_records(rec))) == 2 * once


def test_replay_cli_report_names_and_outputs(tmp_path, capsys) -> None:
    log = write_log(tmp_path / "d.log", drive())
    out = tmp_path / "out" / "d.log"
    rc = main(["replay", str(log), "--report", str(out), "--records", str(tmp_path / "r.jsonl")])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "decoded 1200" in text and "not in the map: 1 ids (40 frames)" in text
    assert "unknown" not in text
    s = json.loads((tmp_path / "out" / "d.log.json").read_text())
    assert s["frames"]["decoded"] == 1200 and s["steps"] == 80 and s["exit_code"] == 0
    assert (tmp_path / "out" / "d.log.png").stat().st_size > 10_000
    # two reports in one directory do not overwrite each other
    main(["replay", str(log), "--report", str(tmp_path / "out" / "d.blf")])
    assert (tmp_path / "out" / "d.blf.json").is_file() and (
        tmp_path / "out" / "d.log.json"
    ).is_file()
    # a name ending in .json is used as it is
    main(["replay", str(log), "--report", str(tmp_path / "out" / "x.json")])
    assert (tmp_path / "out" / "x.json").is_file() and (tmp_path / "out" / "x.png").is_file()


def test_timeline_has_sources_gaps_and_bands(tmp_path, hmap, hdb) -> None:
    log = write_log(
        tmp_path / "g.log",
        honda_drive(
            hdb, 8.0, kmh=lambda t: 30.0, gap=(3.0, 5.0), wheel_rl=lambda t, v: v + 8.0 * (t > 6)
        ),
    )
    rep = replay(log, hmap, hdb)
    tl = rep.timeline
    t = tl["t"]
    assert tl["sources"] == [
        "xmission",
        "car_speed",
        "wheel_fl",
        "wheel_fr",
        "wheel_rl",
        "wheel_rr",
    ]
    in_gap = [i for i, x in enumerate(t) if 3.55 <= x <= 4.95]  # > max_gap_s after 2.99
    # every source's trace and the fused speed are gaps during the data gap, not lines
    assert all(math.isnan(tl["value"]["wheel_fl"][i]) for i in in_gap)
    assert all(math.isnan(tl["speed"][i]) for i in in_gap)
    assert all(tl["verdict"][i] == 3 for i in in_gap)  # UNKNOWN
    # the fused speed is never negative, and follows 30 km/h outside the gap
    ok = [v for v in tl["speed"] if not math.isnan(v)]
    assert min(ok) >= 0 and abs(ok[-1] - 30 * KMH) < 0.3
    late = [i for i, x in enumerate(t) if x > 6.5]
    assert all(tl["source_verdict"]["wheel_rl"][i] == 1 for i in late)
    assert all(tl["source_verdict"]["wheel_fl"][i] == 0 for i in late)
    from rta_sdk.integrations.can.report import write_report

    js, png = write_report(rep, tmp_path / "rep")
    assert png.stat().st_size > 10_000 and json.loads(js.read_text())["sources"]["wheel_rl"]


def test_pacing_fast_realtime_and_factor(tmp_path, smap, db, capsys) -> None:
    log = write_log(tmp_path / "d.log", drive(n=60))  # 0.6 s of log
    t0 = time.perf_counter()
    assert main(["replay", str(log), "--fast"]) == 0
    fast = time.perf_counter() - t0
    rep = replay(log, smap, db, realtime=True)
    assert rep.pace == "realtime" and rep.wall_s >= 0.59
    rep2 = replay(log, smap, db, pace=3.0)
    assert rep2.pace == "3x" and 0.19 <= rep2.wall_s < rep.wall_s
    assert replay(log, smap, db).wall_s < 0.3 and fast < 3.0
    assert main(["replay", str(log), "--pace", "0"]) == 2
    assert "--pace: must be > 0" in capsys.readouterr().err


def test_shipped_maps_load_through_importlib_resources() -> None:
    from importlib import resources

    from rta_sdk.integrations.can import cli
    from rta_sdk.integrations.can.mapping import shipped_map

    assert "__file__" not in Path(cli.__file__).read_text()
    for name in ("toyota_speed", "honda_speed"):
        m = load_map(name)
        dbc = resolve(m, m.dbc.path)
        assert isinstance(dbc, resources.abc.Traversable)
        db, skips = load_dbc(dbc)
        assert db.messages and skips == []
        assert shipped_map(name).read_text("utf-8").startswith("#")


def test_shipped_map_works_from_a_zip_install(tmp_path) -> None:
    """The package imported from a zip file (no file system paths inside it): the default
    map and its DBC still load, and a replay runs."""
    import subprocess
    import sys
    import zipfile

    pkg = Path(__file__).resolve().parents[1] / "rta_sdk"
    zpath = tmp_path / "rta.zip"
    with zipfile.ZipFile(zpath, "w") as z:
        for f in pkg.rglob("*"):
            if f.is_file() and "__pycache__" not in f.parts:
                z.write(f, Path("rta_sdk") / f.relative_to(pkg))
    log = write_log(tmp_path / "d.log", drive(n=100))
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); import rta_sdk; "
        "assert rta_sdk.__file__.startswith(sys.argv[1]), rta_sdk.__file__; "
        "from rta_sdk._cli import main; sys.exit(main(['replay', sys.argv[2]]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(zpath), str(log)], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert "decoded 300" in out.stdout


SKIP_FIELDS = ("latency_us", "step")


def _same_replays(log, smap, db, tmp_path, config=None) -> int:
    """Replay with and without skipping idle steps: identical decisions, records, counts."""
    runs = []
    for skip in (False, True):
        rec = tmp_path / f"r{skip}.jsonl"
        rep = replay(log, smap, db, records=rec, skip_idle_steps=skip, config=config)
        # "step" counts the arbiter's own evaluations, which skipping makes fewer
        recs = [{k: v for k, v in r.items() if k not in SKIP_FIELDS} for r in read_records(rec)]
        runs.append((rep, recs))
    (a, ra), (b, rb) = runs
    assert ra == rb and ra
    assert a.timeline == b.timeline
    for key in ("steps", "time_under_s", "reasons", "faults", "sources", "frames", "problems"):
        assert getattr(a, key) == getattr(b, key), key
    assert a.forward_switches == b.forward_switches
    assert a.reverse_switches == b.reverse_switches
    return b.idle_steps_skipped


@pytest.mark.parametrize("strategy", ["dynamic-simplex", "d-myopic", "simplex"])
def test_skipping_idle_steps_changes_no_decision(tmp_path, hmap, hdb, smap, db, strategy) -> None:
    from rta_sdk._config import config_from_mapping

    cfg = config_from_mapping({"strategy": strategy})
    msgs = honda_drive(
        hdb,
        30.0,
        kmh=lambda t: 20.0 + 10.0 * math.sin(t / 3),
        wheel_rl=lambda t, v: v + (4.0 if 12 < t < 16 else 0.0),
        background=3,
    )
    msgs = [
        m for m in msgs if not (m.arbitration_id == 0x158 and 20.0 < m.timestamp - 1.6e9 < 21.0)
    ]
    skipped = _same_replays(write_log(tmp_path / "h.log", msgs), hmap, hdb, tmp_path, cfg)
    assert skipped > 100  # the design is exercised, not only allowed
    skipped = _same_replays(
        write_log(tmp_path / "t.log", drive(n=1500, stop_speed_at=8.0)), smap, db, tmp_path, cfg
    )
    assert skipped > 50


def test_skipping_idle_steps_on_a_long_steady_drive(tmp_path, smap, db) -> None:
    """70 s of steady driving: the arbiter is still stepped at least once a second."""
    log = write_log(tmp_path / "s.log", drive(n=7000, kmh=lambda t: 20.0))
    skipped = _same_replays(log, smap, db, tmp_path)
    assert 1300 - 70 - 5 <= skipped < 1400 - 70


def test_a_map_reports_every_range_and_rule_problem_with_its_file(tmp_path) -> None:
    text = MAP.read_text(encoding="utf-8")
    assert "[step]\nrate_hz = 20.0\n" in text
    text = text.replace("[step]\nrate_hz = 20.0\n", "[step]\nrate_hz = -5.0\non = 'message'\n")
    text += "\n[speed_check]\nwindow = 1\nnoise_frac = 1.0\n"
    bad = tmp_path / "bad.toml"
    bad.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as ei:
        load_map(bad)
    problems = ei.value.problems
    assert f"{bad}: step.rate_hz: must be > 0, got -5.0" in problems
    assert f"{bad}: speed_check.window: must be >= 2, got 1" in problems
    assert f"{bad}: speed_check.noise_frac: must be in [0, 1), got 1.0" in problems
