"""Training the surrogate models from the authors' segment table (extra ``train``).

Per controller: a regression of normalised average speed (one-hot scene labels, scaled
weather and flags, MLP 64-32) and a collision classifier (same inputs plus pairwise
interactions, class-balanced logistic regression, then Platt scaling fitted on grouped
out-of-fold scores and folded into the coefficients, so that the exported model *is* the
calibrated one). Validation: grouped K-fold, where a group is one set of conditions (scene
labels + weather), so repeated runs of the same conditions never sit in both folds.

All heads are exported into one ONNX graph (opset 17) with one input ``features`` and one
output per head, and described in ``models/manifest.json``.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import require
from ..schema import av_schema
from .data import CONTROLLER_NAMES, SPEED_MAX_MPS, SegmentTable, read_segments, sha256_file
from .metrics import collision_metrics, speed_metrics

OPSET = 17
CONTROLLER_IDS = ("performant", "safety")


@dataclass(frozen=True, slots=True)
class TrainResult:
    out_dir: Path
    manifest: dict[str, Any]


def _preprocessor(interactions: bool) -> Any:
    compose = require("sklearn.compose", "train")
    prep = require("sklearn.preprocessing", "train")
    pipe = require("sklearn.pipeline", "train")
    ct = compose.ColumnTransformer(  # type: ignore[attr-defined]
        [
            (
                "scene",
                prep.OneHotEncoder(  # type: ignore[attr-defined]
                    categories=[np.arange(5.0), np.arange(3.0), np.arange(2.0)],
                    handle_unknown="ignore",
                    sparse_output=False,
                ),
                [0, 1, 2],
            ),
            ("num", prep.StandardScaler(), list(range(3, 11))),  # type: ignore[attr-defined]
        ]
    )
    if not interactions:
        return ct
    return pipe.Pipeline(  # type: ignore[attr-defined]
        [
            ("ct", ct),
            (
                "poly",
                prep.PolynomialFeatures(degree=2, interaction_only=True, include_bias=False),  # type: ignore[attr-defined]
            ),
        ]
    )


def make_speed_model(seed: int) -> Any:
    pipe = require("sklearn.pipeline", "train")
    nn = require("sklearn.neural_network", "train")
    return pipe.Pipeline(  # type: ignore[attr-defined]
        [
            ("pre", _preprocessor(False)),
            (
                "mlp",
                nn.MLPRegressor(  # type: ignore[attr-defined]
                    hidden_layer_sizes=(64, 32),
                    alpha=1e-3,
                    max_iter=400,
                    early_stopping=True,
                    random_state=seed,
                ),
            ),
        ]
    )


def make_collision_model(seed: int) -> Any:
    pipe = require("sklearn.pipeline", "train")
    lm = require("sklearn.linear_model", "train")
    return pipe.Pipeline(  # type: ignore[attr-defined]
        [
            ("pre", _preprocessor(True)),
            (
                "lr",
                lm.LogisticRegression(  # type: ignore[attr-defined]
                    class_weight="balanced", C=0.05, max_iter=5000, random_state=seed
                ),
            ),
        ]
    )


def _platt(z: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    lm = require("sklearn.linear_model", "train")
    m = lm.LogisticRegression(C=1e6, max_iter=1000).fit(z.reshape(-1, 1), y)  # type: ignore[attr-defined]
    return float(m.coef_[0, 0]), float(m.intercept_[0])


def fit_calibrated_collision(
    X: np.ndarray, y: np.ndarray, groups: np.ndarray, seed: int, folds: int
) -> Any:
    """Class-balanced LR whose coefficients absorb a Platt fit on grouped OOF scores."""
    ms = require("sklearn.model_selection", "train")
    z = np.zeros(len(y))
    for tr, te in ms.GroupKFold(n_splits=folds).split(X, y, groups):  # type: ignore[attr-defined]
        m = make_collision_model(seed).fit(X[tr], y[tr])
        z[te] = m.decision_function(X[te])
    a, b = _platt(z, y)
    final = make_collision_model(seed).fit(X, y)
    lr = final.named_steps["lr"]
    lr.coef_ = lr.coef_ * a
    lr.intercept_ = lr.intercept_ * a + b
    return final


def cross_validate(
    table: SegmentTable, seed: int, folds: int, progress: Callable[[str], None] | None = None
) -> dict[str, dict[str, dict[str, float]]]:
    ms = require("sklearn.model_selection", "train")
    X, groups = table.X, table.groups
    out: dict[str, dict[str, dict[str, float]]] = {}
    for k, cid in enumerate(CONTROLLER_IDS):
        ys, yc = table.speed[:, k], table.collision[:, k]
        ps, pc = np.zeros(len(ys)), np.zeros(len(yc))
        bs, bc = np.zeros(len(ys)), np.zeros(len(yc))
        for f, (tr, te) in enumerate(
            ms.GroupKFold(n_splits=folds).split(X, ys, groups)  # type: ignore[attr-defined]
        ):
            if progress:
                progress(f"cv {cid} fold {f + 1}/{folds}")
            ps[te] = make_speed_model(seed).fit(X[tr], ys[tr]).predict(X[te])
            cm = fit_calibrated_collision(X[tr], yc[tr], groups[tr], seed, folds - 1)
            pc[te] = cm.predict_proba(X[te])[:, 1]
            bs[te], bc[te] = ys[tr].mean(), yc[tr].mean()
        sm = speed_metrics(ys, np.clip(ps, 0, None), 0.0)
        sm["mae_baseline"] = float(np.mean(np.abs(ys - bs)))
        cmx = collision_metrics(yc, pc, float(yc.mean()))
        from .metrics import brier, ece, log_loss

        cmx["brier_baseline"] = brier(yc, bc)
        cmx["log_loss_baseline"] = log_loss(yc, bc)
        cmx["ece_baseline"] = ece(yc, bc)
        out[cid] = {"speed": sm, "collision": cmx}
    return out


def _export(models: dict[str, Any], n_features: int) -> Any:
    """One ONNX graph: input ``features`` [N, 11] float32, one output per head."""
    skl2onnx = require("skl2onnx", "train")
    onnx = require("onnx", "train")
    from skl2onnx.common.data_types import FloatTensorType

    graphs = []
    for name, m in models.items():
        opts = {id(m): {"zipmap": False}} if name.startswith("collision") else None
        g = skl2onnx.to_onnx(  # type: ignore[attr-defined]
            m,
            initial_types=[("features", FloatTensorType([None, n_features]))],
            target_opset={"": OPSET, "ai.onnx.ml": 3},
            options=opts,
        )
        g = onnx.compose.add_prefix(g, prefix=f"{name}__", rename_inputs=False)  # type: ignore[attr-defined]
        graphs.append((name, g))
    nodes: list[Any] = []
    inits: list[Any] = []
    outputs: list[Any] = []
    opsets: dict[str, int] = {}
    for name, g in graphs:
        nodes.extend(g.graph.node)
        inits.extend(g.graph.initializer)
        outs = list(g.graph.output)
        if name.startswith("collision"):
            # probability output [N, 2] -> keep column 1 as [N, 1]
            prob = next(o for o in outs if "probab" in o.name)
            idx = onnx.helper.make_tensor(f"{name}__idx", onnx.TensorProto.INT64, [1], [1])  # type: ignore[attr-defined]
            inits.append(idx)
            nodes.append(
                onnx.helper.make_node("Gather", [prob.name, f"{name}__idx"], [name], axis=1)  # type: ignore[attr-defined]
            )
        else:
            nodes.append(onnx.helper.make_node("Identity", [outs[0].name], [name]))  # type: ignore[attr-defined]
        outputs.append(
            onnx.helper.make_tensor_value_info(name, onnx.TensorProto.FLOAT, [None, 1])  # type: ignore[attr-defined]
        )
        for op in g.opset_import:
            opsets[op.domain] = max(opsets.get(op.domain, 0), op.version)
    inp = onnx.helper.make_tensor_value_info("features", onnx.TensorProto.FLOAT, [None, n_features])  # type: ignore[attr-defined]
    graph = onnx.helper.make_graph(nodes, "rta_surrogate", [inp], outputs, inits)  # type: ignore[attr-defined]
    model = onnx.helper.make_model(  # type: ignore[attr-defined]
        graph,
        opset_imports=[onnx.helper.make_opsetid(d, v) for d, v in sorted(opsets.items())],  # type: ignore[attr-defined]
        producer_name="rta-sdk",
    )
    model.ir_version = 8
    onnx.checker.check_model(model)  # type: ignore[attr-defined]
    return model


def train_surrogate(
    data: str | Path,
    out_dir: str | Path,
    *,
    seed: int = 0,
    folds: int = 5,
    command: str = "",
    progress: Callable[[str], None] | None = None,
) -> TrainResult:
    warnings.filterwarnings("ignore", category=UserWarning)
    warnings.filterwarnings("ignore", message=".*ConvergenceWarning.*")
    table = read_segments(data)
    schema = av_schema()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics = cross_validate(table, seed, folds, progress)
    models: dict[str, Any] = {}
    for k, cid in enumerate(CONTROLLER_IDS):
        if progress:
            progress(f"final fit {cid}")
        models[f"speed_{cid}"] = make_speed_model(seed).fit(table.X, table.speed[:, k])
        models[f"collision_{cid}"] = fit_calibrated_collision(
            table.X, table.collision[:, k], table.groups, seed, folds
        )
    onnx_model = _export(models, table.X.shape[1])
    fname = "surrogate.onnx"
    (out / fname).write_bytes(onnx_model.SerializeToString())
    labels = sorted({tuple(int(v) for v in r) for r in table.X[:, :4]})
    manifest: dict[str, Any] = {
        "format": "rta-sdk-models",
        "version": 1,
        "surrogate": {
            "file": fname,
            "sha256": sha256_file(out / fname),
            "opset": OPSET,
            "input": {
                "name": "features",
                "dtype": "float32",
                "features": list(schema.names),
                "scaling": "raw feature values in schema units; one-hot and standard scaling "
                "happen inside the graph",
            },
            "outputs": {
                f"{head}_{cid}": {
                    "controller": cid,
                    "kind": head,
                    "meaning": "normalised average speed"
                    if head == "speed"
                    else "calibrated collision probability on the segment",
                }
                for cid in CONTROLLER_IDS
                for head in ("speed", "collision")
            },
            "controllers": [
                {"id": cid, "source": CONTROLLER_NAMES[k], "speed_max_mps": SPEED_MAX_MPS[k]}
                for k, cid in enumerate(CONTROLLER_IDS)
            ],
            "schema": schema.to_dict(),
            "domain": {
                "min": [float(v) for v in table.X.min(axis=0)],
                "max": [float(v) for v in table.X.max(axis=0)],
                "scene_labels_seen": [list(x) for x in labels],
            },
            "metrics_cv": metrics,
            "cv": {"folds": folds, "grouping": "scene labels + weather (columns 0-7)"},
        },
        "training_data": {
            "source": "BaitingLuo/Dynamic_Simplex @cd94fa4a, "
            "ANTI-CARLA/trained_monitors/prior_data/mcts_lut.csv (80 % sample as shipped in "
            "shared/data/dynamic-simplex/historical_segments.csv)",
            "file": Path(table.path).name,
            "sha256": table.sha256,
            "rows": len(table.X),
        },
        "command": command,
        "seed": seed,
    }
    gen_path = out / "generative.json"
    if gen_path.exists():
        manifest["generative"] = {"file": gen_path.name, "sha256": sha256_file(gen_path)}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return TrainResult(out, manifest)
