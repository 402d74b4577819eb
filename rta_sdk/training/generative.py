"""Fitting the generative models from data (extra ``train``: scipy comes with scikit-learn).

What the authors' data support, and what they do not (docs/models.md):

- weather transitions: the segment table holds independent runs on a grid, no sequences, so
  no transition can be estimated; the paper's neighbourhood walk (+-5 units per tau_q) is
  shipped and marked as a prior;
- traffic density: likewise no sequences; a +-1 walk per transition is the prior;
- permanent failure: no failure times exist; a Weibull prior is shipped, and
  :func:`fit_weibull` (maximum likelihood, right-censoring supported) is the fitting code,
  tested on synthetic failure times with known parameters;
- intermittent occlusion: ``occlusion.csv`` is fitted by least squares to
  p = base(scene) * exp(-min(w_a, 100 - w_b) / c), with the fit error reported;
- monitor-alarm durations and inter-arrival times: a documented parametric model until
  monitor logs exist.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..artifacts import sha256_file
from ..errors import require
from .data import DataError


def fit_weibull(times: np.ndarray, censored: np.ndarray | None = None) -> tuple[float, float]:
    """Maximum-likelihood Weibull (shape k, scale lambda) from failure times [s].

    ``censored[i]`` True means unit i was still working at ``times[i]`` (right-censored).
    Solves the profile-likelihood equation for k by Brent's method:
    sum(w_i t^k ln t)/sum(t^k) - 1/k - sum_{failed} ln t / r = 0, lambda = (sum t^k / r)^(1/k).
    """
    opt = require("scipy.optimize", "train")
    t = np.asarray(times, dtype=np.float64)
    c = np.zeros(len(t), dtype=bool) if censored is None else np.asarray(censored, dtype=bool)
    if len(t) < 2 or np.any(t <= 0) or not np.all(np.isfinite(t)):
        raise ValueError("need at least two positive, finite times")
    failed = ~c
    r = int(failed.sum())
    if r < 1:
        raise ValueError("need at least one observed failure")
    scale0 = float(t.max())
    t = t / scale0  # the shape is scale-invariant; normalising keeps t**k finite
    lt = np.log(t)
    mean_lf = float(lt[failed].mean())

    def g(k: float) -> float:
        tk = t**k
        return float((tk * lt).sum() / tk.sum() - 1.0 / k - mean_lf)

    k = float(opt.brentq(g, 1e-2, 50.0))  # type: ignore[attr-defined]
    lam = float(((t**k).sum() / r) ** (1.0 / k)) * scale0
    return k, lam


def fit_occlusion(path: str | Path) -> dict[str, Any]:
    """Least-squares fit of p = base(scene) * exp(-min(w_a, 100 - w_b) / c) to occlusion.csv."""
    opt = require("scipy.optimize", "train")
    p = Path(path)
    try:
        d = np.loadtxt(p, delimiter=",", ndmin=2)
    except (OSError, ValueError) as exc:
        raise DataError(f"{p}: cannot read ({exc})") from exc
    if d.shape[1] != 7:
        raise DataError(f"{p}: expected 7 columns (label0..3, w_a, w_b, p), got {d.shape[1]}")
    scenes = sorted({tuple(int(v) for v in r) for r in d[:, :4]})
    idx = np.array([scenes.index(tuple(int(v) for v in r)) for r in d[:, :4]])
    x = np.minimum(d[:, 4], 100.0 - d[:, 5])
    y = d[:, 6]

    def model(params: np.ndarray) -> np.ndarray:
        base = params[:-1][idx]
        return np.asarray(base * np.exp(-x / params[-1]))

    x0 = np.array([max(float(y[idx == i].max()), 1e-3) for i in range(len(scenes))] + [40.0])
    res = opt.least_squares(lambda q: model(q) - y, x0, bounds=(1e-6, np.inf))  # type: ignore[attr-defined]
    pred = model(res.x)
    err = pred - y
    return {
        "form": "p = base(scene) * exp(-min(w_a, 100 - w_b) / c); w_a, w_b read as cloudiness, "
        "precipitation",
        "base": {",".join(map(str, s)): float(b) for s, b in zip(scenes, res.x[:-1])},
        "c": float(res.x[-1]),
        "rmse": float(np.sqrt(np.mean(err**2))),
        "max_abs_error": float(np.max(np.abs(err))),
        "rows": len(y),
        "source": p.name,
        "sha256": sha256_file(p),
    }


def build_generative(
    data_dir: str | Path, out_dir: str | Path, command: str = ""
) -> dict[str, Any]:
    data = Path(data_dir)
    occ = fit_occlusion(data / "occlusion.csv")
    k_prior, lam_prior = 1.5, 3.6e6
    doc: dict[str, Any] = {
        "format": "rta-sdk-generative",
        "version": 1,
        "parameters": {
            "weather_step_size": 5.0,
            "weibull_shape": k_prior,
            "weibull_scale_s": lam_prior,
            "alarm_base_rate_per_s": 1.0 / 120.0,
            "alarm_mean_duration_s": 5.0,
            "occlusion_decay": occ["c"],
        },
        "provenance": {
            "weather": "prior: the paper's neighbourhood walk, +-5 units per tau_q = 20 s "
            "(the data hold no weather sequences)",
            "traffic": "prior: +-1 level per transition (the data hold no traffic sequences)",
            "permanent_failure": f"prior: Weibull(k={k_prior}, lambda={lam_prior:.3g} s); no "
            "failure times exist in the data; fit_weibull() fits one when they do",
            "occlusion": occ,
            "monitor_alarms": "parametric: exponential inter-arrival with mean 120 s scaled by "
            "exp(-min(cloudiness, 100 - precipitation) / c), exponential duration with mean "
            "5 s; to be refitted from monitor logs",
        },
        "command": command,
    }
    if not math.isfinite(occ["c"]):
        raise DataError("occlusion fit did not converge")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "generative.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return doc
