"""The compiled one-row surrogate evaluator (surrogate.evaluator, issue 28) against
onnxruntime, the reference: the shipped graphs, a graph of another shape, a difference
beyond the tolerance, a missing extra. The plain-Python source of the evaluator runs where
numba is not installed (same arithmetic); onnx is needed to read the graph's weights."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import NOMINAL

from rta_sdk import Arbiter, ConfigError, ModelLoadError, Observation
from rta_sdk._config import config_from_mapping
from rta_sdk._surrogate import fused as fz
from rta_sdk._surrogate.onnx import OnnxSurrogate

pytest.importorskip("onnx", reason="the evaluator reads the graph through onnx (extra fast)")
import onnx

MODELS = Path(__file__).resolve().parents[1] / "rta_sdk" / "models"
HAVE_NUMBA = importlib.util.find_spec("numba") is not None
SETS = {"": MODELS / "surrogate.onnx", "highway": MODELS / "highway" / "surrogate.onnx"}


def _probe(s: OnnxSurrogate) -> np.ndarray:
    feats = [s.schema[n] for n in s._names]
    return fz.probe_rows(s._lo, s._hi, s._label_cols, s._labels, [f.integer for f in feats])


def _reference(model_set: str) -> OnnxSurrogate:
    if model_set == "highway":
        from rta_sdk.lab.sim.schema import highway_schema

        return OnnxSurrogate.load(model_set="highway", schema=highway_schema())
    return OnnxSurrogate.load()


@pytest.mark.parametrize("model_set", list(SETS))
def test_the_evaluators_source_equals_onnxruntime_over_the_domain(model_set: str) -> None:
    ref = _reference(model_set)
    f = fz.FusedSurrogate.from_onnx(SETS[model_set].read_bytes(), ref.controller_ids,
                                    len(ref._names), compiled=False)
    X = _probe(ref)
    assert X.shape[0] >= fz.PROBE_ROWS and len(ref._labels) > 0
    # every seen scene-label combination is among the probe rows
    seen = {tuple(int(v) for v in r) for r in X[:, ref._label_cols]}
    assert ref._labels <= seen
    d = f.largest_difference(ref._session, ref._in, ref._outs, X[:160])
    assert d <= fz.TOLERANCE
    # and it is not trivially zero: the outputs vary over the rows
    outs = np.asarray([f(x).copy() for x in X[:40]])
    assert outs.std(axis=0).min() > 1e-4


@pytest.mark.skipif(not HAVE_NUMBA, reason="the compiled evaluator needs numba (extra fast)")
@pytest.mark.parametrize("model_set", list(SETS))
def test_compiled_scores_equal_onnxruntime_scores(model_set: str) -> None:
    ref = _reference(model_set)
    kw = {"model_set": "highway", "schema": ref.schema} if model_set == "highway" else {}
    fast = OnnxSurrogate.load(evaluator="compiled", **kw)  # type: ignore[arg-type]
    assert fast.evaluator == "compiled" and fast.fused_difference <= fz.TOLERANCE
    rng = np.random.default_rng(3)
    X = _probe(ref)
    for x in X[rng.choice(len(X), 200, replace=False)]:
        row = {n: float(v) for n, v in zip(ref._names, x)}
        a, b = ref.score(row), fast.score(row)
        for sa, sb in zip(a, b):
            assert sb.performance == pytest.approx(sa.performance, abs=1e-5)
            assert sb.collision == pytest.approx(sa.collision, abs=1e-5)
            assert sb.in_domain == sa.in_domain


def _mutated(change: str) -> bytes:
    m = onnx.load_from_string(SETS[""].read_bytes())
    nodes = m.graph.node
    if change == "op":
        relu = next(n for n in nodes if n.op_type == "Relu")
        relu.op_type = "Sigmoid"
    elif change == "extra node":
        from onnx import helper

        i = next(k for k, n in enumerate(nodes) if n.op_type == "Sigmoid")
        out = nodes[i].output[0]
        nodes[i].output[0] = out + "_pre"
        nodes.insert(i + 1, helper.make_node("Neg", [out + "_pre"], [out]))
    elif change == "slice":
        init = next(t for t in m.graph.initializer if t.name == "sn")
        from onnx import numpy_helper

        init.CopyFrom(numpy_helper.from_array(np.asarray([4], dtype=np.int64), "sn"))
    return bytes(m.SerializeToString())


@pytest.mark.parametrize("change", ["op", "extra node", "slice"])
def test_a_graph_of_another_shape_is_refused(change: str) -> None:
    ref = OnnxSurrogate.load()
    pattern = r"differs from the exported|sliced elsewhere"
    with pytest.raises(fz.FusedUnavailableError, match=pattern):
        fz.FusedSurrogate.from_onnx(_mutated(change), ref.controller_ids, len(ref._names),
                                    compiled=False)


def test_a_difference_beyond_the_tolerance_refuses_compiled_and_auto_falls_back(
        monkeypatch: pytest.MonkeyPatch) -> None:
    def off_by_a_little(*args: object) -> None:
        fz._fused_src.eval_row(*args)  # type: ignore[arg-type]
        out = args[-1]
        out[0] += 1e-4  # type: ignore[index]

    monkeypatch.setattr(fz, "compiled_eval_row", lambda: off_by_a_little)
    with pytest.raises(ModelLoadError, match=r"evaluator = 'compiled'.*differs from onnxruntime"):
        OnnxSurrogate.load(evaluator="compiled")
    auto = OnnxSurrogate.load(evaluator="auto")
    assert auto.evaluator == "onnxruntime" and "differs from onnxruntime" in auto.evaluator_note
    assert auto.score(NOMINAL) == OnnxSurrogate.load().score(NOMINAL)


def test_without_numba_compiled_names_the_extra_and_auto_keeps_onnxruntime(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(fz, "_COMPILED", None)
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba -> ImportError
    with pytest.raises(ModelLoadError, match=r"numba is not installed.*rta-sdk\[fast\]"):
        OnnxSurrogate.load(evaluator="compiled")
    auto = OnnxSurrogate.load(evaluator="auto")
    assert auto.evaluator == "onnxruntime" and "numba" in auto.evaluator_note


def test_the_config_key_is_checked_and_reaches_the_arbiter() -> None:
    with pytest.raises(ConfigError, match=r"surrogate\.evaluator.*allowed values"):
        config_from_mapping({"surrogate": {"evaluator": "tensorrt"}})
    assert config_from_mapping({}).surrogate.evaluator == "onnxruntime"
    cfg = config_from_mapping({"strategy": "simplex", "surrogate": {"evaluator": "auto"}})
    a, r = Arbiter(cfg), Arbiter(config_from_mapping({"strategy": "simplex"}))
    want = "compiled" if HAVE_NUMBA else "onnxruntime"
    assert a._surrogate.evaluator == want  # type: ignore[attr-defined]
    for i in range(30):
        f = dict(NOMINAL, precipitation=float(3 * i), cloudiness=float(2 * i))
        o = Observation(t_s=0.1 * i, speed_mps=4.0, features=f)
        da, dr = a.step(o), r.step(o)
        assert (da.controller, da.reason) == (dr.controller, dr.reason)
        for sa, sr in zip(da.scores, dr.scores):
            assert sa.collision == pytest.approx(sr.collision, abs=1e-5)
