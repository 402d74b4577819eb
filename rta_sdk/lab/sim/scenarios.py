"""Scenario families on highway-env road networks: one road segment of a route each.

A family builds a :class:`SegmentWorld` from a :class:`~.routes.SegmentSpec` and a seeded
generator: the highway-env road (network and traffic), the ego vehicle at the segment's
entry, the ego's planned path to the segment's goal, and the segment's structural labels.
The four built-in families use highway-env's own road networks and traffic models (IDM and
MOBIL vehicles); what the testbed adds is the ego vehicle (driven by the arbiter's
controllers), bounded traffic (a window around the ego, so that a step costs the same on a
long highway as on a short one) and scripted hazards (a braking lead vehicle, a cut-in).

Adding a family: subclass :class:`Family`, implement ``network``, ``labels`` and ``populate``
(and optionally ``maintain`` for traffic that keeps arriving), and register it in
:data:`FAMILIES` (docs/sim.md walks through an example).
"""

from __future__ import annotations

import math
import sys
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from .schema import (
    CURVATURE_GENTLE,
    CURVATURE_SHARP,
    CURVATURE_STRAIGHT,
    PRIORITY,
    ROAD_HIGHWAY,
    ROAD_INTERSECTION,
    ROAD_MERGE,
    ROAD_ROUNDABOUT,
    YIELD,
)

if TYPE_CHECKING:
    from .routes import SegmentSpec

LaneIndex = tuple[str, str, int]


def _he() -> Any:
    """highway-env's modules, imported on first use (extra ``sim``)."""
    from rta_sdk._errors import require_extra

    require_extra("highway_env", "sim")
    import highway_env.road.lane as lane
    import highway_env.road.regulation as regulation
    import highway_env.road.road as road
    import highway_env.vehicle.behavior as behavior
    import highway_env.vehicle.controller as controller
    import highway_env.vehicle.kinematics as kinematics
    import highway_env.vehicle.objects as objects

    class _M:
        pass

    m = _M()
    for mod in (lane, regulation, road, behavior, controller, kinematics, objects):
        for k, v in vars(mod).items():
            if not k.startswith("_"):
                setattr(m, k, v)
    return m


_HE: Any = None


def he() -> Any:
    global _HE
    if _HE is None:
        _HE = _he()
    return _HE


def env_road(env_cls: Any) -> Any:
    """The road (network and obstacles) that a highway-env environment builds, with
    highway-env's vehicle classes left as they were.

    Constructing an environment resets it, and a reset may configure vehicle *classes*:
    ``IntersectionEnv`` sets ``IDMVehicle.DISTANCE_WANTED``, ``COMFORT_ACC_MAX`` and
    ``COMFORT_ACC_MIN`` for every IDM car of the process from then on. Networks are built
    once per process, so without this an episode's traffic would depend on whether the
    process had met an intersection before (a grid worker had, a fresh process had not)."""
    kept = _vehicle_class_attributes()
    try:
        env = env_cls(config={"simulation_frequency": 10, "policy_frequency": 10})
        env._make_road()
    finally:
        _restore_class_attributes(kept)
    return env.road


def _vehicle_class_attributes() -> dict[type, dict[str, Any]]:
    he()  # the vehicle modules, imported
    out: dict[type, dict[str, Any]] = {}
    for name, mod in list(sys.modules.items()):
        if mod is None or not name.startswith("highway_env.vehicle"):
            continue
        for cls in vars(mod).values():
            if isinstance(cls, type) and cls.__module__ == name:
                out[cls] = {k: v for k, v in vars(cls).items() if not k.startswith("__")}
    return out


_MISSING = object()


def _restore_class_attributes(kept: dict[type, dict[str, Any]]) -> None:
    for cls, attrs in kept.items():
        now = {k: v for k, v in vars(cls).items() if not k.startswith("__")}
        for k in now.keys() - attrs.keys():
            delattr(cls, k)
        for k, v in attrs.items():
            if now.get(k, _MISSING) is not v:
                setattr(cls, k, v)


# -- the ego vehicle --------------------------------------------------------------------
_EGO_CLASS: Any = None


def ego_class() -> Any:
    """The ego vehicle: an IDM vehicle of highway-env whose commands come from outside.

    It is an ``IDMVehicle`` so that highway-env's road rules and traffic treat it like any
    other car and so that the safety controller can use highway-env's IDM and MOBIL on it;
    ``act`` does not decide anything: the testbed sets the low-level command every step.
    """
    global _EGO_CLASS
    if _EGO_CLASS is not None:
        return _EGO_CLASS
    m = he()

    class EgoVehicle(m.IDMVehicle):  # type: ignore[misc, name-defined]
        command: dict[str, float]
        target_lane_index: LaneIndex

        def act(self, action: Any = None) -> None:
            if self.crashed:
                return
            m.Vehicle.act(self, dict(self.command))

        path_lanes: tuple[LaneIndex, ...] = ()

        def follow_road(self) -> None:
            # follow the planned roads, staying in the lane the ego is in where that lane
            # goes on (the next road has a lane of that id starting where this one ends);
            # else take the planned lane (highway-env's own choice at a change of lane count
            # is "the closest lane", which may differ from the plan). Taking the planned
            # lane where the ego's own lane goes on would be a lane change nobody asked
            # for, into whoever drives beside it (a merge's main road gains its ramp lane)
            tgt = self.target_lane_index
            net = self.road.network
            lane = net.get_lane(tgt)
            if not lane.after_end(self.position):
                return
            edges = [lane_index[:2] for lane_index in self.path_lanes]
            if tgt[:2] not in edges:
                return
            k = edges.index(tgt[:2])
            if k + 1 >= len(edges):
                return
            nxt = self.path_lanes[k + 1]
            if tgt[2] < len(net.graph[nxt[0]][nxt[1]]):
                same = (nxt[0], nxt[1], tgt[2])
                gap = lane.position(lane.length, 0.0) - net.get_lane(same).position(0.0, 0.0)
                if float(np.hypot(gap[0], gap[1])) < 1.0:
                    nxt = same
            self.target_lane_index = nxt

        def apply(self, accel_mps2: float, lane_change: int) -> None:
            """Keep following the route, start a lane change if asked and possible, and
            store (steering, acceleration) for the next integration step."""
            self.follow_road()
            if lane_change and self.lane_index == self.target_lane_index:
                _from, _to, _id = self.target_lane_index
                n = len(self.road.network.graph[_from][_to])
                new = int(np.clip(_id + lane_change, 0, n - 1))
                if new != _id:
                    idx = (_from, _to, new)
                    if self.road.network.get_lane(idx).is_reachable_from(self.position):
                        self.target_lane_index = idx
            steer = float(
                np.clip(
                    self.steering_control(self.target_lane_index),
                    -self.MAX_STEERING_ANGLE,
                    self.MAX_STEERING_ANGLE,
                )
            )
            self.command = {"steering": steer, "acceleration": float(accel_mps2)}

    _EGO_CLASS = EgoVehicle
    return EgoVehicle


