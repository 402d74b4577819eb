"""Model-set integrity (issue 30, item 7): the shipped sets' manifests are pinned in the
package, and a recorded training domain wider than the schema's ranges is refused, so that
no edit of a manifest alone (no model file touched) can switch the out-of-domain check off."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest

import rta_sdk
from rta_sdk import Arbiter, ModelLoadError, Observation, load_config, nominal_av_features
from rta_sdk._artifacts import SHIPPED_MANIFEST_SHA256, ModelSet
from rta_sdk._surrogate.onnx import OnnxSurrogate

MODELS = Path(rta_sdk.__file__).resolve().parent / "models"


@pytest.mark.parametrize("model_set", sorted(SHIPPED_MANIFEST_SHA256))
def test_the_pins_are_the_shipped_manifests(model_set: str) -> None:
    path = MODELS / model_set / "manifest.json" if model_set else MODELS / "manifest.json"
    assert hashlib.sha256(path.read_bytes()).hexdigest() == SHIPPED_MANIFEST_SHA256[model_set], (
        "a shipped manifest changed: update SHIPPED_MANIFEST_SHA256 in rta_sdk/_artifacts.py "
        "with the new sha256, and say why in the commit")
    ModelSet.locate(None, model_set)  # loads


def test_a_changed_shipped_manifest_is_refused_and_the_arbiter_fails_closed(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("RTA_MODELS_DIR", raising=False)
    monkeypatch.setitem(SHIPPED_MANIFEST_SHA256, "", "0" * 64)  # as if the file had changed
    with pytest.raises(ModelLoadError, match="installed package was changed"):
        ModelSet.locate()
    arbiter = Arbiter(load_config())
    assert arbiter.model_error is not None and "installed package" in arbiter.model_error
    d = arbiter.step(Observation(0.0, 5.0, nominal_av_features(), segment=0,
                                 segment_remaining_m=100.0))
    assert d.controller == "safety" and d.fault


def widened_copy(tmp_path: Path, lo: float, hi: float) -> Path:
    out = tmp_path / "models"
    shutil.copytree(MODELS, out, ignore=shutil.ignore_patterns("highway", "*.md"))
    m = json.loads((out / "manifest.json").read_text())
    n = len(m["surrogate"]["domain"]["min"])
    m["surrogate"]["domain"]["min"] = [lo] * n
    m["surrogate"]["domain"]["max"] = [hi] * n
    (out / "manifest.json").write_text(json.dumps(m))
    return out


@pytest.mark.parametrize(("lo", "hi"), [(-1e308, 1e308), (0.0, 1e6), (float("nan"), 1.0),
                                        (5.0, 1.0)])
def test_a_domain_wider_than_the_schema_is_refused(tmp_path: Path, lo: float,
                                                   hi: float) -> None:
    models = widened_copy(tmp_path, lo, hi)
    with pytest.raises(ModelLoadError, match=r"surrogate\.domain"):
        OnnxSurrogate.load(models)
    cfg = load_config()
    import dataclasses

    cfg = dataclasses.replace(cfg, surrogate=dataclasses.replace(cfg.surrogate,
                                                                 models_dir=str(models)))
    arbiter = Arbiter(cfg)
    assert arbiter.model_error is not None and "surrogate.domain" in arbiter.model_error
    d = arbiter.step(Observation(0.0, 5.0, nominal_av_features(), segment=0,
                                 segment_remaining_m=100.0))
    assert d.controller == "safety"


def test_a_user_set_with_its_recorded_domain_still_loads(tmp_path: Path) -> None:
    out = tmp_path / "models"
    shutil.copytree(MODELS, out, ignore=shutil.ignore_patterns("highway", "*.md"))
    sur = OnnxSurrogate.load(out)
    assert sur.n_controllers == 2
