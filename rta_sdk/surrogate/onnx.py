"""OnnxSurrogate: the shipped surrogate models through onnxruntime, verified at load.

Loading checks, in order, and raises :class:`~rta_sdk.errors.ModelLoadError` naming the file
and what differs: the manifest exists and parses; the model file exists; its sha256 equals
the manifest's; the manifest's input features equal the schema's names and order; the
graph's input and outputs are those the manifest lists; the manifest scores as many
controllers as the ladder has. Sessions are single-threaded.

Scoring flags inputs outside the training support (per-feature range, and scene-label
combinations never seen in training) with ``Scores.in_domain = False``; NaN input raises
:class:`~rta_sdk.errors.ModelInputError` (the arbiter turns both into a fail-closed decision).
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ModelInputError, ModelLoadError
from ..schema import FeatureSchema, av_schema
from ..types import Scores
from .data import sha256_file


def single_thread_session(path: Path) -> Any:
    """An onnxruntime session with one intra-op and one inter-op thread, CPU provider."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    except Exception as exc:
        raise ModelLoadError(f"{path}: onnxruntime cannot load it ({exc})") from exc


def default_models_dir() -> Path:
    """RTA_MODELS_DIR, else the source tree's ``models/``, else the installed share dir."""
    env = os.environ.get("RTA_MODELS_DIR")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parents[2] / "models"
    if (here / "manifest.json").is_file():
        return here
    return Path(sys.prefix) / "share" / "rta-sdk" / "models"


def load_manifest(models_dir: str | Path | None = None) -> tuple[Path, dict[str, Any]]:
    d = Path(models_dir) if models_dir else default_models_dir()
    mpath = d / "manifest.json"
    if not mpath.is_file():
        raise ModelLoadError(f"{mpath}: model manifest not found")
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ModelLoadError(f"{mpath}: unreadable manifest ({exc})") from exc
    if not isinstance(manifest, dict) or manifest.get("format") != "rta-sdk-models":
        raise ModelLoadError(f"{mpath}: not an rta-sdk model manifest")
    return d, manifest


def verify_file(path: Path, expected_sha256: str) -> None:
    if not path.is_file():
        raise ModelLoadError(f"{path}: model file missing")
    got = sha256_file(path)
    if got != expected_sha256:
        raise ModelLoadError(
            f"{path}: sha256 mismatch (manifest {expected_sha256[:16]}..., file {got[:16]}...): "
            "the file was modified or replaced"
        )