# -- the road: neighbours ahead across lane ends, cheaply ------------------------------
_ROADS: list[Any] = []
LOOKAHEAD_M = 45.0  # a leader is seen this far beyond the end of one's lane
NEAR_M = 70.0  # vehicles farther than this are never neighbours


def road_classes() -> tuple[Any, Any]:
    """highway-env's Road and RegulatedRoad with a neighbour search of our own.

    highway-env finds a vehicle's leader on its current lane only, and the ring of a
    roundabout or the box of an intersection is a chain of short lanes: a follower does not
    see a leader that has just entered the next lane and drives into it. Its option to search
    connected lanes looks at every branch (phantom leaders on roads not taken) and made
    steps four times slower here. This search extends the lane ahead by LOOKAHEAD_M along its
    own geometry (a vehicle whose projection is within the lane's width there is a leader),
    and skips vehicles farther than NEAR_M before projecting.
    """
    if _ROADS:
        return _ROADS[0], _ROADS[1]
    m = he()

    class _Neighbours:
        vehicles: list[Any]
        objects: list[Any]
        network: Any

        def neighbour_vehicles(self, vehicle: Any, lane_index: Any = None) -> tuple[Any, Any]:
            lane_index = lane_index or vehicle.lane_index
            if not lane_index:
                return None, None
            lane = self.network.get_lane(lane_index)
            s = lane.local_coordinates(vehicle.position)[0]
            half = lane.width_at(s) / 2.0 + 1.0
            px, py = float(vehicle.position[0]), float(vehicle.position[1])
            front = rear = None
            s_front, s_rear = math.inf, -math.inf
            limit = lane.length + LOOKAHEAD_M
            for v in (*self.vehicles, *self.objects):
                if v is vehicle:
                    continue
                dx, dy = v.position[0] - px, v.position[1] - py
                if dx * dx + dy * dy > NEAR_M * NEAR_M:
                    continue
                sv, lat = lane.local_coordinates(v.position)
                if abs(lat) > half:
                    continue
                if hasattr(v, "action") and math.cos(
                        float(v.heading) - float(lane.heading_at(min(max(sv, 0.0), lane.length)))
                ) < 0.0:
                    # a car driving against the lane is no leader or follower on it: an
                    # oncoming one waiting at its entry, seen from inside a junction, made
                    # the ego stop for it while it waited for the ego (a gridlock)
                    continue
                if s <= sv < limit:
                    if sv < s_front:
                        s_front, front = sv, v
                elif sv < s and sv >= -lane.VEHICLE_LENGTH and sv > s_rear:
                    s_rear, rear = sv, v
            return front, rear

    class TestbedRoad(_Neighbours, m.Road):  # type: ignore[misc, name-defined]
        pass

    class TestbedRegulatedRoad(_Neighbours, m.RegulatedRoad):  # type: ignore[misc, name-defined]
        pass

    _ROADS.extend([TestbedRoad, TestbedRegulatedRoad])
    return TestbedRoad, TestbedRegulatedRoad


# -- scripted hazards -------------------------------------------------------------------
_HAZARDS: dict[str, Any] = {}


def hazard_classes() -> dict[str, Any]:
    """Traffic vehicles with a script: a lead that brakes hard, a car that cuts in."""
    if _HAZARDS:
        return _HAZARDS
    m = he()

    class BrakingLead(m.IDMVehicle):  # type: ignore[misc, name-defined]
        """Drives as IDM, then brakes hard to a low speed for a while (a jam ahead)."""

        brake_at_s: float = 5.0
        hold_s: float = 3.0
        low_speed_mps: float = 6.0
        decel_mps2: float = 6.0
        clock_s: float = 0.0
        cruise_mps: float = 22.0

        def act(self, action: Any = None) -> None:
            if self.crashed:
                return
            t = self.clock_s
            if self.brake_at_s <= t < self.brake_at_s + self.hold_s:
                self.follow_road()
                steer = self.steering_control(self.target_lane_index)
                a = -self.decel_mps2 if self.speed > self.low_speed_mps else 0.0
                m.Vehicle.act(self, {"steering": float(steer), "acceleration": a})
                return
            self.target_speed = self.cruise_mps
            super().act(action)

        def step(self, dt: float) -> None:
            self.clock_s += dt
            super().step(dt)

    class CutIn(m.IDMVehicle):  # type: ignore[misc, name-defined]
        """Changes into the ego's lane once the ego is close behind (an aggressive cut-in)."""

        ego: Any = None
        trigger_gap_m: float = 20.0
        slower_by_mps: float = 3.0
        done: bool = False

        def act(self, action: Any = None) -> None:
            ego = self.ego
            if not self.done and ego is not None and not self.crashed:
                gap = self.lane_distance_to(ego)  # negative: the ego is behind
                if -self.trigger_gap_m < gap < -2.0 and ego.lane_index[:2] == self.lane_index[:2]:
                    self.target_lane_index = ego.lane_index
                    self.target_speed = max(ego.speed - self.slower_by_mps, 5.0)
                    self.done = True
            if self.done:
                # keep the forced lane: skip MOBIL, keep IDM on the new lane
                self.enable_lane_change = False
            super().act(action)

    class JunctionCar(m.IDMVehicle):  # type: ignore[misc, name-defined]
        """IDM traffic that yields at a junction the way the ego's controllers do."""

        path: EgoPath | None = None
        family: Family | None = None
        priority: bool = False

        def act(self, action: Any = None) -> None:
            super().act(action)
            if self.crashed or self.path is None or self.family is None:
                return
            s0 = self.path.project(self.position)
            stop = junction_stop(self, self.path, s0, self.road.vehicles, self.family,
                                 self.priority, TRAFFIC_GAP)
            if math.isfinite(stop):
                a = idm_stop_accel(self.speed, max(self.target_speed, 1.0), stop,
                                   self.COMFORT_ACC_MAX, -self.COMFORT_ACC_MIN,
                                   self.TIME_WANTED, self.ACC_MAX)
                self.action["acceleration"] = float(
                    max(min(self.action["acceleration"], a), -max(self.speed, 0.0) / 0.1)
                )

    _HAZARDS["brake"] = BrakingLead
    _HAZARDS["cut-in"] = CutIn
    _HAZARDS["junction"] = JunctionCar
    return _HAZARDS


