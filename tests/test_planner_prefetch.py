"""Score-table prefetch: while nothing is planned, the planner fills the table where the next
decision reads first, so that the first decision after a forward switch needs no inference
(issue 28). Real ONNX surrogate; the compiled kernel where numba is installed, else its
uncompiled source (same semantics)."""

from __future__ import annotations

import importlib.util

import pytest
from helpers import critical, obs

from rta_sdk import Arbiter, Reason, av_schema
from rta_sdk._config import config_from_mapping
from rta_sdk._planning.ds_planner import DynamicSimplexPlanner
from rta_sdk._planning.kernel import Kernel, source_kernel
from rta_sdk._surrogate.onnx import OnnxSurrogate
from rta_sdk._types import Assessment, State, Verdict
from rta_sdk.testing import FakeClock

SCH = av_schema()
HAVE_NUMBA = importlib.util.find_spec("numba") is not None
ITER = 300 if HAVE_NUMBA else 60


def _kernel() -> Kernel | None:
    return None if HAVE_NUMBA else source_kernel()


def state(t: float = 0.0, controller: int = 0, camera: int = 0,
          weather: tuple[float, ...] = (20.0, 35.0, 10.0, 45.0)) -> State:
    return State(t, 2.0, (0.0, 0.0, 0.0), weather, 2.0, controller, (camera, 0, 0), (0,), 1, 0,
                 40.0)


def planner(clock: FakeClock | None = None) -> DynamicSimplexPlanner:
    c = config_from_mapping({"planning": {"max_iterations": ITER, "budget_ms": 60_000.0,
                                          "slice_ms": 60_000.0, "kernel": "auto"}})
    p = DynamicSimplexPlanner(c, SCH, OnnxSurrogate.load(), clock=clock or FakeClock(),
                              kernel=_kernel())
    assert p.kernel in ("numba", "source")
    return p


def decide(p: DynamicSimplexPlanner, root: State):
    p.reset(root, (0, 1))
    return p.think(60_000.0)


def test_after_a_prefetch_the_first_decision_infers_nothing_and_decides_alike() -> None:
    drive, switch = state(0.0, controller=0), state(1.5, controller=1)
    cold = planner()
    a = decide(cold, switch)
    cold_rows = len(cold._table)
    assert cold._mcts.fills >= 1 and cold_rows > 0  # the cold decision filled the table

    warm = planner()
    assert warm.prefetch(drive, 1.0) is True  # a frozen clock: the whole block in one call
    assert warm.prefetch_done and warm.prefetched_rows >= cold_rows
    assert warm.prefetch(drive, 1.0) is True and warm.prefetched_rows == len(warm._table)
    b = decide(warm, switch)
    assert warm._mcts.fills == 0  # every cell the search read was there
    assert (b.controller, b.visits, b.q_values, b.iterations) == (
        a.controller, a.visits, a.q_values, a.iterations)


def test_prefetch_keeps_to_its_budget_in_chunks_on_a_moving_clock() -> None:
    # every clock read moves 0.5 ms: a 1 ms budget allows one chunk per call, not the block
    p = planner(FakeClock(autojump_ns=500_000))
    calls = 0
    while not p.prefetch(state(), 1.0):
        calls += 1
        assert calls < 500, "no progress"
    assert calls >= 2 and p.prefetch_done
    rows = p.prefetched_rows
    # the same cell again: nothing to do; a weather change: a new block, mostly in already
    assert p.prefetch(state(), 1.0) is True and p.prefetched_rows == rows
    p2 = state(weather=(25.0, 35.0, 10.0, 45.0))
    while not p.prefetch(p2, 1.0):
        pass
    assert 0 < p.prefetched_rows - rows < rows


def test_the_arbiter_prefetches_while_the_performant_controller_drives() -> None:
    clock = FakeClock(autojump_ns=20_000)
    c = config_from_mapping({
        "planning": {"max_iterations": ITER, "budget_ms": 60_000.0, "slice_ms": 60_000.0},
        "switching": {"warmup_s": 0.0},
    })
    p = planner(clock)
    a = Arbiter(c, planner=p, clock=clock)
    t = 0.0
    for _ in range(20):
        d = a.step(obs(t))
        assert d.controller == "performant" and not d.fault
        t += 0.05
    assert p.prefetch_done and p.prefetched_rows > 0
    rows = p.prefetched_rows
    d = a.step(obs(t, monitors={"camera": critical()}))  # a forward switch
    assert d.controller == "safety" and d.switched
    ok = Assessment(Verdict.OK, 1.0, "")
    d = a.step(obs(t + 0.05, speed=1.0, monitors={"camera": ok}))  # cleared: planned
    assert d.planner is not None and d.planner.done
    assert p._mcts.fills == 0 and p.prefetched_rows >= rows
    # prefetch off: nothing is filled before the switch
    c_off = config_from_mapping({"planning": {"prefetch_ms": 0.0, "max_iterations": ITER}})
    q = planner(clock)
    b = Arbiter(c_off, planner=q, clock=clock)
    for i in range(5):
        b.step(obs(0.05 * i))
    assert q.prefetched_rows == 0
    # idle time given by the host (Arbiter.think) prefetches as well
    b.think(5.0)
    assert q.prefetched_rows > 0


class _BadPrefetch:
    """A planner whose prefetch raises (hostile plug-in)."""

    def __init__(self, exc: BaseException) -> None:
        self.exc = exc

    def reset(self, root, candidates) -> None:
        pass

    def think(self, budget_ms):
        from rta_sdk._types import PlannerAdvice

        return PlannerAdvice(None, True)

    def prefetch(self, root, budget_ms):
        raise self.exc


@pytest.mark.parametrize("exc", [RuntimeError("boom"), SystemExit(3), MemoryError()])
def test_a_prefetch_that_raises_fails_closed(exc: BaseException) -> None:
    c = config_from_mapping({"surrogate": {"kind": "table"}})
    a = Arbiter(c, planner=_BadPrefetch(exc), clock=FakeClock(autojump_ns=10_000))
    d = a.step(obs(0.0))
    assert d.fault and d.reason is Reason.PLANNER_FAULT and "prefetch" in d.detail
    assert d.controller == "safety"
    assert a.fault_counts[Reason.PLANNER_FAULT.value] == 1
