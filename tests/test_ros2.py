"""ROS 2 conventions and messages without a ROS installation (extra ros2).

Type hashes against the ones ROS 2 tools print; key expressions and liveliness tokens
against rmw_zenoh's design document's own examples; attachments against zenoh-ext's
serializer; CDR byte for byte against fixtures written by rosbags (tests/golden/ros2_cdr.json,
``python tests/test_ros2.py`` rewrites them) and re-encoded by a second, independent
serializer (mcap_ros2's); every decoder against hostile payloads.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

rosbags = pytest.importorskip("rosbags")
ze = pytest.importorskip("zenoh.ext")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from rta_sdk import ConfigError, Verdict, av_schema  # noqa: E402
from rta_sdk.integrations.ros2 import messages as m  # noqa: E402
from rta_sdk.integrations.ros2 import rmw  # noqa: E402
from rta_sdk.integrations.ros2.codec import (  # noqa: E402
    Ros2Wire,
    WireError,
    numeric_fields,
    status_message,
)
from rta_sdk.integrations.ros2.config import (  # noqa: E402
    ROS2_EXAMPLE,
    BridgeSettings,
    parse_ros2,
)
from rta_sdk.testing import nominal_av_features  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from ros2_helpers import (  # noqa: E402
    ACKERMANN_HASH,
    BOOL_HASH,
    ODOMETRY_HASH,
    STRING_HASH,
    TWIST_HASH,
    attachment,
)

GOLDEN = Path(__file__).parent / "golden" / "ros2_cdr.json"
STAMP_NS = 1_765_600_000_250_000_000
LADDER = ["performant", "safety"]
SETTINGS = BridgeSettings(100.0, 65536, ("occlusion",))
GID = bytes(range(16))


# -- known messages, built with rosbags (the fixtures) ---------------------------------------
def known_messages() -> dict[str, tuple[str, object]]:
    import numpy as np

    T = m.typestore().types
    tw = m.twist((2.0, 0.0, 0.0), (0.0, 0.0, 0.1))
    feats = nominal_av_features()
    return {
        "twist": (m.TWIST, tw),
        "twist_stamped": (
            m.TWIST_STAMPED,
            T[m.TWIST_STAMPED](header=m.header(STAMP_NS, "base_link"), twist=tw),
        ),
        "ackermann": (
            m.ACKERMANN,
            T[m.ACKERMANN](
                header=m.header(STAMP_NS, "base_link"),
                drive=T["ackermann_msgs/msg/AckermannDrive"](
                    steering_angle=0.125,
                    steering_angle_velocity=0.0,
                    speed=3.0,
                    acceleration=1.0,
                    jerk=0.0,
                ),
            ),
        ),
        "ackermann_fallback": (
            m.ACKERMANN,
            T[m.ACKERMANN](
                header=m.header(STAMP_NS, "base_link"),
                drive=T["ackermann_msgs/msg/AckermannDrive"](
                    steering_angle=0.0,
                    steering_angle_velocity=0.0,
                    speed=0.0,
                    acceleration=3.0,
                    jerk=0.0,
                ),
            ),
        ),
        "odometry": (
            m.ODOMETRY,
            T[m.ODOMETRY](
                header=m.header(STAMP_NS, "odom"),
                child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=0.0),
                        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                    covariance=np.zeros(36),
                ),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=m.twist((3.0, 4.0, 0.0), (0.0, 0.0, 0.0)), covariance=np.zeros(36)
                ),
            ),
        ),
        "scene": (
            m.SCENE,
            T[m.SCENE](
                header=m.header(STAMP_NS),
                names=list(feats),
                values=np.array(list(feats.values()), dtype=float),
                segment=2,
                segment_remaining_m=40.0,
            ),
        ),
        "verdicts": (
            m.DIAGNOSTIC_ARRAY,
            T[m.DIAGNOSTIC_ARRAY](
                header=m.header(STAMP_NS),
                status=[
                    T[m.DIAGNOSTIC_STATUS](
                        level=1,
                        name="occlusion",
                        message="62% occluded",
                        hardware_id="cam0",
                        values=[],
                    )
                ],
            ),
        ),
        "status": (m.DIAGNOSTIC_STATUS, status_message(STATUS, "rta_bridge", "safety")),
        "lock": (m.BOOL, T[m.BOOL](data=True)),
    }


STATUS = {
    "controller": "safety",
    "shadow": None,
    "reason": "check-failed",
    "detail": "commands of ['performant'] stale",
    "switches": 1,
    "fallback_active": False,
    "observation_age_ms": 12.5,
    "command_age_ms": {"performant": 300.0, "safety": 10.0},
    "parts_age_ms": {"scene": 40.0},
    "rejected": {"command:type-hash-mismatch": 2},
    "counts": {"outputs": 99},
    "errors": [],
    "uptime_s": 4.0,
}


def write_fixtures() -> None:
    out = {
        name: {"type": typ, "cdr": m.serialize(msg, typ).hex()}
        for name, (typ, msg) in known_messages().items()
    }
    GOLDEN.write_text(json.dumps(out, indent=1) + "\n")


def fixtures() -> dict[str, dict[str, str]]:
    return dict(json.loads(GOLDEN.read_text()))


def config_from_example() -> dict:
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    return dict(tomllib.loads(ROS2_EXAMPLE)["ros2"])


# -- names, hashes, keys, tokens -------------------------------------------------------------
def test_type_hashes_are_the_ones_ros2_tools_print() -> None:
    assert m.type_hash(m.TWIST) == TWIST_HASH
    assert m.type_hash(m.ODOMETRY) == ODOMETRY_HASH
    assert m.type_hash(m.ACKERMANN) == ACKERMANN_HASH
    assert m.type_hash("std_msgs/msg/String") == STRING_HASH
    assert m.type_hash(m.BOOL) == BOOL_HASH
    own = m.type_hash(m.SCENE)
    assert own.startswith("RIHS01_") and len(own) == 7 + 64 and own not in (TWIST_HASH,)


def test_dds_type_names() -> None:
    assert m.dds_type_name(m.TWIST) == "geometry_msgs::msg::dds_::Twist_"
    assert m.ros_type_name("nav_msgs::msg::dds_::Odometry_") == m.ODOMETRY
    for bad in ("Twist", "a::b::c::d", "a::msg::dds_::_", "a::msg::dds_::T"):
        assert m.ros_type_name(bad) is None, bad
    with pytest.raises(ValueError, match="package/msg/Type"):
        m.dds_type_name("Twist")


def test_key_expressions_are_the_design_documents_examples() -> None:
    assert rmw.topic_key(0, "/chatter", "std_msgs/msg/String") == (
        f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    assert rmw.topic_key(0, "/robot1/chatter", "std_msgs/msg/String") == (
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    assert rmw.topic_key_any_type(2, "/a/b") == "2/a/b/*/*"
    assert rmw.qualified("/robot1", "cmd_vel") == "/robot1/cmd_vel"
    assert rmw.qualified("", "cmd_vel") == "/cmd_vel"
    assert rmw.qualified("/robot1", "/odom") == "/odom"
    for bad in ("chatter", "/", "/a/", "/a//b", "/1a", "/a-b", "/a__b"):
        with pytest.raises(ValueError, match="topic"):
            rmw.topic_key(0, bad, m.TWIST)


def test_liveliness_tokens_are_the_design_documents_examples() -> None:
    zid = "aac3178e146ba6f1fc6e6a4085e77f21"
    node = rmw.Node(2, zid, 0, "", "listener")
    assert node.token() == f"@ros2_lv/2/{zid}/0/0/NN/%/%/listener"
    sub = node.entity_token(
        10, rmw.EntityKind.SUBSCRIPTION, "/chatter", "std_msgs/msg/String", rmw.Qos(depth=10)
    )
    assert sub == (
        f"@ros2_lv/2/{zid}/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/"
        f"{STRING_HASH}/::,10:,:,:,,"
    )
    talker = rmw.Node(2, "8b20917502ee955ac4476e0266340d5c", 0, "", "talker")
    pub = talker.entity_token(
        10, rmw.EntityKind.PUBLISHER, "/chatter", "std_msgs/msg/String", rmw.Qos(depth=7)
    )
    assert pub == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
        f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
    )
    # namespaces and nested topics are mangled; the defaults (reliable, depth 42) are blank
    ns = rmw.Node(0, zid, 3, "/robot1", "rta_bridge")
    t = ns.entity_token(
        4,
        rmw.EntityKind.PUBLISHER,
        "/robot1/cmd_vel",
        m.TWIST,
        rmw.Qos(rmw.Reliability.BEST_EFFORT, 42),
    )
    assert t.startswith(f"@ros2_lv/0/{zid}/3/4/MP/%/%robot1/rta_bridge/%robot1%cmd_vel/")
    assert t.endswith("/2::,:,:,:,,")


def test_gid_is_xxh3_128_of_the_token_low_half_first() -> None:
    import xxhash

    token = "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/1/MP/%/%/rta_bridge/%cmd_vel/x/y/z"
    g = rmw.gid(token)
    h = xxhash.xxh3_128(token.encode())
    low, high = h.intdigest() & (2**64 - 1), h.intdigest() >> 64
    assert g == low.to_bytes(8, "little") + high.to_bytes(8, "little")
    assert len(g) == 16 and rmw.gid(token + "x") != g


def test_attachment_is_zenoh_ext_serialization() -> None:
    ours = rmw.encode_attachment(42, STAMP_NS, GID)
    theirs = ze.z_serialize((ze.Int64(42), ze.Int64(STAMP_NS), GID)).to_bytes()
    assert ours == theirs and len(ours) == 33
    assert rmw.decode_attachment(theirs) == (42, STAMP_NS, GID)
    pub = rmw.Publisher(GID)
    assert [rmw.decode_attachment(pub.attachment(7)).sequence_number for _ in range(3)] == [1, 2, 3]
    for bad, msg in (
        (None, "no attachment"),
        (ours[:-1], "32 bytes, expected 33"),
        (ours + b"\0", "34 bytes"),
        (ours[:16] + b"\x0f" + ours[17:], "GID length 15"),
    ):
        with pytest.raises(rmw.AttachmentError, match=msg):
            rmw.decode_attachment(bad)
    with pytest.raises(ValueError, match="16 bytes"):
        rmw.encode_attachment(1, 1, b"x")


# -- CDR, byte for byte ----------------------------------------------------------------------
def test_cdr_of_known_messages_matches_the_fixtures() -> None:
    fx = fixtures()
    known = known_messages()
    assert set(fx) == set(known)
    for name, (typ, msg) in known.items():
        assert fx[name]["type"] == typ
        assert m.serialize(msg, typ).hex() == fx[name]["cdr"], name


def test_a_second_serializer_writes_the_same_bytes() -> None:
    """mcap_ros2's CDR writer is a separate implementation: it must agree on every fixture."""
    from mcap_ros2._dynamic import serialize_dynamic

    for name, f in fixtures().items():
        typ = f["type"]
        raw = bytes.fromhex(f["cdr"])
        text, _ = m.typestore().generate_msgdef(typ, ros_version=2)
        encode = serialize_dynamic(typ, text)[typ]
        assert bytes(encode(_as_dict(m.deserialize(raw, typ)))) == raw, name


