"""Anytime UCT Monte Carlo tree search over a semi-Markov decision process.

Node keying. Tree nodes are keyed by *(parent node, action, key(next_state))*. For a finite
SMDP the key is the state itself, so the tree is the exact state tree. The Dynamic Simplex
model samples continuous event times, so exact states never repeat; it supplies a
discretised key (event kind, scene, weather, failures, monitor state, controller, switch
count) and a node's statistics pool the sampled states that share that key. Each
simulation continues from the freshly sampled state, not from a stored representative.

Discount: gamma per decision step (default), or gamma**(duration_s / tau) when
``time_discount_tau_s`` is set.

Exploration scaled to the returns (``normalise="minmax"``, the default): the UCB score of
an action is ``(Q - Q_min) / (Q_max - Q_min) + c * sqrt(ln N / n)``, where Q_min and Q_max are
the smallest and largest action values the tree has backed up so far (MuZero's
normalisation). ``c_uct`` then means the same for any reward scale or offset: multiplying
every reward by 100 leaves the search unchanged. ``normalise="none"`` is plain UCT on the raw
values (``c_uct = sqrt(2)`` there assumes returns in [0, 1]).

Bounded memory: at most ``max_nodes`` nodes below the root; at the limit an iteration still
simulates and backs up, it only stops growing the tree.

Parameters: one :class:`SearchParams`, validated once, shared with the compiled kernel
(:class:`~rta_sdk._planning.kernel.KernelSearch`), so both searches take the same defaults.

Anytime: the budget in milliseconds is turned into a deadline once; the deadline and the
cancel flag are checked before every iteration, and the best answer so far is returned
with the iteration count, elapsed time and why the search stopped.
"""

from __future__ import annotations

import gc
import math
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING, Generic, Literal, Protocol, TypedDict, TypeVar

import numpy as np

from .._clock import SYSTEM_CLOCK, Clock, Deadline
from .._errors import ConfigError, PlannerError

if TYPE_CHECKING:
    from typing import Unpack  # 3.11+, for type checkers only

S = TypeVar("S", bound=Hashable)
A = TypeVar("A")
S_co = TypeVar("S_co", covariant=True)


@dataclass(frozen=True, slots=True)
class Transition(Generic[S_co]):
    next_state: S_co
    reward: float
    duration_s: float
    terminal: bool


class SMDP(Protocol[S, A]):
    """A generative semi-Markov decision process."""

    def actions(self, state: S) -> Sequence[A]: ...

    def step(self, state: S, action: A, rng: np.random.Generator) -> Transition[S]: ...


class Cancel(Protocol):
    def is_set(self) -> bool: ...


@dataclass(frozen=True, slots=True)
class SearchResult(Generic[A]):
    action: A
    actions: tuple[A, ...]
    policy: tuple[float, ...]  # N(s,a) / N(s)
    q_values: tuple[float, ...]
    visits: tuple[int, ...]
    iterations: int  # in this call
    total_iterations: int  # at the root, including reused subtree visits
    elapsed_ms: float
    stopped: str  # "budget" | "iterations" | "cancelled"


def check_run_limits(budget_ms: float | None, max_iterations: int | None,
                     cancel: object | None) -> None:
    """What bounds one ``run`` of a search (the interpreted one and the kernel alike): a
    budget [ms] > 0, an iteration count >= 1 or a cancel callable, at least one of them."""
    if budget_ms is None and max_iterations is None and cancel is None:
        raise PlannerError("search needs budget_ms, max_iterations or cancel")
    if budget_ms is not None and not budget_ms > 0:
        raise PlannerError(f"budget_ms: must be > 0, got {budget_ms}")
    if max_iterations is not None and max_iterations < 1:
        raise PlannerError(f"max_iterations: must be >= 1, got {max_iterations}")


@dataclass(frozen=True, slots=True)
class SearchParams:
    """The search's parameters, for the interpreted search and the kernel alike.

    ``pause_gc``: pause Python's cyclic garbage collector while a search runs. Its full passes
    over a large tree of Python nodes take tens of milliseconds and can break a deadline, but
    pausing it is process-wide (every thread of the host application), so it is off unless
    the caller asks. The kernel keeps its tree in arrays and ignores it.
    """

    c_uct: float = math.sqrt(2.0)
    gamma: float = 0.9
    max_depth: int = 16
    time_discount_tau_s: float | None = None
    normalise: Literal["minmax", "none"] = "minmax"
    max_nodes: int = 100_000
    pause_gc: bool = False

    def __post_init__(self) -> None:
        errs = []
        if self.normalise not in NORMALISATIONS:
            errs.append(f"normalise: {self.normalise!r} is not one of {list(NORMALISATIONS)}")
        if not self.c_uct >= 0:
            errs.append(f"c_uct: must be >= 0, got {self.c_uct}")
        if not 0 < self.gamma <= 1:
            errs.append(f"gamma: must be in (0, 1], got {self.gamma}")
        if self.max_depth < 1:
            errs.append(f"max_depth: must be >= 1, got {self.max_depth}")
        if self.time_discount_tau_s is not None and not self.time_discount_tau_s > 0:
            errs.append(f"time_discount_tau_s: must be > 0, got {self.time_discount_tau_s}")
        if self.max_nodes < 1:
            errs.append(f"max_nodes: must be >= 1, got {self.max_nodes}")
        if errs:
            raise ConfigError("; ".join(errs))

    @classmethod
    def resolve(cls, params: SearchParams | None, overrides: SearchOverrides) -> SearchParams:
        """``params`` (default: the defaults) with keyword ``overrides`` applied."""
        base = params if params is not None else cls()
        if not overrides:
            return base
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ConfigError(f"unknown search parameter(s) {unknown}; allowed: {sorted(known)}")
        return replace(base, **overrides)