# -- the ego's planned path ------------------------------------------------------------
_JUNCTION_POINTS: dict[tuple[int, Any, float], np.ndarray] = {}


def junction_points(network: Any, in_junction: Any, step_m: float = 1.0) -> np.ndarray:
    """Points [m] every ``step_m`` along every lane of ``network`` inside a junction (cached
    per network and predicate)."""
    # the networks are cached for the process; a bound method's function is the predicate
    key = (id(network), getattr(in_junction, "__func__", in_junction), step_m)
    pts = _JUNCTION_POINTS.get(key)
    if pts is None:
        out: list[np.ndarray] = []
        for a, tos in network.graph.items():
            for b, lanes in tos.items():
                for i, lane in enumerate(lanes):
                    if not in_junction((a, b, i)):
                        continue
                    n = max(int(lane.length / step_m), 1)
                    out.extend(lane.position(float(x), 0.0)
                               for x in np.linspace(0.0, lane.length, n, endpoint=False))
        pts = np.asarray(out, dtype=np.float64).reshape(-1, 2)
        _JUNCTION_POINTS[key] = pts
    return pts


class EgoPath:
    """The ego's route through a segment as a polyline at 1 m spacing.

    ``s`` is the distance along the route [m], ``curvature`` its absolute curvature [1/m];
    progress is the projection of the ego's position on the polyline (searched near the
    last projection, so that a path that loops past itself is followed in order).
    """

    __slots__ = ("_last", "curvature", "heading", "junction", "lanes", "s", "xy")

    def __init__(
        self,
        network: Any,
        lanes: Sequence[LaneIndex],
        step_m: float = 1.0,
        in_junction: Any = None,
        box_clearance_m: float = 0.0,
    ) -> None:
        pts: list[np.ndarray] = []
        heads: list[float] = []
        junction: list[bool] = []
        for idx in lanes:
            lane = network.get_lane(idx)
            n = max(int(lane.length / step_m), 1)
            inside = bool(in_junction(idx)) if in_junction is not None else False
            for s in np.linspace(0.0, lane.length, n, endpoint=False):
                pts.append(lane.position(float(s), 0.0))
                heads.append(float(lane.heading_at(float(s))))
                junction.append(inside)
        self.lanes = tuple(lanes)
        self.junction = np.asarray(junction, dtype=bool)
        self.xy = np.asarray(pts, dtype=np.float64)
        if box_clearance_m > 0.0 and in_junction is not None:
            # the box is where the path comes within reach of a junction lane, not only its
            # own junction lanes: an entry lane crosses the ring's outer lane before it ends
            box = junction_points(network, in_junction, step_m)
            if len(box):
                d2 = ((self.xy[:, None, :] - box[None, :, :]) ** 2).sum(axis=2).min(axis=1)
                self.junction |= d2 < box_clearance_m**2
        self.heading = np.unwrap(np.asarray(heads, dtype=np.float64))
        d = np.r_[0.0, np.linalg.norm(np.diff(self.xy, axis=0), axis=1)]
        self.s = np.cumsum(d)
        ds = np.maximum(np.gradient(self.s), 1e-6)
        k = np.abs(np.gradient(self.heading) / ds)
        # smooth over +-3 m: lane joints make single-point spikes
        ker = np.ones(7) / 7.0
        self.curvature = np.convolve(np.pad(k, 3, mode="edge"), ker, mode="valid")
        self._last = 0

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    def project(self, pos: np.ndarray) -> float:
        """Distance along the path of the point nearest ``pos`` [m]."""
        lo = max(self._last - 10, 0)
        hi = min(self._last + 60, len(self.s))
        d = np.sum((self.xy[lo:hi] - pos) ** 2, axis=1)
        i = lo + int(np.argmin(d))
        self._last = i
        return float(self.s[i])

    def index_at(self, s_m: float) -> int:
        return min(int(np.searchsorted(self.s, s_m)), len(self.s) - 1)

    def reset(self) -> None:
        self._last = 0


def trace_lanes(network: Any, start: LaneIndex, destination: str | None) -> list[LaneIndex]:
    """The lanes highway-env's own route following visits from ``start`` to ``destination``."""
    path = [start]
    if destination is None:
        return path
    try:
        nodes = network.shortest_path(start[1], destination)
    except KeyError:
        nodes = []
    route: list[Any] = [start] + [(nodes[i], nodes[i + 1], None) for i in range(len(nodes) - 1)]
    cur = start
    for _ in range(64):
        lane = network.get_lane(cur)
        nxt = network.next_lane(cur, route=route, position=lane.position(lane.length, 0.0))
        if nxt == cur or nxt in path:
            break
        path.append(nxt)
        cur = nxt
        if cur[1] == destination:
            break
    return path


# -- one segment -----------------------------------------------------------------------
@dataclass(slots=True)
class SegmentWorld:
    """A live segment: the road with its traffic, the ego, its path and its labels."""

    family: Family
    spec: SegmentSpec
    road: Any
    ego: Any
    path: EgoPath
    start_s: float
    goal_s: float
    labels: dict[str, float]
    rng: np.random.Generator
    time_s: float = 0.0
    progress_m: float = 0.0
    state: dict[str, float] = field(default_factory=dict)  # the family's spawn timers

    @property
    def length_m(self) -> float:
        return self.goal_s - self.start_s

    @property
    def remaining_m(self) -> float:
        return max(self.goal_s - self.start_s - self.progress_m, 0.0)

    @property
    def done(self) -> bool:
        return self.progress_m >= self.goal_s - self.start_s

    def step(self, dt: float) -> None:
        """Advance traffic and ego by ``dt`` [s] (the ego's command must be set)."""
        self.family.maintain(self)
        road = self.road
        road.act()
        road.step(dt)
        self.time_s += dt
        self.progress_m = max(self.path.project(self.ego.position) - self.start_s, 0.0)

    def in_junction(self) -> bool:
        """Inside a roundabout ring or an intersection box (handover forbidden)."""
        return self.family.in_junction(self)


