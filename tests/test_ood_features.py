"""The feature-based OOD monitor (issue 33): hand-computed scores, the shipped model set on the
real CARLA frames, the export checked against torch, calibration, and failing closed on a
missing or tampered backbone."""

from __future__ import annotations

import glob
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from rta_sdk import Verdict
from rta_sdk._assembly import build_bank
from rta_sdk._config import config_from_mapping
from rta_sdk._errors import ConfigError, ModelLoadError
from rta_sdk._monitors import build_monitor
from rta_sdk._monitors.features import (
    FEATURE_OOD_CONFIG,
    STATISTICS,
    FeatureOodDetector,
    StatsModel,
    fit_stats_model,
    image_statistics,
    knn_distance,
    ood_monitor,
    resize_bilinear,
    robust_scale,
    stats_score,
    unit_rows,
)
from rta_sdk._monitors.image import load_image
from rta_sdk._monitors.ood import OodDetector
from rta_sdk.testing import FakeClock

SHIPPED = Path(__file__).resolve().parent.parent / "rta_sdk" / "models"
CAMERA = Path(__file__).resolve().parent.parent.parent / "shared/data/dynamic-simplex/camera"


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    files = sorted(glob.glob(str(CAMERA / "*.png")))
    if not files:
        pytest.skip("../shared/data/dynamic-simplex/camera not beside the checkout")
    return [load_image(f) for f in files]


def test_knn_distance_by_hand() -> None:
    bank = unit_rows(np.array([[1.0, 0.0], [0.0, 1.0]]))
    q = np.array([[2.0, 0.0], [1.0, 1.0], [-1.0, 0.0]])
    # 1 - cos: the first is on a bank vector, the second at 45 degrees, the third opposite
    d1 = knn_distance(bank, q, 1)
    assert d1 == pytest.approx([0.0, 1.0 - np.sqrt(0.5), 1.0])
    d2 = knn_distance(bank, q, 2)
    assert d2 == pytest.approx([0.5, 1.0 - np.sqrt(0.5), 1.5])


def test_robust_scale_by_hand() -> None:
    x = np.array([[1.0, 10.0], [2.0, 10.0], [3.0, 10.0], [4.0, 10.0], [5.0, 10.0]])
    med, scale = robust_scale(x)
    assert med == pytest.approx([3.0, 10.0])
    # MAD of column 0 = 1 (|1-3|, |2-3|, 0, 1, 2 -> median 1); column 1 has none: floored
    assert scale == pytest.approx([1.4826, 1e-3 * 10.0])


def test_stats_score_is_the_mahalanobis_distance() -> None:
    m = StatsModel(np.array([3.0, 10.0]), np.array([2.0, 0.5]), np.eye(2))
    # identity precision: the Euclidean length of z = ((6-3)/2, (12-10)/0.5) = (1.5, 4)
    assert stats_score(m, np.array([[6.0, 12.0]])) == pytest.approx([np.hypot(1.5, 4.0)])
    m = StatsModel(np.zeros(2), np.ones(2), np.array([[2.0, 1.0], [1.0, 2.0]]))
    # z P z^T for z = (1, -1): 2 - 1 - 1 + 2 = 2
    assert stats_score(m, np.array([[1.0, -1.0]])) == pytest.approx([np.sqrt(2.0)])


def test_fit_stats_model_against_numpy_and_full_shrinkage() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=(200, 3)) @ np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.3], [0, 0, 1]])
    m = fit_stats_model(x, shrink=0.0)
    z = (x - m.center) / m.scale
    assert m.precision == pytest.approx(np.linalg.inv(np.cov(z.T)), rel=1e-9)
    full = fit_stats_model(x, shrink=1.0)  # all shrinkage: a scaled identity
    c = np.cov(((x - full.center) / full.scale).T)
    assert full.precision == pytest.approx(np.eye(3) * 3.0 / np.trace(c), rel=1e-9)
    # a frame unusual in its combination, though each statistic alone is typical, scores
    # higher than one at the same single-statistic distances along the correlation
    corr = fit_stats_model(rng.multivariate_normal([0, 0], [[1, 0.9], [0.9, 1]], 500))
    along = stats_score(corr, np.array([[1.0, 1.0]]) * corr.scale + corr.center)
    across = stats_score(corr, np.array([[1.0, -1.0]]) * corr.scale + corr.center)
    assert across[0] > 2.0 * along[0]


def test_statistics_of_a_flat_grey_frame() -> None:
    f = np.full((48, 64, 3), 102, np.uint8)  # 0.4
    s = dict(zip(STATISTICS, image_statistics(f), strict=True))
    assert s["luma_mean"] == pytest.approx(0.4) and s["luma_std"] == pytest.approx(0.0, abs=1e-6)
    assert s["saturation_mean"] == pytest.approx(0.0) and s["dark_share"] == 0.0
    assert s["log_laplacian"] == pytest.approx(np.log(1e-4), abs=1e-3)  # no detail at all
    assert s["dark_channel_p5"] == pytest.approx(0.4)
    assert s["bright_channel_p95"] == pytest.approx(0.4)


