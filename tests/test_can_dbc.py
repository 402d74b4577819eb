"""Strict and lenient DBC loading: a broken line or message is skipped alone, the rest kept."""

from __future__ import annotations

import pytest

pytest.importorskip("cantools")
from hypothesis import given, settings
from hypothesis import strategies as st
from test_can import DBC, HONDA_DBC

from rta_sdk.integrations.can.dbc import DbcError, load_dbc

HONDA = HONDA_DBC.read_text()
TOYOTA = DBC.read_text()
LKAS_HUD_A = """
BO_ 13274 LKAS_HUD_A: 5 ADAS
 SG_ SET_ME_X41 : 6|7@0+ (1,0) [0|127] "" BDY
 SG_ SOLID_LANES : 10|1@0+ (1,0) [0|1] "" BDY
 SG_ COUNTER : 37|2@0+ (1,0) [0|3] "" BDY
 SG_ CHECKSUM : 35|4@0+ (1,0) [0|15] "" BDY
"""


def write(tmp_path, text: str, name: str = "x.dbc"):
    p = tmp_path / name
    p.write_text(text)
    return p


def messages(db) -> set[str]:
    return {m.name for m in db.messages}


def test_typo_in_a_signal_line_skips_that_line_only(tmp_path) -> None:
    text = TOYOTA.replace(
        'SG_ SPEED : 47|16@0+ (0.01,0) [0|250] "km/h" XXX',
        'SG_ SPEED : 47|16@0+ (0.01,0) [0|250] "km/h XXX',
    )
    assert text != TOYOTA
    db, skips = load_dbc(write(tmp_path, text))
    full, _ = load_dbc(DBC)
    assert messages(db) == messages(full) and len(db.messages) == 60  # every message kept
    assert len(skips) == 1
    s = skips[0]
    assert (
        s.reason
        == "message SPEED: malformed signal line (SG_); the message keeps its other signals"
    )
    assert TOYOTA.splitlines()[s.line - 1].strip().startswith("SG_ SPEED :")
    speed = db.get_message_by_name("SPEED")
    assert {sg.name for sg in speed.signals} == {"ENCODER", "CHECKSUM"}
    # every other message keeps every signal
    for m in full.messages:
        if m.name != "SPEED":
            assert len(db.get_message_by_name(m.name).signals) == len(m.signals), m.name


def test_typo_in_a_message_header_skips_that_message(tmp_path) -> None:
    text = HONDA.replace("BO_ 464 WHEEL_SPEEDS: 8 VSA", "BO_ 464 WHEEL_SPEEDS 8 VSA")
    db, skips = load_dbc(write(tmp_path, text))
    assert messages(db) == {"ENGINE_DATA", "CAR_SPEED", "STEERING_CONTROL"}
    assert [s.reason for s in skips] == ["malformed message header (BO_)"]


def test_honda_civic_standard_id_above_11_bits_skips_that_message(tmp_path) -> None:
    """opendbc's raw Honda Civic DBC: LKAS_HUD_A at 0x33DA without the extended bit."""
    text = (
        HONDA
        + LKAS_HUD_A
        + (
            'CM_ SG_ 13274 SET_ME_X41 "always 0x41";\n'
            'BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;\n'
            'BA_ "GenMsgCycleTime" BO_ 13274 100;\n'
            'VAL_ 13274 SOLID_LANES 1 "solid" 0 "none" ;\n'
        )
    )
    db, skips = load_dbc(write(tmp_path, text))
    assert messages(db) == {"ENGINE_DATA", "WHEEL_SPEEDS", "CAR_SPEED", "STEERING_CONTROL"}
    assert skips[0].reason.startswith(
        "message LKAS_HUD_A: standard frame id 0x33DA is more than 11 bits"
    )
    assert [s.reason for s in skips[1:]] == [
        "CM_ statement refers to the skipped message 13274",
        "BA_ statement refers to the skipped message 13274",
        "VAL_ statement refers to the skipped message 13274",
    ]
    with pytest.raises(DbcError, match="more than 11 bits in message LKAS_HUD_A"):
        load_dbc(write(tmp_path, text), strict=True)


def test_unbalanced_quote_does_not_swallow_what_follows(tmp_path) -> None:
    text = HONDA.replace(
        'CM_ SG_ 344 XMISSION_SPEED "vehicle speed from the transmission";',
        'CM_ SG_ 344 XMISSION_SPEED "vehicle speed from the transmission;',
    )
    db, skips = load_dbc(write(tmp_path, text))
    assert len(db.messages) == 4 and len(skips) == 1
    assert "without its closing ';'" in skips[0].reason
    assert db.get_message_by_name("CAR_SPEED").get_signal_by_name("CAR_SPEED").comment


