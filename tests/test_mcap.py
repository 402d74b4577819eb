"""Decision records as MCAP, read back with the mcap library (extra mcap)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

pytest.importorskip("mcap")
from mcap.reader import make_reader

from rta_sdk import Arbiter, Observation, load_config
from rta_sdk._cli import main as rta
from rta_sdk._records import RecordWriter, read_records
from rta_sdk.integrations.ros2.mcap_export import (
    CHANNELS,
    LEVELS,
    McapRecordSink,
    export_file,
    export_records,
    notable,
    read_channels,
)
from rta_sdk.testing import nominal_av_features

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "rta_sdk" / "integrations" / "ros2" / "data" / "foxglove-layout.json"


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> tuple[Path, list[dict]]:
    d = tmp_path_factory.mktemp("demo")
    rec = d / "demo.jsonl"
    assert rta(["demo", "--records", str(rec), "--json"]) == 0
    return rec, list(read_records(rec))


def test_every_record_is_on_every_channel_at_its_time(demo, tmp_path) -> None:
    rec, records = demo
    out = tmp_path / "demo.mcap"
    assert rta(["records", "export", "--mcap", str(out), str(rec), "--start-ns", "1000"]) == 0
    with open(out, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: c for c in summary.channels.values()}
        assert sorted(topics) == sorted(CHANNELS)
        for c in topics.values():
            assert c.message_encoding == "json"
            schema = summary.schemas[c.schema_id]
            assert schema.encoding == "jsonschema" and json.loads(schema.data)["type"] == "object"
        assert summary.statistics.message_count == len(records) * len(CHANNELS)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["rta"]["ladder"] == "performant,safety"
        assert meta["rta"]["config_sha256"] == records[0]["config_sha256"]
    ch = read_channels(out)
    times = [1000 + round(r["t_s"] * 1e9) for r in records]
    for topic in CHANNELS:
        assert [t for t, _ in ch[topic]] == sorted(times), topic
    by_time = sorted(records, key=lambda r: r["t_s"])
    assert [m["controller"] for _, m in ch["/rta/controller"]] == [r["controller"] for r in by_time]
    assert [m["rung"] for _, m in ch["/rta/controller"]] == [
        ["performant", "safety"].index(r["controller"]) for r in by_time
    ]
    assert [m for _, m in ch["/rta/decision"]] == by_time
    switched = [m for _, m in ch["/rta/controller"] if m["switched"]]
    assert {m["reason"] for m in switched} >= {"critical-alarm"}
    for (_, v), r in zip(ch["/rta/verdicts"], by_time):
        for name, mon in r["monitors"].items():
            assert v["monitors"][name]["verdict"] == mon["verdict"]
            assert v["monitors"][name]["level"] == LEVELS[mon["verdict"]]
    for (_, s), r in zip(ch["/rta/scores"], by_time):
        assert {c: x["collision"] for c, x in s["scores"].items()} == {
            x["controller"]: x["collision"] for x in r["scores"]
        }
    for (_, i), r in zip(ch["/rta/inputs"], by_time):
        assert i["speed_mps"] == r["speed_mps"] and i["features"] == r["features"]


def test_records_that_cannot_be_placed_are_skipped_and_counted(demo, tmp_path, capsys) -> None:
    _, records = demo
    bad = [
        records[0],
        {**records[1], "t_s": "soon"},
        {**records[1], "t_s": -1.0},
        {k: v for k, v in records[2].items() if k != "controller"},
        records[3],
    ]
    s = export_records(bad, tmp_path / "x.mcap")
    assert (s.records, s.written, s.skipped) == (5, 2, 3)
    assert s.problems == [
        "record 2: t_s 'soon' is not a finite number",
        "record 3: t_s -1 outside [0, 1e9] s",
        "record 4: no controller",
    ]
    assert len(read_channels(tmp_path / "x.mcap")["/rta/decision"]) == 2
    # through the command: exit 1, the skipped ones on stderr
    src = tmp_path / "bad.jsonl"
    src.write_text("".join(json.dumps(r) + "\n" for r in bad))
    assert rta(["records", "export", "--mcap", str(tmp_path / "y.mcap"), str(src)]) == 1
    err = capsys.readouterr().err
    assert "skipped record 3: t_s -1 outside" in err
    # a torn last line (a crash mid-write) is skipped by the reader; a bad middle line is not
    src.write_text(json.dumps(records[0]) + "\n" + '{"v": 2, "t_s')
    assert export_file(src, tmp_path / "z.mcap").written == 1
    src.write_text('{"v": 2, "t_s\n' + json.dumps(records[0]) + "\n")
    assert rta(["records", "export", "--mcap", str(tmp_path / "w.mcap"), str(src)]) == 2
    assert f"{src}:1: not a JSON record" in capsys.readouterr().err
    assert rta(["records", "export", "--mcap", str(tmp_path / "v.mcap"), "missing.jsonl"]) == 2
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    assert rta(["records", "export", "--mcap", str(tmp_path / "u.mcap"), str(empty)]) == 2


def test_the_sink_writes_mcap_straight_from_the_arbiter(tmp_path) -> None:
    """What a closed-loop simulation calls: the record writer's lines become MCAP."""
    sink = McapRecordSink(tmp_path / "live.mcap")
    cfg = load_config()
    arb = Arbiter(cfg, records=RecordWriter(sink))  # type: ignore[arg-type]
    feats = nominal_av_features()
    for i in range(30):
        obs = Observation(i * 0.1, 5.0, feats, {"occlusion": "CRITICAL" if i >= 20 else "OK"})
        arb.step(obs)
    arb.close()
    sink.close()
    ch = read_channels(tmp_path / "live.mcap")
    ctl = [m for _, m in ch["/rta/controller"]]
    assert ctl[0]["t_s"] == 0.0 and len(ctl) == sink.summary.written >= 2
    forced = [m for m in ctl if m["switched"]]
    assert forced and forced[-1]["controller"] == "safety"
    assert math.isclose(forced[-1]["t_s"], 2.0)
    with pytest.raises(ValueError, match="closed"):
        sink.write("{}\n")


