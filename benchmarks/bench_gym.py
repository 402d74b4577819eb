"""The Gymnasium wrapper's overhead per step, beside the bare environment step, same run.

Two cases (docs/performance.md, "Gymnasium wrapper"):

- **CartPole, a Python table surrogate** (examples/gym_cartpole.py, shield mode, a random
  agent): the bare ``env.step`` loop and the wrapped one alternate, ``--reps`` times;
  overhead = p50(wrapped step) - p50(bare step);
- **the testbed, the shipped ONNX surrogate, planner idle** (rta_sdk.lab.sim.gym_env, DS with
  the envelope, pair mode): a wrapped step is split by timers around the inner ``env.step``
  and the two controllers; overhead = the rest (the adapter with its scene kinematics, the
  arbiter's step, the bookkeeping), over the steps on which the planner did not search.

    python benchmarks/bench_gym.py [--steps 3000] [--reps 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _stats import machine  # noqa: E402


def cartpole_loop(env: Any, steps: int, seed: int) -> np.ndarray:
    import gym_cartpole as cp

    agent = cp.random_agent(seed)
    obs, info = env.reset(seed=seed)
    out = np.empty(steps, dtype=np.int64)
    for i in range(steps):
        a = agent(obs, info)
        t0 = time.perf_counter_ns()
        obs, _, term, trunc, info = env.step(a)
        out[i] = time.perf_counter_ns() - t0
        if term or trunc:
            obs, info = env.reset()
    return out


class _Timed:
    """Sums the host time of the calls it wraps (ns)."""

    def __init__(self, fn: Any) -> None:
        self.fn, self.ns = fn, 0

    def __call__(self, *a: Any, **k: Any) -> Any:
        t0 = time.perf_counter_ns()
        try:
            return self.fn(*a, **k)
        finally:
            self.ns += time.perf_counter_ns() - t0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.fn, name)


def testbed_overhead(config: str, steps: int, seed: int) -> dict[str, np.ndarray]:
    """Per-step times [ns] on planner-idle steps: the bare env.step, and the wrapper's
    overhead split into the adapter (the testbed's observation: labels, weather, the scene
    kinematics), the arbiter's step and the rest (the wrapper's own work)."""
    from rta_sdk.lab.sim.gym_env import make_testbed_wrapper

    w = make_testbed_wrapper(config)
    inner = w.env
    env_step = _Timed(inner.step)
    inner.step = env_step  # type: ignore[method-assign]
    w.performant = perf = _Timed(w.performant)
    w.safety = safe = _Timed(w.safety)
    w.on_control_action = resp = _Timed(w.on_control_action)
    loop = w._loop
    loop.adapter = adapter = _Timed(loop.adapter)
    arb = w.arbiter
    arb_step = _Timed(arb.step)
    arb.step = arb_step  # type: ignore[method-assign]
    timers = (env_step, perf, safe, resp, adapter, arb_step)
    w.reset(seed=seed)
    cols: dict[str, list[int]] = {"bare": [], "overhead": [], "adapter": [], "arbiter": [],
                                  "wrapper": []}
    for _ in range(steps):
        for t in timers:
            t.ns = 0
        t0 = time.perf_counter_ns()
        _, _, term, trunc, _ = w.step(None)
        total = time.perf_counter_ns() - t0
        d = w.decision
        if d is not None and d.planner is None and not arb.planning:
            over = total - env_step.ns - perf.ns - safe.ns - resp.ns
            cols["bare"].append(env_step.ns)
            cols["overhead"].append(over)
            cols["adapter"].append(adapter.ns)
            cols["arbiter"].append(arb_step.ns)
            cols["wrapper"].append(over - adapter.ns - arb_step.ns)
        if term or trunc:
            seed += 1
            w.reset(seed=seed)
    return {k: np.array(v) for k, v in cols.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args()
    import gym_cartpole as cp
    import gymnasium

    print(f"{machine()}; load {os.getloadavg()[0]:.2f}")
    bare_env, wrapped = gymnasium.make("CartPole-v1"), cp.wrap(gymnasium.make("CartPole-v1"))
    rows = []
    for r in range(a.reps):
        b = cartpole_loop(bare_env, a.steps, r)
        w = cartpole_loop(wrapped, a.steps, r)
        rows.append((np.median(b) / 1e3, np.median(w) / 1e3, np.percentile(w, 99) / 1e3))
    print("\nCartPole, table surrogate, shield mode (per env.step, us)")
    print("| rep | bare p50 | wrapped p50 | overhead p50 | wrapped p99 |\n|---|---|---|---|---|")
    for i, (b50, w50, w99) in enumerate(rows):
        print(f"| {i + 1} | {b50:.1f} | {w50:.1f} | {w50 - b50:.1f} | {w99:.1f} |")
    med = float(np.median([w - b for b, w, _ in rows]))
    print(f"median overhead at p50: {med:.1f} us (target: at most 100 us)")

    for config, label in (("DS", "DS with the envelope"),
                          ("DS-paper", "DS without the envelope")):
        print(f"\ntestbed, shipped ONNX surrogate, {label}, planner idle (p50 / p99, us)")
        print("| rep | steps | bare env.step | overhead | of it: adapter | arbiter.step "
              "| wrapper's own |\n|---|---|---|---|---|---|---|")
        meds = []
        for r in range(a.reps):
            c = testbed_overhead(config, a.steps // 3, 100 + r)
            meds.append([np.median(c[k]) / 1e3 for k in ("overhead", "wrapper")])
            cells = " | ".join(f"{np.median(c[k]) / 1e3:.0f} / {np.percentile(c[k], 99) / 1e3:.0f}"
                               for k in ("bare", "overhead", "adapter", "arbiter", "wrapper"))
            print(f"| {r + 1} | {len(c['bare'])} | {cells} |")
        m = np.median(np.array(meds), axis=0)
        print(f"median overhead at p50: {m[0]:.1f} us, of it the wrapper's own {m[1]:.1f} us "
              "(target: at most 300 us)")

if __name__ == "__main__":
    main()
