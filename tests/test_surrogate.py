from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import NOMINAL

from rta_sdk import ModelInputError, ModelLoadError
from rta_sdk._cli import main
from rta_sdk._surrogate.onnx import OnnxSurrogate
from rta_sdk.lab.training.data import DataError, read_segments, sha256_file
from rta_sdk.lab.training.metrics import ece, roc_auc

MODELS = Path(__file__).resolve().parents[1] / "rta_sdk" / "models"


@pytest.fixture
def models_copy(tmp_path) -> Path:
    d = tmp_path / "models"
    shutil.copytree(MODELS, d)
    return d


def test_shipped_models_load_and_score() -> None:
    s = OnnxSurrogate.load(controllers=["performant", "safety"])
    sc = s.score(NOMINAL)
    assert len(sc) == 2 and all(0 <= x.performance <= 1 and 0 <= x.collision <= 1 for x in sc)
    assert all(x.in_domain for x in sc)
    # common speed scale: the autopilot's normalised speed is scaled by 3.72 / 5.89
    raw = OnnxSurrogate.load(performance_scale="per-controller").score(NOMINAL)
    assert sc[1].performance == pytest.approx(raw[1].performance * 3.72 / 5.89, rel=1e-6)
    assert sc[0].performance == pytest.approx(raw[0].performance, rel=1e-6)