def test_replay_writes_mcap(shared_data, tmp_path) -> None:
    log = shared_data / "can" / "real_vehicle" / "scion_xb_mphlog.log"
    out = tmp_path / "replay.mcap"
    rec = tmp_path / "replay.jsonl"
    assert rta(["replay", str(log), "--records", str(rec), "--mcap", str(out)]) in (0, 1)
    records = list(read_records(rec))
    ch = read_channels(out)
    assert len(ch["/rta/decision"]) == len(records) > 0
    # without --records the records go through a temporary file
    out2 = tmp_path / "replay2.mcap"
    assert rta(["replay", str(log), "--mcap", str(out2)]) in (0, 1)
    assert [m for _, m in read_channels(out2)["/rta/controller"]] == [
        m for _, m in ch["/rta/controller"]
    ]


def test_eval_demo_writes_one_message_per_step(shared_data, tmp_path) -> None:
    out = tmp_path / "eval.mcap"
    data = shared_data / "dynamic-simplex"
    assert rta(["eval", "demo", "--data-dir", str(data), "--mcap", str(out)]) == 0
    ctl = [m for _, m in read_channels(out)["/rta/controller"]]
    steps = [round(m["t_s"] * 10) for m in ctl]
    assert steps == list(range(len(steps))) and len(steps) > 100  # every 0.1 s step
    assert {m["controller"] for m in ctl} == {"performant", "safety"}


def _resolve(msg: object, fields: list[str]) -> object:
    for f in fields:
        assert isinstance(msg, dict) and f in msg, (f, msg)
        msg = msg[f]
    return msg


def test_the_foxglove_layout_reads_what_the_export_writes(demo, tmp_path) -> None:
    rec, _ = demo
    layout = json.loads(LAYOUT.read_text())
    ids: list[str] = []

    def walk(node: object) -> None:
        if isinstance(node, str):
            ids.append(node)
        else:
            assert isinstance(node, dict) and 0 < node["splitPercentage"] < 100
            walk(node["first"])
            walk(node["second"])

    walk(layout["layout"])
    assert sorted(ids) == sorted(layout["configById"]) and len(set(ids)) == len(ids)
    export_file(rec, tmp_path / "d.mcap")
    ch = read_channels(tmp_path / "d.mcap")
    # every message path names an exported channel and a field its messages have
    paths = []
    for cfg in layout["configById"].values():
        paths += [p["value"] for p in cfg.get("paths", [])]
        if "topicPath" in cfg:
            paths.append(cfg["topicPath"])
        if "imageMode" in cfg:  # the Image panel: the camera channel (rta sim demo --mcap)
            assert cfg["imageMode"]["imageTopic"] == "/rta/camera"
    assert len(paths) >= 10
    for p in paths:
        topic, *fields = p.split(".")
        assert topic in ch, p
        value = _resolve(ch[topic][-1][1], fields)
        if fields and fields[-1] in ("collision", "performance", "rung", "level", "speed_mps"):
            assert isinstance(value, (int, float)), p


