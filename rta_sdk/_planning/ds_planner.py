"""The arbiter's non-myopic reverse-switch planner: MCTS over the Dynamic Simplex SMDP.

Time-sliced (docs/planner.md): :meth:`reset` at each decision event preempts the running
search and re-roots the tree (reusing the subtree when the new root is in it);
:meth:`think` continues the search for a slice of milliseconds. A decision is done once
``planning.max_iterations`` iterations or ``planning.budget_ms`` of compute are spent.

The search runs in the compiled kernel (:mod:`rta_sdk._planning.kernel`) where numba is
installed (``planning.kernel = "auto"``), else in the interpreted reference
(:mod:`rta_sdk._planning.mcts`); both make the same decisions for the same seed. The kernel
is compiled (or loaded from numba's cache) and warmed up here, when the planner is built,
never inside a step. :attr:`DynamicSimplexPlanner.kernel` names the one in use and every
:class:`~rta_sdk._types.PlannerAdvice` carries it.
"""

from __future__ import annotations

from collections.abc import Sequence

from .._clock import SYSTEM_CLOCK, Clock
from .._config import RtaConfig
from .._errors import ConfigError, MissingExtraError, PlannerError
from .._schema import FeatureSchema
from .._surrogate import Surrogate
from .._types import PlannerAdvice, State, Verdict
from .ds_model import DynamicSimplexSMDP, FeatureNames, PlanState, ScoreFn, Segment
from .generative import ParametricGenerativeModels
from .kernel import Candidates, Kernel, KernelScoreTable, KernelSearch, load_kernel
from .mcts import MCTS, SearchParams
from .space import TemporalSpace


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
    PREFETCH_MIN_ROWS = 32  # the smallest chunk prefetch() infers in one call

    def __init__(
        self,
        config: RtaConfig,
        schema: FeatureSchema,
        surrogate: Surrogate,
        *,
        generative: ParametricGenerativeModels | None = None,
        clock: Clock = SYSTEM_CLOCK,
        kernel: Kernel | None = None,
    ) -> None:
        """``kernel`` overrides ``planning.kernel`` with a given kernel object (tests)."""
        self.config = config
        self.schema = schema
        self.clock = clock
        p = config.planning
        self.generative = generative or ParametricGenerativeModels()
        self.space = TemporalSpace.build(schema.temporal, self.generative, schema, schema.traffic)
        names = FeatureNames(schema.structural, schema.temporal, schema.traffic, schema.failure)
        self.scores = ScoreFn(surrogate, names, space=self.space, max_cells=p.max_score_cells)
        self._route = tuple(
            Segment(tuple(float(seg.features.get(n, 0.0)) for n in schema.structural), seg.length_m)
            for seg in config.route
        )
        self._vmax = speeds_for_performance(config, surrogate)
        self._search_params = SearchParams(
            c_uct=p.c_uct,
            gamma=p.gamma,
            max_depth=p.max_depth,
            time_discount_tau_s=p.time_discount_tau_s,
            normalise=p.value_normalisation,
            max_nodes=p.max_tree_nodes,
            pause_gc=p.pause_gc,
        )
        self._mcts: MCTS[PlanState, int] | KernelSearch[PlanState] | None = None
        self._ahead: tuple[Segment, ...] = ()
        self._restart = False
        self._seed = config.planning.seed
        self._iterations = 0
        self._spent_ms = 0.0
        self._t0: float | None = None
        self.reused = 0
        self._table: KernelScoreTable | None = None
        self._pf_key: tuple[object, ...] | None = None
        self._pf_block: Candidates | None = None
        self._pf_cursor = 0
        self.prefetched_rows = 0
        self._alarm_component = 0
        self._kernel: Kernel | None = None
        self.kernel, self.kernel_note = "python", ""
        self._choose_kernel(kernel)
        self.scores.warm()

    # -- the kernel -------------------------------------------------------------------------
    def _choose_kernel(self, given: Kernel | None) -> None:
        """Pick and warm up the search implementation (never inside a step)."""
        choice = self.config.planning.kernel
        if given is None and choice == "python":
            self.kernel_note = "planning.kernel = 'python'"
            return
        if given is None and choice == "auto" and not self.scores.batched:
            # the kernel's table fills by batched inference; one score() call per row
            # makes its fills cost more than the compiled search saves
            self.kernel_note = "interpreted search: the surrogate has no batched predict"
            return
        try:
            kern = given if given is not None else load_kernel()
            self._table = self._build_table(kern)
        except (MissingExtraError, PlannerError, ConfigError) as exc:
            if given is not None or choice == "numba":
                raise
            # auto: the interpreted search, and why
            self.kernel_note = f"interpreted search: {exc}"
            return
        self._kernel = kern
        self.kernel = kern.name
        info = kern.info
        self.kernel_note = (
            f"{info.name} kernel, {info.cache} in {info.warmup_s:.2f} s"
            + (f" ({info.note})" if info.note else "")
        )

    def _build_table(self, kern: Kernel) -> KernelScoreTable:
        p = self.config.planning
        first = Segment(tuple(0.0 for _ in self.schema.structural), p.default_segment_m)
        probe = self._model(self._route[: p.horizon_scenes] or (first,))
        table = KernelScoreTable(
            kern,
            probe,
            max_cells=p.max_score_cells,
            fill_weather_steps=p.fill_weather_steps,
            max_fill_rows=p.max_fill_rows,
        )
        table.warm()
        self._alarm_component = probe.alarm_component
        return table

    def _model(self, ahead: Sequence[Segment]) -> DynamicSimplexSMDP:
        p = self.config.planning
        return DynamicSimplexSMDP(
            ahead,
            self.scores,
            self.generative,
            self.config.reward,
            self._vmax,
            tau_q_s=p.tau_q_s,
            horizon=p.horizon_scenes,
            space=self.space,
        )

    # -- the planner protocol ---------------------------------------------------------------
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

    def _plan_state(self, root: State, ahead: Sequence[Segment]) -> PlanState:
        remaining = (
            root.segment_remaining_m if root.segment_remaining_m is not None else ahead[0].length_m
        )
        alarm = any(m in (Verdict.WARNING, Verdict.CRITICAL) for m in root.monitors)
        return PlanState(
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

    def reset(self, root: State, candidates: Sequence[int]) -> None:
        ahead = self._route_ahead(root)
        ps = self._plan_state(root, ahead)
        if self._mcts is None or ahead != self._ahead or self._restart:
            self._restart = False
            model = self._model(ahead)
            if self._kernel is not None and isinstance(self._mcts, KernelSearch):
                self._mcts.retarget(model, self._seed)  # the arena and table stay
            elif self._kernel is not None:
                self._mcts = KernelSearch(
                    model,
                    kernel=self._kernel,
                    table=self._table,
                    params=self._search_params,
                    seed=self._seed,
                    clock=self.clock,
                )
            else:
                self._mcts = MCTS(
                    model,
                    self._search_params,
                    seed=self._seed,
                    clock=self.clock,
                    key=model.key,
                )
            self._ahead = ahead
        if self._mcts.set_root(ps, tuple(candidates)):
            self.reused += 1
        self._iterations = 0
        self._spent_ms = 0.0

    def restart(self, seed: int | None = None) -> None:
        """A new run (``Arbiter.reset``): the next decision searches afresh from ``seed``
        (None: ``planning.seed``), as the first one of a new planner would; the score table
        (a cache of the surrogate) stays."""
        self._restart = True
        self._seed = self.config.planning.seed if seed is None else int(seed)
        self._t0 = None  # the monitor clock's origin is the run's first decision

    def prefetch(self, root: State, budget_ms: float) -> bool:
        """Fill the score table where a search from ``root`` reads first (the block around
        it: the scenes ahead, both alarm states, nearby weather, every traffic level), in
        chunks, for about ``budget_ms``. The arbiter calls it while no decision is being
        planned, so that the first decision after a forward switch finds the table warm
        instead of spending its budget on inference (docs/planner.md). Returns True once
        the block around ``root`` is in (nothing left to do for it); the rows inferred are
        counted in :attr:`prefetched_rows`. The search, its tree and its random stream are
        not touched: decisions are the same with and without it (only faster)."""
        tb = self._table
        if tb is None or self._kernel is None:
            return True  # the interpreted search caches as it goes: nothing to prefetch
        t_end = self.clock.now_ns() + budget_ms * 1e6
        h = self.config.planning.horizon_scenes
        ahead = self._route_ahead(root)[:h]
        t0 = self._t0
        ps = self._plan_state(root, ahead)
        self._t0 = t0  # the monitor clock's origin is the first decision's, not this call's
        wcell, traffic, fmask, static = tb.root_cell(ps)
        regions = [tb.region(seg.structural, static) for seg in ahead]
        key = (tb.epoch, tuple(regions), wcell, traffic, fmask, ps.alarm)
        if key != self._pf_key:
            self._pf_key = key
            self._pf_block = tb.root_block(
                regions, wcell, traffic, fmask, ps.alarm, self._alarm_component,
                KernelSearch.ALARM_PENALTY,
            )
            self._pf_cursor = 0
        block = self._pf_block
        done = 0
        while block is not None and self._pf_cursor < len(block):
            left = t_end - self.clock.now_ns()
            if left <= 0:
                break
            # at least a small chunk while there is time left, even where the measured cost
            # of a fill says it does not fit (progress on a loaded machine, at the cost of an
            # overrun of one small fill: tens of microseconds)
            rows = max(min(tb.rows_within(left), tb.max_fill_rows), self.PREFETCH_MIN_ROWS)
            part = block[self._pf_cursor : self._pf_cursor + rows]
            self._pf_cursor += len(part)
            done += tb.fill(part, len(part))
        self.prefetched_rows += done
        return self.prefetch_done

    @property
    def prefetch_done(self) -> bool:
        """The block around the last root :meth:`prefetch` was given is in the table."""
        return self._pf_block is not None and self._pf_cursor >= len(self._pf_block)

    @property
    def tree_size(self) -> int:
        return 0 if self._mcts is None else self._mcts.tree_size

    @property
    def score_cells(self) -> int:
        """Cells in the score table in use."""
        return len(self._table) if self._table is not None else len(self.scores)

    def think(self, budget_ms: float) -> PlannerAdvice:
        p = self.config.planning
        if self._mcts is None:
            return PlannerAdvice(None, True, stopped="no root", kernel=self.kernel)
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
            kernel=self.kernel,
        )
