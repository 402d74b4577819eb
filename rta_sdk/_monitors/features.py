"""Feature-based out-of-distribution monitor on camera frames (issue 33).

Two non-conformity scores per frame, each calibrated by inductive conformal prediction, the
smaller p-value (Bonferroni: ``min(1, 2 min(p_f, p_s))``) through the same martingale and
CUSUM as the VAE detector (:mod:`rta_sdk._monitors.ood`):

- **features**: the frame, resized to the backbone's input, through an ImageNet-pretrained
  EfficientNet-Lite0 (``ood_backbone.onnx``, exported once by ``rta train ood``) to its 1,280
  globally pooled features; the score is the cosine distance to the nearest of the training
  frames' features (``ood_features_bank.npy``, unit vectors): ``d = 1 - max_j <f, b_j>``
  (mean of the ``k`` nearest when k > 1). Semantic features tell a new scene layout or another
  domain, and are built to ignore lighting and weather;
- **statistics**: :func:`image_statistics` (brightness, contrast, channel means, saturation,
  sharpness, dark and bright shares, percentiles, the dark channel), standardised by the
  training frames' median and scaled MAD, ``z_i = (s_i - median_i) / (1.4826 MAD_i)``, and
  scored as the Mahalanobis distance ``sqrt(z P z^T)`` with ``P`` the inverse of their
  shrunk covariance (:func:`fit_stats_model`): darkening, fog, noise and blur move these
  even when the scene is a known one.

Calibration scores come from the training frames themselves, each block of consecutive frames
scored against a bank without that block and its neighbours (``guard`` frames): the distance
of a stretch never seen, not of a near-duplicate (``rta train ood``; docs/monitors.md).

Per frame there is one combined p-value, so the martingale is the power martingale of that
p-value, ``log M = log eps + (eps - 1) log p``, and the detector a CUSUM with forgetting
``S = max(0, lambda S + log M)`` (:data:`FEATURE_OOD_CONFIG`: eps 0.5, lambda 0.5, alarm at
S > 1.6: two frames at the p-value floor of ~100 calibration scores alarm, a run of mildly
unusual frames does not; chosen by benchmarks/eval_ood_features.py).

The runtime is numpy and onnxruntime; torch is needed only to export the backbone.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._artifacts import ModelSet
from .._errors import ConfigError, ModelLoadError
from .._types import Assessment
from .image import MAX_FRAME_PIXELS
from .ood import (
    Conformal,
    MartingaleDetector,
    OodConfig,
    OodDetector,
    OodStep,
    assessment_of,
    ood_config,
)

ENTRY = "ood_features"
STATISTICS = (
    "luma_mean",
    "luma_std",
    "red_mean",
    "green_mean",
    "blue_mean",
    "saturation_mean",
    "log_laplacian",
    "dark_share",
    "bright_share",
    "luma_p5",
    "luma_p95",
    "dark_channel_p5",
    "dark_channel_mean",
    "bright_channel_p95",
)
# the detector on the one combined p-value per frame (see the module docstring)
FEATURE_OOD_CONFIG = OodConfig(
    martingale="power", power_eps=0.5, cusum_sigma=0.0, cusum_tau=1.6, cusum_forget=0.5
)
# a MAD below this share of the median (or 1e-6) is raised to it: a statistic that did not
# vary over the training frames does not make every later frame infinitely unusual
MAD_FLOOR = 1e-3
# covariance shrinkage of the statistics' Mahalanobis score (benchmarks/eval_ood_features.py)
STATS_SHRINK = 0.2


def as_rgb(frame: Any) -> np.ndarray:
    """An H x W x 3 uint8 view of ``frame`` (extra channels dropped), or ValueError."""
    a = np.asarray(frame)
    if a.ndim != 3 or a.shape[2] < 3:
        raise ValueError(f"expected an H x W x 3 image, got shape {a.shape}")
    if a.shape[0] * a.shape[1] > MAX_FRAME_PIXELS:
        raise ValueError(f"image of {a.shape[0]} x {a.shape[1]} exceeds {MAX_FRAME_PIXELS} pixels")
    if a.shape[0] < 4 or a.shape[1] < 4:
        raise ValueError(f"image of {a.shape[0]} x {a.shape[1]} is too small (4 x 4 at least)")
    if a.dtype != np.uint8:
        if not np.issubdtype(a.dtype, np.number) or not np.isfinite(a).all():
            raise ValueError("image values must be finite numbers")
        a = np.clip(a, 0, 255).astype(np.uint8)
    return a[:, :, :3]


def resize_bilinear(frame: Any, hw: tuple[int, int]) -> np.ndarray:
    """H x W x 3 uint8 -> 1 x 3 x h x w float32 in [0, 1], bilinear (pixel centres aligned,
    as ``torch.nn.functional.interpolate(align_corners=False)`` without antialiasing)."""
    a = as_rgb(frame).astype(np.float32) / 255.0
    h, w = hw
    H, W = a.shape[:2]
    ys = np.clip((np.arange(h) + 0.5) * H / h - 0.5, 0.0, H - 1)
    xs = np.clip((np.arange(w) + 0.5) * W / w - 0.5, 0.0, W - 1)
    y0 = np.floor(ys).astype(np.intp)
    x0 = np.floor(xs).astype(np.intp)
    y1 = np.minimum(y0 + 1, H - 1)
    x1 = np.minimum(x0 + 1, W - 1)
    wy = (ys - y0)[:, None, None].astype(np.float32)
    wx = (xs - x0)[None, :, None].astype(np.float32)
    top = a[y0][:, x0] * (1.0 - wx) + a[y0][:, x1] * wx
    bot = a[y1][:, x0] * (1.0 - wx) + a[y1][:, x1] * wx
    out = top * (1.0 - wy) + bot * wy
    return np.ascontiguousarray(out.transpose(2, 0, 1)[None], dtype=np.float32)


STATS_MAX_WIDTH = 128  # statistics on a block average no wider than this (speed)


def _block_mean(a: np.ndarray) -> np.ndarray:
    f = max(1, a.shape[1] // STATS_MAX_WIDTH)
    if f == 1:
        return a
    h, w = a.shape[0] // f, a.shape[1] // f
    out: np.ndarray = a[: h * f, : w * f].reshape(h, f, w, f, 3).mean(axis=(1, 3))
    return out


def _quantiles(x: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    """Order statistics at round(q (n - 1)) (np.partition: no full sort)."""
    idx = [round(q * (x.size - 1)) for q in qs]
    part = np.partition(x, idx)
    return [float(part[i]) for i in idx]


def image_statistics(frame: Any) -> np.ndarray:
    """The low-level statistics of a frame (block-averaged to at most
    :data:`STATS_MAX_WIDTH` pixels wide), in :data:`STATISTICS` order (values in [0, 1]
    except the log sharpness): luma = channel mean; saturation = (max - min) / max per pixel;
    sharpness = mean |4-neighbour Laplacian| of the luma; dark / bright share = luma below
    0.1 / above 0.9; the dark channel is the per-pixel minimum over R, G, B (fog lifts it)."""
    a = _block_mean(as_rgb(frame).astype(np.float32) / 255.0)
    g = a.mean(axis=2)
    lap = np.abs(4.0 * g[1:-1, 1:-1] - g[:-2, 1:-1] - g[2:, 1:-1] - g[1:-1, :-2] - g[1:-1, 2:])
    hi = a.max(axis=2)
    lo = a.min(axis=2)
    sat = (hi - lo) / (hi + 1e-3)
    rgb = a.reshape(-1, 3).mean(axis=0)
    p_g = _quantiles(g.ravel(), (0.05, 0.95))
    p_lo = _quantiles(lo.ravel(), (0.05,))
    p_hi = _quantiles(hi.ravel(), (0.95,))
    return np.array(
        [
            g.mean(),
            g.std(),
            rgb[0],
            rgb[1],
            rgb[2],
            sat.mean(),
            math.log(float(lap.mean()) + 1e-4),
            (g < 0.1).mean(),
            (g > 0.9).mean(),
            p_g[0],
            p_g[1],
            p_lo[0],
            lo.mean(),
            p_hi[0],
        ],
        dtype=np.float64,
    )


def unit_rows(x: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (a zero row stays zero)."""
    x = np.asarray(x, dtype=np.float32)
    n = np.linalg.norm(x, axis=1, keepdims=True)
    out: np.ndarray = x / np.maximum(n, 1e-12)
    return out