def test_replay_mcap_has_every_step_and_decimates_on_request(tmp_path) -> None:
    # the shipped sample drive (no ../shared needed): 600 steps at 10 Hz on the Toyota map
    from importlib import resources

    sample = resources.files("rta_sdk.integrations.can").joinpath("data", "samples",
                                                                   "toyota_speed.log.gz")
    log = tmp_path / "toyota_speed.log.gz"
    log.write_bytes(sample.read_bytes())
    every, some, events = (tmp_path / f"{n}.mcap" for n in ("every", "some", "events"))
    rec = tmp_path / "every.jsonl"
    base = ["replay", str(log), "--map", "toyota_speed"]
    assert rta([*base, "--mcap", str(every), "--records", str(rec)]) in (0, 1)
    records = list(read_records(rec))
    ch = read_channels(every)["/rta/decision"]
    assert len(ch) == len(records) > 100  # every step, not only the decision events
    quiet = [r for r in records if not notable(r)]
    loud = [r for r in records if notable(r)]
    assert quiet and loud
    assert rta([*base, "--mcap", str(some), "--mcap-every", "10"]) in (0, 1)
    got = [m for _, m in read_channels(some)["/rta/decision"]]
    assert len(got) == len(loud) + -(-len(quiet) // 10)
    assert [r["t_s"] for r in got if notable(r)] == [r["t_s"] for r in loud]  # all kept
    assert rta([*base, "--mcap", str(events), "--mcap-every", "0"]) in (0, 1)
    assert len(read_channels(events)["/rta/decision"]) < len(loud) + len(quiet) // 10
    assert rta([*base, "--mcap", str(events), "--mcap-every", "-1"]) == 2
    # the same decimation from a records file, and its count in the summary
    out = tmp_path / "export.mcap"
    s = export_file(rec, out, every=10)
    assert s.decimated == len(quiet) - -(-len(quiet) // 10) and s.written == len(got)
    assert rta(["records", "export", "--every", "0", "--mcap", str(out), str(rec)]) == 2


def test_the_layout_is_a_package_resource_written_by_a_command(tmp_path, capsys) -> None:
    out = tmp_path / "layout.json"
    assert rta(["records", "layout", "--out", str(out)]) == 0
    assert json.loads(out.read_text()) == json.loads(LAYOUT.read_text())
    assert "Import" in capsys.readouterr().out
    assert rta(["records", "layout", "--out", "-"]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads(LAYOUT.read_text())


def test_camera_frames_go_out_as_foxglove_compressed_images(tmp_path) -> None:
    import base64

    from mcap.reader import make_reader

    png = b"\x89PNG\r\n\x1a\n" + bytes(range(40))
    recs = [{"t_s": 0.1 * i, "controller": "performant", "events": []} for i in range(5)]
    out = tmp_path / "cam.mcap"
    s = export_records(recs, out, images=[(0.1, png), (0.2, png), (float("nan"), png)])
    assert s.messages["/rta/camera"] == 2 and s.images_skipped == 1
    ch = read_channels(out)["/rta/camera"]
    assert [t for t, _ in ch] == [100_000_000, 200_000_000]
    msg = ch[0][1]
    assert base64.b64decode(msg["data"]) == png and msg["format"] == "png"
    assert msg["timestamp"] == {"sec": 0, "nsec": 100_000_000}
    with open(out, "rb") as fh:
        schemas = {sch.name for sch, c, _ in make_reader(fh).iter_messages()
                   if c.topic == "/rta/camera"}
    assert schemas == {"foxglove.CompressedImage"}
