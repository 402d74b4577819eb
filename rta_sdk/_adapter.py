"""The loop every adapter runs, as hooks (python-can's ``BusABC.recv`` -> ``_recv_internal``
is the model): a base that does the work, transports that fill in what only they know.

One step of an adapter is always the same three stages::

    observation = compose(t_s)            # hook: the latest inputs as an Observation,
                                          #   or a string saying why there is none
    decision = arbiter.step(observation)  # or arbiter.fail_closed(...) for that string
    publish(decision)                     # hook: forward the commands, tell the vehicle

A composition that raises or has nothing to decide on never skips the step: it fails
closed through the arbiter (``Arbiter.fail_closed``), so the decision is recorded and
counted in one place, the arbiter's. A publication that raises is counted in
:attr:`AdapterLoop.errors` and never raised.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import Counter, deque
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, NamedTuple

from ._errors import PLUGIN_FAULTS
from ._kinematics import EgoState, TrackedObject
from ._types import Decision, Observation, Reason, Verdict

if TYPE_CHECKING:
    from ._arbiter import Arbiter


class AdapterLoop(ABC):
    """Base of an adapter: owns the arbiter, the last decision and the loop's counters.

    Subclasses implement :meth:`compose` and :meth:`publish` (and :meth:`samples` where an
    in-process monitor bank wants frames); callers call :meth:`step_once`.
    """

    def __init__(self, arbiter: Arbiter) -> None:
        self.arbiter = arbiter
        self.decision: Decision | None = None
        self.loop_counts: Counter[str] = Counter()
        self.errors: deque[str] = deque(maxlen=8)

    @abstractmethod
    def compose(self, t_s: float) -> Observation | Mapping[str, Any] | str:
        """The observation of this step from the latest inputs, or why there is none (the
        step then fails closed with it as the detail)."""

    @abstractmethod
    def publish(self, decision: Decision) -> None:
        """Act on the decision: forward the commands of ``decision.controller`` (or the
        fallback), send the decision on."""

    def samples(self) -> Mapping[str, Any] | None:
        """Samples for the arbiter's in-process monitor bank (None: none)."""
        return None

    def step_once(self, t_s: float) -> Decision:
        """Compose, decide, publish. Never raises."""
        try:
            obs = self.compose(t_s)
        except PLUGIN_FAULTS as exc:  # an adapter's bug (sys.exit too) must not skip the step
            obs = f"compose: {type(exc).__name__}: {str(exc)[:200]}"
            self.errors.append(obs)
        if isinstance(obs, str):
            d = self.arbiter.fail_closed(Reason.STALE_INPUT, obs, t_s=t_s)
        else:
            try:
                samples = self.samples()
                d = self.arbiter.step(obs) if samples is None else self.arbiter.step(obs, samples)
            except PLUGIN_FAULTS as exc:  # step() never raises; if it ever did: fail closed
                self.errors.append(f"arbiter: {type(exc).__name__}: {str(exc)[:200]}")
                d = self.arbiter.fail_closed(Reason.INTERNAL_FAULT, repr(exc)[:200], t_s=t_s)
        self.decision = d
        self.loop_counts["steps"] += 1
        try:
            self.publish(d)
        except PLUGIN_FAULTS as exc:  # a closed session, a full bus: counted, never raised
            self.loop_counts["publish-failed"] += 1
            self.errors.append(f"publish: {type(exc).__name__}: {str(exc)[:200]}")
        return d


class InboundObservation(NamedTuple):
    """An observation as a transport's decoder hands it to an adapter's loop, every field
    checked: its sequence state (``seq``, the sender's ``stamp_ns`` and ``session``), speed
    [m/s], the schema's features, monitor verdicts by name, the sender's time ``t_s`` [s]
    (informational), the route position, the sender's own input ages [ms], and the envelope's
    kinematics. A NamedTuple, not a frozen dataclass: as immutable, and built in a seventh of
    the time on the hot path."""

    seq: int
    stamp_ns: int
    session: str | None
    speed_mps: float
    features: dict[str, float]
    monitors: dict[str, Verdict]
    t_s: float | None = None
    segment: int | None = None
    segment_remaining_m: float | None = None
    input_ages_ms: dict[str, float] | None = None
    ego: EgoState | None = None
    objects: tuple[TrackedObject, ...] | None = None


class CommandTracker:
    """When each controller's latest command arrived [ns] and how old it may be: the
    freshness every adapter needs of the commands it forwards."""

    __slots__ = ("_last", "max_age_ns")

    def __init__(self, max_age_ms: Mapping[str, float]) -> None:
        self.max_age_ns = {c: int(ms * 1e6) for c, ms in max_age_ms.items()}
        self._last: dict[str, int] = {}

    def seen(self, controller: str, rx_ns: int) -> None:
        if rx_ns >= self._last.get(controller, -(1 << 62)):
            self._last[controller] = rx_ns

    def age_ns(self, controller: str, now_ns: int) -> int | None:
        """How old its latest command is [ns]; None when none came yet."""
        t = self._last.get(controller)
        return None if t is None else now_ns - t

    def fresh(self, controller: str, now_ns: int) -> bool:
        age = self.age_ns(controller, now_ns)
        return age is not None and age <= self.max_age_ns[controller]
