"""Out-of-distribution detector on camera frames (Cai and Koutsoukos, as the paper uses it).

A VAE trained on nominal frames (``models/ood_vae.onnx``; noise is an input so that sampling
is reproducible) reconstructs each frame ``n_samples`` times (10); the reconstruction error of
each is a nonconformity score, turned into a p-value against the calibration scores
(inductive conformal anomaly detection, ``models/ood_calibration.json``). The p-values of one
frame build a martingale:

- simple mixture (SMM):  M = integral_0^1 prod_i eps * p_i^(eps - 1) d eps
- power, fixed eps:      M = prod_i eps * p_i^(eps - 1)

Detectors on M:
- stateful CUSUM (Cai):  S = max(0, S + log M - sigma); alarm when S > tau (sigma 10, tau 14),
  then S resets;
- stateless threshold:   alarm when M > threshold (the paper: 100; the authors' code: 1e4).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..artifacts import ModelSet
from ..errors import ModelLoadError
from ..types import Assessment, Verdict
from .image import MAX_FRAME_PIXELS

_EPS_GRID = np.linspace(0.0005, 0.9995, 1000)  # midpoint rule for the SMM integral


def smm(p: np.ndarray) -> float:
    """Simple-mixture martingale of one frame's p-values (midpoint rule over eps)."""
    logp = np.log(np.clip(p, 1e-12, 1.0)).sum()
    n = len(p)
    e = _EPS_GRID
    log_terms = n * np.log(e) + (e - 1.0) * logp
    m = log_terms.max()
    return float(math.exp(m) * np.exp(log_terms - m).mean())


def power_martingale(p: np.ndarray, eps: float = 0.5) -> float:
    return float(np.prod(eps * np.clip(p, 1e-12, 1.0) ** (eps - 1.0)))


@dataclass(frozen=True, slots=True)
class OodConfig:
    n_samples: int = 10
    # "upper": p-value of a large reconstruction error (Cai and Koutsoukos, the paper);
    # "two-sided": also of an unusually small one, which catches shifts that make frames
    # simpler to reconstruct (darkening, fog); see docs/monitors.md for the measurements
    tail: Literal["upper", "two-sided"] = "upper"
    martingale: Literal["smm", "power"] = "smm"
    power_eps: float = 0.5
    detector: Literal["cusum", "threshold"] = "cusum"
    cusum_sigma: float = 10.0
    cusum_tau: float = 14.0
    threshold: float = 100.0  # the paper; the authors' code: 1e4
    seed: int = 0


@dataclass(frozen=True, slots=True)
class OodStep:
    p_values: np.ndarray
    martingale: float
    cusum: float
    alarm: bool


def preprocess(frame: Any, shape: tuple[int, int]) -> np.ndarray:
    """H x W x 3 uint8 -> 1 x 3 x h x w float32 in [0, 1], by block averaging."""
    a = np.asarray(frame)
    if a.ndim != 3 or a.shape[2] < 3:
        raise ValueError(f"expected an H x W x 3 image, got shape {a.shape}")
    if a.shape[0] * a.shape[1] > MAX_FRAME_PIXELS:
        raise ValueError(f"image of {a.shape[0]} x {a.shape[1]} exceeds {MAX_FRAME_PIXELS} pixels")
    h, w = shape
    fy, fx = a.shape[0] // h, a.shape[1] // w
    if fy < 1 or fx < 1:
        raise ValueError(f"image {a.shape[:2]} smaller than the model input {shape}")
    a = a[: h * fy, : w * fx, :3].astype(np.float32) / 255.0
    a = a.reshape(h, fy, w, fx, 3).mean(axis=(1, 3))
    return np.ascontiguousarray(a.transpose(2, 0, 1)[None])


class OodDetector:
    """Streaming OOD monitor: call :meth:`assess` on frames in order."""

    def __init__(
        self,
        models_dir: str | Path | None = None,
        cfg: OodConfig | None = None,
        component: str | None = None,
        model_set: str = "",
    ) -> None:
        self.cfg = cfg or OodConfig()
        self.component = component
        models = ModelSet.locate(models_dir, model_set)
        spec = models.entry("ood")
        try:
            self._sess = models.session(spec)
            calib = json.loads(models.read_entry(spec["calibration"]).decode("utf-8"))
            self.calibration = np.sort(np.asarray(calib["scores"], dtype=np.float64).ravel())
            self.shape = (int(spec["input_hw"][0]), int(spec["input_hw"][1]))
            self.latent = int(spec["latent"])
        except ModelLoadError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            raise ModelLoadError(
                f"{models.label}: malformed 'ood' manifest entry ({type(exc).__name__}: {exc})"
            ) from exc
        if self.calibration.size == 0 or not np.isfinite(self.calibration).all():
            raise ModelLoadError(f"{models.label}: OOD calibration scores empty or not finite")
        self._rng = np.random.default_rng(self.cfg.seed)
        self._s = 0.0
        self.digest = str(spec["sha256"])

    @classmethod
    def from_options(
        cls,
        component: str | None = None,
        models_dir: str | None = None,
        model_set: str = "",
        **options: Any,
    ) -> OodDetector:
        """From config options: a models folder or shipped set, and :class:`OodConfig` fields."""
        return cls(models_dir, OodConfig(**options), component, model_set)

    def reset(self) -> None:
        self._s = 0.0
        self._rng = np.random.default_rng(self.cfg.seed)

    def scores(self, frame: Any) -> np.ndarray:
        x = preprocess(frame, self.shape)
        eps = self._rng.standard_normal((self.cfg.n_samples, self.latent)).astype(np.float32)
        (s,) = self._sess.run(["scores"], {"image": x, "noise": eps})
        return np.asarray(s, dtype=np.float64).ravel()

    def p_values(self, scores: np.ndarray) -> np.ndarray:
        cal = self.calibration
        n = len(cal)
        ge = n - np.searchsorted(cal, scores, side="left")  # calibration scores >= s
        upper = (ge + 1.0) / (n + 1.0)
        if self.cfg.tail == "upper":
            return upper
        le = np.searchsorted(cal, scores, side="right")  # calibration scores <= s
        lower = (le + 1.0) / (n + 1.0)
        out: np.ndarray = np.minimum(1.0, 2.0 * np.minimum(upper, lower))
        return out

    def update(self, frame: Any) -> OodStep:
        p = self.p_values(self.scores(frame))
        cfg = self.cfg
        m = smm(p) if cfg.martingale == "smm" else power_martingale(p, cfg.power_eps)
        if cfg.detector == "cusum":
            self._s = max(0.0, self._s + math.log(max(m, 1e-300)) - cfg.cusum_sigma)
            alarm = self._s > cfg.cusum_tau
            s_out = self._s
            if alarm:
                self._s = 0.0
        else:
            alarm = m > cfg.threshold
            s_out = 0.0
        return OodStep(p, m, s_out, alarm)

    def assess(self, sample: Any, now_s: float) -> Assessment:
        st = self.update(sample)
        cfg = self.cfg
        if cfg.detector == "cusum":
            margin = cfg.cusum_tau - st.cusum
        else:
            margin = math.log10(cfg.threshold) - math.log10(max(st.martingale, 1e-300))
        if st.alarm:
            v = Verdict.CRITICAL
        elif cfg.detector == "cusum" and st.cusum > 0.5 * cfg.cusum_tau:
            v = Verdict.WARNING
        else:
            v = Verdict.OK
        log_m = math.log(max(st.martingale, 1e-300))
        return Assessment(v, float(margin), f"log M = {log_m:.1f}", self.component)
