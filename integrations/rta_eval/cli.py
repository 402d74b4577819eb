"""``rta eval run|report`` (extras sim, plot)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

DEFAULT_DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "dynamic-simplex"


def add_parser(sub: Any) -> None:
    p = sub.add_parser("eval", help="trace-driven experiments on the authors' CARLA runs")
    s = p.add_subparsers(dest="eval_command", required=True)
    r = s.add_parser("run", help="run the grid of configurations x tracks x runs x faults")
    r.add_argument("--out", default="out/eval")
    r.add_argument("--data-dir", default=str(DEFAULT_DATA))
    r.add_argument("--outcomes", default=None, help="17-column CSV of segment outcomes")
    r.add_argument("--runs", type=int, default=30)
    r.add_argument("--quick", action="store_true", help="3 runs, one fault mode (for CI)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    r.set_defaults(func=_run)
    q = s.add_parser("report", help="summary and plots from a results folder")
    q.add_argument("folder")
    q.set_defaults(func=_report)


def _run(args: argparse.Namespace) -> int:
    import sys

    from .campaign import grid, local_executor, run_campaign

    data = Path(args.data_dir)
    outcomes = Path(args.outcomes) if args.outcomes else data / "historical_segments.csv"
    if not (data / "tracks").is_dir() or not outcomes.is_file():
        print(f"rta eval: needs {data}/tracks and {outcomes}", file=sys.stderr)
        return 2
    tasks = grid(
        3 if args.quick else args.runs,
        faults=("none",) if args.quick else ("none", "permanent", "intermittent"),
        seed=args.seed,
    )
    path = run_campaign(
        tasks, Path(args.out), local_executor(str(data), str(outcomes), args.workers)
    )
    print(f"wrote {path} ({len(tasks)} runs) and {path.parent / 'summary.json'}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from .campaign import report

    for p in report(Path(args.folder)):
        print(f"wrote {p}")
    return 0
