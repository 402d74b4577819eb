"""The arbiter's non-myopic reverse-switch planner: MCTS over the Dynamic Simplex SMDP.

Time-sliced (docs/planner.md): :meth:`reset` at each decision event preempts the running
search and re-roots the tree (reusing the subtree when the new root is in it);
:meth:`think` continues the search for a slice of milliseconds. A decision is done once
``planning.max_iterations`` iterations or ``planning.budget_ms`` of compute are spent.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..clock import SYSTEM_CLOCK, Clock
from ..config import RtaConfig
from ..schema import FeatureSchema
from ..surrogate import Surrogate
from ..types import PlannerAdvice, State, Verdict
from .ds_model import DynamicSimplexSMDP, FeatureNames, PlanState, ScoreFn, Segment
from .generative import ParametricGenerativeModels
from .mcts import MCTS


def speeds_for_performance(config: RtaConfig, surrogate: object) -> tuple[float, ...]:
    """Speed [m/s] a performance score of 1 stands for, per controller.

    A surrogate on a common speed scale says so with ``speed_scale_mps``; otherwise each
    controller's ``max_speed_mps`` (the authors' code: normalised speed x 8 m/s).
    """
    common = float(getattr(surrogate, "speed_scale_mps", 0.0) or 0.0)
    if common > 0:
        return tuple(common for _ in config.controllers)
    return tuple(c.max_speed_mps or 8.0 for c in config.controllers)


class DynamicSimplexPlanner:
    def __init__(
        self,
        config: RtaConfig,
        schema: FeatureSchema,
        surrogate: Surrogate,
        *,
        generative: ParametricGenerativeModels | None = None,
        clock: Clock = SYSTEM_CLOCK,
    ) -> None:
        self.config = config
        self.schema = schema
        self.clock = clock
        names = FeatureNames(schema.structural, schema.temporal, schema.traffic, schema.failure)
        self.scores = ScoreFn(surrogate, names)
        self.generative = generative or ParametricGenerativeModels()
        self._route = tuple(
            Segment(tuple(float(seg.features.get(n, 0.0)) for n in schema.structural), seg.length_m)
            for seg in config.route
        )
        self._vmax = speeds_for_performance(config, surrogate)
        self._mcts: MCTS[PlanState, int] | None = None
        self._ahead: tuple[Segment, ...] = ()
        self._iterations = 0
        self._spent_ms = 0.0
        self._t0: float | None = None
        self.reused = 0

    def _route_ahead(self, root: State) -> tuple[Segment, ...]:
        h = self.config.planning.horizon_scenes
        if self._route and root.segment < len(self._route):
            ahead = self._route[root.segment : root.segment + h]
            cur = Segment(root.structural, ahead[0].length_m)
            return (cur, *ahead[1:])
        seg = Segment(root.structural, self.config.planning.default_segment_m)
        return (seg,) * h

    def _t_q(self, t_s: float) -> float:
        tau = self.config.planning.tau_q_s
        if self._t0 is None:
            self._t0 = t_s
        return tau - ((t_s - self._t0) % tau)

    def reset(self, root: State, candidates: Sequence[int]) -> None:
        p = self.config.planning
        ahead = self._route_ahead(root)
        remaining = (
            root.segment_remaining_m if root.segment_remaining_m is not None else ahead[0].length_m
        )
        alarm = any(m in (Verdict.WARNING, Verdict.CRITICAL) for m in root.monitors)
        ps = PlanState(
            scene=0,
            remaining_m=max(float(remaining), 0.0),
            temporal=self.scores.snap(root.temporal),
            traffic=float(round(root.traffic)),
            controller=root.controller,
            failures=root.failures,
            alarm=alarm,
            switches=root.switches,
            t_q=self._t_q(root.t_s),
        )
        if self._mcts is None or ahead != self._ahead:
            model = DynamicSimplexSMDP(
                ahead,
                self.scores,
                self.generative,
                self.config.reward,
                self._vmax,
                tau_q_s=p.tau_q_s,
                horizon=p.horizon_scenes,
            )
            self._mcts = MCTS(
                model,
                c_uct=p.c_uct,
                gamma=p.gamma,
                max_depth=p.max_depth,
                seed=p.seed,
                clock=self.clock,
                time_discount_tau_s=p.time_discount_tau_s,
                key=model.key,
            )
            self._ahead = ahead
        if self._mcts.set_root(ps, tuple(candidates)):
            self.reused += 1
        self._iterations = 0
        self._spent_ms = 0.0

    def think(self, budget_ms: float) -> PlannerAdvice:
        p = self.config.planning
        if self._mcts is None:
            return PlannerAdvice(None, True, stopped="no root")
        left_it = p.max_iterations - self._iterations
        left_ms = p.budget_ms - self._spent_ms
        res = self._mcts.run(
            budget_ms=max(min(budget_ms, left_ms), 1e-3), max_iterations=max(left_it, 1)
        )
        self._iterations += res.iterations
        self._spent_ms += res.elapsed_ms
        done = self._iterations >= p.max_iterations or self._spent_ms >= p.budget_ms
        stopped = (
            "iterations"
            if self._iterations >= p.max_iterations
            else ("budget" if done else "slice")
        )
        return PlannerAdvice(
            controller=int(res.action),
            done=done,
            iterations=self._iterations,
            elapsed_ms=self._spent_ms,
            stopped=stopped,
            q_values=tuple(round(q, 6) for q in res.q_values),
            visits=res.visits,
        )
