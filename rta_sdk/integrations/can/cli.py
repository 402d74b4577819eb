"""``rta replay``: registered with the rta command through the ``rta_sdk.cli`` entry point.

Exit codes: 0 replayed cleanly; 1 replayed, with problems in the data (listed on stderr);
2 nothing replayed: a usage or input error (missing, empty or unreadable log, unknown
format, bad map, DBC or config). Only the standard library is imported until the command
runs, so that ``rta replay --help`` is immediate.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

DEFAULT_MAP = "toyota_speed"  # a shipped map (importlib.resources), see mapping.SHIPPED


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "replay",
        help="replay a CAN log through the arbiter (extra: can)",
        description="Replay a CAN log (candump .log, .asc, .blf, .trc, .csv, .mf4; .gz too) "
        "through the arbiter. Exit codes: 0 clean, 1 replayed with problems in the data, "
        "2 usage or input error.",
    )
    p.add_argument("log", nargs="+", help="a log; several logs, folders or globs: fleet replay; "
                   "sample:toyota_speed or sample:honda_speed: a shipped sample drive")
    p.add_argument("--dbc", default=None, help="DBC file (default: the map's)")
    p.add_argument(
        "--map",
        default=DEFAULT_MAP,
        help="signal map: a TOML file, or a shipped map's name: toyota_speed (default), "
        "honda_speed",
    )
    p.add_argument("--config", default=None, help="arbiter config TOML")
    p.add_argument("--strict-dbc", action="store_true", help="refuse a DBC with any problem")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--fast", action="store_true", help="as fast as possible, no pacing (the default)"
    )
    g.add_argument("--realtime", action="store_true", help="paced at the log's own speed")
    g.add_argument(
        "--pace", type=float, default=None, metavar="X", help="paced at X times the log's speed"
    )
    p.add_argument(
        "--records", default=None, help="decision records, JSON Lines (the file is truncated)"
    )
    p.add_argument("--append-records", action="store_true", help="append to --records instead")
    p.add_argument(
        "--mcap",
        default=None,
        metavar="FILE",
        help="also write the decision records as MCAP for Foxglove (extra: mcap): one "
        "record per step (the --records file too), see --mcap-every",
    )
    p.add_argument(
        "--mcap-every",
        type=int,
        default=1,
        metavar="N",
        help="with --mcap: of the steps without an event, switch or fault keep every N-th "
        "(default 1: every step); 0: only the records the arbiter writes by default",
    )
    p.add_argument(
        "--report",
        default=None,
        metavar="OUT",
        help="write OUT.json (summary) and OUT.png (timeline, extra: plot)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    fleet = p.add_argument_group("fleet replay (several logs, or --jobs)")
    from rta_sdk.lab.campaigns import add_executor_arguments

    add_executor_arguments(fleet, 0, workers_flags=("--jobs", "-j"))
    fleet.add_argument("--report-dir", default=None, help="one report per log in this folder")
    fleet.add_argument("--records-dir", default=None, help="one records file per log here")
    fleet.add_argument(
        "--aggregate",
        default=None,
        metavar="FILE",
        help="write per-log summaries and the aggregate as JSON",
    )
    p.set_defaults(func=run)
    from .gateway_cli import add_parser as add_gateway_parser

    add_gateway_parser(sub)  # rta can-gateway


def _err(msg: str) -> None:
    print(f"rta replay: {msg}", file=sys.stderr)


@contextlib.contextmanager
def _python_can_without_mf4(log: str) -> Iterator[None]:
    """python-can imports asammdf whenever it is installed (extra ``mf4``: about half a
    second), for its MF4 reader only. This command is its own process, and a log that is not
    MF4 does not need it: hide asammdf while python-can is first imported (cantools imports
    it), so that a small replay starts in well under a second either way."""
    if "can" in sys.modules or ".mf4" in log.lower()[-4:] or "asammdf" in sys.modules:
        yield
        return
    sys.modules["asammdf"] = None  # type: ignore[assignment]  # import asammdf -> ImportError
    try:
        import can  # noqa: F401
    except ImportError:
        pass
    finally:
        del sys.modules["asammdf"]
    yield


def run(args: argparse.Namespace) -> int:
    from .samples import SAMPLE_PREFIX, sample_path

    with contextlib.ExitStack() as stack:
        try:
            args.log = [stack.enter_context(sample_path(x)) if x.startswith(SAMPLE_PREFIX)
                        else x for x in args.log]
        except ValueError as exc:
            _err(str(exc))
            return 2
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from rta_sdk import ConfigError, RtaError, load_config

    from .fleet import expand_logs

    logs = expand_logs(args.log)
    if len(logs) != 1 or args.workers:
        return run_fleet_command(args, logs)
    args.log = logs[0]

    if args.pace is not None and not (args.pace > 0 and args.pace < float("inf")):
        _err(f"--pace: must be > 0, got {args.pace}")
        return 2
    from .dbc import load_dbc
    from .mapping import load_map, resolve
    from .replay import replay

    try:
        smap = load_map(args.map)
        dbc_path = (
            args.dbc if args.dbc else (resolve(smap, smap.dbc.path) if smap.dbc.path else None)
        )
        db = None
        if dbc_path is not None:
            with _python_can_without_mf4(args.log):
                db, skips = load_dbc(dbc_path, strict=args.strict_dbc or smap.dbc.strict)
            for skip in skips:
                _err(f"{dbc_path}: skipped line {skip.line}: {skip.reason}")
        cfg = load_config(args.config) if args.config else None
        if args.mcap and args.mcap_every < 0:
            _err("--mcap-every must be >= 0")
            return 2
        if args.mcap and args.mcap_every > 0:
            import dataclasses

            # Foxglove users scrub every step: the arbiter records each one
            base = cfg or load_config()
            cfg = dataclasses.replace(
                base, records=dataclasses.replace(base.records, every_step=True))
        pace = 1.0 if args.realtime else (args.pace or 0.0)
        tmp = tempfile.TemporaryDirectory() if args.mcap and not args.records else None
        records = args.records or (str(Path(tmp.name) / "records.jsonl") if tmp else None)
        rep = replay(
            args.log,
            smap,
            db,
            config=cfg,
            pace=pace,
            records=records,
            append_records=args.append_records,
        )
        if rep.input_error:
            for p in rep.problems:
                _err(p)
            return 2
        written = []
        if args.report:
            from .report import write_report

            written = write_report(rep, args.report)
    except ConfigError as exc:
        for p in exc.problems:
            _err(p)
        return 2
    except RtaError as exc:
        _err(str(exc))
        return 2
    _print_summary(rep)
    for w in written:
        print(f"wrote {w}")
    for p in rep.problems:
        _err(p)
    for n in rep.notes:
        if not n.startswith("speed check re-synchronised"):
            _err(f"note: {n}")
    if args.json:
        print(json.dumps(rep.summary()))
    code: int = rep.exit_code
    if args.mcap and records:
        code = max(code, export_mcap(records, args.mcap, "rta replay",
                                     every=max(args.mcap_every, 1)))
    if tmp is not None:
        tmp.cleanup()
    return code


def _print_summary(rep: Any) -> None:
    f = rep.frames
    rejected = f.get("rejected", {})
    print(
        f"{rep.log}: {f.get('read', 0)} frames over {rep.log_span_s:g} s ({rep.format}), "
        f"decoded {f.get('decoded', 0)}, rejected {sum(rejected.values())}"
        + (f" {rejected}" if rejected else "")
        + ", "
        f"not in the map: {len(f.get('not_in_map_ids', {}))} ids "
        f"({f.get('not_in_map_frames', 0)} frames)"
        + (f", skipped lines {f['skipped_lines']}" if f.get("skipped_lines") else "")
    )
    under = ", ".join(f"{c} {s:g} s" for c, s in rep.time_under_s.items())
    print(
        f"steps {rep.steps}; time under: {under or '-'}; switches forward "
        f"{rep.forward_switches}, reverse {rep.reverse_switches}; faults {rep.faults or '{}'}"
    )
    for name, s in rep.sources.items():
        parts = []
        if s["faulty_steps"]:
            faults = ", ".join(f"{k} {v}" for k, v in s["faults"].items())
            parts.append(
                f"faulty {s['faulty_steps']} steps ({faults}), first fault at "
                f"{s['first_fault_t_s']:g} s, max |off the fused| {s['max_abs_residual_mps']:g} m/s"
            )
        if s["silent_steps"]:
            parts.append(f"silent {s['silent_steps']} steps (no sample for max_gap_s)")
        if parts:
            print(f"speed source {name}: " + "; ".join(parts))


def run_fleet_command(args: argparse.Namespace, logs: list[str]) -> int:
    """Many logs in parallel: one summary line and report per log, then the aggregate."""
    import os
    from pathlib import Path

    from rta_sdk import ConfigError
    from rta_sdk.lab.campaigns import executor_from_args

    from .fleet import LOG_SUFFIXES, ReplayTask, report_prefix, run_fleet

    if not logs:
        _err(f"no log files found in {' '.join(args.log)} (suffixes: {', '.join(LOG_SUFFIXES)})")
        return 2
    if args.report or args.records:
        _err("with several logs use --report-dir and --records-dir")
        return 2
    if args.realtime or args.pace:
        _err("fleet replay runs as fast as possible (no --realtime, --pace)")
        return 2
    for d in (args.report_dir, args.records_dir):
        if d:
            os.makedirs(d, exist_ok=True)
    tasks = [
        ReplayTask(
            log,
            args.map,
            args.dbc,
            args.config,
            args.strict_dbc,
            report_prefix(args.report_dir, log, i),
            None
            if not args.records_dir
            else str(Path(args.records_dir) / f"{i:04d}-{Path(log).name}.jsonl"),
        )
        for i, log in enumerate(logs)
    ]
    if not args.workers:
        args.workers = min(len(tasks), os.cpu_count() or 1)
    try:
        ex = executor_from_args(args)
    except ConfigError as exc:
        for p in exc.problems:
            _err(p)
        return 2
    try:
        per_log, agg = run_fleet(tasks, ex)
    finally:
        close = getattr(ex, "close", None)
        if close is not None:
            close()
    for s in per_log:
        rate = f", {s['frames_per_s']:g} frames/s" if s.get("frames_per_s") else ""
        print(
            f"{s['log']}: exit {s['exit_code']}, steps {s.get('steps', 0)}, "
            f"faults {s.get('faults') or '{}'}{rate}"
        )
        for p in s.get("problems", []):
            _err(f"{s['log']}: {p}")
    print(
        f"{agg['logs']} logs: {agg['steps']} steps, switches forward "
        f"{agg['forward_switches']}, reverse {agg['reverse_switches']}; faults "
        f"{agg['faults'] or '{}'}; {agg['frames']} frames, {agg['frames_per_cpu_s']} frames "
        "per CPU second"
    )
    if args.aggregate:
        Path(args.aggregate).write_text(
            json.dumps({"logs": per_log, "aggregate": agg}, indent=2) + "\n", encoding="utf-8"
        )
        print(f"wrote {args.aggregate}")
    if args.json:
        print(json.dumps(agg))
    return int(agg["exit_code"])


def export_mcap(records: str, mcap: str, prog: str, every: int = 1) -> int:
    """``records`` as MCAP (:func:`rta_sdk.adapters.export_records`); an exit code."""
    from rta_sdk.adapters import export_records

    return export_records(records, mcap, prog, every=every)