def test_tampered_model_refused(models_copy) -> None:
    f = models_copy / "surrogate.onnx"
    b = bytearray(f.read_bytes())
    b[len(b) // 2] ^= 0xFF
    f.write_bytes(bytes(b))
    with pytest.raises(ModelLoadError, match=r"surrogate\.onnx: sha256 mismatch .* modified"):
        OnnxSurrogate.load(models_copy)


def test_missing_model_and_manifest(models_copy) -> None:
    (models_copy / "surrogate.onnx").unlink()
    with pytest.raises(ModelLoadError, match=r"surrogate\.onnx: model file missing"):
        OnnxSurrogate.load(models_copy)
    (models_copy / "manifest.json").unlink()
    with pytest.raises(ModelLoadError, match=r"manifest\.json: model manifest not found"):
        OnnxSurrogate.load(models_copy)


def test_schema_mismatch(models_copy) -> None:
    m = json.loads((models_copy / "manifest.json").read_text())
    m["surrogate"]["input"]["features"][0] = "road_kind"
    (models_copy / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ModelLoadError, match=r"schema mismatch: model inputs \['road_kind'"):
        OnnxSurrogate.load(models_copy)


def test_ladder_mismatch() -> None:
    with pytest.raises(ModelLoadError, match=r"scores 2 controllers .* the ladder has 3"):
        OnnxSurrogate.load(controllers=["a", "b", "c"])


def test_nan_and_out_of_domain() -> None:
    s = OnnxSurrogate.load()
    with pytest.raises(ModelInputError, match="non-finite"):
        s.score({**NOMINAL, "precipitation": float("nan")})
    with pytest.raises(ModelInputError, match=r"non-finite input in \['cloudiness'\]"):
        s.predict(np.array([[0, 0, 0, 2, np.nan, 0, 0, 45, 0, 0, 0]], dtype=float))
    unseen = {
        **NOMINAL,
        "road_type": 4.0,
        "road_curvature": 2.0,
        "traffic_signs": 1.0,
        "traffic_density": 9.0,
    }
    assert not any(x.in_domain for x in s.score(unseen))
    outside = {**NOMINAL, "sun_altitude": -80.0}
    assert not s.score(outside)[0].in_domain


def test_batch_equals_single() -> None:
    s = OnnxSurrogate.load()
    rng = np.random.default_rng(0)
    X = np.column_stack(
        [
            rng.integers(0, 2, 64),
            np.zeros(64),
            np.zeros(64),
            rng.integers(0, 4, 64),
            rng.integers(0, 21, (64, 3)) * 5.0,
            np.full(64, 45.0),
            rng.integers(0, 2, (64, 3)),
        ]
    ).astype(float)
    sp, co, _ = s.predict(X)
    names = s.schema.names
    for i in (0, 17, 63):
        single = s.score(dict(zip(names, X[i])))
        assert single[0].performance == pytest.approx(sp[i, 0], abs=1e-7)
        assert single[1].collision == pytest.approx(co[i, 1], abs=1e-7)


class _CountingSession:
    """The real onnxruntime session, counting its runs."""

    def __init__(self, inner) -> None:
        self.inner, self.runs = inner, 0

    def run(self, *args, **kwargs):
        self.runs += 1
        return self.inner.run(*args, **kwargs)


def test_score_reuses_the_last_row_and_infers_any_change() -> None:
    s = OnnxSurrogate.load()
    counting = s._session = _CountingSession(s._session)
    first = s.score(NOMINAL)
    assert s.score(dict(NOMINAL)) is first and counting.runs == 1  # same inputs: no inference
    fresh = OnnxSurrogate.load()
    for name in s.schema.names:  # every input counts: a change of any one is inferred
        changed = {**NOMINAL, name: NOMINAL[name] + 1.0}
        before = counting.runs
        assert s.score(changed) == fresh.score(changed) and counting.runs == before + 1
    assert s.score(NOMINAL) == first and counting.runs == len(s.schema.names) + 2
    with pytest.raises(ModelInputError, match="non-finite"):  # NaN never matches the cache
        s.score({**NOMINAL, "precipitation": float("nan")})
    # features that are not model inputs (speed, ...) do not count
    assert s.score({**NOMINAL, "not_an_input": 3.0}) is s.score(NOMINAL)


def test_lbc_collision_rises_with_precipitation(shared_data) -> None:
    # the data say so: LBC collision rate 1.2 % (precip < 25) -> 3.4 % (precip >= 75)
    table = read_segments(shared_data / "dynamic-simplex" / "historical_segments.csv")
    lo, hi = (
        table.collision[table.X[:, 5] < 25, 0].mean(),
        table.collision[table.X[:, 5] >= 75, 0].mean(),
    )
    assert hi > lo
    s = OnnxSurrogate.load()
    X = table.X[:2000].copy()
    means = []
    for precip in (0.0, 30.0, 60.0, 90.0):
        X[:, 5] = precip
        means.append(float(s.predict(X)[1][:, 0].mean()))
    assert means == sorted(means), means


def test_manifest_names_the_training_data(shared_data) -> None:
    m = json.loads((MODELS / "manifest.json").read_text())
    src = shared_data / "dynamic-simplex" / "historical_segments.csv"
    assert m["training_data"]["sha256"] == sha256_file(src)
    assert m["surrogate"]["sha256"] == sha256_file(MODELS / "surrogate.onnx")
    assert m["command"].startswith("rta train all --data-dir")


def synthetic_csv(path: Path, n: int = 1500, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(n):
        lab = [rng.integers(0, 5), rng.integers(0, 3), rng.integers(0, 2), rng.integers(0, 11)]
        w = [*(rng.integers(0, 21, 3) * 5).tolist(), 45]
        cam = list(rng.random(3) < 0.1)
        p_lbc = 0.01 + 0.0006 * w[1] + 0.2 * cam[0]
        v_lbc = np.clip(0.7 - 0.002 * w[1] - 0.2 * cam[0] + rng.normal(0, 0.05), 0, 1)
        v_ap = np.clip(0.5 - 0.001 * w[1] + rng.normal(0, 0.05), 0, 1)
        rows.append(
            lab
            + w
            + [int(c) for c in cam]
            + [v_lbc, int(rng.random() < p_lbc), v_ap, int(rng.random() < 0.02), 90, 95]
        )
    path.write_text("\n".join(",".join(str(float(x)) for x in r) for r in rows) + "\n")
    return path


def test_training_is_reproducible_and_beats_baseline(tmp_path) -> None:
    pytest.importorskip("sklearn")
    from rta_sdk.lab.training.surrogate import train_surrogate

    csv = synthetic_csv(tmp_path / "synth.csv")
    a = train_surrogate(csv, tmp_path / "a", seed=3, folds=3)
    b = train_surrogate(csv, tmp_path / "b", seed=3, folds=3)
    X = read_segments(csv).X
    pa = OnnxSurrogate.load(tmp_path / "a").predict(X)
    pb = OnnxSurrogate.load(tmp_path / "b").predict(X)
    assert np.allclose(pa[0], pb[0], atol=1e-6) and np.allclose(pa[1], pb[1], atol=1e-6)
    m = a.manifest["surrogate"]["metrics_cv"]["performant"]
    assert m["speed"]["mae"] < m["speed"]["mae_baseline"]
    assert m["collision"]["auc"] > 0.6
    assert b.manifest["seed"] == 3


def test_evaluate_cli_json(tmp_path, capsys) -> None:
    csv = synthetic_csv(tmp_path / "s.csv", n=300)
    assert main(["train", "evaluate", "--data", str(csv), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for cid in ("performant", "safety"):
        assert set(out[cid]["speed"]) >= {"mae", "mae_baseline"}
        assert set(out[cid]["collision"]) >= {"brier", "brier_baseline", "log_loss", "auc", "ece"}


def test_bad_csv_clear_error(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,3\n")
    with pytest.raises(DataError, match=r"bad\.csv:1: expected 17 comma-separated columns, got 3"):
        read_segments(bad)
    assert main(["train", "evaluate", "--data", str(bad)]) == 2
    assert "expected 17" in capsys.readouterr().err


def test_metrics_worked_numbers() -> None:
    y = np.array([0, 0, 1, 1])
    assert roc_auc(y, np.array([0.1, 0.4, 0.35, 0.8])) == pytest.approx(0.75)
    assert roc_auc(y, np.array([0.5, 0.5, 0.5, 0.5])) == pytest.approx(0.5)
    assert ece(np.array([0, 1]), np.array([0.5, 0.5])) == pytest.approx(0.0)


def test_outcome_rows_split_whole_groups_deterministically() -> None:
    from rta_sdk.lab.training.data import outcome_rows

    rng = np.random.default_rng(0)
    base = rng.integers(0, 5, (300, 11)).astype(float)
    X = np.vstack([base, base[::-1]])  # every condition group appears twice, far apart
    m = outcome_rows(X)
    assert np.array_equal(m[:300], m[300:][::-1])  # a group never straddles the split
    assert np.array_equal(m, outcome_rows(X.copy()))
    assert 0.1 < m.mean() < 0.4
