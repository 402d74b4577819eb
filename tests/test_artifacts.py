"""Model sets: located by folder, environment or package resource; verified file by file."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from rta_sdk._artifacts import (
    ENV_MODELS_DIR,
    ModelSet,
    sha256_bytes,
    sha256_file,
    shipped_models,
    single_thread_session,
    write_manifest_entry,
)
from rta_sdk._errors import ModelLoadError

MODELS = Path(__file__).resolve().parents[1] / "rta_sdk" / "models"


def make_set(tmp_path: Path, files: dict[str, bytes], extra: dict | None = None) -> Path:
    d = tmp_path / "set"
    d.mkdir(exist_ok=True)
    entries = {}
    for name, data in files.items():
        (d / name).write_bytes(data)
        entries[name.split(".")[0]] = {"file": name, "sha256": sha256_bytes(data)}
    manifest = {"format": "rta-sdk-models", **entries, **(extra or {})}
    (d / "manifest.json").write_text(json.dumps(manifest))
    return d


def test_the_shipped_set_is_a_package_resource() -> None:
    ms = ModelSet.locate()
    assert ms.label == "<package rta_sdk/models>"
    spec = ms.entry("surrogate")
    data = ms.read_entry(spec)
    assert sha256_bytes(data) == spec["sha256"] == sha256_file(MODELS / "surrogate.onnx")
    assert shipped_models("highway").name == "highway"
    sess = ms.session(spec)
    assert [i.name for i in sess.get_inputs()] == ["features"]


def test_explicit_folder_then_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    d = make_set(tmp_path, {"a.bin": b"hello"})
    monkeypatch.setenv(ENV_MODELS_DIR, str(d))
    assert ModelSet.locate().label == str(d)
    assert ModelSet.locate().read_entry(ModelSet.locate().entry("a")) == b"hello"
    monkeypatch.delenv(ENV_MODELS_DIR)
    assert ModelSet.locate(d).label == str(d)
    assert ModelSet.locate().label.startswith("<package")


@pytest.mark.parametrize(
    "manifest, message",
    [
        (None, "model manifest not found"),
        ("{not json", "unreadable manifest"),
        ('["a list"]', "not an rta-sdk model manifest"),
        ('{"format": "other"}', "not an rta-sdk model manifest"),
    ],
)
def test_bad_manifests(tmp_path: Path, manifest: str | None, message: str) -> None:
    d = tmp_path / "m"
    d.mkdir()
    if manifest is not None:
        (d / "manifest.json").write_text(manifest)
    with pytest.raises(ModelLoadError, match=message):
        ModelSet(d)


def test_entries_and_files_are_verified(tmp_path: Path) -> None:
    d = make_set(tmp_path, {"a.bin": b"hello"}, {"bad": 5})
    ms = ModelSet(d)
    with pytest.raises(ModelLoadError, match="no 'missing' entry"):
        ms.entry("missing")
    with pytest.raises(ModelLoadError, match="no 'bad' entry"):
        ms.entry("bad")
    (d / "a.bin").write_bytes(b"HELLO")
    with pytest.raises(ModelLoadError, match=r"sha256 mismatch .* modified or replaced"):
        ms.read_entry(ms.entry("a"))
    (d / "a.bin").unlink()
    with pytest.raises(ModelLoadError, match="model file missing"):
        ms.read_entry(ms.entry("a"))
    with pytest.raises(ModelLoadError, match="sha256 mismatch"):
        ms.read("manifest.json", None)


@pytest.mark.parametrize("name", ["../secret.bin", "sub/../../secret.bin", "a\\..\\..\\secret.bin"])
def test_file_names_must_stay_inside_the_set(tmp_path: Path, name: str) -> None:
    """The file outside exists and its sha256 is the one given: only the guard refuses it
    (a test whose pattern also matched "file missing" or a sha256 mismatch passed with the
    guard removed)."""
    (tmp_path / "secret.bin").write_bytes(b"s")
    ms = ModelSet(make_set(tmp_path, {"a.bin": b"x"}))
    (tmp_path / "set" / "sub").mkdir()
    with pytest.raises(ModelLoadError, match=r"file '.*' points outside the model set$"):
        ms.read(name, sha256_bytes(b"s"))


def test_an_absolute_name_is_refused_even_for_a_file_that_exists(tmp_path: Path) -> None:
    outside = tmp_path / "secret.bin"
    outside.write_bytes(b"s")
    ms = ModelSet(make_set(tmp_path, {"a.bin": b"x"}))
    with pytest.raises(ModelLoadError, match=r"points outside the model set$"):
        ms.read(str(outside), sha256_bytes(b"s"))


@pytest.mark.parametrize("name", ["", None, 5])
def test_a_file_entry_must_be_a_name(tmp_path: Path, name: object) -> None:
    ms = ModelSet(make_set(tmp_path, {"a.bin": b"x"}))
    with pytest.raises(ModelLoadError, match=r"a file entry must be a non-empty name"):
        ms.read(name, sha256_bytes(b"x"))


def test_a_symlink_out_of_the_set_is_refused(tmp_path: Path) -> None:
    outside = tmp_path / "secret.bin"
    outside.write_bytes(b"s")
    d = make_set(tmp_path, {"a.bin": b"x"})
    os.symlink(outside, d / "link.bin")
    with pytest.raises(ModelLoadError, match="resolves outside the model set"):
        ModelSet(d).read("link.bin", sha256_bytes(b"s"))


def test_onnxruntime_refusal_is_a_model_load_error() -> None:
    with pytest.raises(ModelLoadError, match=r"bad\.onnx: onnxruntime cannot load it"):
        single_thread_session(b"not an onnx graph", "bad.onnx")


def test_write_manifest_entry_keeps_the_other_entries_and_loads(tmp_path: Path) -> None:
    d = make_set(tmp_path, {"a.bin": b"a"})
    (d / "b.bin").write_bytes(b"bb")
    before = json.loads((d / "manifest.json").read_text())
    write_manifest_entry(d, "b", {"file": "b.bin", "sha256": sha256_bytes(b"bb")})
    after = json.loads((d / "manifest.json").read_text())
    assert after == {**before, "b": {"file": "b.bin", "sha256": sha256_bytes(b"bb")}}
    assert sorted(p.name for p in d.iterdir()) == ["a.bin", "b.bin", "manifest.json"]
    assert ModelSet(d).verify_files() == 2
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    write_manifest_entry(fresh, "a", {"file": "a.bin", "sha256": sha256_bytes(b"a")})
    doc = json.loads((fresh / "manifest.json").read_text())
    assert doc == {"format": "rta-sdk-models", "version": 1,
                   "a": {"file": "a.bin", "sha256": sha256_bytes(b"a")}}
