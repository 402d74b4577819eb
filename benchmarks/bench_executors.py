"""Campaign executors side by side: one local worker, two local workers, Ray with two actors.

Two workloads, each run 3 times per executor in the same process (medians, ratios):
- the `rta eval run --quick` grid (60 trace-driven runs; needs ../shared/data), the real
  per-task cost of an experiment;
- a trivial task (a 1 ms sleep), whose wall time is the executor's own cost per task.

    python benchmarks/bench_executors.py [--data-dir ../shared/data/dynamic-simplex]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path
from typing import Any

from rta_sdk.executor import InlineExecutor, LocalExecutor, RayExecutor


def tiny(task: int) -> int:
    time.sleep(0.001)
    return task


def timed(ex: Any, fn: Any, tasks: list[Any], setup: Any = None) -> float:
    t0 = time.perf_counter()
    res = list(ex.run(fn, tasks, setup=setup))
    assert all(r.ok for r in res)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data-dir", default="../shared/data/dynamic-simplex")
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    from rta_sdk.integrations.eval import campaign

    data = Path(args.data_dir)
    setup = campaign.worker_setup(str(data), str(data / "historical_segments.csv"))
    grid = campaign.grid(3, faults=("none",))
    ray_ex = RayExecutor(workers=2)
    execs = {"local-1": InlineExecutor(), "local-2": LocalExecutor(2), "ray-2": ray_ex}
    out: dict[str, Any] = {"loadavg_before": os.getloadavg(), "tasks_grid": len(grid)}
    try:
        for name, ex in execs.items():
            g = [timed(ex, campaign._one, grid, setup) for _ in range(args.reps)]
            t = [timed(ex, tiny, list(range(200))) for _ in range(args.reps)]
            out[name] = {
                "grid_s": statistics.median(g),
                "grid_all": g,
                "per_tiny_task_ms": 1e3 * statistics.median(t) / 200,
            }
    finally:
        ray_ex.close()
    base = out["local-2"]["grid_s"]
    out["speedup_2_vs_1"] = out["local-1"]["grid_s"] / base
    out["ray_overhead_vs_local_2"] = out["ray-2"]["grid_s"] / base - 1.0
    out["loadavg_after"] = os.getloadavg()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
