"""``rta data fetch`` (issue 32): the authors' data built from their repository at the pinned
commit, every file checked against its pinned sha256.

Real git throughout: a small repository made here stands in for the authors' (named as such:
the machines here have no internet), fetched both in place and through git's transfer
(``file://``); and, where a snapshot of the authors' repository is on this machine
(``$RTA_DS_MIRROR``), the real thing, checked against ``../shared/data``."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from pathlib import Path

import pytest

from rta_sdk._cli import main
from rta_sdk.lab import datasets

MIRROR = Path(os.environ.get("RTA_DS_MIRROR", "/work/.mirror/BaitingLuo+Dynamic_Simplex/repo"))
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "dynamic-simplex"


def _sha(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def _git(*args: str, cwd: Path) -> str:
    env = {**os.environ, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t",
           "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@t"}
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True,
                          env=env).stdout.strip()


@pytest.fixture
def stand_in(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, object]:
    """A stand-in for the authors' repository (a real git repository made here) and a pin of
    it in the shipped pin's format."""
    repo = tmp_path / "upstream"
    (repo / "ANTI-CARLA" / "calibration").mkdir(parents=True)
    table = "".join(f"{i},0,0,1,0,0,0,45,0,0,0,0.5,0,0.5,0,100,100\n" for i in range(10))
    (repo / "ANTI-CARLA" / "lut.csv").write_text(table)
    (repo / "ANTI-CARLA" / "calibration" / "0000.png").write_bytes(b"\x89PNG fake frame")
    _git("init", "-q", cwd=repo)
    _git("add", "-A", cwd=repo)
    _git("commit", "-q", "-m", "stand-in", cwd=repo)
    commit = _git("rev-parse", "HEAD", cwd=repo)
    rows = [7, 2, 2, 9]
    picked = "".join(table.splitlines(keepends=True)[i] for i in rows).encode()
    frame = b"\x89PNG fake frame"
    spec = {
        "repository": str(repo), "commit": commit, "paper": "p", "license": "l",
        "files": [{"source": "ANTI-CARLA/calibration/0000.png", "path": "camera/0000.png",
                   "sha256": _sha(frame)}],
        "tables": [{"source": "ANTI-CARLA/lut.csv", "source_sha256": _sha(table.encode()),
                    "path": "historical_segments.csv", "sha256": _sha(picked), "rows": rows}],
    }
    monkeypatch.setattr(datasets, "pin", lambda: json.loads(json.dumps(spec)))
    return {"repo": repo, "spec": spec, "picked": picked}


def test_fetch_builds_the_folder_in_place_and_over_git_and_keeps_what_is_right(
        stand_in: dict[str, object], tmp_path: Path) -> None:
    repo = stand_in["repo"]
    assert isinstance(repo, Path)
    rep = datasets.fetch(tmp_path / "a", str(repo), show_progress=False)
    folder = tmp_path / "a" / "dynamic-simplex"
    assert (rep.written, rep.kept) == (2, 0) and rep.folder == folder
    assert (folder / "historical_segments.csv").read_bytes() == stand_in["picked"]
    assert (folder / "camera" / "0000.png").read_bytes() == b"\x89PNG fake frame"
    assert "commit" in (folder / "SOURCE.md").read_text()
    # through git's transfer (a URL, not a folder): the same bytes
    rep2 = datasets.fetch(tmp_path / "b", f"file://{repo}", show_progress=False)
    assert rep2.written == 2
    assert (tmp_path / "b" / "dynamic-simplex" / "historical_segments.csv").read_bytes() == \
        stand_in["picked"]
    # again: nothing to do; a damaged file is fetched again, the good one kept
    assert datasets.fetch(tmp_path / "a", str(repo), show_progress=False).written == 0
    (folder / "camera" / "0000.png").write_bytes(b"damaged")
    again = datasets.fetch(tmp_path / "a", str(repo), show_progress=False)
    assert (again.written, again.kept) == (1, 1)
    assert (folder / "camera" / "0000.png").read_bytes() == b"\x89PNG fake frame"


