"""The envelope in the arbiter: input paths, fail-closed, the proper response, the way back.

Runs the default configuration (the shipped ONNX surrogate and the MCTS planner) with the
envelope switched on, as an integrator would (``[envelope] checks = ["rss", "ttc"]``).
"""

from __future__ import annotations

import io
import json
import math
from typing import Any

import pytest
from helpers import NOMINAL

from rta_sdk import Arbiter, Observation, Verdict
from rta_sdk._config import config_from_mapping
from rta_sdk._errors import ConfigError
from rta_sdk._kinematics import MAX_OBJECTS, EgoState, TrackedObject
from rta_sdk._records import RecordWriter
from rta_sdk._types import Assessment, Reason, SwitchKind
from rta_sdk.testing import FakeClock

EGO = EgoState(0.0, 0.0, 0.0)


def envelope_config(switching: dict[str, Any] | None = None, **envelope: Any) -> Any:
    data: dict[str, Any] = {"envelope": {"checks": ["rss", "ttc"], **envelope}}
    if switching:
        data["switching"] = switching
    return config_from_mapping(data)


# the nominal road made a place where the domain rules forbid reverse switches
FORBID_HERE = {"forbid": [{"feature": "road_type", "values": [0.0]}]}


def leader(gap_m: float, speed: float = 20.0) -> TrackedObject:
    """A car ahead in the ego's lane, ``gap_m`` between the bumpers (both 4.5 m long)."""
    return TrackedObject("lead", 4.5 + gap_m, 0.0, 0.0, speed, lane=0)


def step(a: Arbiter, t: float, speed: float, objects: Any, ego: Any = EGO,
         **kw: Any) -> Any:
    return a.step(Observation(t, speed, kw.pop("features", NOMINAL), ego=ego, objects=objects,
                              **kw))


def test_configured_but_fed_nothing_fails_closed_never_ok() -> None:
    a = Arbiter(envelope_config(), clock=FakeClock())
    d = a.step(Observation(0.0, 5.0, NOMINAL))
    assert d.reason is Reason.CHECK_FAULT and d.fault and d.controller == "safety"
    assert d.detail == "rss: UNKNOWN (no ego kinematics or objects reported)"
    d = step(a, 0.05, 5.0, None)  # the ego without objects: still not OK
    assert d.reason is Reason.CHECK_FAULT
    assert a.fault_counts["check-fault"] == 2


def test_an_empty_road_is_fine_and_a_close_leader_forces_the_switch_with_the_brake() -> None:
    a = Arbiter(envelope_config(), clock=FakeClock())
    d = step(a, 0.0, 20.0, ())
    assert d.controller == "performant" and not d.fault
    d = step(a, 0.05, 20.0, [leader(8.0)])
    assert d.reason is Reason.CHECK_FAILED and d.switched and d.switch_kind is SwitchKind.FORWARD
    assert d.detail.startswith("rss: lead ahead: longitudinal gap 8.0 m") and not d.fault
    act = d.control_action
    assert act is not None and act.brake_mps2 == 6.0 and act.speed_cap_mps == 5.0
    assert act.decel_request_mps2 == 3.0 and act.emergency
    # still too close: no new switch, the proper response goes on
    d = step(a, 0.1, 18.0, [leader(7.0)])
    assert d.reason is Reason.CHECK_FAILED and not d.switched
    assert d.control_action is not None and d.control_action.brake_mps2 == 6.0
    assert a.forward_switches == 1 and a.fault_counts == {}


def test_the_way_back_after_the_envelope_is_its_own() -> None:
    # the default handover speed is 10 m/s, and the domain rules forbid reverse switches
    # here: the envelope's return ignores both when told to
    a = Arbiter(envelope_config(FORBID_HERE, return_hold_s=1.0, return_domain_rules=False),
                clock=FakeClock())
    signs = dict(NOMINAL)
    step(a, 0.0, 20.0, (), features=signs)
    assert step(a, 0.1, 20.0, [leader(5.0)], features=signs).switched
    reasons = []
    t = 0.1
    while t < 3.5:
        t = round(t + 0.1, 6)
        d = step(a, t, 20.0, [leader(60.0)], features=signs)
        reasons.append(d.reason)
        if d.reason is Reason.HANDOVER_DONE:
            break
    assert reasons[:10] == [Reason.ENVELOPE_HOLD] * 10
    assert reasons[10] is Reason.REVERSE_REQUESTED
    assert Reason.HANDOVER_WARMUP in reasons and reasons[-1] is Reason.HANDOVER_DONE
    assert d.switched and d.controller == "performant" and d.switch_kind is SwitchKind.REVERSE
    # a handover at any speed asks for no speed cap
    assert all(r is not Reason.HANDOVER_SPEED for r in reasons)


