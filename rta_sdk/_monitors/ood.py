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

A CUSUM with forgetting (``cusum_forget`` lambda < 1: S = max(0, lambda S + log M - sigma))
bounds what a long run of mildly unusual frames can add up to, while one strongly shifted
frame still alarms at once.

The calibration file names its score: ``"mse"`` (the reconstruction error, the paper),
``"relative"`` (the error divided by the frame's own fine-detail energy, see
:func:`frame_complexity`, so that a busy scene is not unusual only for being busy) or
``"coarse"`` (the error between 8 x 8 block means of frame and reconstruction, the graph's
``coarse_scores`` output: the layout of the scene, not the detail a VAE never reconstructs).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .._artifacts import ModelSet
from .._errors import ConfigError, ModelLoadError
from .._types import Assessment, Verdict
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


SCORE_KINDS = ("mse", "relative", "coarse")
# added to the complexity in the relative score: a flat (black, grey) frame does not divide by 0
RELATIVE_FLOOR = 1e-4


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
    # lambda in S = max(0, lambda S + log M - sigma); 1 is Cai and Koutsoukos' CUSUM
    cusum_forget: float = 1.0
    threshold: float = 100.0  # the paper; the authors' code: 1e4
    seed: int = 0

    def __post_init__(self) -> None:
        if self.n_samples < 1:
            raise ConfigError(f"ood n_samples = {self.n_samples}: need at least 1")
        if not 0.0 < self.cusum_forget <= 1.0:
            raise ConfigError(f"ood cusum_forget = {self.cusum_forget}: must be in (0, 1]")
        if not 0.0 < self.power_eps < 1.0:
            raise ConfigError(f"ood power_eps = {self.power_eps}: must be in (0, 1)")
        if self.cusum_tau <= 0 or self.threshold <= 0:
            raise ConfigError("ood cusum_tau and threshold must be > 0")


@dataclass(frozen=True, slots=True)
class OodStep:
    p_values: np.ndarray
    martingale: float
    cusum: float
    alarm: bool


def ood_config(options: dict[str, Any], base: OodConfig | None = None) -> OodConfig:
    """``options`` (monitor config keys) over ``base`` (the defaults of :class:`OodConfig` if
    None); an unknown key is a :class:`ConfigError` naming the allowed ones."""
    known = {f.name for f in fields(OodConfig)}
    bad = sorted(set(options) - known)
    if bad:
        raise ConfigError(f"ood options {bad} unknown; allowed: {sorted(known)}")
    return replace(base, **options) if base is not None else OodConfig(**options)


def frame_complexity(x: np.ndarray) -> float:
    """Fine-detail energy of a preprocessed frame (1 x 3 x h x w): the mean squared difference
    to its 4 x 4 block average. A VAE reconstructs blurry, so its error grows with this."""
    _, c, h, w = x.shape
    hb, wb = h // 4, w // 4
    a = x[:, :, : hb * 4, : wb * 4].reshape(c, hb, 4, wb, 4)
    return float(((a - a.mean(axis=(2, 4), keepdims=True)) ** 2).mean())


def relative_scores(scores: np.ndarray, complexity: float) -> np.ndarray:
    out: np.ndarray = scores / (complexity + RELATIVE_FLOOR)
    return out


class Conformal:
    """Inductive conformal p-values of scores against sorted calibration scores (upper tail,
    or two-sided with ``tail = "two-sided"``)."""

    __slots__ = ("calibration", "tail")

    def __init__(self, calibration: np.ndarray, tail: str = "upper") -> None:
        self.calibration = np.sort(np.asarray(calibration, dtype=np.float64).ravel())
        self.tail = tail

    def p_values(self, scores: np.ndarray) -> np.ndarray:
        cal = self.calibration
        n = len(cal)
        ge = n - np.searchsorted(cal, scores, side="left")  # calibration scores >= s
        upper = (ge + 1.0) / (n + 1.0)
        if self.tail == "upper":
            return upper
        le = np.searchsorted(cal, scores, side="right")  # calibration scores <= s
        lower = (le + 1.0) / (n + 1.0)
        out: np.ndarray = np.minimum(1.0, 2.0 * np.minimum(upper, lower))
        return out


