"""Kalman-filter sensor checks on redundant speed sources (extra ``kalman``: filterpy).

State x = [v, a] (speed [m/s], acceleration [m/s^2]), constant-acceleration model:
    x' = F x,  F = [[1, dt], [0, 1]],  Q = white-noise acceleration of variance ``q``.
Every source measures v with its own noise variance r (z = H x + w, H = [1, 0]). Each
measurement's normalised innovation squared NIS = y^2 / S (y = z - H x, S = H P H' + r) is
chi-square with one degree of freedom while the source is healthy:

- spike: one NIS above the chi-square gate (p = 0.999: 10.83); the sample is not fused;
- drift: the mean NIS over the last ``window`` samples above its own gate (chi-square with
  ``window`` dof at p = 0.999, divided by ``window``): a bias building up;
- stuck: the value has not changed for ``stuck_s`` while the fused speed moved by more
  than ``stuck_motion_mps``.

A faulty source is excluded from the fusion until it passes the gates again, so the fused
speed the arbiter gets follows the healthy sources.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import require
from ..types import Assessment, Verdict

CHI2_1_999 = 10.828


def chi2_gate(dof: int, p: float = 0.999) -> float:
    """Chi-square quantile (Wilson-Hilferty approximation; exact enough for gating)."""
    from statistics import NormalDist

    z = NormalDist().inv_cdf(p)
    k = float(dof)
    return k * (1.0 - 2.0 / (9.0 * k) + z * math.sqrt(2.0 / (9.0 * k))) ** 3


@dataclass(frozen=True, slots=True)
class SourceState:
    fault: str  # "" | "spike" | "drift" | "stuck"
    nis: float
    mean_nis: float


class SpeedEstimator:
    """Fuses redundant speed sources; flags stuck, drifting and spiking ones."""

    def __init__(
        self,
        sources: Sequence[str],
        *,
        r: Mapping[str, float] | float = 0.1,
        q: float = 6.0,
        window: int = 20,
        stuck_s: float = 1.0,
        stuck_motion_mps: float = 0.5,
    ) -> None:
        kf_mod = require("filterpy.kalman", "kalman")
        self.sources = tuple(sources)
        self._r = {s: float(r[s] if isinstance(r, Mapping) else r) for s in self.sources}
        self.q = q
        self.window = window
        self._gate_mean = chi2_gate(window) / window
        self.stuck_s = stuck_s
        self.stuck_motion = stuck_motion_mps
        kf = kf_mod.KalmanFilter(dim_x=2, dim_z=1)  # type: ignore[attr-defined]
        kf.x = np.zeros((2, 1))
        kf.P = np.diag([100.0, 10.0])
        kf.H = np.array([[1.0, 0.0]])
        self._kf = kf
        self._t: float | None = None
        self._nis: dict[str, deque[float]] = {s: deque(maxlen=window) for s in self.sources}
        self._last_val: dict[str, tuple[float, float, float]] = {}  # value, since t, v then
        self.state: dict[str, SourceState] = {s: SourceState("", 0.0, 0.0) for s in self.sources}

    @property
    def speed_mps(self) -> float:
        return float(self._kf.x[0, 0])

    @property
    def accel_mps2(self) -> float:
        return float(self._kf.x[1, 0])

    def reset(self) -> None:
        kf = self._kf
        kf.x = np.zeros((2, 1))
        kf.P = np.diag([100.0, 10.0])
        self._t = None
        for h in self._nis.values():
            h.clear()
        self._last_val.clear()
        self.state = {s: SourceState("", 0.0, 0.0) for s in self.sources}

    def _predict(self, t: float) -> None:
        kf = self._kf
        if self._t is None:
            self._t = t
            return
        dt = max(t - self._t, 0.0)
        self._t = t
        if dt <= 0:
            return
        kf.F = np.array([[1.0, dt], [0.0, 1.0]])
        # x = F x; P = F P F' + Q, Q for white-noise acceleration of variance q
        kf.Q = self.q * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        kf.predict()

    def update(self, t: float, measurements: Mapping[str, float]) -> dict[str, SourceState]:
        """Fuse the measurements taken at ``t`` [s] (speeds in m/s).

        Every source's NIS is taken against the same prediction; the healthy ones are then
        fused in one vector update (z = [z_i], H = [1, 0] per row, R = diag(r_i)).
        """
        self._predict(t)
        kf = self._kf
        first = not any(self._nis[s] for s in self.sources)
        v_pred = float(kf.x[0, 0])
        p00 = float(kf.P[0, 0])
        use: list[tuple[float, float]] = []
        for s, z in measurements.items():
            if s not in self._r or not math.isfinite(z):
                continue
            r = self._r[s]
            y = z - v_pred
            nis = y * y / (p00 + r)
            hist = self._nis[s]
            hist.append(min(nis, 1e6))
            mean = sum(hist) / len(hist)
            fault = ""
            if nis > CHI2_1_999 and not first:
                fault = "spike"
            elif len(hist) == hist.maxlen and mean > self._gate_mean:
                fault = "drift"
            lv = self._last_val.get(s)
            if lv is None or z != lv[0]:
                self._last_val[s] = (z, t, v_pred)
            elif t - lv[1] >= self.stuck_s and abs(v_pred - lv[2]) > self.stuck_motion:
                fault = "stuck"
            self.state[s] = SourceState(fault, nis, mean)
            use.append((z, r) if not fault else (math.nan, r))
        faulty = sum(1 for v in self.state.values() if v.fault)
        # faults are excluded from the fusion, unless most sources disagree with the filter:
        # then the filter, not the sources, has lost track, and re-synchronises on all
        resync = first or faulty > len(self.sources) // 2
        rows = (
            [(z, r) for z, r in use if not math.isnan(z)]
            if not resync
            else [
                (measurements[s], self._r[s])
                for s in measurements
                if s in self._r and math.isfinite(measurements[s])
            ]
        )
        if rows:
            zs = np.array([[z] for z, _ in rows])
            H = np.zeros((len(rows), 2))
            H[:, 0] = 1.0
            kf.update(zs, R=np.diag([r for _, r in rows]), H=H)
        return dict(self.state)

    def assess(self, sample: Mapping[str, Any], now_s: float) -> Assessment:
        """Monitor protocol: ``sample`` = {"t_s": t, "speeds": {source: m/s}}."""
        st = self.update(float(sample.get("t_s", now_s)), sample["speeds"])
        bad = {s: v.fault for s, v in st.items() if v.fault}
        healthy = len(self.sources) - len(bad)
        if healthy == 0:
            return Assessment(Verdict.CRITICAL, -1.0, f"no healthy speed source: {bad}")
        if bad:
            return Assessment(Verdict.WARNING, float(healthy), f"faulty speed sources: {bad}")
        return Assessment(Verdict.OK, float(healthy), f"fused speed {self.speed_mps:.2f} m/s")