def test_the_return_keeps_the_domain_rules_by_default() -> None:
    assert config_from_mapping({}).envelope.return_domain_rules is True
    a = Arbiter(envelope_config(FORBID_HERE, return_hold_s=0.0), clock=FakeClock())
    signs = dict(NOMINAL)
    step(a, 0.0, 20.0, (), features=signs)
    step(a, 0.1, 20.0, [leader(5.0)], features=signs)
    d = step(a, 0.2, 20.0, [leader(60.0)], features=signs)
    assert d.reason is Reason.DOMAIN_RULE and d.controller == "safety"


def test_no_handover_into_a_violated_envelope() -> None:
    a = Arbiter(envelope_config(return_hold_s=0.0), clock=FakeClock())
    step(a, 0.0, 20.0, ())
    step(a, 0.1, 20.0, [leader(5.0)])
    assert step(a, 0.2, 20.0, [leader(60.0)]).reason is Reason.REVERSE_REQUESTED
    assert a.shadow == "performant"
    d = step(a, 0.3, 20.0, [leader(5.0)])  # during the warm-up: violated again
    assert d.reason is Reason.CHECK_FAILED and a.shadow is None and d.controller == "safety"
    # and the hold starts over
    assert step(a, 0.4, 20.0, [leader(60.0)]).reason is Reason.REVERSE_REQUESTED


def test_another_cause_during_the_hold_takes_the_usual_way_back() -> None:
    a = Arbiter(envelope_config(return_hold_s=0.5), clock=FakeClock())
    step(a, 0.0, 20.0, ())
    step(a, 0.1, 20.0, [leader(5.0)])
    alarm = {"occlusion": Assessment(Verdict.CRITICAL, -1.0, "dark")}
    d = step(a, 0.2, 20.0, [leader(60.0)], monitors=alarm)
    assert d.reason is Reason.CRITICAL_ALARM
    ds = [step(a, 0.3 + 0.1 * i, 20.0, [leader(60.0)], monitors={"occlusion": Verdict.OK})
          for i in range(20)]
    reasons = [d.reason for d in ds]
    # the planner's way now: the clearing alarm is an event, the planner advises the hand-back,
    # and the handover waits for the handover speed (10 m/s) as any other
    assert Reason.ENVELOPE_HOLD not in reasons
    assert reasons[0] is Reason.REVERSE_REQUESTED and ds[0].planner is not None
    assert reasons[-1] is Reason.HANDOVER_SPEED and ds[-1].controller == "safety"


def test_typed_values_and_mappings_give_the_same_decisions() -> None:
    def drive(typed: bool) -> list[Any]:
        a = Arbiter(envelope_config(), clock=FakeClock())
        out = []
        for i, gap in enumerate((50.0, 30.0, 8.0, 6.0, 40.0, 60.0, 60.0)):
            lead = leader(gap)
            ego = EgoState(0.0, 0.0, 0.01, lane_heading_rad=0.0)
            if typed:
                o = Observation(0.1 * i, 20.0, NOMINAL, ego=ego, objects=[lead])
                out.append(a.step(o))
            else:
                m = {"t_s": 0.1 * i, "speed_mps": 20.0, "features": dict(NOMINAL),
                     "ego": {"x_m": 0.0, "y_m": 0.0, "heading_rad": 0.01, "lane_heading_rad": 0.0},
                     "objects": [{"id": "lead", "x_m": lead.x_m, "y_m": 0.0, "heading_rad": 0.0,
                                  "speed_mps": 20, "lane": 0}]}
                out.append(a.step(m))
        return out

    typed, mapped = drive(True), drive(False)
    assert [(d.reason, d.controller, d.detail) for d in typed] == [
        (d.reason, d.controller, d.detail) for d in mapped]
    assert any(d.reason is Reason.CHECK_FAILED for d in typed)


