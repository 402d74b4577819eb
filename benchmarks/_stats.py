"""Shared helpers for the benchmarks: medians, percentiles and a side-by-side table."""

from __future__ import annotations

import platform
from collections.abc import Callable

import numpy as np


def timeit_ns(fn: Callable[[], object], n: int, warmup: int = 50) -> np.ndarray:
    import time

    for _ in range(warmup):
        fn()
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn()
        out[i] = time.perf_counter_ns() - t0
    return out


def summary_us(ns: np.ndarray) -> dict[str, float]:
    return {
        "p50_us": float(np.percentile(ns, 50) / 1e3),
        "p99_us": float(np.percentile(ns, 99) / 1e3),
        "mean_us": float(ns.mean() / 1e3),
        "n": len(ns),
    }


def machine() -> str:
    import os

    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def table(
    rows: list[tuple[str, dict[str, float]]], keys: tuple[str, ...] = ("p50_us", "p99_us")
) -> str:
    head = "| case | " + " | ".join(keys) + " |\n|---|" + "---|" * len(keys)
    lines = [head]
    for name, r in rows:
        lines.append(f"| {name} | " + " | ".join(f"{r[k]:.2f}" for k in keys) + " |")
    return "\n".join(lines)
