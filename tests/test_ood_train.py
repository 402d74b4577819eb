"""`rta train ood` end to end on a handful of frames, then the result through `rta monitor ood`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_monitors import textured

from rta_sdk._cli import main
from rta_sdk._monitors.ood import ConformalCusum, OodConfig, OodDetector, frame_complexity
from rta_sdk.lab.training.ood import scene_split


def test_scene_split_stretches_and_guards() -> None:
    s = scene_split(100, "TCTCH", guard=3)
    # stretches of 20; 3 frames dropped on each side of every change of role
    assert s["train"] == [*range(0, 17), *range(43, 57)]
    assert s["calibration"] == [*range(23, 37), *range(63, 77)]
    assert s["held_out"] == list(range(83, 100))
    same = scene_split(10, "TTC", guard=1)  # no guard inside a run of one role
    assert same["train"] == list(range(0, 6)) and same["calibration"] == list(range(8, 10))


@pytest.mark.parametrize(
    ("n", "roles", "guard", "match"),
    [
        (100, "TXH", 0, "letters"),
        (100, "TTH", 0, "one T and one C"),
        (6, "TCH", 1, "too few"),
        (100, "TCH", -1, ">= 0"),
    ],
)
def test_scene_split_errors(n: int, roles: str, guard: int, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        scene_split(n, roles, guard)


def test_cusum_forgetting_bounds_a_slow_climb() -> None:
    cal = np.linspace(0.0, 1.0, 200)
    mild = np.full(10, 0.985)  # p = 0.02 for every sample: log M = 13.9, a little over sigma
    plain = ConformalCusum(cal, OodConfig())
    forget = ConformalCusum(cal, OodConfig(cusum_forget=0.5))
    a = [plain.step(mild).alarm for _ in range(20)]
    b = [forget.step(mild).alarm for _ in range(20)]
    assert any(a) and not any(b)
    strong = np.full(10, 2.0)  # beyond every calibration score: alarms at once either way
    assert ConformalCusum(cal, OodConfig(cusum_forget=0.5)).step(strong).alarm


def test_frame_complexity_is_detail_energy() -> None:
    flat = np.full((1, 3, 8, 8), 0.5, np.float32)
    assert frame_complexity(flat) == 0.0
    checker = (np.indices((8, 8)).sum(axis=0) % 2).astype(np.float32)
    assert frame_complexity(np.broadcast_to(checker, (1, 3, 8, 8))) == pytest.approx(0.25)


def _write_frames(folder: Path, seeds: range) -> list[str]:
    from PIL import Image

    folder.mkdir()
    for i in seeds:
        Image.fromarray(textured(i, 64, 96)).save(folder / f"{i:04d}.png")
    return sorted(str(p) for p in folder.glob("*.png"))


def test_train_ood_cli_then_monitor_uses_it(tmp_path, capsys) -> None:
    pytest.importorskip("torch")
    pytest.importorskip("PIL")
    frames = _write_frames(tmp_path / "frames", range(15))
    out = tmp_path / "my-camera"
    rc = main(
        [
            "train",
            "ood",
            "--method",
            "vae",
            "--frames",
            str(tmp_path / "frames"),
            "--out",
            str(out),
            "--epochs",
            "3",
            "--input-hw",
            "32x48",
            "--roles",
            "TCH",
            "--guard",
            "1",
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0
    assert "held-out stretch:" in text and "false alarms in 4 frames" in text
    assert "rta monitor ood --models" in text
    manifest = json.loads((out / "manifest.json").read_text())
    entry = manifest["ood"]
    assert entry["input_hw"] == [32, 48] and entry["command"].startswith("rta train ood")
    assert len(entry["split"]["train"]) == 4 and len(entry["split"]["calibration"]) == 3
    rep = json.loads((out / "ood_report.json").read_text())
    assert rep["held_out"]["frames"] == 4 and rep["model_sha256"] == entry["sha256"]
    assert set(rep["scores"]) == {"train", "calibration", "held_out"}
    cal = json.loads((out / "ood_calibration.json").read_text())
    assert len(cal["scores"]) == 3 * 10 and cal["score"] == "relative"  # the default
    try:
        import matplotlib  # noqa: F401

        assert (out / "ood_report.png").stat().st_size > 1000
    except ImportError:
        assert "matplotlib is missing" in text
    # the model set is what the monitor command loads (sha256-checked through the manifest)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "rta_sdk",
            "monitor",
            "ood",
            "--models",
            str(out),
            "--json",
            *frames[:6],
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)
    assert [r["image"] for r in rows] == frames[:6]
    assert all(r["verdict"] in ("OK", "WARNING", "CRITICAL") for r in rows)
    assert all(r["detail"].startswith("log M = ") for r in rows)
    # the same frames through the library give the same margins
    det = OodDetector(out)
    from rta_sdk._monitors.image import load_image

    margins = [
        round(det.assess(load_image(f), float(i)).margin, 4) for i, f in enumerate(frames[:6])
    ]
    assert margins == [r["margin"] for r in rows]


def test_train_ood_with_a_calibration_folder(tmp_path, capsys) -> None:
    pytest.importorskip("torch")
    pytest.importorskip("PIL")
    _write_frames(tmp_path / "frames", range(6))
    _write_frames(tmp_path / "calib", range(100, 108))
    out = tmp_path / "m"
    args = ["train", "ood", "--method", "vae", "--frames", str(tmp_path / "frames")]
    args += ["--calib-frames", str(tmp_path / "calib"), "--out", str(out), "--epochs", "2"]
    args += ["--input-hw", "32x48"]
    assert main([*args, "--score", "relative", "--guard", "0"]) == 0
    entry = json.loads((out / "manifest.json").read_text())["ood"]
    assert len(entry["split"]["train"]) == 6
    assert entry["split"]["calibration"] == [f"{i:04d}.png" for i in range(100, 106)]
    assert entry["split"]["held_out"] == ["0106.png", "0107.png"]
    assert OodDetector(out).score_kind == "relative"
    capsys.readouterr()


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--input-hw", "30x48"], "multiples of 8"),
        (["--input-hw", "big"], "expected HxW"),
        (["--roles", "TTT"], "one T and one C"),
    ],
)
def test_train_ood_bad_arguments(tmp_path, capsys, extra: list[str], match: str) -> None:
    pytest.importorskip("PIL")
    _write_frames(tmp_path / "frames", range(6))
    rc = main(
        ["train", "ood", "--method", "vae", "--frames", str(tmp_path / "frames"), "--out",
         str(tmp_path / "o"), *extra]
    )
    assert rc == 2 and match in capsys.readouterr().err


def test_train_ood_no_frames(tmp_path, capsys) -> None:
    (tmp_path / "empty").mkdir()
    rc = main(["train", "ood", "--frames", str(tmp_path / "empty"), "--out", str(tmp_path / "o")])
    assert rc == 2 and "no .png frames" in capsys.readouterr().err
    rc = main(["train", "ood", "--frames", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert rc == 2 and "not a folder" in capsys.readouterr().err
