"""The closed loop on highway-env with the shipped highway models (extra sim)."""

from __future__ import annotations

import pytest

pytest.importorskip("highway_env")

from rta_sdk import Reason, Verdict
from rta_sdk.lab.sim.routes import Route, SegmentSpec
from rta_sdk.lab.sim.testbed import (
    HOST_COLUMNS,
    Episode,
    EpisodeSpec,
    models_for,
    run_episode,
)

SHORT = Route("short", (SegmentSpec("highway", density=4, lanes=3, hazard="brake",
                                    length_m=220.0),
                        SegmentSpec("roundabout", density=3, exit="east")))
WALL = HOST_COLUMNS


def _row(**kw):
    spec = EpisodeSpec(route=SHORT, **kw)
    return Episode(spec, models_for(None)).run().row()


def test_two_episodes_are_reproducible_and_sane() -> None:
    a = _row(config="DS", fault="intermittent", seed=5, start_weather=(5.0, 80.0, 30.0))
    b = _row(config="DS", fault="intermittent", seed=5, start_weather=(5.0, 80.0, 30.0))
    assert {k: v for k, v in a.items() if k not in WALL} == {
        k: v for k, v in b.items() if k not in WALL}
    assert a["steps"] > 100 and a["route_length_m"] > 300
    assert 0.0 <= a["route_completion"] <= 1.0 and 0.0 <= a["infraction_score"] <= 1.0
    assert a["segment_families"].startswith("highway")


def test_the_safety_controller_does_not_see_the_camera() -> None:
    rows = [_row(config="idm", fault=f, seed=3) for f in ("none", "permanent")]
    keys = ("completed", "travel_time_s", "distance_m", "collision")
    assert [rows[0][k] for k in keys] == [rows[1][k] for k in keys]
    assert rows[1]["faults"] == 1 and rows[1]["detection_delays_frames"] != ""


def test_a_permanent_fault_hands_over_at_its_detection() -> None:
    ep = Episode(EpisodeSpec(config="DS", fault="permanent", seed=2, route=SHORT,
                             permanent_at_s=3.0), models_for(None))
    seen = []

    def watch(fr) -> None:
        crit = any(a.verdict is Verdict.CRITICAL for a in fr.verdicts.values())
        seen.append((fr.t_s, crit, fr.decision.controller, fr.decision.reason))

    res = ep.run(watch)
    first = next(i for i, s in enumerate(seen) if s[1])
    assert 3.0 < seen[first][0] <= 3.0 + 0.1 * 4  # detected within three frames
    assert seen[first][2] == "idm" and seen[first][3] is Reason.CRITICAL_ALARM
    assert all(s[2] == "idm" for s in seen[first:])  # a permanent fault: no way back
    assert res.reverse_switches == 0


@pytest.mark.slow
def test_run_episode_row_for_every_configuration() -> None:
    for cfg in ("learned", "idm", "SA", "GS", "DS"):
        row = run_episode(cfg, 1, "intermittent", "track3")
        assert row["config"] == cfg and row["steps"] > 0
        if cfg in ("learned", "idm"):
            assert row["forward_switches"] == row["reverse_switches"] == 0


def test_the_shipped_highway_set_is_whole_and_is_what_the_loop_runs() -> None:
    import hashlib

    from rta_sdk._artifacts import ModelSet
    from rta_sdk.lab.sim.policy import LearnedPolicy

    ms = ModelSet.locate(None, "highway")
    for key in ("policy", "surrogate", "generative", "ood"):
        spec = ms.entry(key)
        data = ms.read_entry(spec)  # verifies the sha256 of the manifest
        assert hashlib.sha256(data).hexdigest() == spec["sha256"]
    models = models_for(None)
    assert models.surrogate.digest == ms.entry("surrogate")["sha256"]
    assert LearnedPolicy().digest == ms.entry("policy")["sha256"]
    # the surrogate reads the testbed's schema: a failed camera raises the policy's risk
    base = {"road_type": 0, "curvature": 0, "right_of_way": 0, "traffic_density": 5,
            "sun_altitude": 50, "precipitation": 20, "fog": 10}
    ok, failed = (models.surrogate.score({**base, "camera_failed": c}) for c in (0, 1))
    assert failed[0].collision > ok[0].collision


def test_building_a_road_network_leaves_highway_envs_vehicle_classes_alone(monkeypatch) -> None:
    # IntersectionEnv's reset sets IDMVehicle.DISTANCE_WANTED, COMFORT_ACC_MAX and
    # COMFORT_ACC_MIN on the class; the testbed builds its networks with the envs, once per
    # process, so a leak changed every later episode's traffic in that process
    from highway_env.vehicle.behavior import IDMVehicle

    from rta_sdk.lab.sim.scenarios import Family, family

    marks = {"DISTANCE_WANTED": 11.5, "COMFORT_ACC_MAX": 2.5, "COMFORT_ACC_MIN": -4.5}
    for k, v in marks.items():
        monkeypatch.setattr(IDMVehicle, k, v)
    # the networks built from an env are built again (and put back afterwards)
    monkeypatch.setattr(Family, "_networks", {})
    for spec in (SegmentSpec("merge"), SegmentSpec("roundabout", exit="east"),
                 SegmentSpec("intersection", exit="left")):
        assert family(spec.family).network(spec) is not None
    assert {k: getattr(IDMVehicle, k) for k in marks} == marks