class Family(ABC):
    """A scenario family: road network, labels, traffic population (a subclass implements the
    four abstract methods; see docs/sim.md, "Adding a scenario family")."""

    name: ClassVar[str] = ""
    road_type: ClassVar[int] = 0
    entry_speed_mps: ClassVar[float] = 25.0
    speed_limit_mps: ClassVar[float] = 30.0
    _networks: ClassVar[dict[Any, Any]] = {}

    @abstractmethod
    def network(self, spec: SegmentSpec) -> Any:
        """The highway-env road network of this segment (cache it in ``_networks``)."""

    @abstractmethod
    def labels(self, spec: SegmentSpec) -> dict[str, float]:
        """The segment's structural labels (road type, curvature, right of way)."""

    @abstractmethod
    def route(self, spec: SegmentSpec, rng: np.random.Generator) -> tuple[list[LaneIndex], float]:
        """The ego's lanes and its start position along them [m]."""

    def make_road(self, network: Any, rng: np.random.Generator) -> Any:
        return road_classes()[0](network=network, np_random=rng, record_history=False)

    @abstractmethod
    def populate(self, world: SegmentWorld) -> None:
        """The traffic at the segment's start."""

    def maintain(self, world: SegmentWorld) -> None:
        """Called before every step: spawn and cull traffic."""
        return None

    def in_junction(self, world: SegmentWorld) -> bool:
        return self.lane_in_junction(world.ego.lane_index)

    def lane_in_junction(self, lane_index: LaneIndex | None) -> bool:
        """Is this lane inside a junction (a roundabout ring, an intersection box)?"""
        return False

    # a path point this close [m] to a junction lane's centre line is in the junction box
    # (0: only the path's own junction lanes are)
    box_clearance_m = 0.0
    # a yielding driver whose front is in the box already clears the junction instead of
    # stopping there (where the junction's own traffic does not yield to it: a ring)
    clear_when_in_box = False

    def goal_margin_m(self) -> float:
        return 20.0

    def segment_length(self, spec: SegmentSpec) -> float:
        """The distance the ego drives on this segment [m] (known before it is built)."""
        net = self.network(spec)
        lanes, start_s = self.route(spec, np.random.default_rng(0))
        path = EgoPath(net, lanes)
        return min(start_s + spec.length_m, path.length_m - self.goal_margin_m()) - start_s

    def build(self, spec: SegmentSpec, rng: np.random.Generator, entry_speed_mps: float | None
              ) -> SegmentWorld:
        net = self.network(spec)
        road = self.make_road(net, rng)
        lanes, start_s = self.route(spec, rng)
        path = EgoPath(net, lanes, in_junction=self.lane_in_junction,
                       box_clearance_m=self.box_clearance_m)
        goal = min(start_s + spec.length_m, path.length_m - self.goal_margin_m())
        lane = net.get_lane(lanes[0])
        speed = self.entry_speed_mps if entry_speed_mps is None else float(entry_speed_mps)
        speed = min(max(speed, 0.0), self.entry_speed_mps)
        ego = ego_class()(road, lane.position(start_s, 0.0), lane.heading_at(start_s), speed)
        ego.target_lane_index = lanes[0]
        ego.lane_index = lanes[0]
        ego.lane = lane
        ego.target_speed = speed
        # the lanes to follow are path_lanes (follow_road above); the route keeps highway-env's
        # form with free lane ids, as MOBIL reads a fixed lane id as "must end in this lane"
        ego.route = [(a, b, None) for a, b, _ in lanes]
        ego.path_lanes = tuple(lanes)
        ego.enable_lane_change = False
        ego.command = {"steering": 0.0, "acceleration": 0.0}
        ego.color = (60, 220, 120)
        road.vehicles.append(ego)
        world = SegmentWorld(self, spec, road, ego, path, start_s, goal, self.labels(spec), rng)
        path.project(ego.position)
        self.populate(world)
        return world

    # helpers for subclasses
    @staticmethod
    def _idm(road: Any, lane_index: LaneIndex, s: float, speed: float, rng: np.random.Generator,
             target: float | None = None, cls: Any = None) -> Any:
        m = he()
        lane = road.network.get_lane(lane_index)
        vcls = cls or m.IDMVehicle
        v = vcls(road, lane.position(s, 0.0), lane.heading_at(s), speed)
        v.target_lane_index = lane_index
        v.lane_index = lane_index
        v.lane = lane
        v.target_speed = speed if target is None else target
        v.DELTA = float(rng.uniform(3.5, 4.5))
        v.timer = float(rng.uniform(0.0, 1.0))
        # traffic does not collide with traffic (a pile-up would block the segment for
        # both controllers alike and cost the step time of the O(N^2) checks); collisions
        # with the ego are checked, as the ego's flag is set
        v.check_collisions = False
        return v

    def _junction_car(self, v: Any, road: Any, priority: bool) -> None:
        """Give a junction car its path (for yielding) and its right of way."""
        v.path = EgoPath(road.network, list(v.route), in_junction=self.lane_in_junction,
                         box_clearance_m=self.box_clearance_m)
        v.path.project(v.position)
        v.family = self
        v.priority = priority

    @staticmethod
    def _free(road: Any, pos: np.ndarray, gap_m: float) -> bool:
        return all(np.linalg.norm(v.position - pos) >= gap_m for v in road.vehicles)


def _window_count(density: float, lanes: int, window_m: float) -> int:
    """Vehicles kept in the traffic window: 3 to 22 per km and lane over levels 0-10."""
    per_km_lane = 3.0 + 1.9 * density
    return round(per_km_lane * lanes * window_m / 1000.0)


