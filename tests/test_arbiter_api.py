"""The embedding API around step(): think(), close(), logging, summaries, misuse."""

from __future__ import annotations

import io
import json
import math
import warnings

import pytest
from helpers import NOMINAL

from rta_sdk import Arbiter, Observation, PlannerAdvice
from rta_sdk._arbiter import _describe
from rta_sdk._config import config_from_mapping
from rta_sdk._records import RecordWriter
from rta_sdk._types import Reason
from rta_sdk.testing import FakeClock


def cfg(**over: object):
    base: dict[str, object] = {"surrogate": {"kind": "table"}}
    base.update(over)
    return config_from_mapping(base)


class Slow:
    """A planner that needs three slices and then advises the performant controller."""

    def __init__(self) -> None:
        self.n = 0

    def reset(self, root: object, candidates: object) -> None:
        self.n = 0

    def think(self, budget_ms: float) -> PlannerAdvice:
        self.n += 1
        return PlannerAdvice(0, self.n >= 3, iterations=self.n, kernel="test")


def planning_arbiter(buf: io.StringIO | None = None) -> Arbiter:
    c = cfg(strategy="dynamic-simplex", switching={"initial_controller": "safety"})
    return Arbiter(
        c, clock=FakeClock(), planner=Slow(), records=RecordWriter(buf) if buf is not None else None
    )


def test_think_needs_planning_and_a_positive_budget(caplog) -> None:
    a = Arbiter(cfg(strategy="simplex"), clock=FakeClock())
    assert a.think(5.0) is None and not a.planning
    b = planning_arbiter()
    assert b.step(Observation(0.0, 1.0, NOMINAL)).reason is Reason.PLANNING and b.planning
    with caplog.at_level("WARNING", logger="rta_sdk"):
        for bad in (True, "5", None, -1.0, 0.0, math.nan, math.inf):
            assert b.think(bad) is None  # type: ignore[arg-type]
    assert "think(True): budget_ms must be a number" in caplog.text
    assert caplog.text.count("budget_ms must be") == 1  # logged once per arbiter
    assert b.planning  # a refused call leaves the search as it was


def test_think_continues_the_search_and_only_answers_are_recorded() -> None:
    buf = io.StringIO()
    b = planning_arbiter(buf)
    b.step(Observation(0.0, 1.0, NOMINAL))  # START: planning, first slice inside step()
    n = len(buf.getvalue().splitlines())
    adv = b.think(1.0)
    assert adv is not None and not adv.done and adv.iterations == 2
    assert len(buf.getvalue().splitlines()) == n  # an unfinished slice is not recorded
    adv = b.think(1.0)
    assert adv is not None and adv.done and adv.kernel == "test"
    assert len(buf.getvalue().splitlines()) == n + 1 and b.steps == 1
    assert b.reason_counts["reverse-requested"] == 1 and not b.planning
    d = b.step(Observation(0.05, 1.0, NOMINAL))
    assert d.shadow == "performant" and d.reason is Reason.HANDOVER_WARMUP


def test_close_is_idempotent_and_a_failing_close_is_logged_not_raised(caplog) -> None:
    class Failing(RecordWriter):
        def close(self) -> None:
            raise OSError("disk")

        def flush(self) -> None:
            raise OSError("disk")

    for own in (True, False):
        a = Arbiter(cfg(strategy="simplex"), clock=FakeClock(), records=Failing(io.StringIO()))
        a._own_records = own
        with caplog.at_level("WARNING", logger="rta_sdk"):
            a.close()
            a.close()
        assert a.closed and a.fault_counts["record-write-failed"] == 1
    assert "closing the decision records failed: OSError: disk" in caplog.text


def test_summary_counts_steps_switches_faults_and_reasons() -> None:
    a = Arbiter(cfg(strategy="simplex"), clock=FakeClock())
    a.step(Observation(0.0, 1.0, NOMINAL))
    a.step(Observation(0.1, math.nan, NOMINAL))
    s = a.summary()
    assert s == {
        "steps": 2,
        "active": "safety",
        "switches": 1,
        "run_switches": 1,
        "forward_switches": 1,
        "reverse_switches": 0,
        "faults": {"invalid-observation": 1},
        "reasons": {"keep": 1, "invalid-observation": 1},
        "model_error": None,
    }


def test_decision_forward_is_a_deprecated_alias() -> None:
    a = Arbiter(cfg(strategy="simplex"), clock=FakeClock())
    d = a.step(Observation(0.0, 1.0, NOMINAL))
    with pytest.warns(DeprecationWarning, match="use Decision.controller"):
        assert d.forward == d.controller == "performant"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert d.controller == "performant"


def test_describe_survives_an_exception_whose_str_raises() -> None:
    class BadError(Exception):
        def __str__(self) -> str:
            raise RuntimeError("str")

    assert _describe(BadError()) == "BadError"
    assert _describe(ValueError("x" * 1000)) == ("ValueError: " + "x" * 1000)[:500]


