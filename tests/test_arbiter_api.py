"""The embedding API around step(): think(), close(), logging, summaries, misuse."""

from __future__ import annotations

import io
import math
import warnings

import pytest
from helpers import NOMINAL

from rta_sdk import Arbiter, Observation, PlannerAdvice
from rta_sdk.arbiter import _describe
from rta_sdk.config import config_from_mapping
from rta_sdk.records import RecordWriter
from rta_sdk.testing import FakeClock
from rta_sdk.types import Reason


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
    from rta_sdk.types import Assessment, Verdict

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
