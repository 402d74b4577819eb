"""``rta replay``: registered with the rta command through the ``rta_sdk.cli`` entry point."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

DEFAULT_MAP = Path(__file__).parent / "data" / "toyota_speed.toml"


def add_parser(sub: Any) -> None:
    p = sub.add_parser("replay", help="replay a CAN log through the arbiter (extra: can)")
    p.add_argument("log")
    p.add_argument("--dbc", default=None, help="DBC file (default: the map's)")
    p.add_argument("--map", default=str(DEFAULT_MAP), help="signal map TOML")
    p.add_argument("--config", default=None, help="arbiter config TOML")
    p.add_argument("--strict-dbc", action="store_true", help="refuse a DBC with any problem")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--fast", action="store_true", help="as fast as possible (default)")
    g.add_argument("--realtime", action="store_true", help="at the log's pace")
    p.add_argument("--records", default=None, help="decision records, JSON Lines")
    p.add_argument("--report", default=None, help="summary JSON and timeline PNG path")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rta_sdk import ConfigError, RtaError, load_config

    from .dbc import load_dbc
    from .mapping import load_map, resolve
    from .replay import replay, write_report

    try:
        smap = load_map(args.map)
        dbc_path = (
            Path(args.dbc)
            if args.dbc
            else (resolve(smap, smap.dbc.path) if smap.dbc.path else None)
        )
        db = None
        if dbc_path is not None:
            db, skips = load_dbc(dbc_path, strict=args.strict_dbc or smap.dbc.strict)
            for skip in skips:
                print(
                    f"rta replay: {dbc_path}: skipped line {skip.line}: {skip.reason}",
                    file=sys.stderr,
                )
        cfg = load_config(args.config) if args.config else None
        rep = replay(args.log, smap, db, config=cfg, realtime=args.realtime, records=args.records)
    except ConfigError as exc:
        for p in exc.problems:
            print(f"rta replay: {p}", file=sys.stderr)
        return 2
    except RtaError as exc:
        print(f"rta replay: {exc}", file=sys.stderr)
        return 2
    if args.report:
        for w in write_report(rep, args.report):
            print(f"wrote {w}")
    summary = rep.summary()
    f = summary["frames"]
    print(
        f"{rep.log}: {f.get('read', 0)} frames over {rep.log_span_s:.2f} s, "
        f"decoded {f.get('decoded', 0)}, "
        f"rejected {f.get('rejected', {})}, unknown ids {len(f.get('unknown_ids', {}))} "
        f"({f.get('unknown_frames', 0)} frames)"
    )
    print(
        f"steps {rep.steps}; time under {rep.time_under_s}; "
        f"switches forward {rep.forward_switches}, "
        f"reverse {rep.reverse_switches}; faults {rep.faults}"
    )
    for p in rep.problems:
        print(f"rta replay: {p}", file=sys.stderr)
    if getattr(args, "json", False):
        print(json.dumps(summary))
    return 1 if rep.partial else 0
