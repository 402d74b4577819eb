"""The shipped sample drives (rta replay sample:NAME): every shipped map has one, it replays
on a fresh install with nothing else, the arbiter does what the module says, and the shipped
files are what the builders write today (not stale)."""

from __future__ import annotations

import gzip
import json
import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest

pytest.importorskip("can")
pytest.importorskip("cantools")

from rta_sdk.integrations.can.mapping import SHIPPED
from rta_sdk.integrations.can.samples import SAMPLES, write_samples

DATA = resources.files("rta_sdk.integrations.can") / "data" / "samples"


def test_every_shipped_map_has_a_sample() -> None:
    assert set(SAMPLES) == set(SHIPPED)


@pytest.mark.parametrize("name", SAMPLES)
def test_the_shipped_samples_are_what_the_builders_write(tmp_path: Path, name: str) -> None:
    write_samples(tmp_path)
    fresh = gzip.decompress((tmp_path / f"{name}.log.gz").read_bytes())
    shipped = gzip.decompress((DATA / f"{name}.log.gz").read_bytes())
    assert fresh == shipped, "rebuild with: python -m rta_sdk.integrations.can.samples"


def replay(tmp_path: Path, name: str) -> tuple[int, dict, str]:
    out = tmp_path / name
    r = subprocess.run([sys.executable, "-m", "rta_sdk", "replay", f"sample:{name}",
                        "--map", name, "--report", str(out)],
                       capture_output=True, text=True, timeout=180, cwd=tmp_path)
    return r.returncode, json.loads(out.with_suffix(".json").read_text()), r.stdout + r.stderr


def test_the_toyota_sample_fails_closed_while_its_speed_is_silent_and_hands_back(
        tmp_path: Path) -> None:
    code, rep, out = replay(tmp_path, "toyota_speed")
    assert code == 1, out  # replayed, with problems in the data (the bad checksums)
    assert "rejected 200 {'checksum': 200}" in out
    assert "switches forward 1, reverse 1" in out and "stale-input" in out  # and back
    assert rep["steps"] == 600


def test_the_honda_sample_shows_the_faulty_wheel(tmp_path: Path) -> None:
    code, rep, out = replay(tmp_path, "honda_speed")
    assert code == 0, out
    assert rep["steps"] == 600
    assert "wheel_rl: faulty" in out and "first fault at 15.05 s" in out


def test_an_unknown_sample_is_a_one_line_error(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "rta_sdk", "replay", "sample:bmw"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "no such sample; the samples: sample:toyota_speed, sample:honda_speed" in r.stderr


@pytest.mark.parametrize(("name", "hint"), [
    ("toyota_sped", "did you mean the shipped map 'toyota_speed'?"),
    ("bmw", "the shipped maps: honda_speed, toyota_speed")])
def test_a_mistyped_map_name_says_what_is_shipped(name: str, hint: str) -> None:
    from rta_sdk import ConfigError
    from rta_sdk.integrations.can.mapping import load_map

    with pytest.raises(ConfigError) as e:
        load_map(name)
    assert hint in str(e.value)