def _as_dict(msg: object) -> object:
    import numpy as np

    if isinstance(msg, np.ndarray):
        return msg.tolist()
    if isinstance(msg, list):
        return [_as_dict(x) for x in msg]
    fields = getattr(msg, "__dataclass_fields__", None)
    if fields is None:
        return msg
    return {k: _as_dict(getattr(msg, k)) for k in fields if k != "__msgtype__" and k.lower() == k}


def wire(**ros2: object) -> Ros2Wire:
    table = config_from_example()
    table.update(ros2)
    return Ros2Wire(parse_ros2(table), SETTINGS, LADDER)


def codec(**ros2: object):  # type: ignore[no-untyped-def]
    return wire(**ros2).codec(av_schema(), LADDER)


def msg(name: str) -> bytes:
    return bytes.fromhex(fixtures()[name]["cdr"])


def att(seq: int = 1, stamp_ns: int = STAMP_NS) -> bytes:
    return attachment(seq, GID, stamp_ns)


def test_decoding_the_fixtures() -> None:
    c = codec()
    o = c.observation((msg("odometry"), att(5)))
    assert (o.seq, o.stamp_ns, o.session, o.speed_mps) == (5, STAMP_NS, GID.hex(), 5.0)
    assert o.t_s == pytest.approx(STAMP_NS / 1e9)
    feats, seg, rem = c.part("scene", (msg("scene"), att())).body
    assert feats == nominal_av_features() and (seg, rem) == (2, 40.0)
    assert c.part("verdicts", (msg("verdicts"), att())).body == {"occlusion": Verdict.WARNING}
    full = c.compose(o, {"scene": (feats, seg, rem), "verdicts": {"occlusion": Verdict.OK}})
    assert full.features == feats and full.monitors == {"occlusion": Verdict.OK}
    assert full.segment == 2 and full.speed_mps == 5.0
    assert c.compose(o, {}) == "no scene received yet on /rta/scene"
    assert c.compose(o, {"scene": (feats, None, None)}) == (
        "no monitor verdicts received yet on /rta/verdicts"
    )


