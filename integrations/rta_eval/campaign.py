"""Experiment campaigns: the grid of runs, a pluggable executor, results CSV, summary, plots."""

from __future__ import annotations

import csv
import json
import sys
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .sim import CONFIGS, Outcomes, load_track, run, to_row

FAULTS = ("none", "permanent", "intermittent")


@dataclass(frozen=True, slots=True)
class Task:
    config: str
    track: int
    fault: str
    seed: int


_STATE: dict[str, Any] = {}


def _init(data_dir: str, outcomes: str) -> None:
    d = Path(data_dir)
    _STATE["outcomes"] = Outcomes(Path(outcomes))
    _STATE["weathers"] = np.loadtxt(d / "weather.csv", delimiter=",", ndmin=2)
    _STATE["tracks"] = {n: load_track(d, n) for n in (1, 2, 3, 4)}


def _one(task: Task) -> dict[str, Any]:
    r = run(
        _STATE["outcomes"],
        _STATE["tracks"][task.track],
        task.config,
        task.fault,
        task.seed,
        _STATE["weathers"],
    )
    return to_row(r)


Executor = Callable[[Sequence[Task], Callable[[], None]], Iterable[dict[str, Any]]]


def local_executor(data_dir: str, outcomes: str, workers: int) -> Executor:
    """Local processes; any callable of the same shape can send tasks elsewhere."""

    def execute(tasks: Sequence[Task], tick: Callable[[], None]) -> Iterable[dict[str, Any]]:
        with ProcessPoolExecutor(workers, initializer=_init, initargs=(data_dir, outcomes)) as ex:
            for row in ex.map(_one, tasks, chunksize=8):
                tick()
                yield row

    return execute


def grid(
    runs: int,
    configs: Sequence[str] = tuple(CONFIGS),
    faults: Sequence[str] = FAULTS,
    tracks: Sequence[int] = (1, 2, 3, 4),
    seed: int = 0,
) -> list[Task]:
    return [
        Task(c, t, f, seed * 100_000 + t * 1000 + i)
        for f in faults
        for t in tracks
        for c in configs
        for i in range(runs)
    ]


def run_campaign(tasks: Sequence[Task], out: Path, execute: Executor) -> Path:
    try:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), desc="runs", file=sys.stderr)
        tick = lambda: bar.update(1)  # noqa: E731
    except ImportError:  # pragma: no cover
        bar, tick = None, lambda: None
    rows = list(execute(tasks, tick))
    if bar is not None:
        bar.close()
    rows.sort(key=lambda r: (r["fault"], r["track"], r["config"], r["seed"]))
    out.mkdir(parents=True, exist_ok=True)
    path = out / "runs.csv"
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (out / "summary.json").write_text(json.dumps(summarise(rows), indent=2) + "\n")
    return path


def _boot_ci(x: np.ndarray, rng: np.random.Generator, n: int = 1000) -> tuple[float, float]:
    if len(x) == 0:
        return (float("nan"), float("nan"))
    meds = np.median(rng.choice(x, size=(n, len(x))), axis=1)
    return float(np.percentile(meds, 2.5)), float(np.percentile(meds, 97.5))


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rng = np.random.default_rng(0)
    out = []
    keys = sorted({(r["fault"], r["track"], r["config"]) for r in rows})
    for f, t, c in keys:
        g = [r for r in rows if (r["fault"], r["track"], r["config"]) == (f, t, c)]
        done = np.asarray(
            [
                float(r["travel_time_s"])
                for r in g
                if str(r["completed"]) == "True" or r["completed"] is True
            ]
        )
        inf = np.asarray([float(r["infraction_score"]) for r in g])
        lo, hi = _boot_ci(done, rng)
        out.append(
            {
                "fault": f,
                "track": int(t),
                "config": c,
                "runs": len(g),
                "median_travel_time_s": float(np.median(done)) if len(done) else None,
                "travel_time_ci95": [lo, hi],
                "failures": len(g) - len(done),
                "median_infraction": float(np.median(inf)),
                "mean_forward_switches": float(np.mean([float(r["forward_switches"]) for r in g])),
                "mean_reverse_switches": float(np.mean([float(r["reverse_switches"]) for r in g])),
            }
        )
    return out


def report(folder: Path) -> list[Path]:
    rows = list(csv.DictReader(open(folder / "runs.csv", encoding="utf-8")))
    summ = summarise(rows)
    (folder / "summary.json").write_text(json.dumps(summ, indent=2) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for fault in sorted({r["fault"] for r in rows}):
        fig, axes = plt.subplots(2, 4, figsize=(14, 6), sharey="row")
        for j, t in enumerate((1, 2, 3, 4)):
            data_t, data_i, labels = [], [], []
            for c in CONFIGS:
                g = [
                    r
                    for r in rows
                    if r["fault"] == fault and int(r["track"]) == t and r["config"] == c
                ]
                if not g:
                    continue
                ok = [float(r["travel_time_s"]) for r in g if r["completed"] == "True"]
                data_t.append(ok or [np.nan])
                data_i.append([float(r["infraction_score"]) for r in g])
                s = next(
                    x for x in summ if x["fault"] == fault and x["track"] == t and x["config"] == c
                )
                labels.append(f"{c}\n({s['failures']})\nrev {s['mean_reverse_switches']:.1f}")
            if not data_t:
                axes[0, j].set_visible(False)
                axes[1, j].set_visible(False)
                continue
            axes[0, j].boxplot(data_t, tick_labels=labels)
            axes[0, j].set_title(f"track {t}")
            axes[1, j].boxplot(data_i, tick_labels=labels)
            axes[0, j].tick_params(labelsize=7)
            axes[1, j].tick_params(labelsize=7)
        axes[0, 0].set_ylabel("travel time [s]\n(completed runs)")
        axes[1, 0].set_ylabel("infraction score")
        fig.suptitle(f"fault: {fault} (failures to complete in brackets, mean reverse switches)")
        fig.tight_layout()
        p = folder / f"boxplots_{fault}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    return written