def test_a_hostile_exception_inside_a_plugin_still_fails_closed() -> None:
    class BadError(Exception):
        def __str__(self) -> str:
            raise RuntimeError("str")

    class Sur:
        n_controllers = 2
        digest = "x"

        def score(self, features: object) -> object:
            raise BadError()

    a = Arbiter(cfg(strategy="simplex"), clock=FakeClock(), surrogate=Sur())  # type: ignore[arg-type]
    d = a.step(Observation(0.0, 1.0, NOMINAL))
    assert (
        d.reason is Reason.SURROGATE_FAULT and d.detail == "BadError" and d.controller == "safety"
    )


def test_last_resort_when_the_switching_routine_itself_fails() -> None:
    a = Arbiter(cfg(strategy="simplex"), clock=FakeClock())
    a.step(Observation(0.0, 1.0, NOMINAL))

    class Broken(type(a._switching)):  # type: ignore[misc]
        __slots__ = ()

        def forward(self, target: int) -> bool:
            raise RuntimeError("switching")

    a._switching.__class__ = Broken
    d = a.step(Observation(0.1, math.nan, NOMINAL))
    assert d.controller == "safety" and d.fault and "RuntimeError: switching" in d.detail
    assert a.active == "safety"


def test_samples_must_be_a_mapping() -> None:
    a = Arbiter(cfg(strategy="simplex"), clock=FakeClock())
    d = a.step(Observation(0.0, 1.0, NOMINAL), samples=[1, 2])  # type: ignore[arg-type]
    assert d.reason is Reason.INVALID_OBSERVATION and "samples: expected a mapping" in d.detail


def test_a_check_that_returns_unknown_or_garbage_is_a_check_fault() -> None:
    from rta_sdk._types import Assessment, Verdict

    class Check:
        def __init__(self, out: object) -> None:
            self.out = out
            self.name = "c"

        def check(self, state: object, now_s: float) -> object:
            return self.out

    for out, detail in ((Assessment(Verdict.UNKNOWN), "c: UNKNOWN"), ("fine", "c: ")):
        a = Arbiter(cfg(strategy="simplex"), clock=FakeClock(), checks=[Check(out)])
        d = a.step(Observation(0.0, 1.0, NOMINAL))
        assert d.reason is Reason.CHECK_FAULT and d.detail.startswith(detail)
    a = Arbiter(
        cfg(strategy="simplex"),
        clock=FakeClock(),
        checks=[Check(Assessment(Verdict.CRITICAL, -1.0, "too close"))],
    )
    d = a.step(Observation(0.0, 1.0, NOMINAL))
    assert d.reason is Reason.CHECK_FAILED and d.detail == "c: too close" and not d.fault


class Scripted:
    """A planner whose answers, clock use and received budgets are scripted."""

    def __init__(self, answers: list[object], clock: FakeClock, cost_ms: float = 0.0) -> None:
        self.answers = answers
        self.clock = clock
        self.cost_ms = cost_ms
        self.budgets: list[float] = []

    def reset(self, root: object, candidates: object) -> None:
        return None

    def think(self, budget_ms: float) -> object:
        self.budgets.append(budget_ms)
        self.clock.advance(self.cost_ms / 1e3)
        return self.answers.pop(0) if self.answers else PlannerAdvice(None, False)


def scripted(answers: list[object], cost_ms: float = 0.0, events: dict | None = None):
    clock = FakeClock()
    p = Scripted(answers, clock, cost_ms)
    c = cfg(
        strategy="dynamic-simplex",
        switching={"initial_controller": "safety"},
        planning={"slice_ms": 1.0},
        events=events or {},
    )
    return Arbiter(c, clock=clock, planner=p), p


def test_budgets_reach_the_planner_and_unfinished_advice_is_in_the_decision() -> None:
    a, p = scripted([PlannerAdvice(None, False, iterations=3)])
    d = a.step(Observation(0.0, 1.0, NOMINAL))
    assert p.budgets == [1.0] and d.reason is Reason.PLANNING
    assert d.planner == PlannerAdvice(None, False, iterations=3)
    adv = a.think(7.5)
    assert p.budgets == [1.0, 7.5] and adv == PlannerAdvice(None, False)


def test_an_answer_for_the_controller_in_charge_keeps_it_without_fault() -> None:
    a, _ = scripted([PlannerAdvice(1, True)])  # 1 is the safety controller, in charge
    d = a.step(Observation(0.0, 1.0, NOMINAL))
    assert d.reason is Reason.PLANNER_KEEP and not d.fault and d.planner == PlannerAdvice(1, True)
    assert a.planning is False and a.think(5.0) is None  # nothing left to plan