def test_commands_are_forwarded_unchanged_or_converted_byte_exactly() -> None:
    c = codec()  # Twist topics, Twist output: the received bytes go out unchanged
    cmd = c.command("performant", (msg("twist"), att(9)))
    assert (cmd.seq, cmd.session, cmd.body) == (9, GID.hex(), msg("twist"))
    stamped = [
        {"id": "performant", "topic": "/p", "type": m.TWIST, "priority": 1},
        {"id": "safety", "topic": "/s", "type": m.TWIST_STAMPED, "priority": 2},
    ]
    c = codec(output_type=m.TWIST_STAMPED, output_frame_id="base_link", controllers=stamped)
    # Twist -> TwistStamped: stamped with the command's source timestamp
    assert c.command("performant", (msg("twist"), att(1, STAMP_NS))).body == msg("twist_stamped")
    assert c.command("safety", (msg("twist_stamped"), att())).body == msg("twist_stamped")
    c = codec(controllers=stamped)  # TwistStamped -> Twist
    assert c.command("safety", (msg("twist_stamped"), att())).body == msg("twist")
    acker = [
        {"id": "performant", "topic": "/p", "type": m.ACKERMANN, "priority": 1},
        {"id": "safety", "topic": "/s", "type": m.ACKERMANN, "priority": 2},
    ]
    c = codec(
        output_type=m.ACKERMANN,
        output_frame_id="base_link",
        controllers=acker,
        fallback={"drive.acceleration": 3.0},
    )
    assert c.command("safety", (msg("ackermann"), att())).body == msg("ackermann")
    # the stamped fallback is stamped when it is published
    out = c.output(None, 1, None, None, STAMP_NS, 0.0, c.fallback, "tick", "stale-input")
    assert out == msg("ackermann_fallback")
    assert codec().fallback == m.serialize(m.twist((0, 0, 0), (0, 0, 0)), m.TWIST)