class Highway(Family):
    """A straight multi-lane highway (highway-v0's network) with a hazard: a lead vehicle
    that brakes hard, a car cutting in, or none."""

    name = "highway"
    road_type = ROAD_HIGHWAY
    entry_speed_mps = 25.0
    speed_limit_mps = 30.0
    AHEAD_M = 200.0
    BEHIND_M = 60.0

    def network(self, spec: SegmentSpec) -> Any:
        key = ("highway", spec.lanes)
        if key not in self._networks:
            self._networks[key] = he().RoadNetwork.straight_road_network(
                spec.lanes, length=2000.0, speed_limit=self.speed_limit_mps
            )
        return self._networks[key]

    def labels(self, spec: SegmentSpec) -> dict[str, float]:
        return {
            "road_type": float(self.road_type),
            "curvature": float(CURVATURE_STRAIGHT),
            "right_of_way": float(PRIORITY),
        }

    def route(self, spec: SegmentSpec, rng: np.random.Generator) -> tuple[list[LaneIndex], float]:
        lane = int(rng.integers(spec.lanes))
        return [("0", "1", lane)], 80.0

    def _speed(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(18.0, 25.0))

    def populate(self, world: SegmentWorld) -> None:
        road, ego, rng, spec = world.road, world.ego, world.rng, world.spec
        x0 = float(ego.position[0])
        target = _window_count(spec.density, spec.lanes, self.AHEAD_M + self.BEHIND_M)
        tries = 0
        while len(road.vehicles) - 1 < target and tries < 200:
            tries += 1
            lane = int(rng.integers(spec.lanes))
            x = x0 + float(rng.uniform(-self.BEHIND_M + 10.0, self.AHEAD_M))
            if abs(x - x0) < 25.0:
                continue
            pos = np.array([x, 4.0 * lane])
            if self._free(road, pos, 18.0):
                v = self._speed(rng)
                road.vehicles.append(self._idm(road, ("0", "1", lane), x, v, rng))
        haz = spec.hazard
        if haz == "brake":
            cls = hazard_classes()["brake"]
            x = x0 + float(rng.uniform(35.0, 55.0))
            lead = self._idm(road, ego.lane_index, x, 22.0, rng, cls=cls)
            lead.brake_at_s = float(rng.uniform(2.0, 7.0))
            lead.hold_s = float(rng.uniform(2.0, 4.0))
            lead.low_speed_mps = float(rng.uniform(3.0, 9.0))
            lead.decel_mps2 = float(rng.uniform(5.0, 7.0))
            lead.cruise_mps = float(rng.uniform(20.0, 24.0))
            lead.enable_lane_change = False
            self._clear_around(road, lead, 15.0)
            road.vehicles.append(lead)
        elif haz == "cut-in" and spec.lanes > 1:
            cls = hazard_classes()["cut-in"]
            side = 1 if ego.lane_index[2] == 0 else -1
            lane = ego.lane_index[2] + side
            x = x0 + float(rng.uniform(40.0, 70.0))
            car = self._idm(road, ("0", "1", lane), x, 19.0, rng, cls=cls)
            car.ego = ego
            car.trigger_gap_m = float(rng.uniform(14.0, 26.0))
            car.slower_by_mps = float(rng.uniform(1.0, 5.0))
            car.enable_lane_change = False
            self._clear_around(road, car, 15.0)
            road.vehicles.append(car)

    @staticmethod
    def _clear_around(road: Any, keep: Any, gap_m: float) -> None:
        road.vehicles[:] = [
            v
            for v in road.vehicles
            if v is keep
            or getattr(v, "is_ego", False)
            or type(v).__name__ == "EgoVehicle"
            or np.linalg.norm(v.position - keep.position) >= gap_m
        ]

    def maintain(self, world: SegmentWorld) -> None:
        road, ego, rng, spec = world.road, world.ego, world.rng, world.spec
        x0 = float(ego.position[0])
        # cull traffic that fell behind or ran far ahead, refill at the front edge
        road.vehicles[:] = [
            v
            for v in road.vehicles
            if v is ego or (x0 - self.BEHIND_M <= v.position[0] <= x0 + self.AHEAD_M + 60.0)
        ]
        target = _window_count(spec.density, spec.lanes, self.AHEAD_M + self.BEHIND_M)
        if len(road.vehicles) - 1 < target and rng.random() < 0.3:
            lane = int(rng.integers(spec.lanes))
            x = x0 + self.AHEAD_M + float(rng.uniform(0.0, 40.0))
            if self._free(road, np.array([x, 4.0 * lane]), 20.0):
                road.vehicles.append(self._idm(road, ("0", "1", lane), x, self._speed(rng), rng))


class Merge(Family):
    """highway-env's merge: a two-lane highway with an on-ramp; ramp traffic merges in front
    of the ego, which drives on the main road."""

    name = "merge"
    road_type = ROAD_MERGE
    entry_speed_mps = 25.0
    speed_limit_mps = 30.0

    def network(self, spec: SegmentSpec) -> Any:
        key = ("merge",)
        if key not in self._networks:
            from highway_env.envs.merge_env import MergeEnv

            road = env_road(MergeEnv)
            self._networks[key] = (road.network, [o.position.copy() for o in road.objects])
        return self._networks[key][0]

    def make_road(self, network: Any, rng: np.random.Generator) -> Any:
        road = super().make_road(network, rng)
        for pos in self._networks[("merge",)][1]:
            road.objects.append(he().Obstacle(road, pos))
        return road

    def labels(self, spec: SegmentSpec) -> dict[str, float]:
        return {
            "road_type": float(self.road_type),
            "curvature": float(CURVATURE_GENTLE),
            "right_of_way": float(PRIORITY),
        }

    def route(self, spec: SegmentSpec, rng: np.random.Generator) -> tuple[list[LaneIndex], float]:
        lane = int(rng.integers(2))
        return [("a", "b", lane), ("b", "c", lane), ("c", "d", lane)], 20.0

    def populate(self, world: SegmentWorld) -> None:
        road, ego, rng, spec = world.road, world.ego, world.rng, world.spec
        n_main = _window_count(spec.density, 2, 300.0)
        tries = 0
        while len(road.vehicles) - 1 < n_main and tries < 200:
            tries += 1
            lane = int(rng.integers(2))
            s = float(rng.uniform(0.0, 280.0))
            if abs(s - ego.position[0]) < 25.0:
                continue
            pos = road.network.get_lane(("a", "b", lane)).position(s, 0.0)
            if self._free(road, pos, 18.0):
                v = float(rng.uniform(18.0, 25.0))
                road.vehicles.append(self._idm(road, ("a", "b", lane), s, v, rng))
        self._ramp_car(world, s=float(rng.uniform(60.0, 120.0)))
        world.state["next_ramp_s"] = float(rng.exponential(self._ramp_gap_s(spec.density)))

    @staticmethod
    def _ramp_gap_s(density: float) -> float:
        return 12.0 / (1.0 + 0.3 * density)

    def _ramp_car(self, world: SegmentWorld, s: float = 0.0) -> None:
        road, rng = world.road, world.rng
        pos = road.network.get_lane(("j", "k", 0)).position(s, 0.0)
        if self._free(road, pos, 15.0):
            v = self._idm(road, ("j", "k", 0), s, float(rng.uniform(14.0, 20.0)), rng,
                          target=float(rng.uniform(22.0, 27.0)))
            road.vehicles.append(v)

    def maintain(self, world: SegmentWorld) -> None:
        road = world.road
        # ramp cars that did not merge stop at the end of the ramp: remove them
        road.vehicles[:] = [
            v for v in road.vehicles
            if v is world.ego
            or (v.position[0] < 460.0 and not (v.lane_index[2] == 2 and v.speed < 1.0))
        ]
        if world.time_s >= world.state["next_ramp_s"]:
            self._ramp_car(world)
            world.state["next_ramp_s"] = world.time_s + float(
                world.rng.exponential(self._ramp_gap_s(world.spec.density))
            )


