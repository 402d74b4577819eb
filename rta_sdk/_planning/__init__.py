"""Reverse-switch planning.

:class:`Planner` is what the arbiter's non-myopic strategies call. It is time-sliced: the
arbiter calls :meth:`Planner.reset` at every decision event (which preempts any running
search and restarts from the new state) and then :meth:`Planner.think` with a small slice of
milliseconds after each forward decision, so the forward path never waits for planning.

The MCTS (:mod:`rta_sdk._planning.mcts`), the SMDP protocol and the Dynamic Simplex model
(:mod:`rta_sdk._planning.ds_model`) live in this package.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

from .._types import PlannerAdvice, State


@runtime_checkable
class Planner(Protocol):
    """A reverse-switch planner. Optionally it also has ``restart(seed)``, which
    ``Arbiter.reset`` calls at a new run (an episode) so that the run searches as a new
    planner seeded with ``seed`` would (None: its configured seed), and
    ``prefetch(root, budget_ms) -> bool``, which the arbiter calls while nothing is planned
    (after a step's decision, for at most ``planning.prefetch_ms``, and in
    ``Arbiter.think``) to prepare the next decision from ``root``; True: nothing left to
    prepare for that root."""

    def reset(self, root: State, candidates: Sequence[int]) -> None:
        """Start a new reverse decision at ``root``; ``candidates`` are controller indices."""
        ...

    def think(self, budget_ms: float) -> PlannerAdvice:
        """Search for at most ``budget_ms`` more and return the advice so far."""
        ...


__all__ = ["Planner"]
