"""The shipped surrogate graph for one row in compiled code: the forward path's evaluator.

onnxruntime needs 35-50 us for one row of the shipped surrogate (a session call's own cost:
the graph is small), more than the rest of an arbiter step. :class:`FusedSurrogate` reads
the graph's weights from the same verified ONNX bytes (through the ``onnx`` package), checks
that the graph is exactly the one ``rta train`` exports (node by node: nothing else can be
hidden in it), and evaluates it for one row with :func:`._fused_src.eval_row` compiled by
numba (both in the extra ``fast``). Every load then compares it with onnxruntime on rows
spread over the model's whole training domain (every scene label combination the model
saw, the domain's corners and random points): a largest difference above :data:`TOLERANCE`
refuses it. onnxruntime stays the reference and the batched path (the planner's table
fills); configuration ``surrogate.evaluator`` chooses (docs/configuration.md).

Any reason the compiled evaluator cannot be used (numba or onnx missing, a graph of
another shape, a difference from onnxruntime) is a :class:`FusedUnavailableError` with the reason.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .._errors import RtaError
from . import _fused_src

TOLERANCE = 1e-5  # largest |fused - onnxruntime| accepted on any output (scores in [0, 1])
PROBE_ROWS = 512  # random rows of the domain checked at load, beside corners and labels


class FusedUnavailableError(RtaError):
    """The compiled evaluator cannot be used for this graph; the message says why."""


_COMPILED: Callable[..., None] | None = None


def compiled_eval_row() -> Callable[..., None]:
    """:func:`._fused_src.eval_row` compiled by numba (cached on disk where numba can)."""
    global _COMPILED
    if _COMPILED is None:
        try:
            import numba
        except ImportError as exc:
            raise FusedUnavailableError(
                "numba is not installed (pip install 'rta-sdk[fast]')"
            ) from exc
        try:
            fn = numba.njit(cache=True, error_model="numpy")(_fused_src.eval_row)
        except RuntimeError:  # no writable cache location: compile in memory
            fn = numba.njit(cache=False, error_model="numpy")(_fused_src.eval_row)
        _COMPILED = fn
    return _COMPILED


class FusedSurrogate:
    """One row of the surrogate graph -> [speed_1..K, collision_1..K] (raw: not clipped)."""

    __slots__ = ("_fn", "_out", "_params", "n_heads")

    def __init__(self, params: tuple[np.ndarray, ...], fn: Callable[..., None]) -> None:
        self._params = params
        self._fn = fn
        self.n_heads = int(params[5].shape[0])
        self._out = np.zeros(2 * self.n_heads)

    @classmethod
    def from_onnx(
        cls, data: bytes, controllers: Sequence[str], n_features: int, *, compiled: bool = True
    ) -> FusedSurrogate:
        """Parse and check the graph; ``compiled=False`` runs the plain-Python source (tests)."""
        try:
            import onnx
            from onnx import numpy_helper
        except ImportError as exc:
            raise FusedUnavailableError(
                "onnx is not installed (pip install 'rta-sdk[fast]')") from exc
        try:
            model = onnx.load_from_string(data)
        except Exception as exc:  # any protobuf failure
            raise FusedUnavailableError(f"the graph does not parse: {exc}") from exc
        g = model.graph
        inits = {t.name: numpy_helper.to_array(t) for t in g.initializer}
        params = _parameters(inits, list(controllers), n_features)
        _check_nodes(g, inits, list(controllers), n_features)
        fn = compiled_eval_row() if compiled else _fused_src.eval_row
        return cls(params, fn)

    def __call__(self, row: Sequence[float]) -> np.ndarray:
        """The raw outputs for one row (the row is rounded to float32 first, as the graph's
        input is). The returned array is reused by the next call."""
        x = np.asarray(row, dtype=np.float32).astype(np.float64)
        self._fn(x, *self._params, self._out)
        return self._out

    def largest_difference(self, session: Any, in_name: str, outs: Sequence[str],
                           X: np.ndarray) -> float:
        """max |self - onnxruntime| over the rows of ``X`` and every output."""
        ref = session.run(list(outs), {in_name: X.astype(np.float32)})
        k = self.n_heads
        worst = 0.0
        for i in range(X.shape[0]):
            got = self(X[i])
            for j in range(2 * k):
                worst = max(worst, abs(float(got[j]) - float(ref[j][i, 0])))
        return worst


def probe_rows(lo: np.ndarray, hi: np.ndarray, label_cols: Sequence[int],
               labels: set[tuple[int, ...]], integer: Sequence[bool], seed: int = 0) -> np.ndarray:
    """Rows over the training domain: :data:`PROBE_ROWS` uniform points (or one per seen
    scene-label combination, if more) whose label columns cycle through every combination
    seen, then the box's corners (at most 256); integer features rounded."""
    rng = np.random.default_rng(seed)
    n = lo.shape[0]
    combos = sorted(labels)
    m = max(PROBE_ROWS, len(combos))
    U = lo + rng.random((m, n)) * (hi - lo)
    if combos:
        U[:, list(label_cols)] = np.asarray(combos, dtype=np.float64)[np.arange(m) % len(combos)]
    corners = np.asarray(list(itertools.islice(itertools.product(*zip(lo, hi)), 256)),
                         dtype=np.float64).reshape(-1, n)
    X = np.vstack([U, corners])
    for j in range(n):
        if integer[j]:
            X[:, j] = np.round(X[:, j])
    return X


