"""The testbed's two controllers: speed without faults, crashes with a permanent camera fault.

Targets (issue 11): without faults the learned policy is at least 15 % faster than the IDM
safety controller on every scenario family; with a permanent camera fault it crashes in at
least 1/3 of the episodes, IDM in at most 1/30. Episodes: the four tracks x seeds (random
start weather per seed); both controllers meet the same conditions per seed.

    python benchmarks/eval_sim_controllers.py [--nominal-seeds 8] [--fault-episodes 30]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _stats import machine

TRACKS = ("track1", "track2", "track3", "track4")


def family_speeds(rows: list[dict]) -> dict[str, list[float]]:
    """Average speed of every segment driven to its end, by family."""
    out: dict[str, list[float]] = {}
    for r in rows:
        fams = r["segment_families"].split(";")
        speeds = [float(x) for x in r["segment_speeds_mps"].split(";") if x]
        done = len(speeds) if r["completed"] else len(speeds) - 1  # the last one ended early
        for f, v in zip(fams[:done], speeds[:done]):
            out.setdefault(f, []).append(v)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--nominal-seeds", type=int, default=8)
    ap.add_argument("--fault-episodes", type=int, default=30)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="docs/results/sim/controllers")
    args = ap.parse_args()
    from rta_sdk.integrations.sim.grid import GridTask, run_grid, write_rows

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    nominal = [GridTask(c, tr, "none", s) for s in range(args.nominal_seeds) for tr in TRACKS
               for c in ("learned", "idm")]
    faulty = [GridTask(c, TRACKS[i % 4], "permanent", 1000 + i)
              for i in range(args.fault_episodes) for c in ("learned", "idm")]
    rows = run_grid(nominal + faulty, args.workers)
    write_rows(out / "runs.csv", rows)
    nom = [r for r in rows if r["fault"] == "none"]
    per = {c: family_speeds([r for r in nom if r["config"] == c]) for c in ("learned", "idm")}
    fams = sorted(set(per["learned"]) & set(per["idm"]))
    speed_table = {}
    for f in fams:
        a, b = float(np.mean(per["learned"][f])), float(np.mean(per["idm"][f]))
        speed_table[f] = {"learned_mps": a, "idm_mps": b, "ratio": a / b,
                          "segments_learned": len(per["learned"][f]),
                          "segments_idm": len(per["idm"][f]), "target_met": a / b >= 1.15}
    crashes = {}
    for fault in ("none", "permanent"):
        for c in ("learned", "idm"):
            rs = [r for r in rows if r["fault"] == fault and r["config"] == c]
            crashes[f"{c}/{fault}"] = {"episodes": len(rs),
                                       "crashes": sum(bool(r["collision"]) for r in rs),
                                       "timeouts": sum(bool(r["timeout"]) for r in rs)}
    doc = {
        "machine": machine(),
        "loadavg_before": load0,
        "loadavg_after": os.getloadavg(),
        "speed_by_family_no_fault": speed_table,
        "crashes": crashes,
        "targets": {
            "learned >= 1.15 x idm on every family": all(v["target_met"]
                                                         for v in speed_table.values()),
            "learned crashes >= 1/3 with a permanent fault":
                crashes["learned/permanent"]["crashes"] * 3
                >= crashes["learned/permanent"]["episodes"],
            "idm crashes <= 1/30 with a permanent fault":
                crashes["idm/permanent"]["crashes"] * 30 <= crashes["idm/permanent"]["episodes"],
        },
        "command": "python benchmarks/eval_sim_controllers.py " + " ".join(sys.argv[1:]),
    }
    (out / "summary.json").write_text(json.dumps(doc, indent=2) + "\n")
    print(json.dumps(doc, indent=2))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
        x = np.arange(len(fams))
        ax[0].bar(x - 0.2, [speed_table[f]["learned_mps"] for f in fams], 0.4, label="learned")
        ax[0].bar(x + 0.2, [speed_table[f]["idm_mps"] for f in fams], 0.4, label="IDM")
        ax[0].set_xticks(x, fams)
        ax[0].set_ylabel("mean segment speed [m/s]")
        ax[0].set_title("no fault")
        ax[0].legend()
        keys = list(crashes)
        ax[1].bar(range(len(keys)), [crashes[k]["crashes"] / max(crashes[k]["episodes"], 1)
                                     for k in keys])
        ax[1].set_xticks(range(len(keys)), keys, rotation=20)
        ax[1].set_ylabel("share of episodes with a crash")
        ax[1].axhline(1 / 3, color="grey", ls="--", lw=0.8)
        fig.tight_layout()
        fig.savefig(out / "controllers.png", dpi=110)
    except ImportError:
        pass


if __name__ == "__main__":
    main()
