"""The paper's three claims on a closed-loop grid of the highway-env testbed.

Reads the CSV of ``rta sim grid`` (configurations learned, idm, SA, GS, DS x routes x fault
modes x seeds; the same seed gives every configuration the same route, traffic, weather and
fault times) and reports, per fault mode:

1. safety: DS's crashes against the safety controller's (idm), Fisher's exact test, two-sided;
2. performance: median travel time of completed runs, DS against learned and idm;
3. switching: mean reverse switches, DS against GS (the greedy, one-step switcher).

    rta sim grid --seeds 10 --out out/sim/grid.csv
    python benchmarks/sim_claims.py out/sim/grid.csv [--json OUT.json] [--plot OUT.png]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import statistics
from collections.abc import Sequence
from typing import Any

CONFIGS = ("learned", "idm", "SA", "GS", "DS")


def fisher_two_sided(a: int, n1: int, b: int, n2: int) -> float:
    """Fisher's exact test on [[a, n1 - a], [b, n2 - b]]: the probability, under the
    hypergeometric null, of a table at most as likely as the one seen."""
    k, n = a + b, n1 + n2

    def p(x: int) -> float:
        return math.comb(n1, x) * math.comb(n2, k - x) / math.comb(n, k)

    seen = p(a)
    lo, hi = max(0, k - n2), min(k, n1)
    return min(1.0, sum(p(x) for x in range(lo, hi + 1) if p(x) <= seen * (1 + 1e-9)))


def _flag(v: str) -> bool:
    return v.strip().lower() in ("1", "true", "1.0")


def cells(rows: Sequence[dict[str, str]]) -> dict[tuple[str, str], dict[str, Any]]:
    out: dict[tuple[str, str], dict[str, Any]] = {}
    for cfg in CONFIGS:
        for fault in sorted({r["fault"] for r in rows}):
            rs = [r for r in rows if r["config"] == cfg and r["fault"] == fault]
            if not rs:
                continue
            done = [float(r["travel_time_s"]) for r in rs if _flag(r["completed"])]
            out[(cfg, fault)] = {
                "runs": len(rs),
                "crashes": sum(_flag(r["collision"]) for r in rs),
                "timeouts": sum(_flag(r["timeout"]) for r in rs),
                "completed": len(done),
                "median_travel_time_s": statistics.median(done) if done else float("nan"),
                "mean_speed_mps": statistics.fmean(float(r["mean_speed_mps"]) for r in rs),
                "reverse_switches": statistics.fmean(float(r["reverse_switches"]) for r in rs),
                "forward_switches": statistics.fmean(float(r["forward_switches"]) for r in rs),
                "performant_share": statistics.fmean(float(r["performant_share"]) for r in rs),
            }
    return out


def claims(c: dict[tuple[str, str], dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    faults = sorted({f for _, f in c})
    for fault in [*faults, "all"]:
        fs = faults if fault == "all" else [fault]

        def tot(cfg: str, key: str, fs: list[str] = fs) -> int:
            return sum(int(c[(cfg, f)][key]) for f in fs if (cfg, f) in c)

        ds, idm = tot("DS", "crashes"), tot("idm", "crashes")
        row: dict[str, Any] = {
            "fault": fault,
            "DS_crashes": f"{ds}/{tot('DS', 'runs')}",
            "idm_crashes": f"{idm}/{tot('idm', 'runs')}",
            "learned_crashes": f"{tot('learned', 'crashes')}/{tot('learned', 'runs')}",
            "p_DS_vs_idm": fisher_two_sided(ds, tot("DS", "runs"), idm, tot("idm", "runs")),
        }
        if fault != "all":
            for cfg in ("learned", "idm", "SA", "GS", "DS"):
                row[f"time_{cfg}"] = c[(cfg, fault)]["median_travel_time_s"]
            row["rev_GS"] = c[("GS", fault)]["reverse_switches"]
            row["rev_DS"] = c[("DS", fault)]["reverse_switches"]
        out.append(row)
    return out


def plot(c: dict[tuple[str, str], dict[str, Any]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    faults = sorted({f for _, f in c})
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    width = 0.8 / len(CONFIGS)
    for j, (key, title) in enumerate((("crash_rate", "crashes / runs"),
                                      ("median_travel_time_s", "median travel time [s]"),
                                      ("reverse_switches", "reverse switches per run"))):
        ax = axes[j]
        for i, cfg in enumerate(CONFIGS):
            vals = []
            for f in faults:
                cell = c[(cfg, f)]
                vals.append(cell["crashes"] / cell["runs"] if key == "crash_rate" else cell[key])
            ax.bar([x + i * width for x in range(len(faults))], vals, width, label=cfg)
        ax.set_xticks([x + 0.4 - width / 2 for x in range(len(faults))], faults)
        ax.set_title(title)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("grid")
    ap.add_argument("--json", default=None)
    ap.add_argument("--plot", default=None)
    args = ap.parse_args()
    with open(args.grid, encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    c = cells(rows)
    print("| config | fault | runs | crashes | timeouts | median time s | mean speed m/s | "
          "fwd | rev | learned share |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (cfg, fault), v in sorted(c.items(), key=lambda kv: (kv[0][1], CONFIGS.index(kv[0][0]))):
        print(f"| {cfg} | {fault} | {v['runs']} | {v['crashes']} | {v['timeouts']} | "
              f"{v['median_travel_time_s']:.1f} | {v['mean_speed_mps']:.1f} | "
              f"{v['forward_switches']:.2f} | {v['reverse_switches']:.2f} | "
              f"{100 * v['performant_share']:.0f} % |")
    cl = claims(c)
    print()
    for r in cl:
        print(json.dumps(r))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"cells": {f"{k[0]}|{k[1]}": v for k, v in c.items()}, "claims": cl},
                      fh, indent=2)
    if args.plot:
        plot(c, args.plot)


if __name__ == "__main__":
    main()