def knn_distance(bank: np.ndarray, queries: np.ndarray, k: int = 1) -> np.ndarray:
    """Cosine distance of each query row to its ``k`` nearest bank rows (mean), both sets of
    rows unit vectors: 1 - <q, b>."""
    d = 1.0 - unit_rows(queries) @ bank.T
    k = min(k, bank.shape[0])
    out: np.ndarray = np.sort(d, axis=1)[:, :k].mean(axis=1).astype(np.float64)
    return out


def robust_scale(stats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Median and scaled MAD (1.4826 MAD, floored: :data:`MAD_FLOOR`) per statistic."""
    med = np.median(stats, axis=0)
    mad = 1.4826 * np.median(np.abs(stats - med), axis=0)
    return med, np.maximum(mad, np.maximum(MAD_FLOOR * np.abs(med), 1e-6))


@dataclass(frozen=True, slots=True)
class StatsModel:
    """Where the training frames' statistics lie: robust centre and scale per statistic, and
    the precision matrix (inverse of the shrunk covariance) of the standardised statistics."""

    center: np.ndarray
    scale: np.ndarray
    precision: np.ndarray


def fit_stats_model(stats: np.ndarray, shrink: float = STATS_SHRINK) -> StatsModel:
    """z = (s - median) / scale; C = (1 - shrink) cov(z) + shrink (tr C / n) I; P = C^-1.
    Shrinkage keeps P well conditioned with few frames (14 statistics, ~100 frames)."""
    center, scale = robust_scale(stats)
    z = (stats - center) / scale
    c = np.atleast_2d(np.cov(z.T))
    n = c.shape[0]
    c = (1.0 - shrink) * c + shrink * (np.trace(c) / n) * np.eye(n)
    return StatsModel(center, scale, np.linalg.inv(c))


def stats_score(model: StatsModel, stats: np.ndarray) -> np.ndarray:
    """Mahalanobis distance of each row of statistics: sqrt(z P z^T), z standardised. Unlike
    the largest single z-score it sees a frame whose statistics are each plausible but not
    together (fog: brighter, flatter and a lifted dark channel at once)."""
    z = (np.atleast_2d(stats) - model.center) / model.scale
    out: np.ndarray = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", z, model.precision, z), 0.0))
    return out


def _floats(doc: Any, key: str, where: str, length: int | None = None) -> np.ndarray:
    v = doc.get(key) if isinstance(doc, dict) else None
    if not isinstance(v, list) or not v:
        raise ModelLoadError(f"{where}: {key!r} missing or empty")
    a = np.asarray(v, dtype=np.float64)
    if a.ndim != 1 or not np.isfinite(a).all():
        raise ModelLoadError(f"{where}: {key!r} must be a list of finite numbers")
    if length is not None and a.size != length:
        raise ModelLoadError(f"{where}: {key!r} has {a.size} values, expected {length}")
    return a


# which p-values the detector combines: both (None), or one alone (its index)
SCORE_USES: dict[str, int | None] = {"both": None, "features": 0, "statistics": 1}


class FeatureOodDetector:
    """Streaming feature-based OOD monitor: call :meth:`assess` on frames in order.

    Same surface as :class:`~rta_sdk._monitors.ood.OodDetector` (``scores``, ``p_values``,
    ``update``, ``assess``, ``reset``); the model set's ``ood_features`` entry names the
    backbone, the feature bank and the calibration, each with its sha256.
    """

    def __init__(
        self,
        models_dir: str | Path | None = None,
        cfg: OodConfig | None = None,
        component: str | None = None,
        model_set: str = "",
        scores: str = "both",
    ) -> None:
        """``scores``: "both" (the monitor), or "features" / "statistics" alone (the
        benchmark's ablation: that p-value alone, no Bonferroni factor)."""
        if scores not in SCORE_USES:
            raise ConfigError(f"ood scores = {scores!r}; allowed: {list(SCORE_USES)}")
        self.cfg = cfg or FEATURE_OOD_CONFIG
        self.component = component
        self._use = SCORE_USES[scores]
        models = ModelSet.locate(models_dir, model_set)
        spec = models.entry(ENTRY)
        where = f"{models.label}: {ENTRY!r} entry"
        try:
            self._sess = models.session(spec)
            bank = np.load(io.BytesIO(models.read_entry(spec["bank"])), allow_pickle=False)
            cal = json.loads(models.read_entry(spec["calibration"]).decode("utf-8"))
            self.shape = (int(spec["input_hw"][0]), int(spec["input_hw"][1]))
            self.k = int(cal.get("k", 1))
        except ModelLoadError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError, IndexError, OSError) as exc:
            raise ModelLoadError(f"{where} malformed ({type(exc).__name__}: {exc})") from exc
        if not (16 <= self.shape[0] <= 1024 and 16 <= self.shape[1] <= 1024):
            raise ModelLoadError(f"{where}: input_hw {list(self.shape)} outside 16..1024")
        if (
            not isinstance(bank, np.ndarray)
            or bank.ndim != 2
            or bank.shape[0] < 1
            or not np.issubdtype(bank.dtype, np.floating)
            or not np.isfinite(bank).all()
        ):
            raise ModelLoadError(f"{where}: the feature bank must be a finite 2-D float array")
        if not 1 <= self.k <= bank.shape[0]:
            raise ModelLoadError(f"{where}: k = {self.k} must be in 1..{bank.shape[0]}")
        n = len(STATISTICS)
        center = _floats(cal, "stats_center", where, n)
        scale = _floats(cal, "stats_scale", where, n)
        if (scale <= 0).any():
            raise ModelLoadError(f"{where}: 'stats_scale' must be > 0")
        prec = _floats(cal, "stats_precision", where, n * n).reshape(n, n)
        if not np.allclose(prec, prec.T, rtol=1e-6, atol=1e-9) or np.linalg.eigvalsh(
            prec
        ).min() <= 0.0:
            raise ModelLoadError(f"{where}: 'stats_precision' must be symmetric positive definite")
        self._stats_model = StatsModel(center, scale, prec)
        self._feat_cal = Conformal(_floats(cal, "feature_scores", where), self.cfg.tail)
        self._stats_cal = Conformal(_floats(cal, "stats_scores", where), self.cfg.tail)
        self._bank = unit_rows(bank)
        self._input = self._sess.get_inputs()[0].name
        outs = self._sess.get_outputs()
        dim = outs[0].shape[-1] if outs and outs[0].shape else None
        if isinstance(dim, int) and dim != self._bank.shape[1]:
            raise ModelLoadError(
                f"{where}: the backbone gives {dim} features, the bank has {self._bank.shape[1]}"
            )
        self._detector = MartingaleDetector(self.cfg)
        self.digest = str(spec["sha256"])

    @classmethod
    def from_options(
        cls,
        component: str | None = None,
        models_dir: str | None = None,
        model_set: str = "",
        **options: Any,
    ) -> FeatureOodDetector:
        """From config options: a models folder or shipped set, and :class:`OodConfig` fields
        over :data:`FEATURE_OOD_CONFIG`."""
        return cls(models_dir, ood_config(options, FEATURE_OOD_CONFIG), component, model_set)

    def reset(self) -> None:
        self._detector.reset()

    def features(self, frame: Any) -> np.ndarray:
        """The backbone's pooled features of ``frame`` (1 x D)."""
        (f,) = self._sess.run(None, {self._input: resize_bilinear(frame, self.shape)})
        return np.asarray(f, dtype=np.float32).reshape(1, -1)

    def scores(self, frame: Any) -> np.ndarray:
        """[feature score, statistics score] of one frame."""
        f = self.features(frame)
        fs = float(knn_distance(self._bank, f, self.k)[0])
        ss = float(stats_score(self._stats_model, image_statistics(frame))[0])
        return np.array([fs, ss])

    def p_values(self, scores: np.ndarray) -> np.ndarray:
        """Conformal p-values of [feature score, statistics score]."""
        pf = self._feat_cal.p_values(np.asarray(scores[:1], dtype=np.float64))
        ps = self._stats_cal.p_values(np.asarray(scores[1:2], dtype=np.float64))
        return np.concatenate([pf, ps])

    def update(self, frame: Any) -> OodStep:
        p = self.p_values(self.scores(frame))
        use = self._use
        # both: Bonferroni over the two p-values; one alone: its p-value as it is
        combined = min(1.0, 2.0 * float(p.min())) if use is None else float(p[use])
        st = self._detector.step_p(np.array([combined]))
        return OodStep(p, st.martingale, st.cusum, st.alarm)

    def assess(self, sample: Any, now_s: float) -> Assessment:
        return assessment_of(self.update(sample), self.cfg, self.component)


def ood_monitor(
    component: str | None = None,
    models_dir: str | None = None,
    model_set: str = "",
    method: str = "auto",
    **options: Any,
) -> FeatureOodDetector | OodDetector:
    """The ``ood`` monitor of a model set: ``method = "features"`` (this module), ``"vae"``
    (:class:`~rta_sdk._monitors.ood.OodDetector`) or ``"auto"`` (features when the set has an
    ``ood_features`` entry, else the VAE)."""
    if method not in ("auto", "features", "vae"):
        raise ConfigError(f"ood method = {method!r}; allowed: auto, features, vae")
    if method == "auto":
        models = ModelSet.locate(models_dir, model_set)
        method = "features" if isinstance(models.manifest.get(ENTRY), dict) else "vae"
    if method == "features":
        return FeatureOodDetector.from_options(component, models_dir, model_set, **options)
    return OodDetector.from_options(component, models_dir, model_set, **options)


__all__ = [
    "ENTRY",
    "FEATURE_OOD_CONFIG",
    "STATISTICS",
    "STATS_SHRINK",
    "FeatureOodDetector",
    "StatsModel",
    "fit_stats_model",
    "image_statistics",
    "knn_distance",
    "ood_monitor",
    "resize_bilinear",
    "robust_scale",
    "stats_score",
    "unit_rows",
]