def test_a_finished_answer_starts_the_handover_in_the_same_decision() -> None:
    a, _ = scripted([PlannerAdvice(0, True, iterations=9)])
    d = a.step(Observation(0.0, 1.0, NOMINAL))
    assert d.reason is Reason.REVERSE_REQUESTED and d.shadow == "performant"
    assert d.control_action is not None and d.control_action.speed_cap_mps == 10.0
    assert d.planner is not None and d.planner.iterations == 9 and d.controller == "safety"
    assert d.t_s == 0.0


@pytest.mark.parametrize("cost_ms, fault", [(100.0, False), (100.5, True)])
def test_a_slice_overrun_beyond_its_limit_is_a_planner_fault(cost_ms: float, fault: bool) -> None:
    # limit = max(10 x slice, limits.plugin_call_ms) = max(10 ms, 100 ms)
    a, _ = scripted([PlannerAdvice(None, False)], cost_ms=cost_ms)
    d = a.step(Observation(0.0, 1.0, NOMINAL))
    assert d.fault is fault
    if fault:
        assert d.reason is Reason.PLANNER_FAULT and d.detail == "think(1 ms) took 100.5 ms"


def test_planner_fault_details_name_the_problem() -> None:
    a, _ = scripted([None])
    d = a.step(Observation(0.0, 1.0, NOMINAL))
    assert d.detail == "think: returned NoneType, not PlannerAdvice"

    class Raising(Scripted):
        def think(self, budget_ms: float) -> object:
            raise RuntimeError("boom")

    clock = FakeClock()
    c = cfg(strategy="dynamic-simplex", switching={"initial_controller": "safety"})
    b = Arbiter(c, clock=clock, planner=Raising([], clock))
    assert b.step(Observation(0.0, 1.0, NOMINAL)).detail == "think: RuntimeError: boom"


def test_time_before_the_first_accepted_observation_is_the_clock() -> None:
    clock = FakeClock(start_ns=5_000_000_000)
    a = Arbiter(cfg(strategy="simplex"), clock=clock)
    d = a.step(Observation(math.nan, 1.0, NOMINAL))
    assert d.t_s == 5.0 and d.fault


def test_think_refuses_a_non_positive_budget_with_its_message(caplog) -> None:
    b = planning_arbiter()
    b.step(Observation(0.0, 1.0, NOMINAL))
    with caplog.at_level("WARNING", logger="rta_sdk"):
        assert b.think(-1.0) is None
    assert "think(-1.0): budget_ms must be > 0" in caplog.text


def test_records_name_the_model_only_when_it_has_a_string_digest() -> None:
    from rta_sdk._types import Scores

    class Sur:
        n_controllers = 2

        def __init__(self, digest: object) -> None:
            if digest is not None:
                self.digest = digest

        def score(self, features: object) -> object:
            return (Scores(0.5, 0.1), Scores(0.4, 0.01))

    for digest, want in (("abc", "abc"), (7, None), (None, None)):
        buf = io.StringIO()
        a = Arbiter(
            cfg(strategy="simplex"),
            clock=FakeClock(),
            surrogate=Sur(digest),  # type: ignore[arg-type]
            records=RecordWriter(buf),
        )
        a.step(Observation(0.0, 1.0, NOMINAL))
        assert json.loads(buf.getvalue().splitlines()[0])["model"] == want


def test_a_failed_close_adds_to_earlier_record_failures(caplog) -> None:
    class Broken(RecordWriter):
        def write(self, record: object) -> None:  # type: ignore[override]
            raise OSError("disk full")

        def close(self) -> None:
            raise OSError("disk full")

    a = Arbiter(cfg(strategy="simplex"), clock=FakeClock(), records=Broken(io.StringIO()))
    a._own_records = True
    a.step(Observation(0.0, 1.0, NOMINAL))
    assert a.fault_counts["record-write-failed"] == 1
    with caplog.at_level("WARNING", logger="rta_sdk"):
        a.close()
    assert a.fault_counts["record-write-failed"] == 2
    assert "a decision record could not be written: disk full" in caplog.text


def test_a_timer_event_reconsiders_the_reverse_switch_in_a_constant_scene() -> None:
    answers = [PlannerAdvice(1, True), PlannerAdvice(0, True)]  # keep first, then switch back
    a, _ = scripted(answers, events={"redecide_s": 10.0})
    reasons = []
    for i in range(260):
        d = a.step(Observation(0.05 * i, 1.0, NOMINAL))
        reasons.append((round(d.t_s, 2), [e.value for e in d.events], d.reason.value))
    assert reasons[0] == (0.0, ["start"], "planner-keep")
    timer = [r for r in reasons if r[1] == ["timer"]]
    assert timer[0] == (10.0, ["timer"], "reverse-requested")  # 10 s after the last event
    assert a.active == "performant" and len(timer) == 1  # no timer once performant drives


def test_no_timer_events_when_switched_off() -> None:
    a, _ = scripted([PlannerAdvice(1, True)], events={"redecide_s": None})
    for i in range(400):
        d = a.step(Observation(0.05 * i, 1.0, NOMINAL))
        assert i == 0 or not d.events
    assert a.active == "safety" and a.shadow is None
