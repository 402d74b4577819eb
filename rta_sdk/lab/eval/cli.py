"""``rta eval run|report`` (extras sim, plot)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from rta_sdk.lab.datasets import default_dynamic_simplex_dir, missing_data_hint

# the authors' data are not shipped: `rta data fetch` builds them (rta_sdk.lab.datasets says
# where they are looked for)
DEFAULT_DATA = default_dynamic_simplex_dir()


def add_parser(sub: Any) -> None:
    from rta_sdk.lab.campaigns import add_executor_arguments

    p = sub.add_parser("eval", help="trace-driven experiments on the authors' CARLA runs")
    s = p.add_subparsers(dest="eval_command", required=True)
    r = s.add_parser("run", help="run the grid of configurations x tracks x runs x faults")
    r.add_argument("--out", default="out/eval")
    r.add_argument("--data-dir", default=str(DEFAULT_DATA))
    r.add_argument("--outcomes", default=None, help="17-column CSV of segment outcomes")
    r.add_argument("--runs", type=int, default=30)
    r.add_argument("--quick", action="store_true", help="3 runs, one fault mode (for CI)")
    r.add_argument("--seed", type=int, default=0)
    add_executor_arguments(r, os.cpu_count() or 1)
    r.add_argument(
        "--experiment",
        default="main",
        choices=("main", "ablation", "sensitivity", "cost", "all"),
        help="main: 5 configs x 4 tracks x 3 faults; ablation: D/ND x myopic/"
        "non-myopic; sensitivity: a1, a3 in 0..1 (a2 = 1); cost: planner iterations",
    )
    r.set_defaults(func=_run)
    dm = s.add_parser("demo", help="one DS drive with a camera fault in the simulator")
    dm.add_argument("--data-dir", default=str(DEFAULT_DATA))
    dm.add_argument("--track", type=int, default=1, choices=(1, 2, 3, 4))
    dm.add_argument("--fault", default="permanent", choices=("none", "permanent", "intermittent"))
    dm.add_argument("--seed", type=int, default=3)
    dm.add_argument("--records", default=None, help="decision records, JSON Lines (truncated)")
    dm.add_argument(
        "--mcap",
        default=None,
        metavar="FILE",
        help="the drive's decision records, one per step, as MCAP for Foxglove (extra: mcap)",
    )
    dm.set_defaults(func=_demo)
    q = s.add_parser("report", help="summary and plots from a results folder")
    q.add_argument("folder")
    q.set_defaults(func=_report)


def _run(args: argparse.Namespace) -> int:
    import sys

    from rta_sdk.lab.campaigns import executor_from_args

    from .campaign import (
        ablation_grid,
        cost_grid,
        failures,
        grid,
        run_campaign,
        sensitivity_grid,
        worker_setup,
    )

    data = Path(args.data_dir)
    outcomes = Path(args.outcomes) if args.outcomes else data / "historical_segments.csv"
    if not (data / "tracks").is_dir() or not outcomes.is_file():
        print(f"rta eval: needs {data}/tracks and {outcomes}: {missing_data_hint(data)}",
              file=sys.stderr)
        return 2
    # the default outcome file is the surrogate's training file: only its held-out rows are
    # drawn; a file given with --outcomes is used whole
    setup = worker_setup(str(data), str(outcomes), held_out_only=args.outcomes is None)
    ex = executor_from_args(args)
    runs = 3 if args.quick else args.runs
    which = (
        ("main", "ablation", "sensitivity", "cost")
        if args.experiment == "all"
        else (args.experiment,)
    )
    for name in which:
        if name == "main":
            faults = ("none",) if args.quick else ("none", "permanent", "intermittent")
            tasks = grid(runs, faults=faults, seed=args.seed)
        elif name == "ablation":
            tasks = ablation_grid(runs, seed=args.seed)
        elif name == "sensitivity":
            tasks = sensitivity_grid(max(1, runs // 3), seed=args.seed)
        else:
            tasks = cost_grid(max(1, runs // 3), seed=args.seed)
        out = Path(args.out) if len(which) == 1 else Path(args.out) / name
        path = run_campaign(tasks, out, ex, setup)
        print(f"wrote {path} ({len(tasks)} runs) and {path.parent / 'summary.json'}")
        lost = failures(out)
        if lost:
            print(
                f"rta eval: {len(lost)} runs failed; see {out / 'failures.json'}", file=sys.stderr
            )
            return 1
    return 0


def _demo(args: argparse.Namespace) -> int:
    import sys

    import numpy as np

    from .sim import Outcomes, load_track, run, to_row

    data = Path(args.data_dir)
    if not (data / "historical_segments.csv").is_file():
        print(f"rta eval demo: {missing_data_hint(data)}", file=sys.stderr)
        return 2
    import tempfile

    from rta_sdk import RtaError
    from rta_sdk._records import RecordWriter

    o = Outcomes(data / "historical_segments.csv")
    w = np.loadtxt(data / "weather.csv", delimiter=",", ndmin=2)
    with tempfile.TemporaryDirectory() as tmp:
        path = args.records or (str(Path(tmp) / "records.jsonl") if args.mcap else None)
        try:
            writer = RecordWriter(path, mode="w") if path else None
        except RtaError as exc:
            print(f"rta eval demo: {exc}", file=sys.stderr)
            return 2
        try:
            r = run(
                o,
                load_track(data, args.track),
                "DS",
                args.fault,
                args.seed,
                w,
                timeline=True,
                records=writer,
                record_every_step=bool(args.mcap),
            )
        finally:
            if writer is not None:
                writer.close()
        print(f"DS on track {args.track}, fault {args.fault}, seed {args.seed}:")
        for line in r.timeline:
            print("  " + line)
        for k, v in to_row(r).items():
            print(f"  {k}: {v}")
        if args.mcap and path:
            return export_mcap(path, args.mcap, "rta eval demo")
    return 0


def _report(args: argparse.Namespace) -> int:
    from .campaign import report

    for p in report(Path(args.folder)):
        print(f"wrote {p}")
    return 0


def export_mcap(records: str, mcap: str, prog: str) -> int:
    """``records`` as MCAP (:func:`rta_sdk.adapters.export_records`); an exit code."""
    from rta_sdk.adapters import export_records

    return export_records(records, mcap, prog)