class SearchOverrides(TypedDict, total=False):
    """Keyword overrides of :class:`SearchParams` (``MCTS(model, gamma=0.95)``)."""

    c_uct: float
    gamma: float
    max_depth: int
    time_discount_tau_s: float | None
    normalise: Literal["minmax", "none"]
    max_nodes: int
    pause_gc: bool


class _Node:
    __slots__ = ("actions", "children", "n", "n_a", "q_a", "size")

    def __init__(self, actions: Sequence[object]) -> None:
        self.actions = tuple(actions)
        k = len(self.actions)
        self.n = 0
        self.n_a = [0] * k
        self.q_a = [0.0] * k
        self.size = 1  # nodes in this subtree
        self.children: dict[tuple[int, Hashable], _Node] = {}


NORMALISATIONS = ("minmax", "none")


RolloutPolicy = Callable[[S, Sequence[A], np.random.Generator], A]


class MCTS(Generic[S, A]):
    """UCT search; ``search`` for one-shot use, ``set_root`` + ``run`` for time-sliced use."""

    def __init__(
        self,
        model: SMDP[S, A],
        params: SearchParams | None = None,
        *,
        seed: int = 0,
        clock: Clock = SYSTEM_CLOCK,
        rollout: RolloutPolicy[S, A] | None = None,
        key: Callable[[S], Hashable] | None = None,
        **overrides: Unpack[SearchOverrides],
    ) -> None:
        p = SearchParams.resolve(params, overrides)
        self.params = p
        self.model = model
        self.c_uct = p.c_uct
        self.gamma = p.gamma
        self.max_depth = p.max_depth
        self.clock = clock
        self.rng = np.random.default_rng(seed)
        self._rollout = rollout
        self._tau = p.time_discount_tau_s
        self._key: Callable[[S], Hashable] = key if key is not None else (lambda s: s)
        self._root: _Node | None = None
        self._root_state: S | None = None
        self.normalise = p.normalise
        self.max_nodes = p.max_nodes
        self._qmin = math.inf
        self._qmax = -math.inf

    @property
    def tree_size(self) -> int:
        """Nodes in the tree below (and including) the root."""
        return 0 if self._root is None else self._root.size

    # -- time-sliced interface ------------------------------------------------------------
    def set_root(self, state: S, actions: Sequence[A] | None = None) -> bool:
        """Make ``state`` the root; reuse the subtree when it is a child of the old root.

        Returns True when a subtree was reused.
        """
        acts = tuple(actions) if actions is not None else tuple(self.model.actions(state))
        if not acts:
            raise PlannerError("root state has no actions")
        reused = False
        new: _Node | None = None
        if self._root is not None:
            k = self._key(state)
            for (_, ck), child in self._root.children.items():
                # the same key can follow several actions: keep the most-visited subtree
                if ck == k and child.actions == acts and (new is None or child.n > new.n):
                    new, reused = child, True
        if new is None:
            new = _Node(acts)
            # a fresh tree: the value range starts again (a reused one keeps its range)
            self._qmin, self._qmax = math.inf, -math.inf
        self._root = new
        self._root_state = state
        return reused

    def run(
        self,
        *,
        budget_ms: float | None = None,
        max_iterations: int | None = None,
        cancel: Cancel | None = None,
    ) -> SearchResult[A]:
        check_run_limits(budget_ms, max_iterations, cancel)
        root, state = self._root, self._root_state
        if root is None or state is None:
            raise PlannerError("run() before set_root()")
        clock = self.clock
        dl = Deadline(clock, budget_ms)
        start, deadline = dl.start_ns, dl.end_ns
        it = 0
        stopped = "iterations"
        # the cyclic garbage collector's full passes over a large tree take tens of ms; tree
        # nodes hold no cycles, so a caller may pause it for the search (SearchParams.pause_gc)
        pause = self.params.pause_gc and gc.isenabled()
        if pause:
            gc.disable()
        try:
            it, stopped = self._loop(root, state, deadline, max_iterations, cancel)
        finally:
            if pause:
                gc.enable()
        elapsed = (clock.now_ns() - start) / 1e6
        return self._result(root, it, elapsed, stopped)

    def _loop(
        self,
        root: _Node,
        state: S,
        deadline: int | None,
        max_iterations: int | None,
        cancel: Cancel | None,
    ) -> tuple[int, str]:
        clock = self.clock
        it = 0
        stopped = "iterations"
        while True:
            if cancel is not None and cancel.is_set():
                stopped = "cancelled"
                break
            if max_iterations is not None and it >= max_iterations:
                stopped = "iterations"
                break
            if deadline is not None and it > 0 and clock.now_ns() >= deadline:
                stopped = "budget"
                break
            self._iterate(root, state)
            it += 1
        return it, stopped

    def search(
        self,
        root: S,
        *,
        budget_ms: float | None = None,
        max_iterations: int | None = None,
        cancel: Cancel | None = None,
        actions: Sequence[A] | None = None,
    ) -> SearchResult[A]:
        """One-shot search from a fresh tree."""
        self._root = None
        self.set_root(root, actions)
        return self.run(budget_ms=budget_ms, max_iterations=max_iterations, cancel=cancel)

    # -- internals ------------------------------------------------------------------------
    def _result(self, root: _Node, it: int, elapsed: float, stopped: str) -> SearchResult[A]:
        n = max(root.n, 1)
        best = max(range(len(root.actions)), key=lambda i: (root.n_a[i], root.q_a[i], -i))
        acts: tuple[A, ...] = root.actions  # type: ignore[assignment]
        return SearchResult(
            action=acts[best],
            actions=acts,
            policy=tuple(c / n for c in root.n_a),
            q_values=tuple(root.q_a),
            visits=tuple(root.n_a),
            iterations=it,
            total_iterations=root.n,
            elapsed_ms=elapsed,
            stopped=stopped,
        )

    def _discount(self, duration_s: float) -> float:
        if self._tau is None:
            return self.gamma
        return float(self.gamma ** (duration_s / self._tau))

    def _select(self, node: _Node) -> int:
        n_a = node.n_a
        for i, cnt in enumerate(n_a):
            if cnt == 0:
                return i
        log_n = math.log(node.n)
        c = self.c_uct
        q = node.q_a
        best_i, best_v = 0, -math.inf
        if self.normalise == "none":
            for i, ni in enumerate(n_a):
                v = q[i] + c * math.sqrt(log_n / ni)
                if v > best_v:
                    best_i, best_v = i, v
            return best_i
        lo = self._qmin
        span = self._qmax - lo
        for i, ni in enumerate(n_a):
            # Q normalised to [0, 1] by the tree's value range (0 while all values agree)
            v = ((q[i] - lo) / span if span > 0 else 0.0) + c * math.sqrt(log_n / ni)
            if v > best_v:
                best_i, best_v = i, v
        return best_i

    def _iterate(self, root: _Node, root_state: S) -> None:
        model, rng, key = self.model, self.rng, self._key
        path: list[tuple[_Node, int, float, float]] = []
        node, state = root, root_state
        tail = 0.0
        depth = 0
        grown = False
        while depth < self.max_depth:
            i = self._select(node)
            tr = model.step(state, node.actions[i], rng)  # type: ignore[arg-type]
            path.append((node, i, tr.reward, self._discount(tr.duration_s)))
            depth += 1
            if tr.terminal:
                break
            state = tr.next_state
            ck = (i, key(state))
            child = node.children.get(ck)
            if child is None:
                tail = self._rollout_value(state, depth)
                if root.size < self.max_nodes:
                    child = _Node(model.actions(state))
                    node.children[ck] = child
                    path.append((child, -1, 0.0, 1.0))
                    grown = True
                break
            node = child
        g = tail
        lo, hi = self._qmin, self._qmax
        for nd, i, r, disc in reversed(path):
            if i < 0:
                nd.n += 1
                continue
            g = r + disc * g
            nd.n += 1
            nd.n_a[i] += 1
            q = nd.q_a[i] + (g - nd.q_a[i]) / nd.n_a[i]
            nd.q_a[i] = q
            if q < lo:
                lo = q
            if q > hi:
                hi = q
            if grown:
                nd.size += 1
        self._qmin, self._qmax = lo, hi

    def _rollout_value(self, state: S, depth: int) -> float:
        model, rng = self.model, self.rng
        fast = getattr(model, "rollout", None)
        if self._rollout is None and fast is not None:
            # the model's own loop for the random default policy (same transitions)
            return float(fast(state, depth, self.max_depth, self.gamma, self._tau, rng))
        total: float = 0.0
        disc: float = 1.0
        while depth < self.max_depth:
            acts = model.actions(state)
            if self._rollout is not None:
                a = self._rollout(state, acts, rng)
            else:
                a = acts[int(rng.integers(len(acts)))]
            tr = model.step(state, a, rng)
            total += disc * tr.reward
            disc *= self._discount(tr.duration_s)
            depth += 1
            if tr.terminal:
                break
            state = tr.next_state
        return total
