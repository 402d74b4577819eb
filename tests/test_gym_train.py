"""Fitting a surrogate to a new environment (docs/gym.md): a segment table of CartPole's
zones, `rta train surrogate --schema`, and the wrapper driving with the trained ONNX model."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
pytest.importorskip("sklearn")

from rta_sdk import Feature, FeatureKind, FeatureSchema, Observation  # noqa: E402
from rta_sdk.integrations.gym import DynamicSimplexWrapper, StepContext  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
import gym_cartpole as cp  # noqa: E402

SCHEMA = FeatureSchema([Feature("zone", FeatureKind.STRUCTURAL, 0, 2, integer=True),
                        Feature("offset", FeatureKind.TEMPORAL, 0, 100, unit="% of 2.4 m")])
# the agent fails near the edge (invented rates of a table, not measured on CartPole)
AGENT_FAILS = (0.02, 0.5, 0.95)


def write_table(folder: Path) -> None:
    (folder / "schema.json").write_text(json.dumps({
        "format": "rta-sdk-segment-table",
        "features": [{"name": "zone", "kind": "structural", "low": 0, "high": 2,
                      "integer": True},
                     {"name": "offset", "kind": "temporal", "low": 0, "high": 100}],
        "categories": {"zone": [0, 1, 2]},
        "controllers": [{"id": "agent", "role": "performant", "speed_max_mps": 1.0},
                        {"id": "fallback", "role": "safety", "speed_max_mps": 1.0}],
        "group_columns": 2, "scene_label_features": ["zone"]}))
    rng = np.random.default_rng(0)
    with open(folder / "segments.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["zone", "offset", "speed_agent", "collision_agent", "speed_fallback",
                    "collision_fallback"])
        for z in range(3):
            for off in range(0, 100, 10):
                for _ in range(20):
                    w.writerow([z, off, round(float(rng.uniform(0.9, 1.0)), 3),
                                int(rng.random() < AGENT_FAILS[z]),
                                round(float(rng.uniform(0.5, 0.7)), 3), 0])


def adapter(ctx: StepContext) -> Observation:
    o = ctx.observation
    return Observation(ctx.t_s, abs(float(o[1])),
                       {"zone": cp.zone(o), "offset": min(abs(float(o[0])) / 2.4 * 100, 100.0)})


def test_a_surrogate_trained_on_a_new_environments_table_drives_the_wrapper(
        tmp_path: Path) -> None:
    write_table(tmp_path)
    out = tmp_path / "models"
    r = subprocess.run([sys.executable, "-m", "rta_sdk", "train", "surrogate",
                        "--data", str(tmp_path / "segments.csv"),
                        "--schema", str(tmp_path / "schema.json"), "--out", str(out),
                        "--folds", "3"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (out / "surrogate.onnx").is_file() and (out / "manifest.json").is_file()
    cfg: dict[str, Any] = {**cp.CONFIG, "surrogate": {"models_dir": str(out)}}
    env = DynamicSimplexWrapper(gymnasium.make("CartPole-v1"), safety=cp.fallback,
                                adapter=adapter, config=cfg, schema=SCHEMA, dt_s=cp.DT_S)
    assert env.arbiter.model_error is None
    scores = env.arbiter.surrogate.score({"zone": 2, "offset": 10.0})  # type: ignore[union-attr]
    calm = env.arbiter.surrogate.score({"zone": 0, "offset": 10.0})  # type: ignore[union-attr]
    assert scores[0].collision > 0.8 > 0.1 > calm[0].collision  # it learned the table
    for seed in range(10):
        res = cp.episode(env, cp.random_agent(seed), seed)
        assert not res["fell"] and res["steps"] == 500
        assert res["steps_by_controller"].get("agent", 0) > 0  # the agent did drive
        assert not res["faults"]


def test_too_few_folds_is_a_one_line_error(tmp_path: Path) -> None:
    write_table(tmp_path)
    r = subprocess.run([sys.executable, "-m", "rta_sdk", "train", "surrogate",
                        "--data", str(tmp_path / "segments.csv"),
                        "--schema", str(tmp_path / "schema.json"), "--out",
                        str(tmp_path / "m"), "--folds", "2"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--folds: 2; at least 3" in r.stderr
