"""``rta bridge`` and ``python -m rta_sdk.integrations.zenoh``."""

from __future__ import annotations

import argparse
import sys
from typing import Any


def add_parser(sub: Any) -> None:
    p = sub.add_parser("bridge", help="run the arbiter as a Zenoh service (extra: zenoh)")
    _args(p)
    p.set_defaults(func=run)


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="bridge TOML (default: the built-in default)")
    p.add_argument("--print-default-config", action="store_true")


def run(args: argparse.Namespace) -> int:
    from rta_sdk import ConfigError

    from .bridge import run_daemon
    from .config import DEFAULT_CONFIG, load_bridge_config

    if args.print_default_config:
        print(DEFAULT_CONFIG, end="")
        return 0
    try:
        cfg = load_bridge_config(args.config)
    except ConfigError as exc:
        for p in exc.problems:
            print(f"rta bridge: {p}", file=sys.stderr)
        return 2
    return run_daemon(cfg)


def main() -> int:
    p = argparse.ArgumentParser(prog="python -m rta_sdk.integrations.zenoh")
    _args(p)
    return run(p.parse_args())