def test_status_levels() -> None:
    assert status_message(STATUS, "n", "safety").level == 1
    assert status_message({**STATUS, "controller": "performant"}, "n", "safety").level == 0
    assert status_message({**STATUS, "fallback_active": True}, "n", "safety").level == 2
    assert status_message({**STATUS, "reason": "stale-input"}, "n", "safety").level == 2
    s = status_message(STATUS, "rta_bridge", "safety")
    kv = {v.key: v.value for v in s.values}
    assert s.name == "rta_bridge: arbiter" and kv["controller"] == "safety"
    assert kv["command_age_ms:performant"] == "300.000"
    assert kv["rejected:command:type-hash-mismatch"] == "2"


# -- hostile input ---------------------------------------------------------------------------
def _twist_nan() -> bytes:
    return m.serialize(m.twist((math.nan, 0, 0), (0, 0, 0)), m.TWIST)


def _scene(names: list[str], values: list[float], rem: float = -1.0) -> bytes:
    import numpy as np

    return m.serialize(
        m.msg_class(m.SCENE)(
            header=m.header(0),
            names=names,
            values=np.array(values, dtype=float),
            segment=-1,
            segment_remaining_m=rem,
        ),
        m.SCENE,
    )


def _verdicts(pairs: list[tuple[str, int]]) -> bytes:
    T = m.typestore().types
    return m.serialize(
        T[m.DIAGNOSTIC_ARRAY](
            header=m.header(0),
            status=[
                T[m.DIAGNOSTIC_STATUS](level=lv, name=n, message="", hardware_id="", values=[])
                for n, lv in pairs
            ],
        ),
        m.DIAGNOSTIC_ARRAY,
    )


