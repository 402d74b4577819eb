"""``rta train``: build the shipped models, and evaluate them on any CSV."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from typing import Any

import numpy as np


def add_parser(sub: Any) -> None:
    t = sub.add_parser("train", help="train surrogate and generative models, or evaluate them")
    tsub = t.add_subparsers(dest="train_command", required=True)
    s = tsub.add_parser("surrogate", help="train the surrogate models (extra: train)")
    s.add_argument("--data", required=True,
                   help="the authors' 17-column segment CSV, or with --schema a table with a "
                   "header of any environment (docs/gym.md)")
    s.add_argument("--schema", default=None,
                   help="the table's description (schema.json: features, controllers; the "
                   "format `rta sim collect` writes)")
    s.add_argument("--out", default="models")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--folds", type=int, default=5)
    s.set_defaults(func=_cmd_train)
    a = tsub.add_parser("all", help="rebuild every model of a set from its data folder")
    a.add_argument("--data-dir", default=None,
                   help="the authors' data (default: the folder `rta data fetch` builds, see "
                   "`rta data where`), or the folder `rta sim collect` wrote")
    a.add_argument("--out", default="models")
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--folds", type=int, default=5)
    a.add_argument("--testbed", default="carla", choices=("carla", "highway"),
                   help="carla: the authors' 17-column table (default); highway: a folder "
                   "with schema.json and segments.csv from the highway-env testbed")
    a.set_defaults(func=_cmd_all)
    o = tsub.add_parser(
        "ood",
        help="train and calibrate the OOD detector on your camera's frames (extra: train)",
        description="Train the OOD VAE on nominal frames, export it to ONNX under a manifest, "
        "calibrate it and write a calibration report. Without --calib-frames the frames (in "
        "name order) are cut into contiguous stretches by --roles (T train, C calibrate, "
        "H hold out); with it, every frame trains and the calibration folder's last quarter "
        "is held out. Use the result with `rta monitor ood --models OUT`.",
    )
    o.add_argument("--frames", required=True, help="folder of nominal .png frames, one drive")
    o.add_argument(
        "--method", choices=("features", "vae"), default="features",
        help="features (default): the pretrained EfficientNet-Lite0 backbone exported to ONNX, "
        "a nearest-neighbour feature score and image statistics, calibrated on blocks of the "
        "frames (minutes); vae: the paper's VAE, trained (--epochs) and calibrated by --roles",
    )
    o.add_argument("--block", type=int, default=None,
                   help="features: frames per calibration block (default 10)")
    o.add_argument("--calib-frames", default=None, help="folder of other nominal frames")
    o.add_argument("--out", required=True, help="model set folder to write")
    o.add_argument("--epochs", type=int, default=300)
    o.add_argument("--seed", type=int, default=0)
    o.add_argument("--input-hw", default=None,
                   help="model input, HxW (vae: multiples of 8, default 72x128; features: "
                   "multiples of 32, default 128x224)")
    o.add_argument(
        "--roles",
        default=None,
        help="one letter per stretch: T train, C calibrate, H hold out, - unused "
        "(default: the shipped recipe, TTTTCCT-HHH-TTTTCCTT, needs >= 20 frames)",
    )
    o.add_argument("--guard", type=int, default=None, help="frames dropped between roles")
    o.add_argument("--augment", choices=("none", "nominal", "strong"), default=None)
    o.add_argument("--calib-copies", type=int, default=None, help="augmented copies per frame")
    o.add_argument("--score", choices=("mse", "relative", "coarse"), default=None)
    o.set_defaults(func=_cmd_ood)
    p = tsub.add_parser("policy", help="behaviour-clone the testbed's driving policy (torch)")
    p.add_argument("--data", required=True, nargs="+", help="demonstration .npz files")
    p.add_argument("--out", required=True, help="the model set's folder")
    p.add_argument("--epochs", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lr", type=float, default=1e-3,
                   help="Adam's initial learning rate (cosine decay to 0); DAgger rounds "
                   "continue at a lower one")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--init", default=None, help="torch state to continue from (DAgger)")
    p.add_argument("--save-state", default=None, help="keep the torch state here")
    p.set_defaults(func=_cmd_policy)
    e = tsub.add_parser("evaluate", help="metrics of the shipped models on a CSV")
    e.add_argument("--data", required=True,
                   help="the authors' 17-column CSV, or a folder `rta sim collect` wrote "
                   "(schema.json + segments.csv)")
    e.add_argument("--models", default=None, help="models directory (default: shipped)")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=_cmd_evaluate)


def _command(verb: str, *pairs: tuple[str, object]) -> str:
    """The command line that reproduces a training run (recorded in the manifest)."""
    return f"rta train {verb} " + " ".join(
        f"{flag} {shlex.quote(str(value))}" for flag, value in pairs
    )


def _bar(total: int, desc: str) -> Any:
    """A tqdm progress bar on stderr, or None without tqdm."""
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, desc=desc, file=sys.stderr)


def _cmd_policy(args: argparse.Namespace) -> int:
    from .policy import train_policy, write_policy_entry

    cmd = "rta train policy --data " + " ".join(shlex.quote(d) for d in args.data) + " " + \
        " ".join(f"{f} {shlex.quote(str(v))}" for f, v in (
            ("--out", args.out), ("--epochs", args.epochs), ("--seed", args.seed),
            ("--lr", args.lr))) + (
            f" --init {shlex.quote(args.init)}" if args.init else "")
    bar = _bar(args.epochs, "policy")

    def progress(ep: int, m: dict[str, float]) -> None:
        if bar is not None:
            bar.set_postfix_str(f"accel MAE {m['accel_mae']:.3f}")
            bar.update(1)

    entry = train_policy(args.data, args.out, epochs=args.epochs, seed=args.seed, lr=args.lr,
                         threads=args.threads, command=cmd, progress=progress,
                         init=args.init, save_state=args.save_state)
    if bar is not None:
        bar.close()
    write_policy_entry(args.out, entry)
    m = entry["metrics_validation"]
    print(f"wrote {args.out}/{entry['file']} (validation: accel MAE {m['accel_mae']:.3f} m/s^2, "
          f"baseline {m['accel_mae_baseline']:.3f}; lane-change recall "
          f"{m['lane_change_recall']:.2f}; ONNX vs torch {entry['export_max_abs_error']:.2g})")
    return 0


def _cmd_all(args: argparse.Namespace) -> int:
    if args.data_dir is None:
        if args.testbed != "carla":
            print("rta train all --testbed highway: give --data-dir (the folder `rta sim "
                  "collect` wrote)", file=sys.stderr)
            return 2
        from rta_sdk.lab.datasets import default_dynamic_simplex_dir, missing_data_hint

        found = default_dynamic_simplex_dir()
        args.data_dir = str(found)
        if not (found / "historical_segments.csv").is_file():
            print(f"rta train all: {missing_data_hint(found)}", file=sys.stderr)
            return 2
    if args.testbed != "carla":
        return _cmd_all_testbed(args)
    from pathlib import Path

    from .generative import build_generative

    cmd = _command(
        "all",
        ("--data-dir", args.data_dir),
        ("--out", args.out),
        ("--seed", args.seed),
        ("--folds", args.folds),
    )
    gen = build_generative(args.data_dir, args.out, command=cmd)
    occ = gen["provenance"]["occlusion"]
    print(
        f"wrote {args.out}/generative.json (occlusion fit: rmse {occ['rmse']:.4f}, "
        f"max error {occ['max_abs_error']:.4f}, c = {occ['c']:.2f})"
    )
    args.data = str(Path(args.data_dir) / "historical_segments.csv")
    rc = _cmd_train(args, cmd)
    frames = Path(args.data_dir) / "camera"
    if rc == 0 and frames.is_dir():
        from .ood import train_ood

        bar = _bar(300, "OOD VAE")
        res = train_ood(
            frames,
            args.out,
            seed=args.seed,
            progress=(lambda ep, loss: bar.update(1)) if bar else None,
        )
        if bar is not None:
            bar.close()
        print(f"wrote {args.out}/{res.entry['file']} and its calibration scores")
        from .ood_features import train_feature_ood

        fres = train_feature_ood(
            frames, args.out,
            command=_command("ood", ("--frames", str(frames)), ("--out", args.out)),
        )
        print(f"wrote {args.out}/{fres.entry['file']} (the feature OOD monitor, the default), "
              f"its bank and calibration")
    return rc


def _parse_hw(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--input-hw {text!r}: expected HxW, for example 72x128") from None
    return h, w


def _cmd_ood_features(args: argparse.Namespace) -> int:
    from .ood_features import BLOCK, GUARD, INPUT_HW, train_feature_ood

    try:
        hw = _parse_hw(args.input_hw) if args.input_hw else INPUT_HW
        if hw[0] % 32 or hw[1] % 32 or not (32 <= hw[0] <= 1024 and 32 <= hw[1] <= 1024):
            raise ValueError(f"--input-hw {args.input_hw}: multiples of 32 in 32..1024")
        block = BLOCK if args.block is None else int(args.block)
        guard = GUARD if args.guard is None else int(args.guard)
        if block < 1 or guard < 0:
            raise ValueError("--block must be >= 1 and --guard >= 0")
    except ValueError as exc:
        print(f"rta train ood: {exc}", file=sys.stderr)
        return 2
    pairs: list[tuple[str, object]] = [("--frames", args.frames), ("--out", args.out)]
    pairs += [("--input-hw", f"{hw[0]}x{hw[1]}"), ("--block", block), ("--guard", guard)]
    bar = None

    def progress(i: int, n: int) -> None:
        nonlocal bar
        if bar is None:
            bar = _bar(n, "OOD features")
        if bar is not None:
            bar.update(1)

    try:
        res = train_feature_ood(args.frames, args.out, input_hw=hw, block=block, guard=guard,
                                command=_command("ood", *pairs), progress=progress)
    except (FileNotFoundError, ValueError) as exc:
        print(f"rta train ood: {exc}", file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.close()
    e = res.entry
    print(f"wrote {args.out}/{e['file']} ({e['storage']} weights, export error "
          f"{e['export_max_abs_error']:.1e}), {e['bank']['file']}, "
          f"{e['calibration']['file']} and manifest.json ({e['frames']} frames)")
    q = [50.0, 90.0, 99.0]
    fq = ", ".join(f"{v:.3f}" for v in np.percentile(res.feature_scores, q))
    sq = ", ".join(f"{v:.2f}" for v in np.percentile(res.stats_scores, q))
    print(f"calibration (p50, p90, p99): feature distance {fq}; statistics distance {sq}")
    print(f"use it: rta monitor ood --models {shlex.quote(str(args.out))} FRAMES...")
    return 0


def _cmd_ood(args: argparse.Namespace) -> int:
    if args.method == "features":
        return _cmd_ood_features(args)
    from dataclasses import replace

    from .ood import OodRecipe, train_ood
    from .ood_report import calibration_report, format_report, write_report

    try:
        fields: dict[str, Any] = {
            "epochs": args.epochs,
            "seed": args.seed,
            "input_hw": _parse_hw(args.input_hw or "72x128"),
        }
        for name in ("roles", "guard", "augment", "calib_copies", "score"):
            if getattr(args, name) is not None:
                fields[name] = getattr(args, name)
        recipe = replace(OodRecipe(), **fields)
    except ValueError as exc:
        print(f"rta train ood: {exc}", file=sys.stderr)
        return 2
    pairs: list[tuple[str, object]] = [("--frames", args.frames)]
    if args.calib_frames:
        pairs.append(("--calib-frames", args.calib_frames))
    pairs += [("--out", args.out), ("--epochs", args.epochs), ("--seed", args.seed)]
    pairs += [("--input-hw", args.input_hw or "72x128"), ("--method", "vae")]
    bar = _bar(recipe.epochs, "OOD VAE")

    def progress(ep: int, loss: float) -> None:
        if bar is not None:
            bar.set_postfix_str(f"loss {loss:.1f}")
            bar.update(1)

    try:
        res = train_ood(
            args.frames,
            args.out,
            calib_dir=args.calib_frames,
            recipe=recipe,
            progress=progress,
            command=_command("ood", *pairs),
        )
    except (FileNotFoundError, ValueError) as exc:
        print(f"rta train ood: {exc}", file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.close()
    rep = calibration_report(res)
    print(f"wrote {args.out}/{res.entry['file']}, ood_calibration.json and manifest.json")
    print(format_report(rep))
    for msg in write_report(rep, res, args.out):
        print(msg)
    print(f"use it: rta monitor ood --models {shlex.quote(str(args.out))} FRAMES...")
    return 0


def _cmd_all_testbed(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .data import TableFormat
    from .generative import build_generative_testbed
    from .surrogate import train_surrogate

    data = Path(args.data_dir)
    cmd = _command(
        "all",
        ("--testbed", args.testbed),
        ("--data-dir", args.data_dir),
        ("--out", args.out),
        ("--seed", args.seed),
        ("--folds", args.folds),
    )
    fmt = TableFormat.load(data / "schema.json")
    gen = build_generative_testbed(data, args.out, command=cmd)
    fit = gen["provenance"]["monitor_alarms"]["fit"]
    print(f"wrote {args.out}/generative.json (alarm rate {fit['base_rate_per_s']:.4f}/s x "
          f"exp(-x / {fit['decay']:.1f}) from {int(fit['onsets'])} alarms)")
    bar = _bar(2 * args.folds + 2, "surrogate")

    def progress(msg: str) -> None:
        if bar is not None:
            bar.set_postfix_str(msg)
            bar.update(1)

    res = train_surrogate(data / "segments.csv", args.out, seed=args.seed, folds=args.folds,
                          command=cmd, progress=progress, fmt=fmt)
    if bar is not None:
        bar.close()
    print(f"wrote {res.out_dir}/surrogate.onnx and {res.out_dir}/manifest.json")
    _print_metrics(res.manifest["surrogate"]["metrics_cv"])
    frames = data / "frames"
    if frames.is_dir():
        from .ood import train_ood

        obar = _bar(300, "OOD VAE")
        # 32 x 32 (block-averaged 64 x 64 frames): the VAE at full size costs 13 ms a frame
        ood = train_ood(frames, args.out, seed=args.seed, input_hw=(32, 32),
                        progress=(lambda ep, loss: obar.update(1)) if obar else None)
        if obar is not None:
            obar.close()
        print(f"wrote {args.out}/{ood.entry['file']} and its calibration scores")
    return 0


def _cmd_train(args: argparse.Namespace, command: str | None = None) -> int:
    from .surrogate import train_surrogate

    if args.folds < 3:  # an inner split of the training folds calibrates the collision model
        from rta_sdk._errors import ConfigError

        raise ConfigError(f"--folds: {args.folds}; at least 3")
    bar = _bar(2 * args.folds + 2, "training")

    def progress(msg: str) -> None:
        if bar is not None:
            bar.set_postfix_str(msg)
            bar.update(1)

    schema = getattr(args, "schema", None)
    cmd = _command(
        "surrogate",
        ("--data", args.data),
        *((("--schema", schema),) if schema else ()),
        ("--out", args.out),
        ("--seed", args.seed),
        ("--folds", args.folds),
    )
    fmt = None
    if schema:
        from .data import TableFormat

        fmt = TableFormat.load(schema)
    res = train_surrogate(
        args.data,
        args.out,
        seed=args.seed,
        folds=args.folds,
        command=command or cmd,
        progress=progress,
        fmt=fmt,
    )
    if bar is not None:
        bar.close()
    print(f"wrote {res.out_dir}/surrogate.onnx and {res.out_dir}/manifest.json")
    _print_metrics(res.manifest["surrogate"]["metrics_cv"])
    return 0


def evaluate(data: str, models: str | None) -> dict[str, Any]:
    from pathlib import Path

    from rta_sdk._surrogate.onnx import OnnxSurrogate

    from .data import TableFormat, read_segments, read_table
    from .metrics import collision_metrics, speed_metrics

    folder = Path(data)
    if folder.is_dir():
        # a testbed's collection: its own schema and controllers, read from schema.json
        fmt = TableFormat.load(folder / "schema.json")
        table = read_table(folder / "segments.csv", fmt)
        sur = OnnxSurrogate.load(models, schema=fmt.schema,
                                 controllers=[c.id for c in fmt.controllers],
                                 roles=[c.role for c in fmt.controllers],
                                 performance_scale="per-controller")
    else:
        table = read_segments(data)
        sur = OnnxSurrogate.load(models, performance_scale="per-controller")
    speed, col, dom = sur.predict(table.X)
    out: dict[str, Any] = {}
    for k, cid in enumerate(sur.controller_ids):
        ys, yc = table.speed[:, k], table.collision[:, k]
        out[cid] = {
            "speed": speed_metrics(ys, speed[:, k], float(np.mean(ys))),
            "collision": collision_metrics(yc, col[:, k], float(np.mean(yc))),
        }
    out["_data"] = {
        "file": table.path,
        "sha256": table.sha256,
        "rows": len(ys),
        "in_domain_share": float(np.mean(dom)),
        "model_sha256": sur.digest,
        "baseline": "the mean of this file (an optimistic baseline)",
    }
    return out


def _print_metrics(m: dict[str, Any]) -> None:
    print(
        f"{'controller':<12} {'speed MAE':>10} {'(base)':>8} {'Brier':>8} {'(base)':>8} "
        f"{'logloss':>8} {'(base)':>8} {'AUC':>6} {'ECE':>6}"
    )
    for cid, v in m.items():
        if cid.startswith("_"):
            continue
        s, c = v["speed"], v["collision"]
        print(
            f"{cid:<12} {s['mae']:>10.4f} {s['mae_baseline']:>8.4f} {c['brier']:>8.4f} "
            f"{c['brier_baseline']:>8.4f} {c['log_loss']:>8.4f} {c['log_loss_baseline']:>8.4f} "
            f"{c['auc']:>6.3f} {c['ece']:>6.4f}"
        )


def _cmd_evaluate(args: argparse.Namespace) -> int:
    res = evaluate(args.data, args.models)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(
            f"{res['_data']['file']}: {res['_data']['rows']} rows, "
            f"{100 * res['_data']['in_domain_share']:.1f} % inside the training support"
        )
        _print_metrics(res)
    return 0