def test_resize_agrees_with_torch_interpolate() -> None:
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(0)
    f = rng.integers(0, 256, (144, 256, 3), dtype=np.uint8)
    want = torch.nn.functional.interpolate(
        torch.from_numpy(f.astype(np.float32).transpose(2, 0, 1)[None] / 255.0),
        size=(128, 224), mode="bilinear", align_corners=False, antialias=False).numpy()
    assert np.abs(resize_bilinear(f, (128, 224)) - want).max() < 1e-4  # float32 rounding


@pytest.mark.parametrize("bad", [np.zeros((10, 10)), np.zeros((2, 2, 3)),
                                 np.full((8, 8, 3), np.nan)])
def test_a_frame_that_is_not_an_image_is_a_value_error(bad: np.ndarray) -> None:
    with pytest.raises(ValueError):
        image_statistics(bad)


def test_the_shipped_set_uses_the_feature_monitor() -> None:
    assert isinstance(ood_monitor(), FeatureOodDetector)
    assert isinstance(ood_monitor(method="vae"), OodDetector)
    assert isinstance(build_monitor("ood", {}), FeatureOodDetector)
    assert isinstance(build_monitor("ood-vae", {}), OodDetector)
    with pytest.raises(ConfigError, match="allowed: auto, features, vae"):
        ood_monitor(method="knn")
    with pytest.raises(ConfigError, match="n_samples"):
        ood_monitor(n_samples=0)
    with pytest.raises(ConfigError, match="allowed: \\['both', 'features', 'statistics'\\]"):
        FeatureOodDetector(scores="pixels")
    for cls in (FeatureOodDetector, OodDetector):
        with pytest.raises(ConfigError, match=r"\['bogus'\] unknown; allowed: .*'power_eps'"):
            cls.from_options(bogus=1)


def test_shipped_monitor_is_quiet_on_its_drive_and_sees_shifts(frames) -> None:
    det = FeatureOodDetector()
    assert det.cfg == FEATURE_OOD_CONFIG
    verdicts = [det.assess(x, float(i)).verdict for i, x in enumerate(frames)]
    assert Verdict.CRITICAL not in verdicts
    shifts = {
        "darkening": lambda x: (x * 0.35).astype(np.uint8),
        "fog": lambda x: (0.45 * x + 0.55 * 200).astype(np.uint8),
        "other domain": lambda x: x[::-1, :, ::-1].copy(),
    }
    for name, fn in shifts.items():
        det.reset()
        first = next((k for k, x in enumerate(frames[40:60]) if det.update(fn(x)).alarm), None)
        assert first is not None and first <= 2, (name, first)


def test_scores_and_p_values_match_the_calibration(frames) -> None:
    det = FeatureOodDetector()
    s = det.scores(frames[0])
    assert s.shape == (2,) and np.isfinite(s).all()
    # a frame of the bank is at distance ~0 from itself: the largest p-value there is
    assert s[0] < 1e-3
    p = det.p_values(s)
    assert p[0] == pytest.approx(1.0)
    dark = det.p_values(det.scores((frames[0] * 0.3).astype(np.uint8)))
    n = len(det._stats_cal.calibration)
    assert dark[1] == pytest.approx(1.0 / (n + 1))  # beyond every calibration score


def _copy_set(tmp_path: Path) -> Path:
    d = tmp_path / "set"
    d.mkdir()
    for name in ("manifest.json", "ood_backbone.onnx", "ood_features_bank.npy",
                 "ood_features_calibration.json"):
        shutil.copy(SHIPPED / name, d / name)
    return d