_HISTORY = """
import json, sys
from rta_sdk.lab.sim.routes import Route, SegmentSpec
from rta_sdk.lab.sim.testbed import HOST_COLUMNS, Episode, EpisodeSpec, models_for

def row(config, seed, *segments):
    spec = EpisodeSpec(config=config, seed=seed, route=Route("r", segments))
    r = Episode(spec, models_for(None)).run().row()
    return {k: v for k, v in r.items() if k not in HOST_COLUMNS}

merge = SegmentSpec("merge", density=2)
first = row("idm", 101, merge)
row("learned", 100, SegmentSpec("intersection", density=4, exit="left"))
print(json.dumps([first, row("idm", 101, merge)]))
"""


def test_an_episode_does_not_depend_on_what_the_process_ran_before() -> None:
    # a fresh interpreter: the first merge episode runs before any intersection was built
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    import rta_sdk

    root = str(Path(rta_sdk.__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [root, *filter(None, [os.environ.get("PYTHONPATH")])])}
    out = subprocess.run([sys.executable, "-c", _HISTORY], env=env, capture_output=True,
                         text=True, timeout=300, check=True)
    first, again = json.loads(out.stdout.strip().splitlines()[-1])
    assert first["steps"] > 50
    assert again == first


@pytest.mark.slow
@pytest.mark.parametrize("seed", [50035, 50053, 50121])
def test_idm_alone_completes_the_roundabouts_where_it_stopped_in_the_ring(seed: int) -> None:
    """IDM alone crashed on these three of 500 new episodes (seeds 50000-50124): the yield
    stop was computed from a conflict point deep in the ring, so the ego stood with its nose
    in the outer lane and a ring car drove into it. The stop is never past the entry now."""
    row = run_episode("idm", seed, "none", f"random-{seed}-roundabout")
    assert row["completed"] and not row["collision"] and not row["timeout"], row


@pytest.mark.slow
@pytest.mark.parametrize("seed", [40002, 40014])
def test_idm_alone_completes_the_roundabouts_where_an_entry_lane_crosses_the_ring(
        seed: int) -> None:
    """IDM alone crashed on these two of the 0.2 grid's 60 roundabout routes (every fault
    mode): an entry lane's last metres cross the outer ring lane, which the junction box did
    not count, so a car waiting there (the ego creeping up on flickering gaps, 40002; a
    traffic car, 40014) stood in the ring traffic's path. The box now reaches 3.5 m around
    every ring lane, and a driver whose front is in it clears it instead of stopping there."""
    row = run_episode("idm", seed, "none", f"random-{seed}-roundabout")
    assert row["completed"] and not row["collision"] and not row["timeout"], row


@pytest.mark.slow
def test_ds_keeps_idm_in_an_intersection_after_an_envelope_switch() -> None:
    """DS timed out at intersection 40004 in the grid of 2026-12-22: the envelope switched to
    IDM in the middle of a turn, handed back 3 s later at 0.9 m/s (its way back ignored the
    domain rules), and the learned policy stood there for 107 s. The way back keeps the
    domain rules now: IDM drives the junction to its end."""
    row = run_episode("DS", 40004, "none", "random-40004-intersection")
    assert row["completed"] and not row["collision"] and not row["timeout"], row
    assert row["envelope_switches"] >= 1 and row["reverse_switches"] == 0, row


@pytest.mark.slow
def test_idm_alone_completes_the_intersection_where_a_crossing_car_sped_up() -> None:
    """IDM alone crashed at intersection 40005 in every fault mode of the 2026-12-22 grid:
    it took a gap against a crossing car predicted at constant speed (6.5 m/s) that sped up
    to 8-9 m/s, and once past its entry line it only cleared the box. Crossing traffic is now
    also predicted speeding up (JunctionGap.others_accel_mps2)."""
    row = run_episode("idm", 40005, "none", "random-40005-intersection")
    assert row["completed"] and not row["collision"] and not row["timeout"], row


@pytest.mark.slow
def test_idm_alone_completes_the_roundabout_where_it_waited_for_ever() -> None:
    """With crossing cars always predicted speeding up, IDM alone waited about 145 s at the
    ring entry of roundabout 40004 and timed out (every fault mode, and DS with IDM in
    charge); patience now relaxes that prediction as it does the gap window."""
    row = run_episode("idm", 40004, "none", "random-40004-roundabout")
    assert row["completed"] and not row["collision"] and not row["timeout"], row