def test_a_checksum_mismatch_names_the_file_and_writes_nothing_of_it(
        stand_in: dict[str, object], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    spec = json.loads(json.dumps(stand_in["spec"]))
    spec["files"][0]["sha256"] = "0" * 64
    monkeypatch.setattr(datasets, "pin", lambda: spec)
    with pytest.raises(datasets.DataFetchError, match=r"calibration/0000\.png -> camera/0000"
                       r"\.png: sha256 .* is not the pinned 0000"):
        datasets.fetch(tmp_path, str(stand_in["repo"]), show_progress=False)
    assert not (tmp_path / "dynamic-simplex" / "camera" / "0000.png").exists()
    spec = json.loads(json.dumps(stand_in["spec"]))
    spec["tables"][0]["source_sha256"] = "f" * 64  # the upstream table is not the pinned one
    monkeypatch.setattr(datasets, "pin", lambda: spec)
    with pytest.raises(datasets.DataFetchError, match=r"lut\.csv: sha256 .* pinned ffff"):
        datasets.fetch(tmp_path / "c", str(stand_in["repo"]), show_progress=False)


def test_the_cli_fetches_says_where_and_fails_clearly(
        stand_in: dict[str, object], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("RTA_DATA_DIR", raising=False)
    monkeypatch.chdir(tmp_path)  # no ../shared/data from here
    assert main(["data", "where"]) == 1
    assert "missing: run rta data fetch" in capsys.readouterr().out
    assert main(["data", "fetch", "--source", str(stand_in["repo"])]) == 0
    out = capsys.readouterr().out
    user = tmp_path / "xdg" / "rta-sdk" / "dynamic-simplex"
    assert str(user) in out and "2 file(s) written" in out
    assert main(["data", "where"]) == 0
    assert capsys.readouterr().out.strip() == str(user)
    assert datasets.default_dynamic_simplex_dir() == user
    monkeypatch.setenv("RTA_DATA_DIR", str(tmp_path / "elsewhere"))
    assert datasets.default_dynamic_simplex_dir() == tmp_path / "elsewhere" / "dynamic-simplex"
    assert main(["data", "fetch", "--dest", str(tmp_path / "d"),
                 "--source", str(tmp_path / "no-such-repo")]) == 2
    err = capsys.readouterr().err
    assert "rta: error: git fetch" in err and "no-such-repo" in err


def test_commands_that_need_the_data_say_how_to_get_them(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "none"
    assert main(["eval", "demo", "--data-dir", str(empty)]) == 2
    assert "rta data fetch" in capsys.readouterr().err
    monkeypatch.setenv("RTA_DATA_DIR", str(empty))
    assert main(["train", "all", "--out", str(tmp_path / "m")]) == 2
    assert "rta data fetch" in capsys.readouterr().err


@pytest.mark.skipif(not MIRROR.is_dir(), reason="no snapshot of the authors' repository "
                    "here (RTA_DS_MIRROR)")
def test_the_real_repository_gives_the_shared_data_byte_for_byte(tmp_path: Path) -> None:
    rep = datasets.fetch(tmp_path, str(MIRROR), show_progress=False)
    spec = datasets.pin()
    assert rep.written == len(spec["files"]) + len(spec["tables"]) == 132
    folder = tmp_path / "dynamic-simplex"
    for e in spec["files"] + spec["tables"]:
        assert _sha((folder / e["path"]).read_bytes()) == e["sha256"]
    lines = (folder / "historical_segments.csv").read_text().splitlines()
    assert len(lines) == 8712 and all(len(x.split(",")) == 17 for x in lines)
    if SHARED.is_dir():
        for e in spec["files"] + spec["tables"]:
            assert (folder / e["path"]).read_bytes() == (SHARED / e["path"]).read_bytes()