def test_every_bad_payload_is_rejected_with_its_reason() -> None:
    c = codec()
    feats = nominal_av_features()
    names, values = list(feats), list(feats.values())
    tw = msg("twist")
    cases = [
        ("command", (b"", att()), "malformed"),
        ("command", (b"\x00\x01\x00\x00\x01\x02", att()), "malformed"),
        ("command", (b"\x00\x03\x00\x00" + tw[4:], att()), "malformed"),  # not CDR
        ("command", (tw[:-3], att()), "malformed"),  # truncated
        ("command", (tw + b"\0" * 8, att()), "malformed"),  # trailing bytes
        ("command", (msg("odometry"), att()), "malformed"),  # another type's bytes
        ("command", (tw, None), "bad-attachment"),
        ("command", (tw, b"\x01" * 33), "bad-attachment"),
        ("command", (tw, att(-1)), "out-of-range"),
        ("command", (tw, att(1, -5)), "out-of-range"),
        ("command", (_twist_nan(), att()), "nan"),
        ("observation", (msg("twist"), att()), "malformed"),
        ("scene", (_scene(names[:-1], values[:-1]), att()), "invalid-features"),
        ("scene", (_scene(names, values[:-1]), att()), "invalid-features"),
        ("scene", (_scene([*names[:-1], names[0]], values), att()), "invalid-features"),
        ("scene", (_scene([*names[:-1], "speed"], values), att()), "invalid-features"),
        ("scene", (_scene(names, [1e9, *values[1:]]), att()), "invalid-features"),
        ("scene", (_scene(names, [math.nan, *values[1:]]), att()), "nan"),
        ("scene", (_scene(names, values, math.inf), att()), "nan"),
        ("verdicts", (_verdicts([("nobody", 0)]), att()), "unknown-monitor"),
        ("verdicts", (_verdicts([("occlusion", 7)]), att()), "out-of-range"),
        ("verdicts", (_verdicts([("occlusion", 0), ("occlusion", 2)]), att()), "duplicate-monitor"),
        ("verdicts", (_verdicts([("occlusion", 0)] * 33), att()), "out-of-range"),
    ]
    for kind, data, reason in cases:
        with pytest.raises(WireError) as info:
            if kind == "command":
                c.command("performant", data)
            elif kind == "observation":
                c.observation(data)
            else:
                c.part(kind, data)
        assert info.value.reason == reason, (kind, reason, str(info.value))
        assert isinstance(info.value, ValueError)  # the bridge's codec contract


def _decoders() -> list[tuple[str, object]]:
    c = codec()
    return [
        ("observation", c.observation),
        ("scene", lambda d: c.part("scene", d)),
        ("verdicts", lambda d: c.part("verdicts", d)),
        ("performant", lambda d: c.command("performant", d)),
    ]


SEEDS = ["odometry", "scene", "verdicts", "twist"]


@settings(max_examples=400, deadline=None)
@given(
    which=st.integers(0, 3),
    edits=st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), max_size=8),
    cut=st.integers(0, 10_000),
    junk=st.binary(max_size=64),
)
def test_mutated_payloads_never_raise_anything_but_a_rejection(which, edits, cut, junk) -> None:
    raw = bytearray(msg(SEEDS[which]))
    for pos, byte in edits:
        raw[pos % len(raw)] = byte
    data = bytes(raw[: max(4, cut % (len(raw) + 1))]) + (junk if cut % 3 == 0 else b"")
    for name, decode in _decoders():
        try:
            decode((data, att()))  # type: ignore[operator]
        except WireError:
            pass  # rejected with a reason: what must happen to anything undecodable
        except Exception as exc:  # pragma: no cover - the failure this test looks for
            raise AssertionError(f"{name}: {type(exc).__name__}: {exc}") from exc


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=600), attach=st.one_of(st.none(), st.binary(max_size=40)))
def test_random_bytes_are_rejected(data: bytes, attach: bytes | None) -> None:
    for _, decode in _decoders():
        with pytest.raises(WireError):
            decode((data, attach))  # type: ignore[operator]


def test_a_huge_sequence_length_is_rejected_before_anything_is_allocated() -> None:
    raw = bytearray(msg("verdicts"))
    # the status array's length field follows the header (stamp 8 bytes, frame_id "" 5+pad)
    hdr = 4 + 8 + 4 + 1 + 3
    assert raw[hdr : hdr + 4] == (1).to_bytes(4, "little")
    raw[hdr : hdr + 4] = (2**31).to_bytes(4, "little")
    with pytest.raises(WireError, match="malformed"):
        codec().part("verdicts", (bytes(raw), att()))


# -- the [ros2] section ----------------------------------------------------------------------
def _problems(**ros2: object) -> str:
    with pytest.raises(ConfigError) as info:
        wire(**ros2)
    return "; ".join(info.value.problems)


