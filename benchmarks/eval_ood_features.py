"""The feature-based OOD monitor (EfficientNet-Lite0 features + image statistics) on the real
CARLA frames, by the scene-held-out protocol of benchmarks/eval_ood_scenes.py, beside the VAE.

The 100 frames are one drive, cut into 5 contiguous stretches of 20. Fold k holds out
stretch k: its frames are neither in the feature bank nor in the calibration; 3 frames are
dropped on each side of every boundary (neighbouring frames are near-duplicates), so 76
frames are unseen over the 5 folds. Per fold a model set is written by the same code as
``rta train ood`` (:func:`rta_sdk.lab.training.ood_features.write_feature_set`, the backbone
exported once) and read back by the runtime monitor (:class:`FeatureOodDetector`):

- false alarms over the unseen stretch in drive order, per 100 frames; over 1,000 nominal
  variants of the unseen frames (flips, shifts of 4 px, brightness x0.9-1.1), per 1,000;
- detection: per fold one sequence (the unseen stretch cycled to 30 frames, shifted from
  frame 10), so 5 sequences per shift: sequences detected within 3 frames (delay <= 2), and
  the largest delay; shifts of benchmarks/eval_ood.py, and a sixth domain: the closed-loop
  testbed's rendered frames (extra sim) in place of the CARLA frames from frame 10;
- latency per frame of the whole monitor (backbone, statistics, p-values, CUSUM), p50 and
  p99 on one core, after 5 warm-up frames.

The VAE's figures beside them are the shipped recipe's row of docs/img/ood_scenes.json (the
same protocol; `benchmarks/eval_ood_scenes.py --recipes block` re-measures them, ~5 min).
Configurations: the shipped detector (FEATURE_OOD_CONFIG) and variants of its score and
CUSUM, each over the same folds.

    python benchmarks/eval_ood_features.py [--json docs/img/ood_features.json]   (~2 min)
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from eval_camera_monitors import SHARED
from eval_ood import nominal_variant, shifts
from tqdm import tqdm

from rta_sdk._monitors.features import (
    FEATURE_OOD_CONFIG,
    FeatureOodDetector,
    image_statistics,
    resize_bilinear,
)
from rta_sdk._monitors.image import load_image
from rta_sdk._monitors.ood import OodConfig
from rta_sdk.lab.training import ood_features as tf

STRETCH = 20
GUARD = 3
SEQ = 30
SHIFT_AT = 10


def testbed_frames(n: int = 14) -> list[np.ndarray]:
    """Frames the closed-loop testbed renders (64 x 64 top-down), several families and
    weathers; empty without the sim extra."""
    try:
        from rta_sdk.lab.sim.camera import Camera
        from rta_sdk.lab.sim.drivers import SAFETY, RuleDriver
        from rta_sdk.lab.sim.routes import random_segment
        from rta_sdk.lab.sim.scenarios import family
        from rta_sdk.lab.sim.testbed import DT_S
        from rta_sdk.lab.sim.weather import Weather
    except ImportError:
        return []
    out: list[np.ndarray] = []
    cam = Camera()
    k = 0
    while len(out) < n:
        fam = ("highway", "merge", "roundabout", "intersection")[k % 4]
        spec = random_segment(np.random.default_rng(k), fam, density=6)
        w = family(fam).build(spec, np.random.default_rng(k), None)
        d = RuleDriver(SAFETY)
        for step in range(40):
            c = d.command(w)
            w.ego.apply(c.accel_mps2, c.lane_change)
            w.step(DT_S)
            if step % 10 == 9 and len(out) < n:
                out.append(cam.frame(w.road, w.ego, Weather(20 * (k % 4), 0, 0), 0.5,
                                     np.random.default_rng(step)))
        k += 1
    return out


def fold_split(n: int, fold: int) -> tuple[list[int], list[int]]:
    lo, hi = fold * STRETCH, (fold + 1) * STRETCH
    unseen = [i for i in range(lo, hi) if (i >= lo + GUARD or lo == 0)
              and (i < hi - GUARD or hi == n)]
    known = [i for i in range(n) if i < lo - GUARD or i >= hi + GUARD]
    return known, unseen


def run_config(sets: list[Path], cfg: OodConfig, folds: list[tuple[list[int], list[int]]],
               ims: list[np.ndarray], shifted: dict[str, list[np.ndarray]],
               variants: list[list[np.ndarray]], scores: str = "both") -> dict[str, Any]:
    fa = n_unseen = fa_var = n_var = 0
    delays: dict[str, list[int | None]] = {name: [] for name in shifted}
    for f, (d, (_, unseen)) in enumerate(zip(sets, folds, strict=True)):
        det = FeatureOodDetector(d, cfg, scores=scores)
        for i in unseen:
            fa += det.update(ims[i]).alarm
        n_unseen += len(unseen)
        det.reset()
        for x in variants[f]:
            fa_var += det.update(x).alarm
            n_var += 1
        for name, frames in shifted.items():
            det.reset()
            seq = [unseen[k % len(unseen)] for k in range(SEQ)]
            got = None
            for k, i in enumerate(seq):
                x = ims[i] if k < SHIFT_AT else frames[i if len(frames) == len(ims)
                                                      else k % len(frames)]
                if det.update(x).alarm and k >= SHIFT_AT:
                    got = k - SHIFT_AT
                    break
            delays[name].append(got)
    cells = {}
    for name, ds in delays.items():
        hit = [x for x in ds if x is not None and x <= 2]
        late = [x for x in ds if x is not None]
        cells[name] = {"within_3": f"{len(hit)}/{len(ds)}",
                       "max_delay": max(late) if late else None, "delays": ds}
    return {"fa_per_100_unseen": round(100.0 * fa / n_unseen, 2),
            "fa_per_1000_variants": round(1000.0 * fa_var / max(n_var, 1), 1),
            "unseen_frames": n_unseen, "detection": cells}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", default=str(SHARED))
    ap.add_argument("--json", default=None)
    ap.add_argument("--variants", type=int, default=200, help="nominal variants per fold")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    t0 = time.perf_counter()
    files = sorted(glob.glob(str(Path(args.frames) / "*.png")))
    ims = [load_image(f) for f in files]
    n = len(ims)
    exp = tf.export_backbone(tf.build_backbone(), ims, tf.INPUT_HW)
    sess = tf._session(exp.model_bytes)
    feats = tf.features_of(sess, tqdm(ims, desc="features", leave=False), tf.INPUT_HW)
    stats = np.asarray([image_statistics(x) for x in ims])
    folds = [fold_split(n, k) for k in range(n // STRETCH)]
    rng = np.random.default_rng(1)
    shifted = {name: [fn(x) for x in ims] for name, fn in shifts(rng).items()}  # type: ignore[operator]
    tb = testbed_frames()
    if tb:
        shifted["testbed frames (another domain)"] = tb
    vr = np.random.default_rng(0)
    variants = [[nominal_variant(ims[u[int(vr.integers(len(u)))]], vr) for _ in range(args.variants)]
                for _, u in folds]
    configs: dict[str, tuple[OodConfig, dict[str, int]]] = {
        "shipped: features + statistics (Mahalanobis), block 10, guard 5, CUSUM lambda 0.5, "
        "tau 1.6": (FEATURE_OOD_CONFIG, {}),
        "the same, calibration guard 3": (FEATURE_OOD_CONFIG, {"guard": 3}),
        "the same, calibration blocks of 8": (FEATURE_OOD_CONFIG, {"block": 8}),
        "the same, calibration blocks of 12": (FEATURE_OOD_CONFIG, {"block": 12}),
        "the same, tau 2.0": (dataclasses.replace(FEATURE_OOD_CONFIG, cusum_tau=2.0), {}),
        "the same, CUSUM without forgetting (lambda 1), tau 3": (dataclasses.replace(
            FEATURE_OOD_CONFIG, cusum_forget=1.0, cusum_tau=3.0), {}),
    }
    result: dict[str, Any] = {"protocol": __doc__.split("\n\n")[1], "configurations": {}}
    with tempfile.TemporaryDirectory() as tmp:
        cache: dict[tuple[tuple[str, int], ...], list[Path]] = {}

        def fold_sets(params: dict[str, int]) -> list[Path]:
            key = tuple(sorted(params.items()))
            if key not in cache:
                cache[key] = []
                for k, (known, _) in enumerate(folds):
                    d = Path(tmp) / f"set{len(cache)}-fold{k}"
                    tf.write_feature_set(d, exp, feats[known], stats[known],
                                         [Path(files[i]).name for i in known], **params)
                    cache[key].append(d)
            return cache[key]

        sets = fold_sets({})
        for name, (cfg, params) in tqdm(configs.items(), desc="configurations"):
            result["configurations"][name] = run_config(fold_sets(params), cfg, folds, ims,
                                                        shifted, variants)
        # feature score alone and statistics alone: the shipped CUSUM on one p-value each
        for which in ("features", "statistics"):
            result["configurations"][f"{which} alone (shipped CUSUM)"] = run_single(
                sets, which, folds, ims, shifted, variants)
        det = FeatureOodDetector(sets[0])
        for x in ims[:5]:
            det.update(x)
        t = []
        for x in ims * 2:
            s = time.perf_counter()
            det.update(x)
            t.append((time.perf_counter() - s) * 1e3)
        b = []
        name = sess.get_inputs()[0].name
        for x in ims:
            s = time.perf_counter()
            sess.run(None, {name: resize_bilinear(x, tf.INPUT_HW)})
            b.append((time.perf_counter() - s) * 1e3)
    result["latency_ms"] = {"monitor_p50": round(float(np.percentile(t, 50)), 2),
                            "monitor_p99": round(float(np.percentile(t, 99)), 2),
                            "backbone_p50": round(float(np.percentile(b, 50)), 2)}
    result["export"] = {"storage": exp.storage, "max_abs_error": exp.max_abs_error,
                        "fp16_max_cosine_error": exp.max_cosine_error_fp16,
                        "bytes": len(exp.model_bytes)}
    vae = Path(__file__).parent.parent / "docs/img/ood_scenes.json"
    if vae.is_file():
        doc = json.loads(vae.read_text())
        result["vae_same_protocol"] = {k: v for k, v in doc["configurations"].items()
                                       if "relative" in k and "block" in k}
    result["loadavg"] = os.getloadavg()
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(result, indent=2))
    print(table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")


def run_single(sets: list[Path], which: str, folds: list[tuple[list[int], list[int]]],
               ims: list[np.ndarray], shifted: dict[str, list[np.ndarray]],
               variants: list[list[np.ndarray]]) -> dict[str, Any]:
    """One score alone (``which``: features or statistics): its p-value, no Bonferroni."""
    return run_config(sets, FEATURE_OOD_CONFIG, folds, ims, shifted, variants,
                      scores=which)


def table(result: dict[str, Any]) -> str:
    confs = result["configurations"]
    names = list(next(iter(confs.values()))["detection"])
    head = "| configuration | FA / 100 unseen | FA / 1000 unseen variants | " + " | ".join(
        names) + " |"
    lines = [head, "|" + "---|" * (3 + len(names))]
    for cname, r in confs.items():
        cells = []
        for nm in names:
            c = r["detection"][nm]
            cells.append(c["within_3"] + (f", <= {c['max_delay']}" if c["max_delay"]
                                          is not None else ""))
        lines.append(f"| {cname} | {r['fa_per_100_unseen']} | {r['fa_per_1000_variants']} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