def _parameters(inits: dict[str, np.ndarray], ctrls: list[str], n_features: int
                ) -> tuple[np.ndarray, ...]:
    def get(name: str) -> np.ndarray:
        a = inits.get(name)
        if a is None:
            raise FusedUnavailableError(f"the graph has no initializer {name!r}")
        return np.asarray(a)

    cats: list[np.ndarray] = []
    while f"cats{len(cats)}" in inits:
        cats.append(get(f"cats{len(cats)}").astype(np.float64).ravel())
    n_cat = len(cats)
    mean = get("mean").astype(np.float64).ravel()
    scale = get("scale").astype(np.float64).ravel()
    if n_cat + len(mean) != n_features or len(scale) != len(mean):
        raise FusedUnavailableError(
            f"{n_cat} label columns + {len(mean)} numeric != {n_features} features")
    d = sum(len(c) for c in cats) + len(mean)
    ncats = np.asarray([len(c) for c in cats], dtype=np.int64)
    cat_arr = np.full((max(n_cat, 1), max([len(c) for c in cats] + [1])), np.nan)
    for j, c in enumerate(cats):
        cat_arr[j, : len(c)] = c
    heads: list[list[tuple[np.ndarray, np.ndarray]]] = []
    for cid in ctrls:
        layers: list[tuple[np.ndarray, np.ndarray]] = []
        while f"speed_{cid}_W{len(layers)}" in inits:
            li = len(layers)
            layers.append((get(f"speed_{cid}_W{li}").astype(np.float64),
                           get(f"speed_{cid}_B{li}").astype(np.float64).ravel()))
        if not layers:
            raise FusedUnavailableError(f"no dense layers for speed_{cid}")
        heads.append(layers)
    n_lay = len(heads[0])
    if any(len(h) != n_lay for h in heads):
        raise FusedUnavailableError("the speed heads have different depths")
    chunks: list[np.ndarray] = []
    off = 0
    lay = np.zeros((len(ctrls), n_lay, 4), dtype=np.int64)
    for k, layers in enumerate(heads):
        rows = d
        for li, (W, b) in enumerate(layers):
            if W.ndim != 2 or W.shape[0] != rows or b.shape != (W.shape[1],):
                raise FusedUnavailableError(f"speed_{ctrls[k]} layer {li}: shapes {W.shape}, "
                                       f"{b.shape} after {rows} inputs")
            lay[k, li] = (off, W.shape[0], W.shape[1], off + W.size)
            chunks += [W.ravel(), b]
            off += W.size + b.size
            rows = W.shape[1]
        if rows != 1:
            raise FusedUnavailableError(f"speed_{ctrls[k]} ends in {rows} outputs, not 1")
    wl = np.stack([get(f"collision_{c}_w").astype(np.float64).ravel() for c in ctrls])
    wq = np.stack([get(f"collision_{c}_W").astype(np.float64) for c in ctrls])
    bq = np.asarray([float(get(f"collision_{c}_b").ravel()[0]) for c in ctrls])
    if wl.shape != (len(ctrls), d) or wq.shape != (len(ctrls), d, d):
        raise FusedUnavailableError(f"collision weights {wl.shape} / {wq.shape} for {d} inputs")
    return (cat_arr, ncats, mean, scale, np.concatenate(chunks), lay, wl,
            np.ascontiguousarray(wq), bq)


