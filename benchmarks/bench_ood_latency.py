"""Per-frame latency of the OOD monitors on the real CARLA frames, side by side in one run:
the feature monitor (whole: resize, backbone, statistics, p-values, CUSUM; and its stages)
and the VAE detector (10 samples), both from the shipped model set, single-threaded
onnxruntime sessions. 3 repetitions of 100 frames each after 5 warm-up frames; medians of
the repetitions' p50 and p99.

    python benchmarks/bench_ood_latency.py [--reps 3]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from eval_camera_monitors import SHARED

from rta_sdk._monitors.features import FeatureOodDetector, image_statistics, resize_bilinear
from rta_sdk._monitors.image import load_image
from rta_sdk._monitors.ood import OodDetector


def timed(fn: Callable[[Any], Any], frames: list[np.ndarray]) -> tuple[float, float]:
    for x in frames[:5]:
        fn(x)
    t = []
    for x in frames:
        s = time.perf_counter()
        fn(x)
        t.append((time.perf_counter() - s) * 1e3)
    return float(np.percentile(t, 50)), float(np.percentile(t, 99))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--frames", default=str(SHARED))
    args = ap.parse_args()
    frames = [load_image(f) for f in sorted(glob.glob(str(Path(args.frames) / "*.png")))]
    feat = FeatureOodDetector()
    vae = OodDetector()
    cases: dict[str, Callable[[Any], Any]] = {
        "feature monitor (whole)": feat.update,
        "  resize to 128 x 224": lambda x: resize_bilinear(x, feat.shape),
        "  backbone (ONNX)": feat.features,
        "  image statistics": image_statistics,
        "VAE detector, 10 samples (whole)": vae.update,
    }
    runs: dict[str, list[tuple[float, float]]] = {k: [] for k in cases}
    for _ in range(args.reps):
        for name, fn in cases.items():  # interleaved: the same load for every case
            runs[name].append(timed(fn, frames))
    out = {name: {"p50_ms": round(float(np.median([r[0] for r in rs])), 2),
                  "p99_ms": round(float(np.median([r[1] for r in rs])), 2)}
           for name, rs in runs.items()}
    out["loadavg"] = os.getloadavg()  # type: ignore[assignment]
    print(json.dumps(out, indent=2))
    print("| case | p50 ms | p99 ms |\n|---|---|---|")
    for name, r in out.items():
        if isinstance(r, dict):
            print(f"| {name} | {r['p50_ms']} | {r['p99_ms']} |")


if __name__ == "__main__":
    main()