class Roundabout(Family):
    """highway-env's roundabout: the ego enters from the south, yields, and leaves by the
    exit the segment names (east, north or west)."""

    name = "roundabout"
    road_type = ROAD_ROUNDABOUT
    entry_speed_mps = 12.0
    speed_limit_mps = 12.0
    EXITS: ClassVar[dict[str, str]] = {"east": "exr", "north": "nxr", "west": "wxr"}
    RING = frozenset({"se", "ex", "ee", "nx", "ne", "wx", "we", "sx"})
    # half a ring lane (2 m) and half a car (1 m), and 0.5 m: an entry lane's last metres
    # cross the outer ring lane; a car standing there was hit by the ring traffic (IDM
    # alone, seeds 40002 and 40014)
    box_clearance_m = 3.5
    clear_when_in_box = True

    def network(self, spec: SegmentSpec) -> Any:
        key = ("roundabout",)
        if key not in self._networks:
            from highway_env.envs.roundabout_env import RoundaboutEnv

            net = env_road(RoundaboutEnv).network
            # cars in the ring have the right of way over cars entering it; an urban speed
            # limit (highway-env's road rules reset yielding cars to the lane's limit)
            for a, tos in net.graph.items():
                for b, lanes in tos.items():
                    for lane in lanes:
                        lane.priority = 1 if (a in self.RING and b in self.RING) else 0
                        lane.speed_limit = self.speed_limit_mps
            self._networks[key] = net
        return self._networks[key]


    def labels(self, spec: SegmentSpec) -> dict[str, float]:
        return {
            "road_type": float(self.road_type),
            "curvature": float(CURVATURE_SHARP),
            "right_of_way": float(YIELD),
        }

    def route(self, spec: SegmentSpec, rng: np.random.Generator) -> tuple[list[LaneIndex], float]:
        net = self.network(spec)
        dest = self.EXITS.get(spec.exit or "", None) or self.EXITS["north"]
        lanes = trace_lanes(net, ("ser", "ses", 0), dest)
        # the outer ring lane, as the ring traffic: nobody crosses the ego's lane to exit
        lanes = [(a, b, 1 if (a in self.RING and b in self.RING) else i) for a, b, i in lanes]
        return lanes, 40.0

    def goal_margin_m(self) -> float:
        return 30.0

    def populate(self, world: SegmentWorld) -> None:
        rng = world.rng
        n = 2 + round(0.5 * world.spec.density)
        for _ in range(n):
            self._spawn(world, ring=True, s=float(rng.uniform(0.0, 30.0)))
        world.state["next_spawn_s"] = float(rng.exponential(self._gap_s(world.spec.density)))

    @staticmethod
    def _gap_s(density: float) -> float:
        return 8.0 / (1.0 + 0.35 * density)

    def _spawn(self, world: SegmentWorld, ring: bool, s: float = 0.0) -> None:
        road, rng = world.road, world.rng
        if ring:
            edges = [("we", "sx"), ("ex", "ee"), ("nx", "ne"), ("ne", "wx"), ("ee", "nx")]
            a, b = edges[int(rng.integers(len(edges)))]
            idx: LaneIndex = (a, b, 1)  # the outer lane: ring traffic keeps it
        else:
            a, b = [("eer", "ees"), ("ner", "nes"), ("wer", "wes")][int(rng.integers(3))]
            idx = (a, b, 0)
        pos = road.network.get_lane(idx).position(s, 0.0)
        if np.linalg.norm(pos - world.ego.position) < 25.0 or not self._free(road, pos, 12.0):
            return
        v = self._idm(road, idx, s, float(rng.uniform(7.0, 10.0)), rng,
                      target=float(rng.uniform(8.0, 11.0)), cls=hazard_classes()["junction"])
        v.plan_route_to(["exr", "sxr", "nxr", "wxr"][int(rng.integers(4))])
        # explicit lanes: the outer ring lane, lane 0 elsewhere (highway-env would guess
        # the lane id from the current edge, which can point past a one-lane exit)
        g = road.network.graph
        v.route = [(a, b, min(1, len(g[a][b]) - 1) if i is None else i) for a, b, i in v.route]
        v.enable_lane_change = False
        self._junction_car(v, road, priority=False)
        road.vehicles.append(v)

    def maintain(self, world: SegmentWorld) -> None:
        road = world.road
        road.vehicles[:] = [
            v for v in road.vehicles
            if v is world.ego or (np.linalg.norm(v.position) < 160.0 and not _stalled_off(v))
        ]
        if world.time_s >= world.state["next_spawn_s"]:
            self._spawn(world, ring=False, s=float(world.rng.uniform(40.0, 70.0)))
            world.state["next_spawn_s"] = world.time_s + float(
                world.rng.exponential(self._gap_s(world.spec.density))
            )

    def lane_in_junction(self, lane_index: LaneIndex | None) -> bool:
        return lane_index is not None and lane_index[0] in self.RING and lane_index[1] in self.RING


def _stalled_off(v: Any) -> bool:
    return bool(v.crashed and v.speed < 0.5 and not getattr(v, "keep", False))