HOSTILE: list[tuple[str, Any, Any, str]] = [
    ("nan position", EGO, [{"id": "a", "x_m": math.nan, "y_m": 0, "heading_rad": 0,
                              "speed_mps": 1}], "observation.objects[0].x_m: nan outside"),
    ("string number", EGO, [{"id": "a", "x_m": "1.0", "y_m": 0, "heading_rad": 0,
                              "speed_mps": 1}], "x_m: expected a number, got str"),
    ("bool number", EGO, [{"id": "a", "x_m": True, "y_m": 0, "heading_rad": 0,
                            "speed_mps": 1}], "x_m: expected a number, got bool"),
    ("negative speed", EGO, [TrackedObject("a", 0.0, 0.0, 0.0, -1.0)],
     "speed_mps: -1.0 outside [0, 150]"),
    ("too many", EGO, [TrackedObject(str(i), 0.0, 0.0, 0.0, 0.0)
                       for i in range(MAX_OBJECTS + 1)], f"at most {MAX_OBJECTS}"),
    ("not a list", EGO, {"id": "a"}, "expected a sequence of objects, got dict"),
    ("unknown key", EGO, [{"id": "a", "x_m": 0, "y_m": 0, "heading_rad": 0, "speed_mps": 1,
                            "colour": "red"}], "unknown keys ['colour']"),
    ("missing key", EGO, [{"id": "a", "x_m": 0}], "missing ['y_m', 'heading_rad', 'speed_mps']"),
    ("half a lane frame", EGO, [TrackedObject("a", 0.0, 0.0, 0.0, 1.0, s_m=1.0)],
     "come all or none"),
    ("bad lane", EGO, [TrackedObject("a", 0.0, 0.0, 0.0, 1.0, lane=99)],
     "lane offset in [-16, 16]"),
    ("long id", EGO, [TrackedObject("x" * 65, 0.0, 0.0, 0.0, 1.0)], "1-64 characters"),
    ("unknown kind", EGO, [TrackedObject("a", 0.0, 0.0, 0.0, 1.0, kind="ufo")], "'ufo'"),
    ("huge size", EGO, [TrackedObject("a", 0.0, 0.0, 0.0, 1.0, length_m=1e9)],
     "length_m: 1000000000.0 outside"),
    ("ego inf", {"x_m": math.inf, "y_m": 0, "heading_rad": 0}, [], "observation.ego.x_m: inf"),
    ("ego path", EgoState(0.0, 0.0, 0.0, path=((0.0, 0.0),)), [], "1 points; 2 to 256"),
    ("ego garbage", "fast", [], "observation.ego: expected a mapping or a typed value, got str"),
]


@pytest.mark.parametrize(("name", "ego", "objects", "detail"), HOSTILE,
                         ids=[h[0] for h in HOSTILE])
def test_malformed_kinematics_fail_closed_naming_the_field(
    name: str, ego: Any, objects: Any, detail: str
) -> None:
    a = Arbiter(envelope_config(), clock=FakeClock())
    d = a.step(Observation(0.0, 5.0, NOMINAL, ego=ego, objects=objects))
    assert d.reason is Reason.INVALID_OBSERVATION and d.controller == "safety"
    assert detail in d.detail, d.detail
    m = {"t_s": 0.1, "speed_mps": 5.0, "features": dict(NOMINAL), "ego": ego, "objects": objects}
    assert a.step(m).reason is Reason.INVALID_OBSERVATION


def test_records_carry_the_checks_and_the_kinematics() -> None:
    buf = io.StringIO()
    a = Arbiter(envelope_config(), clock=FakeClock(), records=RecordWriter(buf))
    step(a, 0.0, 20.0, ())
    step(a, 0.1, 20.0, [leader(5.0)])
    a.close()
    recs = [json.loads(line) for line in buf.getvalue().splitlines()]
    forced = next(r for r in recs if r["reason"] == "check-failed")
    assert forced["checks"]["rss"]["verdict"] == "CRITICAL"
    assert forced["checks"]["ttc"]["verdict"] in ("OK", "CRITICAL")
    assert forced["objects"][0]["id"] == "lead" and forced["ego"]["x_m"] == 0.0
    assert forced["control_action"]["brake_mps2"] == 6.0


def test_fixed_baselines_ignore_the_envelope_by_design() -> None:
    cfg = config_from_mapping({"strategy": "performant-only", "envelope": {"checks": ["rss"]}})
    a = Arbiter(cfg, clock=FakeClock())
    assert step(a, 0.0, 20.0, [leader(1.0)]).controller == "performant"


@pytest.mark.parametrize(("envelope", "message"), [
    ({"checks": ["rss", "lidar"]}, "envelope.checks[1]: 'lidar' is not allowed; allowed values: "
                                   "['rss', 'ttc']"),
    ({"checks": ["rss", "rss"]}, "envelope.checks: duplicate names ['rss', 'rss']"),
    ({"rss": {"response_time_s": 1e300}}, "envelope.rss.response_time_s: must be in [0, 5], "
                                          "got 1e+300"),
    ({"rss": {"brake_min_mps2": 9.0}}, "envelope.rss.brake_min_mps2: 9 exceeds "
                                       "envelope.rss.brake_max_mps2 8"),
    ({"brake_mps2": 3.0}, "envelope.brake_mps2: 3 is below envelope.rss.brake_min_mps2 6"),
    ({"ttc": {"horizon_s": 10.0, "step_s": 0.01}}, "envelope.ttc.step_s: 1000 prediction steps"),
    ({"return_rule": "never"}, "envelope.return_rule: 'never' is not allowed"),
    ({"ttc": {"margin": 1}}, "envelope.ttc.margin: unknown key"),
])
def test_envelope_config_errors_name_the_key_and_the_allowed_values(
    envelope: dict[str, Any], message: str
) -> None:
    with pytest.raises(ConfigError) as err:
        config_from_mapping({"envelope": envelope})
    assert message in str(err.value)