def _check_nodes(g: Any, inits: dict[str, np.ndarray], ctrls: list[str], n_features: int
                 ) -> None:
    """The graph's nodes must be exactly those the training export writes (op, inputs,
    outputs and the attributes that matter), in that order: the parameters above are then
    the whole computation."""
    n_cat = 0
    while f"cats{n_cat}" in inits:
        n_cat += 1
    want: list[tuple[str, tuple[str, ...], tuple[str, ...], tuple[tuple[str, Any], ...]]] = []
    parts = []
    for j in range(n_cat):
        want.append(("Slice", ("features", f"s{j}", f"e{j}", f"ax{j}"), (f"col{j}",), ()))
        want.append(("Equal", (f"col{j}", f"cats{j}"), (f"eq{j}",), ()))
        want.append(("Cast", (f"eq{j}",), (f"oh{j}",), (("to", 1),)))
        parts.append(f"oh{j}")
    want += [
        ("Slice", ("features", "sn", "en", "axn"), ("num",), ()),
        ("Sub", ("num", "mean"), ("num_c",), ()),
        ("Div", ("num_c", "scale"), ("num_s",), ()),
        ("Concat", (*parts, "num_s"), ("P",), (("axis", 1),)),
    ]
    outputs = [o.name for o in g.output]
    for name in outputs:
        if name.startswith("speed_"):
            x = "P"
            n_lay = sum(1 for li in range(64) if f"{name}_W{li}" in inits)
            for li in range(n_lay):
                last = li == n_lay - 1
                want.append(("MatMul", (x, f"{name}_W{li}"), (f"{name}_mm{li}",), ()))
                want.append(("Add", (f"{name}_mm{li}", f"{name}_B{li}"),
                             (name if last else f"{name}_b{li}",), ()))
                if not last:
                    want.append(("Relu", (f"{name}_b{li}",), (f"{name}_r{li}",), ()))
                    x = f"{name}_r{li}"
        elif name.startswith("collision_"):
            want += [
                ("MatMul", ("P", f"{name}_w"), (f"{name}_lin",), ()),
                ("MatMul", ("P", f"{name}_W"), (f"{name}_PW",), ()),
                ("Mul", (f"{name}_PW", "P"), (f"{name}_q",), ()),
                ("ReduceSum", (f"{name}_q", f"{name}_ax"), (f"{name}_qs",), (("keepdims", 1),)),
                ("Add", (f"{name}_lin", f"{name}_qs"), (f"{name}_z0",), ()),
                ("Add", (f"{name}_z0", f"{name}_b"), (f"{name}_z",), ()),
                ("Sigmoid", (f"{name}_z",), (name,), ()),
            ]
        else:
            raise FusedUnavailableError(f"unknown output {name!r}")
    expect_outs = [f"{kind}_{c}" for c in ctrls for kind in ("speed", "collision")]
    if sorted(outputs) != sorted(expect_outs):
        raise FusedUnavailableError(f"outputs {outputs} are not {expect_outs}")
    got = []
    for n in g.node:
        attrs = tuple(sorted((a.name, int(a.i)) for a in n.attribute))
        got.append((n.op_type, tuple(n.input), tuple(n.output), attrs))
    want_norm = [(op, i, o, tuple(sorted(a))) for op, i, o, a in want]
    if got != want_norm:
        first = next((i for i, (a, b) in enumerate(zip(got, want_norm)) if a != b),
                     min(len(got), len(want_norm)))
        raise FusedUnavailableError(
            f"the graph differs from the exported surrogate at node {first} "
            f"({len(got)} nodes, {len(want_norm)} expected)")
    # the index constants select what the evaluator assumes
    for j in range(n_cat):
        if [int(inits[f"s{j}"][0]), int(inits[f"e{j}"][0]), int(inits[f"ax{j}"][0])] != [
                j, j + 1, 1]:
            raise FusedUnavailableError(f"label column {j} is sliced elsewhere")
    if [int(inits["sn"][0]), int(inits["en"][0]), int(inits["axn"][0])] != [
            n_cat, n_features, 1]:
        raise FusedUnavailableError("the numeric columns are sliced elsewhere")
    for name in outputs:
        if name.startswith("collision_") and int(np.asarray(inits[f"{name}_ax"]).ravel()[0]) != 1:
            raise FusedUnavailableError(f"{name} sums over another axis")
    if [i.name for i in g.input] != ["features"]:
        raise FusedUnavailableError("the graph's input is not 'features'")
