"""Pluggable safety-verification protocols (reachability, contracts, ...).

A check that returns CRITICAL forces the forward switch; one that raises or returns garbage
is a fault and fails closed (paper, section 3.1: the myopic selector accepts the verdicts of
safety-verification protocols).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from .types import Assessment, State


@runtime_checkable
class SafetyCheck(Protocol):
    @property
    def name(self) -> str: ...

    def check(self, state: State, now_s: float) -> Assessment: ...
