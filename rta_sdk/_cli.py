"""The ``rta`` command. The library never reads sys.argv; only this module does."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from ._errors import ConfigError, RtaError
from ._version import __version__


def _cmd_config_check(args: argparse.Namespace) -> int:
    from ._config import load_config, to_toml

    try:
        cfg = load_config(args.file)
    except ConfigError as exc:
        print(f"{args.file}: {len(exc.problems)} problem(s)", file=sys.stderr)
        for p in exc.problems:
            print(f"  - {p}", file=sys.stderr)
        return 2
    print(f"# {args.file}: valid; resolved configuration:")
    print(to_toml(cfg.to_dict()), end="")
    return 0


def _cmd_config_default(args: argparse.Namespace) -> int:
    from ._config import default_config_text

    print(default_config_text(), end="")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from ._demo import run_demo

    res = run_demo(
        strategy=args.strategy, surrogate=args.surrogate, seed=args.seed, records_path=args.records
    )
    if args.json:
        print(json.dumps(res.summary, indent=2))
        return 0
    print(f"rta demo: strategy={args.strategy} surrogate={args.surrogate} seed={args.seed}")
    print("decision timeline: the steps with a decision event, a switch or a fault")
    print("  columns: time, route segment, speed [m/s], events, -> controller in charge,")
    print("  switch, reason; then per controller its surrogate scores as performance/collision")
    print("  (normalised speed / collision likelihood)")
    for line in res.timeline:
        print("  " + line)
    print("summary:")
    for k, v in res.summary.items():
        print(f"  {k}: {_plain(v)}")
    return 0


def _plain(v: object) -> str:
    """A summary value for people: counts as 'name n, ...' (none: '-'), not dict reprs."""
    if isinstance(v, dict):
        return ", ".join(f"{k} {_plain(x)}" for k, x in v.items()) or "-"
    if isinstance(v, (list, tuple)):
        return ", ".join(_plain(x) for x in v) or "-"
    if v is None:
        return "-"
    return str(v)


def _cmd_monitor(args: argparse.Namespace) -> int:
    from ._monitors.features import FeatureOodDetector, ood_monitor
    from ._monitors.image import BlurMonitor, OcclusionMonitor, load_image
    from ._monitors.ood import OodDetector

    mon: OcclusionMonitor | BlurMonitor | OodDetector | FeatureOodDetector
    if args.kind == "occlusion":
        mon = OcclusionMonitor.as_coded() if args.as_coded else OcclusionMonitor()
    elif args.kind == "blur":
        mon = BlurMonitor()
    else:
        opts = {"tail": args.tail} if args.tail != "upper" else {}
        mon = ood_monitor(models_dir=args.models, method=args.ood_method, **opts)
    rows = []
    rc = 0
    for i, path in enumerate(args.images):
        try:
            img = load_image(path)
            a = mon.assess(img, float(i))
            if a.verdict.name == "CRITICAL" and rc == 0:
                rc = 1  # a frame the monitor condemns: a script can tell without parsing
            rows.append(
                {
                    "image": path,
                    "verdict": a.verdict.name,
                    "margin": round(a.margin, 4),
                    "detail": a.detail,
                }
            )
        except Exception as exc:  # one bad file (unreadable, a decompression bomb) is reported
            rows.append(
                {
                    "image": path,
                    "verdict": "UNKNOWN",
                    "margin": 0.0,
                    "detail": f"cannot read: {exc}",
                }
            )
            rc = 2
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            print(f"{r['verdict']:<9} {r['margin']:>9.4f}  {r['image']}  ({r['detail']})")
    return rc


def build_parser() -> argparse.ArgumentParser:
    from ._config import STRATEGIES

    p = argparse.ArgumentParser(
        prog="rta", description="rta-sdk: Dynamic Simplex runtime assurance"
    )
    p.add_argument("--version", action="version", version=f"rta-sdk {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="run the built-in drive through the real arbiter")
    d.add_argument("--strategy", default="dynamic-simplex", choices=STRATEGIES)
    d.add_argument("--surrogate", default="onnx", choices=("onnx", "table"))
    d.add_argument("--seed", type=int, default=1)
    d.add_argument("--json", action="store_true", help="print only the summary as JSON")
    d.add_argument("--records", default="", help="write the decision records (JSON Lines) here")
    d.set_defaults(func=_cmd_demo)

    m = sub.add_parser(
        "monitor",
        help="run a camera monitor on image files (OOD: as a stream)",
        description="Exit status: 0 no frame CRITICAL, 1 some frame CRITICAL, "
        "2 some file could not be read.",
    )
    m.add_argument("kind", choices=("occlusion", "blur", "ood"))
    m.add_argument("images", nargs="+")
    m.add_argument("--json", action="store_true")
    m.add_argument("--as-coded", action="store_true", help="occlusion: the authors' variant")
    m.add_argument("--tail", choices=("upper", "two-sided"), default="upper", help="ood p-values")
    m.add_argument("--method", dest="ood_method", choices=("auto", "features", "vae"),
                   default="auto", help="ood: the feature monitor, the VAE, or auto (features "
                   "when the model set has them)")
    m.add_argument("--models", default=None, help="models directory (default: shipped)")
    m.set_defaults(func=_cmd_monitor)

    c = sub.add_parser("config", help="check or print configuration")
    csub = c.add_subparsers(dest="config_command", required=True)
    chk = csub.add_parser("check", help="validate a TOML config and print it resolved")
    chk.add_argument("file")
    chk.set_defaults(func=_cmd_config_check)
    dft = csub.add_parser("default", help="print the documented default config")
    dft.set_defaults(func=_cmd_config_default)

    from importlib import metadata

    for ep in metadata.entry_points(group="rta_sdk.cli"):
        # the adapters (integrations/) and the lab add their own subcommands; the core never
        # imports them
        try:
            ep.load()(sub)
        except ImportError as exc:
            missing = sub.add_parser(ep.name, help=f"(unavailable: {exc})")
            missing.set_defaults(func=lambda a, n=ep.name, e=exc: _unavailable(n, e))
    return p


def _unavailable(name: str, exc: Exception) -> int:
    print(f"rta {name}: unavailable: {exc}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        rc: int = args.func(args)
        return rc
    except RtaError as exc:
        print(f"rta: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"rta: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
