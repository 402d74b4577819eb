"""IDM alone (the testbed's safety controller) on seeds never used before: failures
(collisions, timeouts) per scenario family, with the 95 % Clopper-Pearson interval of its
failure rate (issue 27: "IDM alone: 0 failures in at least 500 episodes on new seeds").

    python benchmarks/sim_idm_alone.py [--seeds 125] [--first-seed 60000] [--workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _stats import machine
from tqdm import tqdm

FAMILIES = ("highway", "merge", "roundabout", "intersection")


@dataclasses.dataclass(frozen=True)
class Task:
    seed: int
    family: str


def one(task: Task) -> dict[str, object]:
    from rta_sdk.lab.sim.testbed import run_episode

    row = run_episode("idm", seed=task.seed, fault="none",
                      route=f"random-{task.seed}-{task.family}")
    return {"seed": task.seed, "family": task.family, **{k: row[k] for k in (
        "completed", "collision", "timeout", "collided_with", "travel_time_s")}}


def clopper_pearson(k: int, n: int) -> tuple[float, float]:
    from scipy.stats import beta

    lo = 0.0 if k == 0 else float(beta.ppf(0.025, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(0.975, k + 1, n - k))
    return lo, hi


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=125)
    ap.add_argument("--first-seed", type=int, default=60_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=None, help="also write the rows here (JSON Lines)")
    ap.add_argument("--families", default=",".join(FAMILIES))
    args = ap.parse_args()
    from rta_sdk.lab.campaigns import make_executor
    from rta_sdk.lab.sim.grid import run_tasks

    fams = tuple(f for f in args.families.split(",") if f)
    tasks = [Task(s, f) for s in range(args.first_seed, args.first_seed + args.seeds)
             for f in fams]
    t0 = time.perf_counter()
    bar = tqdm(total=len(tasks), desc="IDM alone", unit="episode")
    rows = run_tasks(one, tasks, args.workers, bar.update,
                     executor=make_executor("local", args.workers))
    bar.close()
    if args.out:
        Path(args.out).write_text("".join(json.dumps(r) + "\n" for r in rows))
    fails = [r for r in rows if not r["completed"]]
    lo, hi = clopper_pearson(len(fails), len(rows))
    print(f"# IDM alone, seeds {args.first_seed}-{args.first_seed + args.seeds - 1} x "
          f"{len(fams)} families, no fault; {machine()}; {time.perf_counter() - t0:.0f} s\n")
    print("| family | episodes | collisions | timeouts |\n|---|---|---|---|")
    for fam in fams:
        rs = [r for r in rows if r["family"] == fam]
        print(f"| {fam} | {len(rs)} | {sum(bool(r['collision']) for r in rs)} | "
              f"{sum(bool(r['timeout']) for r in rs)} |")
    print(f"\nfailures {len(fails)}/{len(rows)}; 95 % Clopper-Pearson {lo:.2%}-{hi:.2%}")
    for r in fails:
        print(f"- seed {r['seed']} {r['family']}: "
              f"{'collision with ' + str(r['collided_with']) if r['collision'] else 'timeout'}")


if __name__ == "__main__":
    main()
