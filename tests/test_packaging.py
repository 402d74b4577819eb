"""The built wheel and sdist, as an integrator would use them (issue 22).

Builds both with `python -m build`, checks their contents (one top-level import name, the
shipped models, LICENSE and NOTICE, no GPL/LGPL data, no local state), then installs the
wheel into a fresh ``--target`` folder, a zip of it, a ``--user`` base and a fresh venv, and
runs the real arbiter from each: the decision records must name the shipped surrogate's
sha256 (no ``surrogate-fault``: the models are found as package resources).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow
MODEL_FILES = (
    "manifest.json",
    "surrogate.onnx",
    "generative.json",
    "ood_vae.onnx",
    "ood_calibration.json",
    "MODEL_CARD.md",
    "highway/manifest.json",
    "highway/policy.onnx",
    "highway/surrogate.onnx",
    "highway/generative.json",
    "highway/ood_vae.onnx",
    "highway/ood_calibration.json",
)
FORBIDDEN = (".log", ".blf", ".asc", ".asc.gz", ".trc", "LICENSE.GPL-3.0", "LICENSE.LGPL-3.0")
SHIPPED_SHA = json.loads((ROOT / "rta_sdk/models/manifest.json").read_text())["surrogate"]["sha256"]

PROBE = """
import json, sys
import rta_sdk
from rta_sdk import Arbiter, Observation, load_config, nominal_av_features
a = Arbiter(load_config())
d = a.step(Observation(0.0, 3.0, nominal_av_features()))
print(json.dumps({"file": rta_sdk.__file__, "digest": a.surrogate and a.surrogate.digest,
                  "reason": d.reason.value, "model_error": a.model_error}))
"""


def run(cmd: list[str], cwd: Path, env: dict[str, str] | None = None) -> str:
    full = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "RTA_MODELS_DIR")}
    full.update(env or {})
    p = subprocess.run(cmd, cwd=cwd, env=full, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, f"{cmd}\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}"
    return p.stdout


@pytest.fixture(scope="module")
def dist(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    run([sys.executable, "-m", "build", "--outdir", str(out), str(ROOT)], cwd=out)
    return out


def wheel(dist: Path) -> Path:
    (w,) = dist.glob("rta_sdk-*.whl")
    return w


def check_records(path: Path) -> None:
    recs = [json.loads(x) for x in path.read_text().splitlines()]
    assert recs and {r["model"] for r in recs} == {SHIPPED_SHA}
    assert not any(r["reason"] == "surrogate-fault" for r in recs)


def test_wheel_contents(dist: Path) -> None:
    names = zipfile.ZipFile(wheel(dist)).namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"rta_sdk"}
    for f in MODEL_FILES:
        assert f"rta_sdk/models/{f}" in names
    licences = [n for n in names if ".dist-info/licenses/" in n]
    assert any(n.endswith("/LICENSE") for n in licences)
    assert any(n.endswith("/NOTICE") for n in licences)
    assert not [
        n for n in names if n.endswith(FORBIDDEN) or "/tests/" in n or n.startswith("tests/")
    ]
    meta = (
        zipfile.ZipFile(wheel(dist))
        .read(next(n for n in names if n.endswith(".dist-info/METADATA")))
        .decode()
    )
    assert "License-Expression: Apache-2.0" in meta and "Project-URL:" in meta
    assert "Classifier: Typing :: Typed" in meta and "Keywords:" in meta


def test_sdist_contents(dist: Path) -> None:
    (sd,) = dist.glob("rta_sdk-*.tar.gz")
    names = tarfile.open(sd).getnames()
    rel = {n.split("/", 1)[1] for n in names if "/" in n}
    assert {"LICENSE", "NOTICE", "README.md", "pyproject.toml"} <= rel
    assert "rta_sdk/models/surrogate.onnx" in rel and "tests/conftest.py" in rel
    # what the tests read besides the package (issue 32: 9 tests failed in an unpacked sdist)
    assert {"docs/configuration.md", "docs/bridge.md", "examples/embed_minimal.py",
            "docs/ros2/rta_msgs/msg/Scene.msg"} <= rel
    assert not [n for n in rel if n.startswith(("docs/results/", "docs/img/"))]
    assert not [n for n in rel if n.endswith(FORBIDDEN) or n.startswith(("mutants/", ".venv"))]


def test_target_install_and_zip_import_find_the_models(dist: Path, tmp_path: Path) -> None:
    target = tmp_path / "target"
    run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "-q",
            "--no-deps",
            "--target",
            str(target),
            str(wheel(dist)),
        ],
        cwd=tmp_path,
    )
    out = json.loads(run([sys.executable, "-c", PROBE], tmp_path, {"PYTHONPATH": str(target)}))
    assert out["file"].startswith(str(target)) and out["digest"] == SHIPPED_SHA
    assert out["model_error"] is None and out["reason"] != "surrogate-fault"
    run(
        [sys.executable, "-m", "rta_sdk", "demo", "--records", "r.jsonl"],
        tmp_path,
        {"PYTHONPATH": str(target)},
    )
    check_records(tmp_path / "r.jsonl")
    # the same package imported from a zip file: resources are read as bytes
    zpath = tmp_path / "rta_sdk.zip"
    with zipfile.ZipFile(zpath, "w") as z:
        for f in (target / "rta_sdk").rglob("*"):
            if f.is_file() and "__pycache__" not in f.parts:
                z.write(f, f.relative_to(target))
    out = json.loads(run([sys.executable, "-c", PROBE], tmp_path, {"PYTHONPATH": str(zpath)}))
    assert out["file"].startswith(str(zpath)) and out["digest"] == SHIPPED_SHA


def test_fresh_venv_and_user_install_run_rta_demo(dist: Path, tmp_path: Path) -> None:
    venv = tmp_path / "venv"
    run([sys.executable, "-m", "venv", str(venv)], cwd=tmp_path)
    run([str(venv / "bin/pip"), "install", "-q", str(wheel(dist))], cwd=tmp_path)
    run([str(venv / "bin/rta"), "demo", "--records", "v.jsonl"], tmp_path)
    check_records(tmp_path / "v.jsonl")
    base_python = Path(sys.base_prefix) / "bin" / "python3"
    if not base_python.is_file():
        pytest.skip(f"no base interpreter at {base_python} for a --user install")
    user = {"PYTHONUSERBASE": str(tmp_path / "userbase"), "PIP_USER": "1"}
    run(
        [str(base_python), "-m", "pip", "install", "-q", "--user", str(wheel(dist))], tmp_path, user
    )
    run([str(tmp_path / "userbase/bin/rta"), "demo", "--records", "u.jsonl"], tmp_path, user)
    check_records(tmp_path / "u.jsonl")
