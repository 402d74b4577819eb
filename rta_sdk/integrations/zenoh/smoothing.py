"""Rate and rate-change limits on the forwarded command at a switch (``[smoothing]``).

At a switch the output jumps from one controller's command to the other's. With
``[smoothing]`` configured, each named number of the forwarded command (``accel_mps2`` in
a JSON command, ``linear.x`` in a ROS 2 Twist) moves from the value last published towards
the new controller's value no faster than ``max_rate`` [units/s], and, when
``max_rate_change`` > 0, with its rate changing no faster than that [units/s^2] (for an
acceleration command: a jerk limit, as Autoware's vehicle command gate applies). It lasts
until every field has caught up with the raw command, or ``window_s`` after the switch,
whichever comes first; then the raw command passes unchanged. Off by default.

What is never smoothed: the fallback payload (a stop); a switch whose decision carries an
emergency control action (the envelope's braking), or that the lock (an e-stop) forces; with
``switches = "reverse"`` (the default) a forward switch (the safety controller's command goes
out at once: smoothing it would delay a stop). A command without a named field, or with a
non-number there, passes raw (counted).

The tracker of one number, with rate bound R and rate-change bound A, at time t after the
last output y with rate v, towards the raw value x:

    u = clip((x - y) / dt, -R, R)                     rate needed, within the rate bound
    u = clip(u, -sqrt(2 A |x - y|), +sqrt(2 A |x - y|))   slow enough to stop at x (A > 0)
    u = clip(u, v - A dt, v + A dt)                   the rate changes by at most A dt
    y <- y + u dt,  v <- u

so |dy/dt| <= R always and |dv/dt| <= A when A > 0 (tests/test_smoothing.py checks both on
random command sequences, and hand-computed steps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal


@dataclass(frozen=True, slots=True)
class SmoothField:
    """One number of the command: a dotted path, its rate bound and rate-change bound."""

    path: str
    max_rate: float  # [units/s], > 0
    max_rate_change: float = 0.0  # [units/s^2]; 0: no bound on the rate's change


@dataclass(frozen=True, slots=True)
class SmoothingConfig:
    fields: list[SmoothField] = field(default_factory=list)  # empty: off
    window_s: float = 2.0  # the longest a smoothing lasts after a switch [s]
    switches: Literal["reverse", "all"] = "reverse"  # which switches are smoothed


def smoothing_problems(cfg: SmoothingConfig) -> list[str]:
    """What is wrong with ``[smoothing]`` (each with its key path)."""
    errs: list[str] = []
    seen: set[str] = set()
    for i, f in enumerate(cfg.fields):
        where = f"smoothing.fields[{i}]"
        parts = f.path.split(".")
        if not f.path or not all(p.isidentifier() for p in parts):
            errs.append(f"{where}.path: {f.path!r} is not a dotted field path (e.g. "
                        "'accel_mps2' or 'linear.x')")
        if f.path in seen:
            errs.append(f"{where}.path: {f.path!r} is named twice")
        seen.add(f.path)
        if not 0 < f.max_rate <= 1e6:  # NaN fails too
            errs.append(f"{where}.max_rate: must be in (0, 1e6], got {f.max_rate!r}")
        if not 0 <= f.max_rate_change <= 1e6:
            errs.append(f"{where}.max_rate_change: must be in [0, 1e6] (0: none), got "
                        f"{f.max_rate_change!r}")
    if not 0 < cfg.window_s <= 60:
        errs.append(f"smoothing.window_s: must be in (0, 60], got {cfg.window_s!r}")
    return errs


class Limiter:
    """One number's tracker (see the module's equations)."""

    __slots__ = ("max_change", "max_rate", "rate", "t_s", "y")

    def __init__(self, max_rate: float, max_change: float = 0.0) -> None:
        self.max_rate = max_rate
        self.max_change = max_change
        self.y = 0.0
        self.rate = 0.0
        self.t_s = 0.0

    def start(self, y0: float, t_s: float) -> None:
        """From the value last published, at rest."""
        self.y, self.rate, self.t_s = float(y0), 0.0, t_s

    def step(self, x: float, t_s: float) -> float:
        """The output at ``t_s`` towards the raw value ``x`` (the last one again when no
        time has passed)."""
        dt = t_s - self.t_s
        if not dt > 0:
            return self.y
        e = x - self.y
        r, a = self.max_rate, self.max_change
        u = min(max(e / dt, -r), r)
        if a > 0:
            stop = math.sqrt(2.0 * a * abs(e))
            u = min(max(u, -stop), stop)
            u = min(max(u, self.rate - a * dt), self.rate + a * dt)
        self.y += u * dt
        self.rate = u
        self.t_s = t_s
        return self.y


class Smoother:
    """The bridge's smoothing: started at a switch from the values last published, stepped
    with each command forwarded by the new controller, ended when every field has caught up
    or the window is over."""

    def __init__(self, cfg: SmoothingConfig) -> None:
        self.cfg = cfg
        self.paths = tuple(f.path for f in cfg.fields)
        self._lims = [Limiter(f.max_rate, f.max_rate_change) for f in cfg.fields]
        self.target: str | None = None  # the controller whose commands are being smoothed
        self._until_s = 0.0
        self.last_out: list[float] | None = None  # the numbers of the last output

    @property
    def enabled(self) -> bool:
        return bool(self.paths)

    @property
    def active(self) -> bool:
        return self.target is not None

    def wants(self, reverse: bool, emergency: bool) -> bool:
        """Is a switch of this kind smoothed?"""
        return (self.enabled and not emergency
                and (reverse or self.cfg.switches == "all"))

    def start(self, target: str, t_s: float) -> bool:
        """A switch to ``target``: smooth from the last output (nothing to smooth from when
        the last output was the fallback or had none of the fields)."""
        if self.last_out is None:
            self.stop()
            return False
        for lim, y0 in zip(self._lims, self.last_out, strict=True):
            lim.start(y0, t_s)
        self.target, self._until_s = target, t_s + self.cfg.window_s
        return True

    def stop(self) -> None:
        self.target = None

    def step(self, raw: list[float], t_s: float) -> list[float] | None:
        """The smoothed numbers for the raw ones at ``t_s``; None once smoothing is over
        (caught up, or past the window): the raw command then goes out."""
        if self.target is None:
            return None
        if t_s >= self._until_s:
            self.stop()
            return None
        out = [lim.step(x, t_s) for lim, x in zip(self._lims, raw, strict=True)]
        if all(abs(y - x) <= 1e-9 * max(1.0, abs(x)) for y, x in zip(out, raw, strict=True)):
            self.stop()
            return None
        return out
