"""Helpers for the ``rta`` subcommands that adapters and the lab add (entry-point group
``rta_sdk.cli``): what they print for the user, kept out of the library's modules."""

from __future__ import annotations

from typing import Any


def export_records(records: str, out: str, prog: str, exporter: str = "mcap",
                   **options: Any) -> int:
    """Decision records (JSON Lines) exported through a plug-in of the entry-point group
    ``rta_sdk.record_exporters`` (``mcap``: extra ``mcap``), for the commands' ``--mcap``
    options (``options``: the exporter's keywords, e.g. ``every`` for MCAP's decimation); what
    went wrong is printed for the user. Returns an exit code: 0 written, 1
    some records skipped, 2 nothing written (or no exporter)."""
    import sys
    from importlib import metadata

    from ._errors import RtaError

    group = metadata.entry_points(group="rta_sdk.record_exporters")
    eps = [e for e in group if e.name == exporter]
    try:
        if not eps:
            raise ImportError(f"no {exporter!r} record exporter is installed")
        export = eps[0].load()
    except ImportError as exc:
        print(f"{prog}: --{exporter}: {exc}: pip install 'rta-sdk[{exporter}]'", file=sys.stderr)
        return 2
    try:
        summary = export(records, out, **options)
    except RtaError as exc:
        print(f"{prog}: --{exporter}: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out} ({summary.written} records, {sum(summary.messages.values())} messages)")
    for problem in summary.problems:
        print(f"{prog}: --{exporter}: skipped {problem}", file=sys.stderr)
    return 2 if summary.written == 0 else (1 if summary.skipped else 0)
