"""Grids of episodes (configurations x routes x fault modes x seeds) on any executor.

Every task is one :func:`~.testbed.run_episode` call; common random numbers come from the
seed (the same seed gives every configuration the same route, traffic, weather and faults).
Tasks run through :mod:`rta_sdk.lab.campaigns` (local processes, Ray, or in process), results in
task order whatever the executor; an episode that failed on every attempt is reported in
``failures``, never dropped silently.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rta_sdk.lab.campaigns import Executor, make_executor

from .testbed import run_episode


@dataclass(frozen=True, slots=True)
class GridTask:
    config: str
    route: str
    fault: str
    seed: int
    models_dir: str | None = None
    monitors: tuple[str, ...] = ("occlusion", "blur")
    # configuration overrides (``testbed_config_mapping`` keys), e.g. (("reward", {...}),)
    overrides: tuple[tuple[str, Any], ...] = ()
    # columns put in front of the episode's row (a study's part, scenario, variant)
    tags: tuple[tuple[str, str], ...] = ()


def _one(task: GridTask) -> dict[str, Any]:
    row = run_episode(task.config, task.seed, task.fault, task.route, task.models_dir,
                      monitors=task.monitors, overrides=task.overrides)
    return {**dict(task.tags), **row}


def grid_tasks(configs: Sequence[str], routes: Sequence[str], faults: Sequence[str],
               seeds: Iterable[int], models_dir: str | None = None,
               monitors: tuple[str, ...] = ("occlusion", "blur")) -> list[GridTask]:
    return [GridTask(c, r, f, s, models_dir, monitors)
            for s in seeds for r in routes for f in faults for c in configs]


def run_grid(
    tasks: Sequence[GridTask],
    workers: int = 2,
    progress: Callable[[int], None] | None = None,
    *,
    executor: Executor | None = None,
    failures: list[dict[str, Any]] | None = None,
    on_row: Callable[[GridTask, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """One row per episode, in task order. ``executor`` (default: ``workers`` local
    processes) runs them. An episode that failed on every attempt goes to ``failures`` (its
    task, error and attempts) when a list is given; without one, any failure raises
    :class:`RuntimeError` once the grid is done. ``on_row(task, row)`` is called as each
    episode finishes (to keep rows as they come)."""
    return run_tasks(_one, tasks, workers, progress, executor=executor, failures=failures,
                     on_row=on_row)


def task_key(task: Any) -> str:
    """A task's identity across runs (a resumed run skips the tasks it already has)."""
    return json.dumps(dataclasses.asdict(task), sort_keys=True, default=str)



def run_tasks(
    fn: Callable[[Any], dict[str, Any]],
    tasks: Sequence[Any],
    workers: int,
    progress: Callable[[int], None] | None,
    *,
    executor: Executor | None = None,
    failures: list[dict[str, Any]] | None = None,
    on_row: Callable[[Any, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """``fn`` over ``tasks`` on ``executor`` (the testbed's campaigns share this)."""
    ex = executor if executor is not None else make_executor("local", max(1, workers))
    out: list[dict[str, Any]] = []
    lost: list[dict[str, Any]] = []
    for r in ex.run(fn, tasks):
        if r.ok and r.value is not None:
            out.append(r.value)
            if on_row is not None:
                on_row(r.task, r.value)
        else:
            lost.append({**dataclasses.asdict(r.task), "error": r.error, "attempts": r.attempts})
        if progress:
            progress(1)
    if failures is not None:
        failures.extend(lost)
    elif lost:
        raise RuntimeError(f"{len(lost)} of {len(tasks)} tasks failed: {lost[0]['error']}")
    return out


def write_failures(path: str | Path, failures: Sequence[dict[str, Any]]) -> None:
    """``failures.json`` (removed when there are none, so that a rerun does not show old
    ones)."""
    p = Path(path)
    if failures:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(list(failures), indent=2) + "\n", encoding="utf-8")
    elif p.exists():
        p.unlink()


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