class OnnxSurrogate:
    """Per-controller speed and collision scores from the shipped ONNX graph."""

    def __init__(
        self,
        models_dir: Path,
        manifest: Mapping[str, Any],
        *,
        schema: FeatureSchema | None = None,
        controllers: Sequence[str] | None = None,
        performance_scale: str = "common",
    ) -> None:
        self.schema = schema or av_schema()
        spec = manifest.get("surrogate")
        if not isinstance(spec, Mapping):
            raise ModelLoadError(f"{models_dir}/manifest.json: no 'surrogate' entry")
        path = models_dir / str(spec.get("file", ""))
        verify_file(path, str(spec.get("sha256", "")))
        feats = list(spec.get("input", {}).get("features", []))
        if feats != list(self.schema.names):
            raise ModelLoadError(
                f"{path}: schema mismatch: model inputs {feats} != schema {list(self.schema.names)}"
            )
        ctrls = [c["id"] for c in spec.get("controllers", [])]
        if controllers is not None and len(controllers) != len(ctrls):
            raise ModelLoadError(
                f"{path}: the model scores {len(ctrls)} controllers {ctrls}, "
                f"the ladder has {len(controllers)} {list(controllers)}"
            )
        self.controller_ids = ctrls
        vmax = [float(c.get("speed_max_mps", 1.0)) for c in spec.get("controllers", [])]
        self.speed_scale_mps = max(vmax) if vmax else 1.0
        if performance_scale == "common":
            # each controller's speed is normalised by its own maximum in the data; put them
            # on one scale (the fastest controller's maximum) so that lambda^p compares speeds
            self._perf_factor = np.asarray([v / self.speed_scale_mps for v in vmax])
        elif performance_scale == "per-controller":
            self._perf_factor = np.ones(len(vmax))
            self.speed_scale_mps = 0.0
        else:
            raise ValueError("performance_scale must be 'common' or 'per-controller'")
        self.speed_max_mps = tuple(vmax)
        self._session = single_thread_session(path)
        in_name = str(spec["input"].get("name", "features"))
        inputs = [i.name for i in self._session.get_inputs()]
        if inputs != [in_name]:
            raise ModelLoadError(f"{path}: graph inputs {inputs} != manifest [{in_name!r}]")
        self._speed_out = [f"speed_{c}" for c in ctrls]
        self._col_out = [f"collision_{c}" for c in ctrls]
        outs = {o.name for o in self._session.get_outputs()}
        missing = [n for n in self._speed_out + self._col_out if n not in outs]
        if missing:
            raise ModelLoadError(f"{path}: graph lacks outputs {missing}")
        self._in = in_name
        self._outs = self._speed_out + self._col_out
        dom = spec.get("domain", {})
        self._lo = np.asarray(dom.get("min", [-np.inf] * len(feats)), dtype=np.float64)
        self._hi = np.asarray(dom.get("max", [np.inf] * len(feats)), dtype=np.float64)
        self._labels = {tuple(int(v) for v in x) for x in dom.get("scene_labels_seen", [])}
        self._lo_list = [float(v) for v in self._lo]
        self._hi_list = [float(v) for v in self._hi]
        self._perf_list = [float(v) for v in self._perf_factor]
        self._k = len(ctrls)
        self._digest = str(spec["sha256"])
        self.path = path
        self.metrics = spec.get("metrics_cv", {})
        self._names = self.schema.names

    @staticmethod
    def load(
        models_dir: str | Path | None = None,
        *,
        schema: FeatureSchema | None = None,
        controllers: Sequence[str] | None = None,
        performance_scale: str = "common",
    ) -> OnnxSurrogate:
        d, manifest = load_manifest(models_dir)
        return OnnxSurrogate(
            d, manifest, schema=schema, controllers=controllers, performance_scale=performance_scale
        )

    @property
    def n_controllers(self) -> int:
        return self._k

    @property
    def digest(self) -> str:
        return self._digest

    def in_domain(self, X: np.ndarray) -> np.ndarray:
        ok = np.all((self._lo <= X) & (self._hi >= X), axis=1)
        if self._labels:
            lab = [tuple(int(v) for v in r) for r in X[:, :4]]
            ok &= np.array([t in self._labels for t in lab], dtype=bool)
        return np.asarray(ok, dtype=bool)

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Batched: performance [N, K], collision probabilities [N, K], in-domain flags [N].

        Performance is the normalised speed, on the common scale unless the surrogate was
        loaded with ``performance_scale="per-controller"`` (the authors' as-coded choice).
        """
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != len(self._names):
            raise ModelInputError(f"expected shape [N, {len(self._names)}], got {list(X.shape)}")
        if not np.isfinite(X).all():
            bad = sorted({self._names[j] for j in np.where(~np.isfinite(X))[1]})
            raise ModelInputError(f"non-finite input in {bad}")
        res = self._session.run(self._outs, {self._in: X.astype(np.float32)})
        k = self._k
        speed = np.clip(np.hstack(res[:k]).astype(np.float64), 0.0, 1.0) * self._perf_factor
        col = np.clip(np.hstack(res[k:]).astype(np.float64), 0.0, 1.0)
        return speed, col, self.in_domain(X)

    def score(self, features: Mapping[str, float]) -> tuple[Scores, ...]:
        """One state (the forward path): a lean single-row version of :meth:`predict`."""
        try:
            row = [float(features[n]) for n in self._names]
        except KeyError as exc:
            raise ModelInputError(f"feature {exc.args[0]!r} missing") from None
        if not all(math.isfinite(v) for v in row):
            raise ModelInputError("non-finite input")
        res = self._session.run(self._outs, {self._in: np.array([row], dtype=np.float32)})
        lo, hi = self._lo_list, self._hi_list
        d = all(lo[i] <= v <= hi[i] for i, v in enumerate(row))
        if d and self._labels:
            d = (int(row[0]), int(row[1]), int(row[2]), int(row[3])) in self._labels
        k = self._k
        f = self._perf_list
        out = []
        for j in range(k):
            sp = min(max(float(res[j][0, 0]), 0.0), 1.0) * f[j]
            c = min(max(float(res[k + j][0, 0]), 0.0), 1.0)
            out.append(Scores(sp, c, d))
        return tuple(out)