class Intersection(Family):
    """highway-env's four-way intersection (with its road rules); the ego arrives from the
    south on the minor road (it yields) or from the east on the major road (it has priority)
    and turns left, goes straight or turns right."""

    name = "intersection"
    road_type = ROAD_INTERSECTION
    entry_speed_mps = 10.0
    speed_limit_mps = 10.0
    TURNS: ClassVar[dict[str, int]] = {"right": -1, "straight": 2, "left": 1}

    def network(self, spec: SegmentSpec) -> Any:
        key = ("intersection",)
        if key not in self._networks:
            from highway_env.envs.intersection_env import IntersectionEnv

            self._networks[key] = env_road(IntersectionEnv).network
        return self._networks[key]


    def _corner(self, spec: SegmentSpec) -> int:
        # highway-env's corners: 0 (south) and 2 are the minor road, 1 and 3 the major one
        return 1 if spec.priority else 0

    def labels(self, spec: SegmentSpec) -> dict[str, float]:
        turn = spec.exit or "straight"
        # a left turn from the major road yields to oncoming traffic (highway-env's lane
        # priorities: 3 straight and right, 2 left on the major road; 1 and 0 on the minor)
        first = spec.priority and turn != "left"
        return {
            "road_type": float(self.road_type),
            "curvature": float(CURVATURE_STRAIGHT if turn == "straight" else CURVATURE_SHARP),
            "right_of_way": float(PRIORITY if first else YIELD),
        }

    def route(self, spec: SegmentSpec, rng: np.random.Generator) -> tuple[list[LaneIndex], float]:
        c = self._corner(spec)
        turn = spec.exit or "straight"
        dest = f"o{(c + self.TURNS.get(turn, 2)) % 4}"
        return trace_lanes(self.network(spec), (f"o{c}", f"ir{c}", 0), dest), 25.0

    def goal_margin_m(self) -> float:
        return 30.0

    def populate(self, world: SegmentWorld) -> None:
        rng = world.rng
        for _ in range(1 + round(0.4 * world.spec.density)):
            self._spawn(world, s=float(rng.uniform(20.0, 90.0)))
        world.state["next_spawn_s"] = float(rng.exponential(self._gap_s(world.spec.density)))

    @staticmethod
    def _gap_s(density: float) -> float:
        return 10.0 / (1.0 + 0.25 * density)

    def _spawn(self, world: SegmentWorld, s: float = 0.0) -> None:
        road, rng = world.road, world.rng
        c_ego = self._corner(world.spec)
        # traffic on the major road (corners 1 and 3), straight on or turning right
        corners = [c for c in (1, 3) if c != c_ego]
        c = corners[int(rng.integers(len(corners)))]
        idx: LaneIndex = (f"o{c}", f"ir{c}", 0)
        pos = road.network.get_lane(idx).position(s, 0.0)
        if not self._free(road, pos, 14.0):
            return
        v = self._idm(road, idx, s, float(rng.uniform(7.0, 10.0)), rng, target=10.0,
                      cls=hazard_classes()["junction"])
        dest = (c + 2) % 4 if rng.random() < 0.75 else (c - 1) % 4
        v.plan_route_to(f"o{dest}")
        v.route = [(a, b, 0 if i is None else i) for a, b, i in v.route]
        # highway-env's intersection traffic (IntersectionEnv._make_vehicles), set on the car:
        # the env sets them on the IDMVehicle class, for every car of the process
        v.DISTANCE_WANTED = 7.0
        v.COMFORT_ACC_MAX = 6.0
        v.COMFORT_ACC_MIN = -3.0
        v.enable_lane_change = False
        self._junction_car(v, road, priority=True)
        road.vehicles.append(v)

    def maintain(self, world: SegmentWorld) -> None:
        road = world.road

        def leaving(v: Any) -> bool:
            li = v.lane_index
            return bool(
                li is not None and "il" in li[0] and "o" in li[1]
                and v.lane.local_coordinates(v.position)[0] >= v.lane.length - 20.0
            )

        road.vehicles[:] = [
            v for v in road.vehicles if v is world.ego or not (leaving(v) or _stalled_off(v))
        ]
        if world.time_s >= world.state["next_spawn_s"]:
            self._spawn(world, s=float(world.rng.uniform(0.0, 20.0)))
            world.state["next_spawn_s"] = world.time_s + float(
                world.rng.exponential(self._gap_s(world.spec.density))
            )

    def lane_in_junction(self, lane_index: LaneIndex | None) -> bool:
        return lane_index is not None and str(lane_index[0]).startswith("ir")


FAMILIES: dict[str, Family] = {
    f.name: f for f in (Highway(), Merge(), Roundabout(), Intersection())
}


def family(name: str) -> Family:
    try:
        return FAMILIES[name]
    except KeyError:
        raise ValueError(
            f"unknown scenario family {name!r}; allowed: {sorted(FAMILIES)}"
        ) from None


def curve_speed(path: EgoPath, s_m: float, lookahead_m: float, lat_acc_mps2: float,
                decel_mps2: float) -> float:
    """The highest speed [m/s] from which the curves ahead can be taken at ``lat_acc``,
    braking at ``decel`` before them: min_j sqrt(a_lat / kappa_j + 2 b d_j)."""
    i0 = path.index_at(s_m)
    i1 = path.index_at(s_m + lookahead_m)
    k = path.curvature[i0 : i1 + 1]
    if len(k) == 0:
        return math.inf
    d = path.s[i0 : i1 + 1] - path.s[i0]
    v2 = lat_acc_mps2 / np.maximum(k, 1e-4) + 2.0 * decel_mps2 * d
    return float(math.sqrt(float(np.min(v2))))


# -- yielding at junctions (the ego's controllers and the junction traffic) --------------
@dataclass(frozen=True, slots=True)
class JunctionGap:
    """How a driver accepts gaps: conflicts are looked for ``horizon_s`` ahead; a conflict is
    another car within ``radius_m`` of a point of one's path within ``window_s`` of one's own
    passage there (passing at ``accel_mps2`` from the current speed)."""

    horizon_s: float
    window_s: float
    radius_m: float
    accel_mps2: float
    # the others are also predicted speeding up at this rate towards their target speed,
    # beside constant speed (0: constant speed only); a crossing car that accelerates from
    # 6.5 m/s was not a conflict at constant speed and hit IDM in the box (intersection 40005)
    others_accel_mps2: float = 0.0


# window and radius: with 1.2 s and 3.5 m, cars entering a roundabout drove into a slow car
# on the ring beside their entry (IDM alone crashed twice in 500 new episodes)
ENTRY_MARGIN_M = 3.0  # a yielding car's front stays this far before the junction's first lane
TRAFFIC_GAP = JunctionGap(horizon_s=4.0, window_s=1.5, radius_m=5.0, accel_mps2=2.0)


STOP_TAU_S = 0.25  # [s] time constant of the final stop at a line (speed / tau below 0.5 m/s)


def idm_stop_accel(v: float, v0: float, gap_m: float, a: float, b: float, time_gap_s: float,
                   max_brake_mps2: float) -> float:
    """IDM towards a standing obstacle ``gap_m`` ahead (a stop line before a conflict):
    a (1 - (v/v0)^4 - (s*/s)^2), s* = s0 + v T / 2 + v^2 / (2 sqrt(a b))."""
    if gap_m <= 0.5:
        # at the line: stop, also from a creep (returning 0 below 0.5 m/s let a car roll on at
        # 0.3 m/s past its stop line into a ring, where it was hit: DS, roundabout 40004);
        # proportional below 0.5 m/s so that a step never reverses the car
        return -max_brake_mps2 if v > 0.5 else -min(max_brake_mps2, max(v, 0.0) / STOP_TAU_S)
    s_star = 2.0 + v * time_gap_s * 0.5 + v * v / (2.0 * math.sqrt(a * b))
    free = 1.0 - (max(v, 0.0) / max(v0, 0.1)) ** 4
    return a * (free - (s_star / gap_m) ** 2)


STOP_BRAKE_MPS2 = 6.0  # the firm braking a junction stop may ask for (RSS's b_min)


