"""Rule-based drivers on kinematics: the safety controller and the expert the policy clones.

Both use highway-env's behaviour models on the ego vehicle: IDM for the longitudinal command
(``IDMVehicle.acceleration``) and MOBIL for lane changes (``IDMVehicle.mobil``), with their
own parameters, plus two rules highway-env's IDM does not have: a curve speed (the highest
speed from which the curvature ahead is taken at a lateral acceleration limit) and yielding
at junctions (a vehicle whose predicted path meets the ego's within a time window makes the
ego stop before the conflict point). The parameters make the difference:

- the **safety controller** (``SAFETY``) is slow and careful: 73 % of the speed limit, a
  1.8 s time gap, gentle curves, long gaps at junctions, polite lane changes. It perceives
  through radar-like kinematics (positions and velocities of the road users, as highway-env
  holds them), so the camera's faults do not reach it;
- the **expert** (``EXPERT``) is fast and assertive: the speed limit, a 0.7 s time gap,
  hard curves, short gaps, eager overtaking. It is privileged (ground truth) and only used to
  produce the demonstrations the learned policy is cloned from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .scenarios import (
    JunctionGap,
    SegmentWorld,
    curve_speed,
    he,
    idm_stop_accel,
    junction_stop,
)
from .schema import PRIORITY, ROAD_INTERSECTION, ROAD_ROUNDABOUT

# standing at a junction, a driver takes smaller gaps from the first time on [s], down to
# IMPATIENT_GAP's window and radius at the second
PATIENCE_S = (10.0, 30.0)
WAITING_MPS = 2.0  # below this the ego is waiting (the stop law creeps up to the line)
# crossing traffic is predicted at constant speed and also speeding up at this rate (the
# traffic's own gap-acceptance acceleration): see JunctionGap.others_accel_mps2; patience
# relaxes it with the window and radius (a driver who has waited long expects constant speed:
# with the full rate always, IDM alone waited ~145 s at a ring entry and timed out, 40004)
OTHERS_ACCEL_MPS2 = 2.0
IMPATIENT_GAP = JunctionGap(horizon_s=6.0, window_s=0.8, radius_m=3.5, accel_mps2=1.5)


@dataclass(frozen=True, slots=True)
class Command:
    """A low-level command: longitudinal acceleration and a lane-change request."""

    accel_mps2: float
    lane_change: int = 0  # -1 left, 0 keep, +1 right (highway-env's lane index order)
    # give up the lane change in progress (the target lane got taken): the vehicle goes
    # back to its own lane before it applies the rest
    abort_lane_change: bool = False


@dataclass(frozen=True, slots=True)
class Sensing:
    """What the safety controller perceives, computed where the sensors are (the vehicle):
    radar-like kinematics of the road users and the map, reduced to the quantities its
    control law reads. :meth:`RuleDriver.act` turns one into a :class:`Command`; over the
    wire (``rta sim serve``) it travels from the vehicle to the controller process."""

    t_s: float
    speed_mps: float
    desired_speed_mps: float  # the lane's limit x the speed factor, capped by the curves
    follow_accel_mps2: float  # IDM car following on the own lane (and the target lane)
    stop_m: float  # distance to the stop before a junction conflict (inf: none)
    lanes_ok: bool  # lane changes allowed here (not in a ring or a junction box)
    changing: bool  # a lane change is in progress
    target_blocked: bool  # ... and its target lane is taken beside the ego
    mobil: int  # MOBIL's lane change now (-1, 0, +1), before the decision timer

    def to_dict(self) -> dict[str, float | int | bool]:
        return {
            "t_s": self.t_s,
            "speed_mps": self.speed_mps,
            "desired_speed_mps": self.desired_speed_mps,
            "follow_accel_mps2": self.follow_accel_mps2,
            "stop_m": self.stop_m,
            "lanes_ok": self.lanes_ok,
            "changing": self.changing,
            "target_blocked": self.target_blocked,
            "mobil": self.mobil,
        }


def stopping_for_junction(speed_mps: float, stop_m: float) -> bool:
    """Is the safety controller stopping for a junction ``stop_m`` [m] ahead that it can
    still stop before at its most braking? Its own stop then satisfies a brake request of
    the envelope (a hard stop short of its stop line leaves the car standing in the way)."""
    return math.isfinite(stop_m) and speed_mps * speed_mps <= 2.0 * SAFETY.max_brake_mps2 * max(
        stop_m, 0.0)


@dataclass(frozen=True, slots=True)
class DriverParams:
    name: str
    speed_factor: float  # desired speed / the lane's speed limit
    accel_mps2: float  # IDM a (comfortable acceleration)
    decel_mps2: float  # IDM b (comfortable deceleration, positive)
    time_gap_s: float  # IDM T
    jam_gap_m: float  # IDM s0 (front bumper to rear bumper, plus a car length in highway-env)
    max_brake_mps2: float  # most braking the controller commands
    lat_acc_mps2: float  # curve speed: a_lat limit
    politeness: float  # MOBIL p
    lane_change_gain_mps2: float  # MOBIL a_th
    lane_change_max_imposed_mps2: float  # MOBIL b_safe
    lane_change_delay_s: float
    junction_horizon_s: float  # how far ahead in time conflicts are looked for
    junction_window_s: float  # a conflict: the other car within this time of the ego's passage
    junction_radius_m: float  # and within this distance of the ego's path
    lane_changes: bool = True


SAFETY = DriverParams(
    name="idm",
    speed_factor=0.73,
    accel_mps2=1.5,
    decel_mps2=3.0,
    time_gap_s=1.8,
    jam_gap_m=10.0,
    max_brake_mps2=8.0,
    lat_acc_mps2=2.5,
    politeness=0.5,
    lane_change_gain_mps2=0.6,
    lane_change_max_imposed_mps2=1.0,
    lane_change_delay_s=2.0,
    junction_horizon_s=6.0,
    junction_window_s=1.7,
    junction_radius_m=5.0,
)

EXPERT = DriverParams(
    name="expert",
    speed_factor=1.0,
    accel_mps2=3.0,
    decel_mps2=5.0,
    time_gap_s=0.7,
    jam_gap_m=7.0,
    max_brake_mps2=8.0,
    lat_acc_mps2=4.5,
    politeness=0.0,
    lane_change_gain_mps2=0.1,
    lane_change_max_imposed_mps2=3.0,
    lane_change_delay_s=0.7,
    junction_horizon_s=3.5,
    junction_window_s=0.9,
    junction_radius_m=3.5,
)


# what RuleDriver._configure sets on the ego (highway-env reads them from the vehicle)
_IDM_KEYS = ("COMFORT_ACC_MAX", "COMFORT_ACC_MIN", "TIME_WANTED", "DISTANCE_WANTED", "DELTA",
             "POLITENESS", "LANE_CHANGE_MIN_ACC_GAIN", "LANE_CHANGE_MAX_BRAKING_IMPOSED",
             "target_speed")


class RuleDriver:
    """IDM + MOBIL with curve speed and junction yielding, on the world's kinematics."""

    __slots__ = ("_since_lc_s", "_stopped_since", "dt_s", "last_stop_m", "params")

    def __init__(self, params: DriverParams, dt_s: float = 0.1) -> None:
        self.params = params
        self.dt_s = dt_s
        self._since_lc_s = 0.0
        self.last_stop_m = math.inf
        self._stopped_since: float | None = None

    def reset(self) -> None:
        self._since_lc_s = 0.0
        self.last_stop_m = math.inf
        self._stopped_since = None

    def desired_speed(self, world: SegmentWorld) -> float:
        p = self.params
        lane = world.ego.lane
        limit = lane.speed_limit if lane is not None and lane.speed_limit else 20.0
        v0 = p.speed_factor * float(limit)
        s = world.start_s + world.progress_m
        return min(v0, curve_speed(world.path, s, 60.0, p.lat_acc_mps2, p.decel_mps2))

    def _configure(self, ego: Any, v0: float) -> None:
        # highway-env's IDM and MOBIL read their parameters from the vehicle they act for
        p = self.params
        d = ego.__dict__
        d["COMFORT_ACC_MAX"] = p.accel_mps2
        d["COMFORT_ACC_MIN"] = -p.decel_mps2
        d["TIME_WANTED"] = p.time_gap_s
        d["DISTANCE_WANTED"] = p.jam_gap_m
        d["DELTA"] = 4.0
        d["POLITENESS"] = p.politeness
        d["LANE_CHANGE_MIN_ACC_GAIN"] = p.lane_change_gain_mps2
        d["LANE_CHANGE_MAX_BRAKING_IMPOSED"] = p.lane_change_max_imposed_mps2
        ego.target_speed = v0

    def command(self, world: SegmentWorld) -> Command:
        """Sense, then act: the same two halves that run in two processes over the wire."""
        s = self.sense(world)
        self.last_stop_m = s.stop_m
        cmd = self.act(s)
        if cmd.abort_lane_change:
            world.ego.target_lane_index = world.ego.lane_index
        return cmd

    def sense(self, world: SegmentWorld, keep: bool = True) -> Sensing:
        """The vehicle's half: the world queries (highway-env's IDM car following and MOBIL
        on the ego, the junction conflict search). Sets the IDM parameters on the ego, which
        highway-env's models read from the vehicle they act for, and changes nothing else;
        with ``keep=False`` not even those (they are put back: sensing for a controller that
        may not be the one in charge; :meth:`adopt` then sets them if it is)."""
        ego = world.ego
        if keep:
            return self._sense(world)
        d = ego.__dict__
        saved = {k: d[k] for k in _IDM_KEYS if k in d}
        try:
            return self._sense(world)
        finally:
            for k in _IDM_KEYS:
                if k in saved:
                    d[k] = saved[k]
                else:
                    d.pop(k, None)

    def adopt(self, world: SegmentWorld, s: Sensing) -> None:
        """The ego's IDM parameters as :meth:`sense` leaves them, for sensing ``s``."""
        self._configure(world.ego, s.desired_speed_mps)

    def _sense(self, world: SegmentWorld) -> Sensing:
        m = he()
        ego, road, p = world.ego, world.road, self.params
        v0 = self.desired_speed(world)
        self._configure(ego, v0)
        front, rear = road.neighbour_vehicles(ego, ego.lane_index)
        a = float(m.IDMVehicle.acceleration(ego, ego_vehicle=ego, front_vehicle=front,
                                            rear_vehicle=rear))
        tgt = ego.target_lane_index
        if ego.lane_index != tgt and ego.lane_index[:2] == tgt[:2]:
            # changing lanes: also respect the leader on the target lane (highway-env's
            # distances are along the current lane, so only for a lane of the same road)
            f2, r2 = road.neighbour_vehicles(ego, ego.target_lane_index)
            a = min(a, float(m.IDMVehicle.acceleration(ego, ego_vehicle=ego, front_vehicle=f2,
                                                       rear_vehicle=r2)))
        stop = self.junction_stop_m(world)
        # lane changes on highways and merges only: in a ring or a junction box a change of
        # lane puts the ego across the path of the cars that keep their lane
        lanes_ok = p.lane_changes and int(world.labels["road_type"]) not in (
            ROAD_ROUNDABOUT, ROAD_INTERSECTION)
        changing = ego.lane_index != ego.target_lane_index
        blocked = lanes_ok and changing and self._target_blocked(world)
        mobil = self._mobil(world) if lanes_ok and not changing and abs(ego.speed) >= 1.0 else 0
        return Sensing(float(world.time_s), float(ego.speed), float(v0), a, float(stop),
                       bool(lanes_ok), bool(changing), bool(blocked), int(mobil))

    def act(self, s: Sensing) -> Command:
        """The controller's half: the stop law, the lane-change timing, the limits."""
        p = self.params
        a = s.follow_accel_mps2
        if math.isfinite(s.stop_m):
            a = min(a, self._idm_to_stop(s.speed_mps, s.desired_speed_mps, s.stop_m))
        lc, abort = self._lane_change(s) if s.lanes_ok else (0, False)
        a = float(np.clip(a, -p.max_brake_mps2, p.accel_mps2 * 1.5))
        # brake to a standstill, never into reverse (highway-env integrates negative speeds)
        return Command(max(a, -max(s.speed_mps, 0.0) / self.dt_s), lc, abort)

    def _idm_to_stop(self, v: float, v0: float, gap_m: float) -> float:
        p = self.params
        return idm_stop_accel(v, v0, gap_m, p.accel_mps2, p.decel_mps2, p.time_gap_s,
                              p.max_brake_mps2)

    def _lane_change(self, s: Sensing) -> tuple[int, bool]:
        self._since_lc_s += self.dt_s
        if s.changing:
            return 0, s.target_blocked
        if self._since_lc_s < self.params.lane_change_delay_s:
            return 0, False
        if abs(s.speed_mps) < 1.0:
            return 0, False
        if s.mobil:
            self._since_lc_s = 0.0
        return s.mobil, False

    def _mobil(self, world: SegmentWorld) -> int:
        ego, road = world.ego, world.road
        m = he()
        for idx in road.network.side_lanes(ego.lane_index):
            if not road.network.get_lane(idx).is_reachable_from(ego.position):
                continue
            if m.IDMVehicle.mobil(ego, idx):
                return 1 if idx[2] > ego.lane_index[2] else -1
        return 0

    def lane_desire(self, world: SegmentWorld) -> int:
        """Would MOBIL change lanes now (no decision timer)? -1, 0 or +1. The label of the
        cloned policy's lane-change head; call after :meth:`command` (same parameters)."""
        ego, road = world.ego, world.road
        if int(world.labels["road_type"]) in (ROAD_ROUNDABOUT, ROAD_INTERSECTION):
            return 0
        if ego.lane_index != ego.target_lane_index or abs(ego.speed) < 1.0:
            return 0
        m = he()
        for idx in road.network.side_lanes(ego.lane_index):
            if road.network.get_lane(idx).is_reachable_from(ego.position) and m.IDMVehicle.mobil(
                ego, idx
            ):
                return 1 if idx[2] > ego.lane_index[2] else -1
        return 0

    def _target_blocked(self, world: SegmentWorld) -> bool:
        """Is the target lane taken beside the ego (someone else moved into it: two cars
        changing into one gap is how lane changes crash)? Then the lane change is given up."""
        ego, road = world.ego, world.road
        tgt = ego.target_lane_index
        if tgt[:2] != ego.lane_index[:2]:
            return False
        front, rear = road.neighbour_vehicles(ego, tgt)
        lane = road.network.get_lane(tgt)
        s = lane.local_coordinates(ego.position)[0]
        for v in (front, rear):
            if v is None:
                continue
            gap = abs(lane.local_coordinates(v.position)[0] - s)
            closing = (v is rear and v.speed > ego.speed) or (v is front and v.speed < ego.speed)
            if gap < ego.LENGTH + 3.0 or (closing and gap < ego.LENGTH + 3.0 + 1.5 * abs(
                    v.speed - ego.speed)):
                return True
        return False

    def waited_s(self, world: SegmentWorld) -> float:
        """How long [s] the ego has been waiting at a junction (standing or creeping, below
        WAITING_MPS), by the world's clock (0 while it drives)."""
        if float(world.ego.speed) >= WAITING_MPS:
            self._stopped_since = None
            return 0.0
        if self._stopped_since is None or self._stopped_since > world.time_s:
            self._stopped_since = float(world.time_s)
        return float(world.time_s) - self._stopped_since

    def gap(self, waited_s: float) -> JunctionGap:
        """The gaps this driver accepts after waiting ``waited_s`` [s] at a junction: its own
        window and radius, shrinking linearly from PATIENCE_S[0] on to IMPATIENT_GAP's at
        PATIENCE_S[1], as a driver who has waited long takes a gap it would not take at
        once. Without it a left turn across a busy priority road could wait for ever (IDM
        alone timed out at an intersection on new seeds)."""
        p = self.params
        lo, hi = PATIENCE_S
        k = min(max((waited_s - lo) / (hi - lo), 0.0), 1.0)
        window = p.junction_window_s + k * (min(IMPATIENT_GAP.window_s, p.junction_window_s)
                                            - p.junction_window_s)
        radius = p.junction_radius_m + k * (min(IMPATIENT_GAP.radius_m, p.junction_radius_m)
                                            - p.junction_radius_m)
        return JunctionGap(p.junction_horizon_s, window, radius, p.accel_mps2,
                           others_accel_mps2=OTHERS_ACCEL_MPS2 * (1.0 - k))

    def junction_stop_m(self, world: SegmentWorld) -> float:
        """Distance [m] to the point where the ego must stop to let a conflicting vehicle
        pass (inf: no conflict). Only in roundabouts and intersections."""
        if int(world.labels["road_type"]) not in (ROAD_ROUNDABOUT, ROAD_INTERSECTION):
            return math.inf
        gap = self.gap(self.waited_s(world))
        return junction_stop(
            world.ego,
            world.path,
            world.start_s + world.progress_m,
            world.road.vehicles,
            world.family,
            int(world.labels["right_of_way"]) == PRIORITY,
            gap,
        )