def test_config_checks_name_what_is_wrong() -> None:
    assert "priorities must rise along the ladder ['performant', 'safety']" in _problems(
        controllers=[
            {"id": "performant", "topic": "/p", "priority": 100},
            {"id": "safety", "topic": "/s", "priority": 10},
        ]
    )
    assert "need exactly one per controller of the arbiter's ladder" in _problems(
        controllers=[{"id": "performant", "topic": "/p", "priority": 1}]
    )
    assert "cannot be forwarded as geometry_msgs/msg/Twist" in _problems(
        controllers=[
            {"id": "performant", "topic": "/p", "type": m.ACKERMANN, "priority": 1},
            {"id": "safety", "topic": "/s", "priority": 2},
        ]
    )
    assert "ros2.output: '/cmd vel': each part" in _problems(output="cmd vel")
    assert "ros2.status: /odom is also ros2.odometry" in _problems(status="/odom")
    assert "ros2.fallback.linear.w: not a number field" in _problems(fallback={"linear.w": 1.0})
    assert "ros2.output_type: 'std_msgs/msg/String'" in _problems(output_type="std_msgs/msg/String")
    assert "ros2.domain_id: 300" in _problems(domain_id=300)
    assert "ros2.node" in _problems(node="rta-bridge")
    with pytest.raises(ConfigError, match=r"ros2\.topics: unknown key"):
        parse_ros2({"topics": {}})
    assert numeric_fields(m.TWIST) == [
        "linear.x",
        "linear.y",
        "linear.z",
        "angular.x",
        "angular.y",
        "angular.z",
    ]


def test_relative_topics_go_under_the_namespace() -> None:
    w = wire(namespace="/robot1", output="cmd_vel")
    assert w.topic(w.section.output) == "/robot1/cmd_vel"
    assert w.topic(w.section.odometry) == "/odom"


def test_shipped_msgs_match_the_ros_package_in_docs() -> None:
    """docs/ros2/rta_msgs is the package a ROS 2 workspace builds: the same definitions."""
    root = Path(__file__).resolve().parents[1]
    for name, file in (("Scene", m.SCENE), ("TrackedObject", m.TRACKED_OBJECT),
                       ("Kinematics", m.KINEMATICS)):
        assert (root / f"docs/ros2/rta_msgs/msg/{name}.msg").read_text() == m.msg_text(file)
        assert f'"msg/{name}.msg"' in (root / "docs/ros2/rta_msgs/CMakeLists.txt").read_text()


def _kinematics(objects: list[dict], path: tuple[list[float], list[float]] = ([], []),
                **ego: object) -> bytes:
    import numpy as np

    T = m.typestore().types
    base = {"kind": 0, "x_m": 10.0, "y_m": 0.0, "heading_rad": 0.0, "speed_mps": 5.0,
            "length_m": 4.5, "width_m": 1.8, "yaw_rate_rps": 0.0, "has_lane": False, "lane": 0,
            "has_lane_frame": False, "s_m": 0.0, "d_m": 0.0, "s_speed_mps": 0.0,
            "d_speed_mps": 0.0}
    fields = {"ego_x_m": 0.0, "ego_y_m": 0.0, "ego_heading_rad": 0.0, "ego_length_m": 4.5,
              "ego_width_m": 1.8, "ego_yaw_rate_rps": 0.0, "has_lane_heading": False,
              "ego_lane_heading_rad": 0.0, "ego_target_lane": 0, **ego}
    return m.serialize(T[m.KINEMATICS](
        header=m.header(0), **fields,
        ego_path_x_m=np.array(path[0], dtype=float), ego_path_y_m=np.array(path[1], dtype=float),
        objects=[T[m.TRACKED_OBJECT](**{**base, **o}) for o in objects]), m.KINEMATICS)


