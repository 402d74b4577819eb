"""Forward path: observation -> decision, four monitor verdicts, simplex strategy.

Measured side by side in one run, ``--reps`` repetitions (medians): the table surrogate
with records off and on (JSON Lines, flush on every record); the shipped ONNX surrogate with
every step a decision event (the weather alternates: each step a new model input), with
the inputs unchanged between steps (no event: the surrogate's last scores reused), and with
records on (interval flush); the same ONNX graph through the compiled one-row evaluator
(``surrogate.evaluator = "compiled"``), records off and on. Also: forward-path latency while the planner is active
(time-sliced) against idle.

    python benchmarks/bench_forward_path.py [--n 20000] [--reps 3]
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent))
import numpy as np
from _stats import machine, summary_us, table, timeit_ns

from rta_sdk import Arbiter, Observation, nominal_av_features
from rta_sdk._config import config_from_mapping
from rta_sdk._records import RecordWriter
from rta_sdk._types import Assessment, Verdict

BASE = nominal_av_features()
MONS = {f"m{i}": Assessment(Verdict.OK, 1.0, "ok") for i in range(4)}


def make_obs(n: int, events: bool = True) -> list[Observation]:
    # events: alternate the weather by a full step so that every observation is a decision
    # event (and a new surrogate input); else the same features every step
    out = []
    for i in range(n):
        f = dict(BASE)
        f["precipitation"] = 10.0 if (i % 2 == 0 or not events) else 20.0
        out.append(Observation(t_s=i * 0.05, speed_mps=5.0, features=f, monitors=MONS))
    return out


def run_case(
    cfg_over: dict, n: int, records: bool | str = False, events: bool = True
) -> dict[str, float]:
    cfg = config_from_mapping({"strategy": "simplex", **cfg_over})
    rec = None
    tmp = None
    if records:
        tmp = tempfile.NamedTemporaryFile("w", suffix=".jsonl", delete=False)
        tmp.close()
        rec = RecordWriter(tmp.name, flush="every" if records is True else records)
    a = Arbiter(cfg, records=rec)
    obs = make_obs(n + 100, events)
    it = iter(obs)
    ns = timeit_ns(lambda: a.step(next(it)), n, warmup=100)
    a.close()
    if rec is not None:
        rec.close()
        Path(tmp.name).unlink()
    return summary_us(ns)


def planning_case(n: int, planning: bool) -> dict[str, float]:
    """DS arbiter; the forward path is timed alone (step() minus the planning slice)."""
    cfg = config_from_mapping({
            "surrogate": {"kind": "table"},
            "planning": {"max_iterations": 10**7, "budget_ms": 60_000.0, "slice_ms": 2.0},
        }
    )
    a = Arbiter(cfg)
    lat = []
    t = 0.0
    a.step(Observation(t_s=t, speed_mps=5.0, features=BASE))
    if planning:
        t += 0.05
        a.step(Observation(t_s=t, speed_mps=5.0, features={**BASE, "camera_center_failed": 1.0}))
        t += 0.05
        a.step(Observation(t_s=t, speed_mps=1.0, features=BASE))  # repair: planning starts
        assert a.planning
    buf = io.StringIO()
    rec = RecordWriter(buf)
    a._records = rec  # measure latency_us as the arbiter itself reports it
    for i in range(n):
        t += 0.05
        f = dict(BASE)
        f["cloudiness"] = 10.0 if i % 2 == 0 else 20.0  # weather event, no replan trigger
        a.step(Observation(t_s=t, speed_mps=1.0, features=f))
    lat = [json.loads(line)["latency_us"] for line in buf.getvalue().splitlines()]
    ns = np.asarray(lat) * 1e3
    return summary_us(ns)


def walk_only(run: Any, cfg: dict, n: int) -> dict[str, float]:
    """``run`` with every record through :func:`json_safe` first (the C encoder refuses)."""
    import rta_sdk._records as records_mod

    fast = records_mod._STRICT

    def refuse(obj: object) -> str:
        raise TypeError("the walk alone")

    records_mod._STRICT = refuse
    try:
        return dict(run(cfg, n, records="interval"))
    finally:
        records_mod._STRICT = fast


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    table_s = {"surrogate": {"kind": "table"}}
    compiled = {"surrogate": {"evaluator": "compiled"}}  # extra fast (numba, onnx)
    cases = [
        ("table surrogate, records off", lambda: run_case(table_s, args.n)),
        ("table surrogate, records on (flush every record)",
         lambda: run_case(table_s, args.n, records=True)),
        ("ONNX surrogate, records off, every step an event", lambda: run_case({}, args.n)),
        ("ONNX surrogate, records off, inputs unchanged",
         lambda: run_case({}, args.n, events=False)),
        ("ONNX surrogate, records on (interval flush), every step an event",
         lambda: run_case({}, args.n, records="interval")),
        ("ONNX graph, compiled evaluator, records off, every step an event",
         lambda: run_case(compiled, args.n)),
        ("ONNX graph, compiled evaluator, records on (interval flush), every step an event",
         lambda: run_case(compiled, args.n, records="interval")),
        ("the same, records encoded by the json_safe walk alone (the baseline before the C "
         "encoder's fast path)", lambda: walk_only(run_case, compiled, args.n)),
    ]
    per: dict[str, list[dict[str, float]]] = {name: [] for name, _ in cases}
    for _ in range(args.reps):
        for name, fn in cases:  # interleaved: each repetition runs every case once
            per[name].append(fn())
    print(f"# forward path, {machine()}, {args.reps} repetitions x {args.n} steps; medians\n")
    print("| case | p50 us | p99 us | p50 per repetition | p99 per repetition |")
    print("|---|---|---|---|---|")
    for name, rs in per.items():
        p50 = [r["p50_us"] for r in rs]
        p99 = [r["p99_us"] for r in rs]
        print(f"| {name} | {np.median(p50):.1f} | {np.median(p99):.1f} | "
              f"{' / '.join(f'{x:.1f}' for x in p50)} | {' / '.join(f'{x:.1f}' for x in p99)} |")
    idle = planning_case(2000, planning=False)
    busy = planning_case(2000, planning=True)
    print("\n# forward-path latency (as recorded by the arbiter) with the planner idle vs active\n")
    print(table([("planner idle", idle), ("planner active (2 ms slices)", busy)]))
    print(f"\nratio p99 active/idle: {busy['p99_us'] / idle['p99_us']:.2f}")


if __name__ == "__main__":
    main()