def test_a_tampered_or_missing_backbone_fails_closed(tmp_path: Path) -> None:
    d = _copy_set(tmp_path)
    raw = bytearray((d / "ood_backbone.onnx").read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (d / "ood_backbone.onnx").write_bytes(bytes(raw))
    with pytest.raises(ModelLoadError, match="sha256"):
        FeatureOodDetector(d)
    (d / "ood_backbone.onnx").unlink()
    with pytest.raises(ModelLoadError):
        FeatureOodDetector(d)
    # in a bank the monitor is unavailable: UNKNOWN, never OK
    cfg = config_from_mapping({"strategy": "simplex", "monitors": {"bank": [
        {"name": "ood", "kind": "ood", "options": {"models_dir": str(d)}}]}})
    bank = build_bank(cfg, FakeClock())
    assert bank is not None
    frame = np.zeros((144, 256, 3), np.uint8)
    res = bank.assess({"ood": frame}, 0.0)
    assert res.assessments["ood"].verdict is Verdict.UNKNOWN


@pytest.mark.parametrize("edit", ["nan", "short", "bank", "precision"])
def test_a_malformed_calibration_or_bank_is_refused(tmp_path: Path, edit: str) -> None:
    import hashlib

    d = _copy_set(tmp_path)
    man = json.loads((d / "manifest.json").read_text())
    e = man["ood_features"]
    if edit == "bank":
        np.save(d / "ood_features_bank.npy", np.full((3, 7), np.inf))
        e["bank"]["sha256"] = hashlib.sha256((d / "ood_features_bank.npy").read_bytes()).hexdigest()
    else:
        cal = json.loads((d / "ood_features_calibration.json").read_text())
        if edit == "nan":
            cal["feature_scores"][0] = float("nan")
        elif edit == "precision":  # negative definite: distances would be imaginary
            cal["stats_precision"] = [-v for v in cal["stats_precision"]]
        else:
            cal["stats_center"] = cal["stats_center"][:3]
        (d / "ood_features_calibration.json").write_text(json.dumps(cal))
        e["calibration"]["sha256"] = hashlib.sha256(
            (d / "ood_features_calibration.json").read_bytes()).hexdigest()
    (d / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(ModelLoadError, match="ood_features"):
        FeatureOodDetector(d)


def test_calibration_leaves_each_block_and_its_guard_out() -> None:
    from rta_sdk.lab.training.ood_features import calibrate

    rng = np.random.default_rng(0)
    feats = rng.normal(size=(40, 8)).astype(np.float32)
    feats[5] = feats[6]  # a near-duplicate inside one block: 0 only if the block were kept
    stats = rng.normal(size=(40, len(STATISTICS)))
    fs, ss = calibrate(feats, stats, block=10, guard=3)
    assert fs.shape == (40,) and ss.shape == (40,)
    assert fs[5] > 0.05 and fs[6] > 0.05
    feats[14] = feats[5]  # within the guard of block 0: still left out
    fs, _ = calibrate(feats, stats, block=10, guard=5)
    assert fs[5] > 0.05
    with pytest.raises(ValueError, match="need at least"):
        calibrate(feats[:20], stats[:20], block=10, guard=3)


@pytest.mark.slow
def test_rta_train_ood_exports_a_backbone_equal_to_torch(tmp_path: Path, frames, capsys) -> None:
    """`rta train ood` (the default, features) on the 100 CARLA frames: the export is checked
    against torch inside; here again, independently, on frames it did not probe."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("efficientnet_lite_pytorch")
    from rta_sdk._cli import main
    from rta_sdk.lab.training.ood_features import INPUT_HW, build_backbone

    out = tmp_path / "cam"
    assert main(["train", "ood", "--frames", str(CAMERA), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "ood_backbone.onnx" in text and "rta monitor ood --models" in text
    det = FeatureOodDetector(out)
    model = build_backbone()
    for x in frames[50:53]:
        with torch.no_grad():
            want = model(torch.from_numpy(resize_bilinear(x, INPUT_HW))).numpy()
        got = det.features(x)
        cos = float((unit_rows(got) * unit_rows(want)).sum())
        assert 1.0 - cos < 1e-4 and np.abs(got - want).max() < 0.05
    man = json.loads((out / "manifest.json").read_text())["ood_features"]
    assert man["storage"] in ("float16", "float32") and man["export_max_abs_error"] < 1e-3
    # the shipped set was made by the same command: same calibration on the same frames
    shipped = json.loads((SHIPPED / "ood_features_calibration.json").read_text())
    mine = json.loads((out / "ood_features_calibration.json").read_text())
    assert mine["frames"] == shipped["frames"]
    assert np.allclose(mine["stats_scores"], shipped["stats_scores"], rtol=1e-6)
    assert np.allclose(mine["feature_scores"], shipped["feature_scores"], atol=1e-4)
    assert main(["train", "ood", "--frames", str(tmp_path / "none"), "--out", str(out)]) == 2
    assert main(["train", "ood", "--frames", str(CAMERA), "--out", str(out),
                 "--input-hw", "100x200"]) == 2


def test_one_score_alone_feeds_its_own_p_value_to_the_detector(frames) -> None:
    """scores = features / statistics (the benchmark's ablation): the detector sees that
    p-value as it is; both: min(1, 2 min p) (Bonferroni)."""
    from rta_sdk._monitors.ood import MartingaleDetector

    both = FeatureOodDetector()
    x = (frames[3] * 0.4).astype(np.uint8)  # darkened: small p-values
    p = both.p_values(both.scores(x))
    for use, want in (("both", min(1.0, 2.0 * float(p.min()))), ("features", float(p[0])),
                      ("statistics", float(p[1]))):
        det = FeatureOodDetector(scores=use)
        ref = MartingaleDetector(det.cfg).step_p(np.array([want]))
        got = det.update(x)
        assert np.array_equal(got.p_values, p)
        assert got.martingale == ref.martingale and got.cusum == ref.cusum, use
