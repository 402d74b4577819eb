"""``rta records export --mcap FILE RECORDS.jsonl`` (extra ``mcap``), registered with the rta
command through the ``rta_sdk.cli`` entry point.

Exit codes: 0 every record exported; 1 exported, some records skipped (listed on stderr);
2 nothing exported (a missing or unreadable file, a line that is not a record, no output).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any


def add_parser(sub: Any) -> None:
    p = sub.add_parser("records", help="work with decision records (export: extra mcap)")
    s = p.add_subparsers(dest="records_command", required=True)
    e = s.add_parser(
        "export",
        help="export decision records (JSON Lines) as MCAP for Foxglove",
        description="Export decision records as MCAP: channels /rta/controller, "
        "/rta/decision, /rta/verdicts, /rta/scores, /rta/inputs (JSON with JSON Schema). "
        "Open the file in Foxglove with the layout `rta records layout` writes. Exit codes: "
        "0 all exported, 1 some records skipped, 2 nothing exported.",
    )
    e.add_argument("records", help="decision records, JSON Lines (rta demo/replay --records)")
    e.add_argument("--mcap", required=True, metavar="FILE", help="the MCAP file to write")
    e.add_argument(
        "--start-ns",
        type=int,
        default=0,
        metavar="NS",
        help="log time of t_s = 0 [ns since the epoch] (default 0)",
    )
    e.add_argument(
        "--every",
        type=int,
        default=1,
        metavar="N",
        help="decimate: of the records without an event, switch or fault write every N-th "
        "(default 1: all)",
    )
    e.set_defaults(func=run_export)
    lay = s.add_parser("layout", help="write the Foxglove layout over the exported channels")
    lay.add_argument("--out", default="rta-layout.json", help="file to write (default: "
                     "rta-layout.json; - for standard output)")
    lay.set_defaults(func=run_layout)


def run_layout(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .mcap_export import layout_json

    text = layout_json()
    if args.out == "-":
        sys.stdout.write(text)
        return 0
    Path(args.out).write_text(text, "utf-8")
    print(f"wrote {args.out}: import it in Foxglove (Layouts, Import from file), then open "
          "an MCAP file from rta records export, rta replay --mcap or rta eval demo --mcap")
    return 0


def run_export(args: argparse.Namespace) -> int:
    from rta_sdk import RtaError

    try:
        from .mcap_export import export_file
    except ImportError as exc:
        print(f"rta records export: {exc}", file=sys.stderr)
        return 2
    try:
        if args.every < 1:
            print("rta records export: --every must be >= 1", file=sys.stderr)
            return 2
        summary = export_file(args.records, args.mcap, start_ns=args.start_ns,
                              every=args.every)
    except RtaError as exc:
        print(f"rta records export: {exc}", file=sys.stderr)
        return 2
    return report(summary, args.mcap, "rta records export")


def report(summary: Any, path: str, prog: str) -> int:
    """Print what an export wrote; the exit code (0 all, 1 some skipped, 2 none)."""
    span = summary.span_s
    where = f" over {span[0]:g}-{span[1]:g} s" if span else ""
    cut = f" ({summary.decimated} quiet ones left out)" if summary.decimated else ""
    print(
        f"wrote {path}: {summary.written} of {summary.records} records{where}{cut}, "
        f"{sum(summary.messages.values())} messages on {len(summary.messages)} channels"
    )
    for p in summary.problems:
        print(f"{prog}: skipped {p}", file=sys.stderr)
    if summary.skipped > len(summary.problems):
        print(f"{prog}: ... {summary.skipped} skipped in all", file=sys.stderr)
    if summary.written == 0:
        return 2
    return 1 if summary.skipped else 0
