"""The paper's experiments in closed loop (``rta sim run``): which episodes a study runs.

A study is four parts, each a grid of episodes on the testbed (docs/results-closed-loop.md):

- ``main``: the configurations (learned alone, IDM alone, SA, GS and DS with the kinematic
  envelope, DS-paper without it) x the four scenario families x the three fault modes (none,
  permanent, intermittent) x ``seeds`` episodes;
- ``ablation``: D-/ND-Myopic and D-/ND-Nonmyopic under intermittent faults, beside GS and DS
  on the same seeds (their rows repeat the main part's: a check of common random numbers);
- ``sensitivity``: DS with a2 = 1 and a1, a3 in {0, 0.5, 1}, under intermittent faults;
- ``planner``: DS with the search bounded by 100/500/1000/2000 iterations, or by 1/5/10/20 ms
  of wall-clock time per decision, under intermittent faults.

An episode of scenario family F with seed s drives the route ``random-s-F`` (five segments of
family F, traffic and hazards drawn from the seed). Common random numbers: for a seed, every
configuration and variant meets the same route, traffic, start weather, weather walk and fault
times (the streams are the seed's; docs/sim.md). Rows carry ``part``, ``scenario`` and
``variant`` in front of the episode's own columns.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rta_sdk._errors import ConfigError
from rta_sdk.lab.campaigns import Executor

from .grid import GridTask, run_grid, task_key, write_failures, write_rows
from .routes import FAMILY_NAMES

PARTS = ("main", "ablation", "sensitivity", "planner")
# SA, GS and DS with the kinematic envelope (the testbed's default), DS-paper without it
MAIN_CONFIGS = ("learned", "idm", "SA", "GS", "DS", "DS-paper")
ABLATION_CONFIGS = ("D-Myopic", "ND-Myopic", "D-Nonmyopic", "ND-Nonmyopic")
FAULT_MODES = ("none", "permanent", "intermittent")
STUDY_FAULT = "intermittent"  # the fault mode of the ablation, sensitivity and planner parts
SENSITIVITY_LEVELS = (0.0, 0.5, 1.0)  # a1 and a3; a2 = 1 (the paper's grid)
PLANNER_ITERATIONS = (100, 500, 1000, 2000)
PLANNER_BUDGETS_MS = (1.0, 5.0, 10.0, 20.0)
# a time-bounded search still stops at this many iterations (far beyond what 20 ms reach)
TIME_BOUNDED_MAX_ITERATIONS = 1_000_000


@dataclass(frozen=True, slots=True)
class StudyPlan:
    """What ``rta sim run`` runs. ``seeds``: episodes per cell of the main part;
    ``study_seeds``: per cell of the other parts (they have more cells and one fault mode)."""

    parts: tuple[str, ...] = ("main",)
    seeds: int = 30
    study_seeds: int = 10
    first_seed: int = 0
    families: tuple[str, ...] = FAMILY_NAMES
    faults: tuple[str, ...] = FAULT_MODES
    models_dir: str | None = None

    def __post_init__(self) -> None:
        bad = [p for p in self.parts if p not in PARTS]
        if bad or not self.parts:
            raise ConfigError(f"parts: {bad or '(none)'} not allowed; allowed: {list(PARTS)}")
        badf = [f for f in self.families if f not in FAMILY_NAMES]
        if badf or not self.families:
            raise ConfigError(f"families: {badf or '(none)'} not allowed; allowed: "
                              f"{list(FAMILY_NAMES)}")
        badm = [f for f in self.faults if f not in FAULT_MODES]
        if badm or not self.faults:
            raise ConfigError(f"faults: {badm or '(none)'} not allowed; allowed: "
                              f"{list(FAULT_MODES)}")
        if self.seeds < 1 or self.study_seeds < 1:
            raise ConfigError("seeds, study_seeds: must be >= 1")

    def to_dict(self) -> dict[str, Any]:
        return {"parts": list(self.parts), "seeds": self.seeds, "study_seeds": self.study_seeds,
                "first_seed": self.first_seed, "families": list(self.families),
                "faults": list(self.faults), "models_dir": self.models_dir}


QUICK_PLAN = StudyPlan(parts=PARTS, seeds=1, study_seeds=1, families=("highway",))


def route_for(family: str, seed: int) -> str:
    return f"random-{seed}-{family}"


def _task(plan: StudyPlan, part: str, config: str, family: str, fault: str, seed: int,
          variant: str = "", overrides: tuple[tuple[str, Any], ...] = ()) -> GridTask:
    return GridTask(config, route_for(family, seed), fault, seed, plan.models_dir,
                    overrides=overrides,
                    tags=(("part", part), ("scenario", family), ("variant", variant)))


def _main(plan: StudyPlan, seeds: Sequence[int]) -> list[GridTask]:
    return [_task(plan, "main", c, fam, f, s)
            for s in seeds for fam in plan.families for f in plan.faults for c in MAIN_CONFIGS]


def _ablation(plan: StudyPlan, seeds: Sequence[int]) -> list[GridTask]:
    return [_task(plan, "ablation", c, fam, STUDY_FAULT, s)
            for s in seeds for fam in plan.families for c in ("GS", "DS", *ABLATION_CONFIGS)]


def sensitivity_variant(a1: float, a3: float) -> str:
    return f"a1={a1:g},a3={a3:g}"


def _sensitivity(plan: StudyPlan, seeds: Sequence[int]) -> list[GridTask]:
    out = []
    for s in seeds:
        for fam in plan.families:
            for a1 in SENSITIVITY_LEVELS:
                for a3 in SENSITIVITY_LEVELS:
                    reward = {"a1": a1, "a2": 1.0, "a3": a3}
                    out.append(_task(plan, "sensitivity", "DS", fam, STUDY_FAULT, s,
                                     sensitivity_variant(a1, a3), (("reward", reward),)))
    return out


def planner_variants() -> list[tuple[str, dict[str, Any]]]:
    """(variant name, planning overrides): iteration-bounded searches (reproducible), then
    time-bounded ones (on this host's clock: not reproducible run to run)."""
    out: list[tuple[str, dict[str, Any]]] = [
        (f"iterations={n}", {"max_iterations": n}) for n in PLANNER_ITERATIONS]
    out += [(f"budget_ms={b:g}", {"budget_ms": b, "slice_ms": b,
                                  "max_iterations": TIME_BOUNDED_MAX_ITERATIONS})
            for b in PLANNER_BUDGETS_MS]
    return out


def _planner(plan: StudyPlan, seeds: Sequence[int]) -> list[GridTask]:
    return [_task(plan, "planner", "DS", fam, STUDY_FAULT, s, name, (("planning", ov),))
            for s in seeds for fam in plan.families for name, ov in planner_variants()]


def study_tasks(plan: StudyPlan) -> list[GridTask]:
    """Every episode of the plan, part by part (seeds ``first_seed`` on)."""
    main_seeds = range(plan.first_seed, plan.first_seed + plan.seeds)
    other = range(plan.first_seed, plan.first_seed + plan.study_seeds)
    builders = {"main": (_main, main_seeds), "ablation": (_ablation, other),
                "sensitivity": (_sensitivity, other), "planner": (_planner, other)}
    out: list[GridTask] = []
    for part in PARTS:
        if part in plan.parts:
            fn, seeds = builders[part]
            out += fn(plan, list(seeds))
    return out


def run_study(
    out_dir: str | Path,
    plan: StudyPlan,
    *,
    executor: Executor | None = None,
    workers: int = 2,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Run the plan's episodes into ``out_dir``: ``episodes.csv`` (one row per episode, in
    task order), ``study.json`` (the plan, the executor, wall time, load average) and
    ``failures.json`` when an episode failed on every attempt. Returns the study record.

    Rows are kept in ``episodes.partial.jsonl`` as episodes finish: a run that is stopped
    loses only the episodes under way, and running the same plan into the same folder again
    resumes (the file goes once every episode is in ``episodes.csv``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tasks = study_tasks(plan)
    failures: list[dict[str, Any]] = []
    load0 = _load()
    t0 = time.perf_counter()
    done = _resume(out / PARTIAL, plan)
    todo = [t for t in tasks if task_key(t) not in done]
    if done and progress:
        progress(len(tasks) - len(todo))
    with open(out / PARTIAL, "a", encoding="utf-8") as keep:
        if not done:
            keep.write(json.dumps({"plan": plan.to_dict()}) + "\n")
        elif keep.tell() and not (out / PARTIAL).read_bytes().endswith(b"\n"):
            keep.write("\n")  # after the line the interruption cut
        keep.flush()

        def on_row(task: GridTask, row: dict[str, Any]) -> None:
            done[task_key(task)] = row
            keep.write(json.dumps({"task": task_key(task), "row": row}) + "\n")
            keep.flush()

        run_grid(todo, workers, progress, executor=executor, failures=failures, on_row=on_row)
    rows = [done[k] for k in map(task_key, tasks) if k in done]  # task order
    wall = time.perf_counter() - t0
    write_rows(out / "episodes.csv", rows)
    if not failures:
        (out / PARTIAL).unlink()
    write_failures(out / "failures.json", failures)
    ex = executor.name if executor is not None else "local"
    nworkers = executor.workers if executor is not None else workers
    record = {
        "plan": plan.to_dict(),
        "episodes": len(rows),
        "failed": len(failures),
        "executor": ex,
        "workers": nworkers,
        "wall_s": round(wall, 1),
        "load_average_start": load0,
        "load_average_end": _load(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
    }
    (out / "study.json").write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return record


PARTIAL = "episodes.partial.jsonl"  # rows as episodes finish; a rerun resumes from it


def _resume(path: Path, plan: StudyPlan) -> dict[str, dict[str, Any]]:
    """The rows an interrupted run of the same plan left in ``path`` (by task key); a file of
    another plan is set aside (renamed ``.old``), a line cut by the interruption ignored."""
    if not path.is_file():
        return {}
    rows: dict[str, dict[str, Any]] = {}
    with open(path, encoding="utf-8") as fh:
        lines = fh.read().splitlines()
    try:
        same = json.loads(lines[0]).get("plan") == json.loads(json.dumps(plan.to_dict()))
    except (IndexError, ValueError, AttributeError):
        same = False
    if not same:
        path.replace(path.with_name(path.name + ".old"))
        return {}
    for line in lines[1:]:
        try:
            rec = json.loads(line)
            rows[str(rec["task"])] = dict(rec["row"])
        except (ValueError, KeyError, TypeError):
            continue  # the line the interruption cut
    return rows


def _load() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover - not on every platform
        return []
