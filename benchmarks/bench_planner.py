"""Planner benchmarks (issue: MCTS reverse-switch planner).

1. 500 iterations of the DS SMDP with the shipped ONNX surrogate: the SDK's MCTS against a
   straightforward reference implementation of Algorithm 1, same run, same states.
2. Time per iteration against horizon length and number of controllers.
3. Decision quality against budget: agreement with a 20,000-iteration search on sampled
   states for budgets of 1, 2, 5, 10, 20, 50 ms; budget overrun p50/p99.

    python benchmarks/bench_planner.py [--states 200] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import numpy as np
from _stats import machine
from reference_mcts import ProtocolGen, ReferenceMCTS, UncachedScores

from rta_sdk import av_schema
from rta_sdk.config import RewardConfig
from rta_sdk.planning.ds_model import DynamicSimplexSMDP, FeatureNames, PlanState, ScoreFn, Segment
from rta_sdk.planning.generative import load_generative
from rta_sdk.planning.mcts import MCTS
from rta_sdk.surrogate.onnx import OnnxSurrogate
from rta_sdk.surrogate.table import TableSurrogate

SCH = av_schema()
NAMES = FeatureNames(SCH.structural, SCH.temporal, SCH.traffic, SCH.failure)
TRACK1 = [
    ((0.0, 0.0, 0.0), 67.7),
    ((1.0, 0.0, 0.0), 84.5),
    ((1.0, 0.0, 0.0), 99.1),
    ((0.0, 2.0, 0.0), 62.6),
    ((0.0, 0.0, 0.0), 27.9),
]


def route(n: int = 3) -> list[Segment]:
    return [Segment(s, length) for s, length in (TRACK1 * 3)[:n]]


def sample_states(n: int, seed: int = 0) -> list[PlanState]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        w = (*tuple(float(v) for v in rng.integers(0, 21, 3) * 5.0), 45.0)
        out.append(
            PlanState(
                0,
                float(rng.uniform(5, 60)),
                w,
                float(rng.integers(0, 6)),
                1,
                (int(rng.random() < 0.2), 0, 0),
                bool(rng.random() < 0.2),
                int(rng.integers(0, 4)),
                float(rng.uniform(1, 20)),
            )
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--states", type=int, default=200)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    sur = OnnxSurrogate.load()
    gen = load_generative()
    vmax = (sur.speed_scale_mps,) * 2
    states = sample_states(args.states)
    print(f"# planner benchmarks, {machine()}\n")

    # 1. 500 iterations: SDK vs reference, same states
    reps = 10 if args.quick else 30
    sdk_ms, warm_ms, ref_ms = [], [], []
    scores = ScoreFn(sur, NAMES)
    for i in range(reps):
        s = states[i % len(states)]
        cold = ScoreFn(sur, NAMES)  # empty table: every new weather/traffic cell is inferred
        m = DynamicSimplexSMDP(route(), cold, gen, RewardConfig(), vmax)
        t0 = time.perf_counter()
        MCTS(m, seed=i, key=m.key).search(s, max_iterations=500, actions=(0, 1))
        sdk_ms.append((time.perf_counter() - t0) * 1e3)
        # warm: the table already holds this region (the next decision on the same route)
        t0 = time.perf_counter()
        MCTS(m, seed=i + 1000, key=m.key).search(s, max_iterations=500, actions=(0, 1))
        warm_ms.append((time.perf_counter() - t0) * 1e3)
        mr = DynamicSimplexSMDP(
            route(), UncachedScores(sur, NAMES), ProtocolGen(gen), RewardConfig(), vmax
        )
        t0 = time.perf_counter()
        ReferenceMCTS(mr, seed=i).search(s, 500)
        ref_ms.append((time.perf_counter() - t0) * 1e3)
    a, b = float(np.median(sdk_ms)), float(np.median(ref_ms))
    w = float(np.median(warm_ms))
    print(f"## 500 iterations, DS SMDP, shipped ONNX surrogate (median of {reps} states)\n")
    print("| implementation | median ms | p90 ms |\n|---|---|---|")
    print(
        f"| rta_sdk MCTS, score table warm (same region as the last decision) | {w:.2f} | {np.percentile(warm_ms, 90):.2f} |"
    )
    print(
        f"| rta_sdk MCTS, score table cold (filled by batched inference) | {a:.2f} | {np.percentile(sdk_ms, 90):.2f} |"
    )
    print(
        f"| reference Algorithm 1 (recursive, inference per node) | {b:.2f} | {np.percentile(ref_ms, 90):.2f} |"
    )
    print(
        f"\nspeed-up over the reference: {b / w:.1f}x warm, {b / a:.1f}x cold "
        "(paper: 0.94 s for 500 iterations on a Threadripper)\n"
    )

    # 2. per-iteration time against horizon and number of controllers
    print(
        "## time per iteration [us] against horizon (scenes) and controllers K (table surrogate)\n"
    )
    print("| horizon | K=2 | K=3 | K=4 |\n|---|---|---|---|")
    for h in (1, 2, 3, 5):
        cells = []
        for k in (2, 3, 4):
            tab = ScoreFn(TableSurrogate.example(k), NAMES)
            m = DynamicSimplexSMDP(
                route(h), tab, gen, RewardConfig(), tuple(8.0 - i for i in range(k)), horizon=h
            )
            mc = MCTS(m, seed=0, key=m.key, max_depth=64)
            s = states[0]._replace(controller=k - 1)
            mc.search(s, max_iterations=200)
            t0 = time.perf_counter()
            mc.search(s, max_iterations=2000)
            cells.append(f"{(time.perf_counter() - t0) / 2000 * 1e6:.1f}")
        print(f"| {h} | " + " | ".join(cells) + " |")

    # 3. decision quality against budget
    n_q = 40 if args.quick else args.states
    ref_iters = 5000 if args.quick else 20000
    budgets = (1, 2, 5, 10, 20, 50)
    agree = {b: 0 for b in budgets}
    overrun = {b: [] for b in budgets}
    iters = {b: [] for b in budgets}
    for i, s in enumerate(states[:n_q]):
        m = DynamicSimplexSMDP(route(), scores, gen, RewardConfig(), vmax)
        best = (
            MCTS(m, seed=10_000 + i, key=m.key)
            .search(s, max_iterations=ref_iters, actions=(0, 1))
            .action
        )
        for bud in budgets:
            res = MCTS(m, seed=i, key=m.key).search(s, budget_ms=bud, actions=(0, 1))
            agree[bud] += res.action == best
            overrun[bud].append(res.elapsed_ms - bud)
            iters[bud].append(res.iterations)
    print(
        f"\n## decision quality: agreement with a {ref_iters}-iteration search on {n_q} sampled states\n"
    )
    print(
        "| budget ms | agreement | median iterations | overrun p50 ms | overrun p99 ms |\n|---|---|---|---|---|"
    )
    for bud in budgets:
        o = np.asarray(overrun[bud])
        print(
            f"| {bud} | {agree[bud] / n_q:.1%} | {int(np.median(iters[bud]))} | {np.percentile(o, 50):.3f} | {np.percentile(o, 99):.3f} |"
        )
    table_error(sur)


def table_error(sur: OnnxSurrogate, n: int = 2000) -> None:
    """Error of the planner's score table (weather snapped to the 5-unit grid) against
    direct inference at the unsnapped weather."""
    rng = np.random.default_rng(5)
    X = np.column_stack(
        [
            rng.integers(0, 2, n),
            np.zeros(n),
            np.zeros(n),
            rng.integers(0, 8, n),
            rng.uniform(0, 100, (n, 3)),
            np.full(n, 45.0),
            (rng.random((n, 3)) < 0.1),
        ]
    ).astype(float)
    direct_p, direct_c, _ = sur.predict(X)
    snapped = X.copy()
    snapped[:, 4:7] = np.round(snapped[:, 4:7] / 5.0) * 5.0
    tab_p, tab_c, _ = sur.predict(snapped)
    dp, dc = np.abs(direct_p - tab_p), np.abs(direct_c - tab_c)
    print(f"\n## score table vs direct inference ({n} random states, weather off the grid)\n")
    print("| quantity | mean abs error | p99 abs error | max abs error |\n|---|---|---|---|")
    print(f"| performance | {dp.mean():.4f} | {np.percentile(dp, 99):.4f} | {dp.max():.4f} |")
    print(f"| collision | {dc.mean():.5f} | {np.percentile(dc, 99):.5f} | {dc.max():.5f} |")


if __name__ == "__main__":
    main()
