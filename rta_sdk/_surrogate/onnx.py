"""OnnxSurrogate: the shipped surrogate models through onnxruntime, verified at load.

Loading checks, in order, and raises :class:`~rta_sdk._errors.ModelLoadError` naming the file
and what differs: the manifest exists and parses; the model file exists; its sha256 equals
the manifest's; the manifest's input features equal the schema's names and order; the
graph's input and outputs are those the manifest lists; the manifest scores as many
controllers as the ladder has, in the ladder's order (by role, or by id where the manifest
gives no roles). Any malformed entry is a ``ModelLoadError``, never a raw ``KeyError``.
Files come through :class:`~rta_sdk._artifacts.ModelSet` (package resources by default).
Sessions are single-threaded.

Scoring flags inputs outside the training support (per-feature range, and scene-label
combinations never seen in training) with ``Scores.in_domain = False``; NaN input raises
:class:`~rta_sdk._errors.ModelInputError` (the arbiter turns both into a fail-closed decision).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._artifacts import ModelSet, single_thread_session
from .._errors import ModelInputError, ModelLoadError
from .._schema import FeatureSchema, av_schema
from .._types import Scores
from .fused import TOLERANCE, FusedSurrogate, FusedUnavailableError, probe_rows

# how score() evaluates one row: the reference runtime, the compiled evaluator (an error
# where it cannot be used), or the compiled one where it can (docs/configuration.md)
EVALUATORS = ("onnxruntime", "compiled", "auto")


class OnnxSurrogate:
    """Per-controller speed and collision scores from the shipped ONNX graph."""

    def __init__(
        self,
        models: ModelSet,
        *,
        schema: FeatureSchema | None = None,
        controllers: Sequence[str] | None = None,
        roles: Sequence[str] | None = None,
        performance_scale: str = "common",
        evaluator: str = "onnxruntime",
    ) -> None:
        self.schema = schema or av_schema()
        if evaluator not in EVALUATORS:
            raise ValueError(f"evaluator must be one of {list(EVALUATORS)}, got {evaluator!r}")
        self._fused: FusedSurrogate | None = None
        self.evaluator = "onnxruntime"  # the one score() uses
        self.evaluator_note = ""  # why "auto" kept onnxruntime
        self.fused_difference = math.nan  # the compiled evaluator's largest difference at load
        # score(): the last input row and its scores (the model is a pure function of them)
        self._last_row: list[float] | None = None
        self._last_scores: tuple[Scores, ...] = ()
        spec = models.entry("surrogate")
        where = models.where(str(spec.get("file", "surrogate")))
        try:
            data = self._configure(models, spec, where, controllers, roles, performance_scale)
            if evaluator != "onnxruntime":
                self._use_fused(data, where, evaluator)
        except ModelLoadError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            # a malformed manifest is a model-load failure, never a raw KeyError
            raise ModelLoadError(
                f"{where}: malformed 'surrogate' manifest entry ({type(exc).__name__}: {exc})"
            ) from exc

    def _configure(
        self,
        models: ModelSet,
        spec: Mapping[str, Any],
        where: str,
        controllers: Sequence[str] | None,
        roles: Sequence[str] | None,
        performance_scale: str,
    ) -> bytes:
        data = models.read_entry(spec)
        feats = list(spec["input"]["features"])
        if feats != list(self.schema.names):
            raise ModelLoadError(
                f"{where}: schema mismatch: model inputs {feats} "
                f"!= schema {list(self.schema.names)}"
            )
        entries = list(spec["controllers"])
        ctrls = [str(c["id"]) for c in entries]
        if controllers is not None and len(controllers) != len(ctrls):
            raise ModelLoadError(
                f"{where}: the model scores {len(ctrls)} controllers {ctrls}, "
                f"the ladder has {len(controllers)} {list(controllers)}"
            )
        _check_ladder(where, entries, controllers, roles)
        self.controller_ids = ctrls
        vmax = [float(c.get("speed_max_mps", 1.0)) for c in entries]
        if not all(math.isfinite(v) and v > 0 for v in vmax):
            raise ModelLoadError(f"{where}: speed_max_mps must be positive numbers, got {vmax}")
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
        self._session = single_thread_session(data, where)
        in_name = str(spec["input"].get("name", "features"))
        inputs = [i.name for i in self._session.get_inputs()]
        if inputs != [in_name]:
            raise ModelLoadError(f"{where}: graph inputs {inputs} != manifest [{in_name!r}]")
        self._speed_out = [f"speed_{c}" for c in ctrls]
        self._col_out = [f"collision_{c}" for c in ctrls]
        outs = {o.name for o in self._session.get_outputs()}
        missing = [n for n in self._speed_out + self._col_out if n not in outs]
        if missing:
            raise ModelLoadError(f"{where}: graph lacks outputs {missing}")
        self._in = in_name
        self._outs = self._speed_out + self._col_out
        dom = spec.get("domain", {})
        n = len(feats)
        self._lo = np.asarray(dom.get("min", [-np.inf] * n), dtype=np.float64).reshape(n)
        self._hi = np.asarray(dom.get("max", [np.inf] * n), dtype=np.float64).reshape(n)
        self._check_domain(where, feats)
        label_names = list(dom.get("scene_label_features", feats[:4]))
        self._label_cols = [feats.index(name) for name in label_names]
        self._labels = {tuple(int(v) for v in x) for x in dom.get("scene_labels_seen", [])}
        self._lo_list = [float(v) for v in self._lo]
        self._hi_list = [float(v) for v in self._hi]
        self._perf_list = [float(v) for v in self._perf_factor]
        self._k = len(ctrls)
        self._digest = str(spec["sha256"])
        self.path = where
        self.metrics = spec.get("metrics_cv", {})
        self._names = self.schema.names
        return data

    def _use_fused(self, data: bytes, where: str, evaluator: str) -> None:
        """The compiled one-row evaluator (``fused``), if it equals onnxruntime on rows over
        the whole training domain; ``compiled`` requires it, ``auto`` falls back."""
        try:
            fused = FusedSurrogate.from_onnx(data, self.controller_ids, len(self._names))
            feats = [self.schema[n] for n in self._names]
            # the training domain; where a manifest records none, the schema's range
            lo = np.where(np.isfinite(self._lo), self._lo, [f.low for f in feats])
            hi = np.where(np.isfinite(self._hi), self._hi, [f.high for f in feats])
            X = probe_rows(lo, hi, self._label_cols, self._labels, [f.integer for f in feats])
            diff = fused.largest_difference(self._session, self._in, self._outs, X)
            if not diff <= TOLERANCE:
                raise FusedUnavailableError(
                    f"it differs from onnxruntime by {diff:.3g} > {TOLERANCE:g} on the "
                    "domain's probe rows")
        except FusedUnavailableError as exc:
            if evaluator == "compiled":
                raise ModelLoadError(
                    f"{where}: surrogate.evaluator = 'compiled' cannot be used: {exc}"
                ) from exc
            self.evaluator_note = str(exc)
            return
        self._fused, self.evaluator, self.fused_difference = fused, "compiled", diff

    def _check_domain(self, where: str, feats: Sequence[str]) -> None:
        """The training domain a manifest records must lie inside the schema's ranges: a
        domain widened past them (to +-1e308, say) would switch the out-of-domain check off
        without any model file changing (issue 30)."""
        bad = []
        for i, name in enumerate(feats):
            f = self.schema[name]
            lo, hi = float(self._lo[i]), float(self._hi[i])
            if lo == -math.inf and hi == math.inf:
                continue  # no domain recorded (a manifest without one): nothing to widen
            if not (f.low <= lo <= hi <= f.high):  # NaN fails too
                bad.append(f"{name} [{lo:g}, {hi:g}] outside the schema's [{f.low:g}, "
                           f"{f.high:g}]")
        if bad:
            raise ModelLoadError(f"{where}: surrogate.domain: " + "; ".join(bad[:4]))

    @staticmethod
    def load(
        models_dir: str | Path | None = None,
        *,
        model_set: str = "",
        schema: FeatureSchema | None = None,
        controllers: Sequence[str] | None = None,
        roles: Sequence[str] | None = None,
        performance_scale: str = "common",
        evaluator: str = "onnxruntime",
    ) -> OnnxSurrogate:
        return OnnxSurrogate(
            ModelSet.locate(models_dir, model_set),
            schema=schema,
            controllers=controllers,
            roles=roles,
            performance_scale=performance_scale,
            evaluator=evaluator,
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
            lab = [tuple(int(v) for v in r) for r in X[:, self._label_cols]]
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

    def predict_scores(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Batched performance and collision [N, K] without the in-domain flags.

        For the planner's score table, which discards them: the label-set check of
        :meth:`in_domain` is a Python loop over the rows and cost more than the inference.
        The same shape and finiteness checks as :meth:`predict`.
        """
        X = np.asarray(X)
        if X.ndim != 2 or X.shape[1] != len(self._names):
            raise ModelInputError(f"expected shape [N, {len(self._names)}], got {list(X.shape)}")
        if not np.isfinite(X).all():
            bad = sorted({self._names[j] for j in np.where(~np.isfinite(X))[1]})
            raise ModelInputError(f"non-finite input in {bad}")
        res = self._session.run(self._outs, {self._in: X.astype(np.float32, copy=False)})
        k = self._k
        speed = np.clip(np.hstack(res[:k]).astype(np.float64), 0.0, 1.0)
        speed *= self._perf_factor
        col = np.clip(np.hstack(res[k:]).astype(np.float64), 0.0, 1.0)
        return speed, col

    def score(self, features: Mapping[str, float]) -> tuple[Scores, ...]:
        """One state (the forward path): a lean single-row version of :meth:`predict`.

        The scores of the last row are kept: a step whose model inputs (scene, weather,
        traffic, failures) are those of the step before returns them without inference
        (most steps: the inputs change at decision events). Any change of any input is
        inferred afresh."""
        try:
            row = [float(features[n]) for n in self._names]
        except KeyError as exc:
            raise ModelInputError(f"feature {exc.args[0]!r} missing") from None
        if row == self._last_row:
            return self._last_scores
        if not all(math.isfinite(v) for v in row):
            raise ModelInputError("non-finite input")
        k = self._k
        if self._fused is not None:
            raw = self._fused(row).tolist()
        else:
            res = self._session.run(self._outs, {self._in: np.array([row], dtype=np.float32)})
            raw = [float(r[0, 0]) for r in res]
        lo, hi = self._lo_list, self._hi_list
        d = all(lo[i] <= v <= hi[i] for i, v in enumerate(row))
        if d and self._labels:
            d = tuple(int(row[i]) for i in self._label_cols) in self._labels
        f = self._perf_list
        out = []
        for j in range(k):
            sp = min(max(raw[j], 0.0), 1.0) * f[j]
            c = min(max(raw[k + j], 0.0), 1.0)
            out.append(Scores(sp, c, d))
        scores = tuple(out)
        self._last_row, self._last_scores = row, scores
        return scores


def _check_ladder(
    where: str,
    entries: Sequence[Mapping[str, Any]],
    controllers: Sequence[str] | None,
    roles: Sequence[str] | None,
) -> None:
    """The model's controller order must be the ladder's: by role where the manifest gives
    roles, else by id. Swapped manifest entries would otherwise swap the scores silently."""
    if all("role" in c for c in entries):
        got = [str(c["role"]) for c in entries]
        if roles is not None and got != list(roles):
            raise ModelLoadError(
                f"{where}: the model's controller roles {got} do not match the ladder's "
                f"{list(roles)} (performant first, safety last)"
            )
        if roles is None and (got[:1] != ["performant"] or got[-1:] != ["safety"]):
            raise ModelLoadError(f"{where}: controller roles {got}: performant first, safety last")
        return
    ids = [str(c["id"]) for c in entries]
    if controllers is not None and ids != list(controllers):
        raise ModelLoadError(
            f"{where}: the model's controllers {ids} are not the ladder's {list(controllers)} "
            "in order (give each manifest controller a 'role' to match by role)"
        )