class MartingaleDetector:
    """A frame's p-values through the martingale (SMM or power) and the detector (CUSUM on
    log M, or a threshold on M); the state of a stream (S) lives here."""

    __slots__ = ("_s", "cfg")

    def __init__(self, cfg: OodConfig) -> None:
        self.cfg = cfg
        self._s = 0.0

    def reset(self) -> None:
        self._s = 0.0

    def step_p(self, p: np.ndarray) -> OodStep:
        cfg = self.cfg
        m = smm(p) if cfg.martingale == "smm" else power_martingale(p, cfg.power_eps)
        if cfg.detector == "cusum":
            log_m = math.log(max(m, 1e-300))
            self._s = max(0.0, cfg.cusum_forget * self._s + log_m - cfg.cusum_sigma)
            alarm = self._s > cfg.cusum_tau
            s_out = self._s
            if alarm:
                self._s = 0.0
        else:
            alarm = m > cfg.threshold
            s_out = 0.0
        return OodStep(p, m, s_out, alarm)


class ConformalCusum:
    """p-values against sorted calibration scores, a martingale per frame, CUSUM or threshold:
    :class:`Conformal` and :class:`MartingaleDetector` together (:class:`OodDetector` adds
    the model in front)."""

    __slots__ = ("_conformal", "_detector", "cfg")

    def __init__(self, calibration: np.ndarray, cfg: OodConfig) -> None:
        self.cfg = cfg
        self._conformal = Conformal(calibration, cfg.tail)
        self._detector = MartingaleDetector(cfg)

    @property
    def calibration(self) -> np.ndarray:
        return self._conformal.calibration

    def reset(self) -> None:
        self._detector.reset()

    def p_values(self, scores: np.ndarray) -> np.ndarray:
        return self._conformal.p_values(scores)

    def step(self, scores: np.ndarray) -> OodStep:
        return self._detector.step_p(self._conformal.p_values(scores))

    def step_p(self, p: np.ndarray) -> OodStep:
        """One frame's p-values (already computed) through the martingale and detector."""
        return self._detector.step_p(p)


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
            calibration = np.asarray(calib["scores"], dtype=np.float64).ravel()
            self.score_kind = str(calib.get("score", "mse"))  # older sets: the plain error
            self.shape = (int(spec["input_hw"][0]), int(spec["input_hw"][1]))
            self.latent = int(spec["latent"])
        except ModelLoadError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            raise ModelLoadError(
                f"{models.label}: malformed 'ood' manifest entry ({type(exc).__name__}: {exc})"
            ) from exc
        if calibration.size == 0 or not np.isfinite(calibration).all():
            raise ModelLoadError(f"{models.label}: OOD calibration scores empty or not finite")
        if self.score_kind not in SCORE_KINDS:
            raise ModelLoadError(
                f"{models.label}: OOD calibration score {self.score_kind!r} unknown "
                f"(known: {', '.join(SCORE_KINDS)})"
            )
        self._output = "coarse_scores" if self.score_kind == "coarse" else "scores"
        outputs = {o.name for o in self._sess.get_outputs()}
        if self._output not in outputs:
            raise ModelLoadError(
                f"{models.label}: the OOD graph has no {self._output!r} output, which its "
                f"calibration ({self.score_kind!r} scores) needs"
            )
        self._conformal = ConformalCusum(calibration, self.cfg)
        self._rng = np.random.default_rng(self.cfg.seed)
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
        return cls(models_dir, ood_config(options), component, model_set)

    @property
    def calibration(self) -> np.ndarray:
        return self._conformal.calibration

    def reset(self) -> None:
        self._conformal.reset()
        self._rng = np.random.default_rng(self.cfg.seed)

    def scores(self, frame: Any) -> np.ndarray:
        """The frame's nonconformity scores, one per sample, of the calibration's kind."""
        x = preprocess(frame, self.shape)
        eps = self._rng.standard_normal((self.cfg.n_samples, self.latent)).astype(np.float32)
        (s,) = self._sess.run([self._output], {"image": x, "noise": eps})
        raw = np.asarray(s, dtype=np.float64).ravel()
        return relative_scores(raw, frame_complexity(x)) if self.score_kind == "relative" else raw

    def p_values(self, scores: np.ndarray) -> np.ndarray:
        return self._conformal.p_values(scores)

    def update(self, frame: Any) -> OodStep:
        return self._conformal.step(self.scores(frame))

    def assess(self, sample: Any, now_s: float) -> Assessment:
        return assessment_of(self.update(sample), self.cfg, self.component)


def assessment_of(st: OodStep, cfg: OodConfig, component: str | None) -> Assessment:
    """A detector step as a monitor's assessment: CRITICAL on an alarm, WARNING past half
    the CUSUM threshold, the margin to the alarm (CUSUM units, or decades of M)."""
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
    return Assessment(v, float(margin), f"log M = {log_m:.1f}", component)
