"""Grids of episodes (configurations x routes x fault modes x seeds), in up to two processes.

Every task is one :func:`~.testbed.run_episode` call; common random numbers come from the
seed (the same seed gives every configuration the same route, traffic, weather and faults).
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .testbed import run_episode


@dataclass(frozen=True, slots=True)
class GridTask:
    config: str
    route: str
    fault: str
    seed: int
    models_dir: str | None = None
    monitors: tuple[str, ...] = ("occlusion", "blur")


def _one(task: GridTask) -> dict[str, Any]:
    return run_episode(task.config, task.seed, task.fault, task.route, task.models_dir,
                       monitors=task.monitors)


def grid_tasks(configs: Sequence[str], routes: Sequence[str], faults: Sequence[str],
               seeds: Iterable[int], models_dir: str | None = None,
               monitors: tuple[str, ...] = ("occlusion", "blur")) -> list[GridTask]:
    return [GridTask(c, r, f, s, models_dir, monitors)
            for s in seeds for r in routes for f in faults for c in configs]


def run_grid(tasks: Sequence[GridTask], workers: int = 2,
             progress: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    if workers <= 1:
        for t in tasks:
            rows.append(_one(t))
            if progress:
                progress(1)
        return rows
    with ProcessPoolExecutor(min(workers, 2)) as ex:
        for row in ex.map(_one, tasks, chunksize=1):
            rows.append(row)
            if progress:
                progress(1)
    return rows


def write_rows(path: str | Path, rows: Sequence[dict[str, Any]]) -> None:
    if not rows:
        return
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def summarise(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per configuration and fault mode: runs, failures to complete (crashes, timeouts),
    median travel time and mean speed of the completed runs, switches."""
    keys = sorted({(r["config"], r["fault"]) for r in rows})
    out = []
    for cfg, fault in keys:
        rs = [r for r in rows if r["config"] == cfg and r["fault"] == fault]
        done = [r for r in rs if r["completed"]]
        out.append({
            "config": cfg,
            "fault": fault,
            "runs": len(rs),
            "crashes": sum(bool(r["collision"]) for r in rs),
            "timeouts": sum(bool(r["timeout"]) for r in rs),
            "median_travel_time_s": float(np.median([r["travel_time_s"] for r in done]))
            if done else float("nan"),
            "mean_speed_mps": float(np.mean([r["mean_speed_mps"] for r in rs])),
            "median_infraction_score": float(np.median([r["infraction_score"] for r in rs])),
            "forward_switches": float(np.mean([r["forward_switches"] for r in rs])),
            "reverse_switches": float(np.mean([r["reverse_switches"] for r in rs])),
            "performant_share": float(np.mean([r["performant_share"] for r in rs])),
        })
    return out