def test_kinematics_decode_into_the_arbiters_types() -> None:
    c = codec(kinematics="/rta/kinematics")
    data = _kinematics([{"id": "lead", "has_lane": True, "lane": 0, "kind": 3},
                        {"id": "7", "has_lane_frame": True, "s_m": 12.0, "d_m": -3.5,
                         "s_speed_mps": 4.0, "d_speed_mps": 0.5}],
                       ([0.0, 5.0, 10.0], [0.0, 0.0, 1.0]), ego_target_lane=-1,
                       has_lane_heading=True, ego_lane_heading_rad=0.1)
    ego, objects = c.part("kinematics", (data, att())).body
    assert ego.target_lane == -1 and ego.lane_heading_rad == 0.1
    assert ego.path == ((0.0, 0.0), (5.0, 0.0), (10.0, 1.0))
    assert objects[0].kind == "static" and objects[0].lane == 0 and objects[0].s_m is None
    assert (objects[1].s_m, objects[1].d_m, objects[1].lane) == (12.0, -3.5, None)
    bad = [
        (_kinematics([{"id": "a", "x_m": math.nan}]), "objects[0].x_m: nan outside"),
        (_kinematics([{"id": "a", "kind": 9}]), "objects[0].kind: 9 not in 0-3"),
        (_kinematics([{"id": ""}]), "objects[0].id: expected a string of 1-64"),
        (_kinematics([{"id": "a"}] * 257), "257 objects > 256"),
        (_kinematics([], ([0.0, 1.0], [0.0])), "ego path: 2 x but 1 y"),
        (_kinematics([], ego_heading_rad=math.inf), "kinematics.ego.heading_rad: inf"),
    ]
    for payload, text in bad:
        with pytest.raises(WireError) as info:
            c.part("kinematics", (payload, att()))
        assert info.value.reason == "invalid-kinematics" and text in info.value.detail, (
            text, info.value.detail)
    # the observation waits for its kinematics once they are configured
    obs = c.observation((msg("odometry"), att()))
    scene = c.part("scene", (_scene(list(nominal_av_features()),
                                    list(nominal_av_features().values())), att())).body
    verdicts = c.part("verdicts", (_verdicts([("occlusion", 0)]), att())).body
    have = {"scene": scene, "verdicts": verdicts}
    assert c.compose(obs, have) == "no kinematics received yet on /rta/kinematics"
    got = c.compose(obs, {**have, "kinematics": (ego, objects)})
    assert not isinstance(got, str) and got.objects == objects and got.ego == ego


if __name__ == "__main__":
    write_fixtures()
    print(f"wrote {GOLDEN}")


def test_the_bridge_picks_its_transport_from_the_section(tmp_path) -> None:
    from rta_sdk.integrations.zenoh.bridge import JsonTransport, make_transport
    from rta_sdk.integrations.zenoh.config import load_bridge_config

    p = tmp_path / "b.toml"
    p.write_text("[ros2]\nenabled = false\n")
    assert isinstance(make_transport(load_bridge_config(p), LADDER), JsonTransport)
    p.write_text("[ros2]\nenabled = false\nodometri = '/odom'\n")  # a typo is not ignored
    with pytest.raises(ConfigError, match=r"ros2\.odometri: unknown key"):
        make_transport(load_bridge_config(p), LADDER)
    p.write_text(ROS2_EXAMPLE)
    t = make_transport(load_bridge_config(p), LADDER)
    assert type(t).__name__ == "Ros2Transport" and t.wire.name == "ros2"
    assert t.wire.command_max_age_ms("performant") == 200.0


def test_the_lock_topic_decodes_std_msgs_bool_with_its_publisher() -> None:
    """twist_mux's lock: std_msgs/msg/Bool, true = locked; sequence and GID from rmw_zenoh's
    attachment, the topic as the source."""
    c = codec(lock="/e_stop")
    T = m.typestore().types
    on = c.lock((msg("lock"), att(7)))
    assert (on.seq, on.session, on.locked, on.source) == (7, GID.hex(), True, "/e_stop")
    off = c.lock((m.serialize(T[m.BOOL](data=False), m.BOOL), att(8)))
    assert off.locked is False and off.seq == 8
    assert wire(lock="e_stop", namespace="/robot1").lock_input == "/robot1/e_stop"
    assert wire().lock_input == ""
    for data, reason in [((msg("lock"), None), "bad-attachment"),
                         ((b"\x00\x01\x00", att(9)), "malformed"),
                         ((msg("twist"), att(9)), "malformed")]:
        with pytest.raises(WireError) as info:
            c.lock(data)
        assert info.value.reason == reason, data


def test_one_lock_input_at_most_and_a_topic_of_its_own() -> None:
    assert "ros2.lock: /odom is also ros2.odometry" in _problems(lock="/odom")
    table = config_from_example()
    table["lock"] = "/e_stop"
    with pytest.raises(ConfigError, match="one lock input at most"):
        Ros2Wire(parse_ros2(table), BridgeSettings(100.0, 65536, ("occlusion",), "rta/lock"),
                 LADDER)