def can_stop_within(v: float, d_m: float, brake_mps2: float = STOP_BRAKE_MPS2) -> bool:
    """Can a car at ``v`` [m/s] stop within ``d_m`` [m] braking at ``brake_mps2``:
    v^2 / (2 b) <= d."""
    return d_m > 0.0 and max(v, 0.0) ** 2 <= 2.0 * brake_mps2 * d_m


def arrival_times(d: np.ndarray, v: float, a: float, v_max: float) -> np.ndarray:
    """Time [s] to cover each distance ``d`` [m] from speed ``v``, accelerating at ``a`` up
    to ``v_max``, then at ``v_max``."""
    v = min(v, v_max)
    t_acc = (v_max - v) / a if a > 0 else 0.0
    d_acc = v * t_acc + 0.5 * a * t_acc * t_acc
    t1 = (-v + np.sqrt(v * v + 2.0 * a * np.minimum(d, d_acc))) / a if a > 0 else d / v
    return np.asarray(np.where(d <= d_acc, t1, t_acc + (d - d_acc) / v_max))


def junction_stop(
    me: Any,
    path: EgoPath,
    s0: float,
    vehicles: Sequence[Any],
    fam: Family,
    priority: bool,
    gap: JunctionGap,
) -> float:
    """Distance [m] along ``path`` to where ``me`` must stop to let a conflicting vehicle
    pass (inf: no conflict, or past the point of stopping).

    At the entry a driver yields to everyone ahead of it (unless it has priority); inside
    the junction only to cars also inside and in front of it: cars beside or behind are
    theirs to handle (braking for them in a ring is what makes followers drive into one).
    Other cars are predicted at constant speed and yaw rate.
    """
    i0 = path.index_at(s0)
    i1 = path.index_at(s0 + 55.0)
    if i1 <= i0:
        return math.inf
    in_box = path.junction[i0:i1]
    if not in_box.any():
        return math.inf  # no junction ahead, or it is behind
    inside = fam.lane_in_junction(me.lane_index)
    inside_only = priority or inside
    behind_m = 2.0 if inside else -3.0
    fwd = np.array([math.cos(me.heading), math.sin(me.heading)])
    others = []
    for v in vehicles:
        if v is me:
            continue
        rel = v.position - me.position
        if float(rel @ rel) > 70.0**2:
            continue
        if v.lane_index == me.lane_index or v.lane_index == me.target_lane_index:
            continue  # leaders and followers are IDM's business
        if float(rel @ fwd) < behind_m:
            continue
        if inside_only and not fam.lane_in_junction(v.lane_index):
            continue
        others.append(v)
    if not others:
        return math.inf
    pts = path.xy[i0:i1]
    ds = path.s[i0:i1] - path.s[i0]
    n = len(others)
    dt = 0.25
    t = np.arange(0.0, gap.horizon_s + 1e-9, dt)
    pos = np.array([v.position for v in others])
    head = np.array([v.heading for v in others])
    spd = np.array([max(v.speed, 0.0) for v in others])
    steer = np.array([float(v.action.get("steering", 0.0)) for v in others])
    beta = np.arctan(0.5 * np.tan(steer))
    yaw = spd * np.sin(beta) / (me.LENGTH / 2.0)
    # constant speed and yaw rate: X(t) = X0 + integral v (cos, sin)(h0 + w t + beta)
    h = head[:, None] + yaw[:, None] * t[None, :] + beta[:, None]
    vx = spd[:, None] * np.cos(h)
    vy = spd[:, None] * np.sin(h)
    px = pos[:, :1] + np.cumsum(np.c_[np.zeros((n, 1)), vx[:, :-1]], axis=1) * dt
    py = pos[:, 1:] + np.cumsum(np.c_[np.zeros((n, 1)), vy[:, :-1]], axis=1) * dt
    if gap.others_accel_mps2 > 0.0:
        top = np.array([max(float(getattr(v, "target_speed", 0.0) or 0.0), v.speed)
                        for v in others])
        grow = np.minimum(spd[:, None] + gap.others_accel_mps2 * t[None, :], top[:, None])
        ax = grow * np.cos(h)
        ay = grow * np.sin(h)
        px = np.concatenate([px, pos[:, :1] + np.cumsum(
            np.c_[np.zeros((n, 1)), ax[:, :-1]], axis=1) * dt])
        py = np.concatenate([py, pos[:, 1:] + np.cumsum(
            np.c_[np.zeros((n, 1)), ay[:, :-1]], axis=1) * dt])
    v_max = max(float(getattr(me, "target_speed", 0.0) or 0.0), 4.0)
    # from the real speed: a floor of 2 m/s made a car starting from standstill expect to be
    # through a ring entry a second early, and a ring car hit it (DS, roundabout 40004)
    t_me = arrival_times(ds, max(float(me.speed), 0.0), gap.accel_mps2, v_max)
    dx = px[:, :, None] - pts[None, None, :, 0]
    dy = py[:, :, None] - pts[None, None, :, 1]
    near = dx * dx + dy * dy < gap.radius_m**2
    close_in_time = np.abs(t[None, :, None] - t_me[None, None, :]) < gap.window_s
    hit = near & close_in_time & in_box[None, None, :]
    if not hit.any():
        return math.inf
    j = int(np.argmax(hit.any(axis=(0, 1))))
    stop = float(ds[j]) - gap.radius_m - me.LENGTH / 2.0 - 4.0
    if not inside:
        # before the junction the stop is never past its entry, whatever the conflict point:
        # a conflict deep in the box put the stop inside the ring's outer lane, and a ring
        # car drove into the ego standing there (IDM alone, 3 crashes in 500 new episodes)
        nose_to_box = float(ds[int(np.argmax(in_box))]) - me.LENGTH / 2.0
        if nose_to_box <= 0.0 and fam.clear_when_in_box:
            # committed: the front is in the junction already; standing there leaves it in
            # the path of cars that do not yield to it (IDM alone crept into a ring lane
            # and was hit: seeds 40002 and 40014), so clear the junction instead
            return math.inf
        entry = nose_to_box - ENTRY_MARGIN_M
        if entry >= 0.0 or fam.clear_when_in_box or not can_stop_within(me.speed, stop):
            stop = min(stop, entry)
        # else: past its entry line, but the conflict is far enough into the box to stop
        # short of it: stop there rather than drive on into it (the entry line alone sent
        # IDM on at 3.9 m/s into a crossing car 9 m into the box: intersection 40005)
    if stop < 0.0 and me.speed > 3.0:
        return math.inf  # past the point of stopping: clear the junction
    return float(max(stop, 0.0))