def test_a_removed_signal_takes_its_value_table_along(tmp_path) -> None:
    text = HONDA.replace(
        'SG_ STEER_TORQUE_REQUEST : 23|1@0+ (1,0) [0|1] "" EPS',
        "SG_ STEER_TORQUE_REQUEST : 23|1@0+ (1,0) [0|1] EPS",
    )
    db, skips = load_dbc(write(tmp_path, text))
    assert len(db.messages) == 4
    assert [s.reason.split(";")[0] for s in skips] == [
        "message STEERING_CONTROL: malformed signal line (SG_)",
        "VAL_ statement refers to the skipped signal STEER_TORQUE_REQUEST of message 228",
    ]


def test_errors_naming_neither_line_nor_message_are_found_by_bisection(tmp_path) -> None:
    text = HONDA + 'BA_ "NoSuchAttribute" BO_ 344 1;\n'
    db, skips = load_dbc(write(tmp_path, text))
    assert len(db.messages) == 4 and len(skips) == 1
    assert skips[0].line == len(text.splitlines()) and "NoSuchAttribute" in skips[0].reason


def test_strict_refuses_in_one_line_and_lenient_errors_are_one_line(tmp_path) -> None:
    bad = write(
        tmp_path, HONDA.replace("BO_ 464 WHEEL_SPEEDS: 8 VSA", "BO_ 464 WHEEL_SPEEDS 8 VSA")
    )
    with pytest.raises(DbcError) as ei:
        load_dbc(bad, strict=True)
    assert str(ei.value).endswith(
        "x.dbc: line 22: invalid syntax at column 22: BO_ 464 WHEEL_SPEEDS >>!<<8 VSA"
    )
    with pytest.raises(DbcError, match="empty file, not a DBC"):
        load_dbc(write(tmp_path, "  \n", "e.dbc"))
    with pytest.raises(DbcError, match="is a directory"):
        load_dbc(tmp_path)
    with pytest.raises(DbcError) as ei:
        load_dbc(write(tmp_path, "\x00\x01 not a dbc at all {{{", "g.dbc"), max_skips=3)
    assert "\n" not in str(ei.value)


@settings(max_examples=25, deadline=None)
@given(st.data())
def test_any_one_broken_line_costs_at_most_one_message(tmp_path_factory, data) -> None:
    lines = HONDA.splitlines()
    i = data.draw(st.integers(0, len(lines) - 1))
    junk = data.draw(st.sampled_from(['"', "SG_ ???", "BO_ x", ";;", 'CM_ "x', "@@@ 1|2"]))
    lines[i] = lines[i][: len(lines[i]) // 2] + junk
    p = tmp_path_factory.mktemp("dbc") / "x.dbc"
    p.write_text("\n".join(lines) + "\n")
    try:
        db, skips = load_dbc(p)
    except DbcError as exc:  # only a broken file header may leave nothing to parse
        assert i < 12, (i, lines[i], exc)
        return
    assert len(db.messages) >= 3, (i, lines[i], skips)


def test_shared_toyota_and_hyundai(shared_data) -> None:
    toyota = shared_data / "can" / "dbc" / "toyota_nodsu_pt_generated.dbc"
    with pytest.raises(DbcError, match="overlapping in message PCS_HUD"):
        load_dbc(toyota, strict=True)
    db, skips = load_dbc(toyota)
    assert len(db.messages) == 60 and skips == []
    hyundai = shared_data / "can" / "dbc" / "hyundai_can_generated.dbc"
    with pytest.raises(DbcError, match="line 1659"):
        load_dbc(hyundai, strict=True)
    db, skips = load_dbc(hyundai)
    assert [s.line for s in skips] == [1659, 1660]
    assert skips[0].reason.startswith("CM_ statement: invalid syntax at column 5: CM_ >>!<<145")
    assert len(db.messages) == 146 and db.get_message_by_name("WHL_SPD11") is not None


@pytest.mark.slow
def test_every_line_broken_every_way(tmp_path) -> None:
    lines = HONDA.splitlines()
    for i in range(len(lines)):
        for junk in ('"', "SG_ ???", "BO_ x", ";;", 'CM_ "x', "@@@ 1|2"):
            broken = list(lines)
            broken[i] = broken[i][: len(broken[i]) // 2] + junk
            p = tmp_path / "x.dbc"
            p.write_text("\n".join(broken) + "\n")
            try:
                db, _ = load_dbc(p)
            except DbcError:
                assert i < 12, (i, broken[i])
                continue
            assert len(db.messages) >= 3, (i, broken[i])
