"""``rta sim launch``: the testbed as separate processes on loopback, started and stopped.

One launch is one episode: the arbiter's bridge (``rta bridge`` with a config written for
the episode: the testbed's arbiter config, its route and schema, simulation time in
lock-step), the two controller processes and the vehicle, each its own Python process.
:class:`Fleet` owns the processes: SIGTERM to each on the way out (SIGKILL after a grace
period), whatever happened, so that no process outlives the launch; SIGINT and SIGTERM of
the launcher stop everything the same way.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from .routes import Route, route_named
from .testbed import CONFIGS, IMAGE_MONITORS, EpisodeSpec, route_config, testbed_config_mapping

DECISIONS_KEY = "rta/bridge/decisions"
COMMAND_MAX_AGE_MS = 200.0  # two control periods (the CAN rule of thumb, docs/can.md)
OBSERVATION_MAX_AGE_MS = 300.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# -- configuration files ------------------------------------------------------------------------
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}"
                               for k, x in v.items()) + "}"
    if isinstance(v, Sequence):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def toml_dumps(data: Mapping[str, Any], prefix: str = "") -> str:
    """TOML for a config mapping: scalars and arrays inline, tables as sections."""
    lines = [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in data.items()
             if not isinstance(v, Mapping)]
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in data.items():
        if isinstance(v, Mapping):
            name = f"{prefix}{k}"
            out += f"\n[{name}]\n" + toml_dumps(v, name + ".")
    return out


def episode_route(spec: EpisodeSpec) -> Route:
    return spec.route if isinstance(spec.route, Route) else route_named(spec.route)


def arbiter_mapping(spec: EpisodeSpec) -> dict[str, Any]:
    """The in-process loop's arbiter config (:class:`~.testbed.Episode`), route included, with
    its initial controller named (the bridge would otherwise start on the safety one)."""
    data = testbed_config_mapping(CONFIGS[spec.config], (), spec.seed, **dict(spec.overrides))
    data["route"] = [{"length_m": s.length_m, "features": dict(s.features)}
                     for s in route_config(episode_route(spec))]
    sw = dict(data.get("switching", {}))
    sw.setdefault("initial_controller", data["controllers"][0]["id"])
    data["switching"] = sw
    return data


def bridge_mapping(port: int, clock: str, arbiter_path: str,
                   records_path: str = "") -> dict[str, Any]:
    return {
        "zenoh": {"mode": "router", "listen": [f"tcp/127.0.0.1:{port}"], "connect": [],
                  "multicast_scouting": False},
        "keys": {"decisions": DECISIONS_KEY},
        # a tick only after two silent periods: the vehicle's 10 Hz is the step rate
        "limits": {"rate_hz": 5.0, "observation_max_age_ms": OBSERVATION_MAX_AGE_MS,
                   "command_max_age_ms": COMMAND_MAX_AGE_MS, "status_hz": 2.0},
        "clock": {"source": clock},
        "observation": {"monitors": list(IMAGE_MONITORS)},
        "fallback": {"payload": '{"type": "stop", "decel_mps2": 3.0}'},
        "arbiter": {"config": arbiter_path, "schema": "model-set",
                    "records_path": records_path},
    }


# -- processes ---------------------------------------------------------------------------------
class Fleet:
    """Child processes by name; every one is stopped on ``close`` (and on ``with`` exit)."""

    def __init__(self, workdir: str | Path) -> None:
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: list[IO[bytes]] = []
        self.env = dict(os.environ)
        self.env.setdefault("PYTHONUNBUFFERED", "1")

    def start(self, name: str, argv: Sequence[str]) -> subprocess.Popen[bytes]:
        log = open(self.workdir / f"{name}.log", "ab")
        self._logs.append(log)
        p = subprocess.Popen(list(argv), stdout=log, stderr=subprocess.STDOUT, env=self.env,
                             stdin=subprocess.DEVNULL)
        self.procs[name] = p
        # who is running, for an operator (and the tests) to check that none is left over
        pids = {n: q.pid for n, q in self.procs.items()}
        (self.workdir / "pids.json").write_text(json.dumps(pids), encoding="utf-8")
        return p

    def log(self, name: str) -> str:
        p = self.workdir / f"{name}.log"
        return p.read_text(encoding="utf-8", errors="replace") if p.exists() else ""

    def wait_line(self, name: str, text: str, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if text in self.log(name):
                return True
            p = self.procs.get(name)
            if p is not None and p.poll() is not None:
                return text in self.log(name)
            time.sleep(0.05)
        return False

    def stop(self, name: str, sig: int = signal.SIGTERM, grace_s: float = 10.0) -> int | None:
        p = self.procs.get(name)
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(sig)
            try:
                p.wait(grace_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        return p.returncode

    def close(self) -> dict[str, int | None]:
        codes = {}
        # the vehicle first, the arbiter last (it flushes the records)
        for name in sorted(self.procs, key=lambda n: (n in ("bridge", "gateway"), n)):
            codes[name] = self.stop(name)
        for f in self._logs:
            f.close()
        self._logs.clear()
        return codes

    def __enter__(self) -> Fleet:
        return self

    def __exit__(self, t: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def rta(*args: str) -> list[str]:
    return [sys.executable, "-m", "rta_sdk", *args]


def spec_args(spec: EpisodeSpec) -> list[str]:
    route = spec.route
    if isinstance(route, Route):
        raise ValueError("a Route object: write it to a .json file first (launch does)")
    return ["--config", spec.config, "--seed", str(spec.seed), "--fault", spec.fault,
            "--route", route, "--monitors", ",".join(spec.monitors)]


def start_bridge(fleet: Fleet, spec: EpisodeSpec, port: int, clock: str,
                 name: str = "bridge") -> None:
    wd = fleet.workdir
    (wd / "arbiter.toml").write_text(toml_dumps(arbiter_mapping(spec)), encoding="utf-8")
    bm = bridge_mapping(port, clock, "arbiter.toml", "records.jsonl")
    (wd / "bridge.toml").write_text(toml_dumps(bm), encoding="utf-8")
    fleet.start(name, rta("bridge", "--config", str(wd / "bridge.toml")))
    if not fleet.wait_line(name, "rta bridge: router", 60.0):
        raise RuntimeError(f"the bridge did not start:\n{fleet.log(name)[-2000:]}")


def start_gateway(fleet: Fleet, spec: EpisodeSpec, buses: tuple[str, str], clock: str,
                  name: str = "gateway") -> None:
    from .wire_can import map_path

    wd = fleet.workdir
    (wd / "arbiter.toml").write_text(toml_dumps(arbiter_mapping(spec)), encoding="utf-8")
    fleet.start(name, rta("can-gateway", "--map", map_path(), "--config",
                          str(wd / "arbiter.toml"), "--schema", "model-set", "--input", buses[0],
                          "--output", buses[1], "--fd", "--clock", clock,
                          "--records", str(wd / "records.jsonl")))
    if not fleet.wait_line(name, "rta can-gateway: serving", 60.0):
        raise RuntimeError(f"the gateway did not start:\n{fleet.log(name)[-2000:]}")


def can_buses() -> tuple[str, str]:
    """Two udp_multicast buses of this launch: their own groups and ports (a socket of one
    binds its port on every group, so two launches must not share ports)."""
    import random

    rng = random.Random()
    out = []
    for _ in range(2):
        group = f"239.{rng.randrange(64, 250)}.{rng.randrange(1, 250)}.{rng.randrange(1, 250)}"
        out.append(f"udp_multicast:{group}@{free_udp_port()}")
    return out[0], out[1]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return int(s.getsockname()[1])


def transport_args(buses: tuple[str, str] | None) -> list[str]:
    if buses is None:
        return ["--transport", "zenoh"]
    return ["--transport", "can", "--vehicle-bus", buses[0], "--actuator-bus", buses[1]]


def start_controllers(fleet: Fleet, connect: str, garbage: str = "",
                      buses: tuple[str, str] | None = None) -> None:
    for kind in ("learned", "idm"):
        start_controller(fleet, kind, connect, garbage == kind, buses)


def start_controller(fleet: Fleet, kind: str, connect: str, garbage: bool = False,
                     buses: tuple[str, str] | None = None, name: str = "") -> None:
    args = ["sim", "controller", "--kind", kind, "--connect", connect, *transport_args(buses)]
    if garbage:
        args.append("--garbage")
    fleet.start(name or kind, rta(*args))


def launch(spec: EpisodeSpec, workdir: str | Path, transport: str = "zenoh",
           mode: str = "lockstep", rate: float = 1.0, timeout_s: float = 600.0
           ) -> dict[str, Any]:
    """One episode over the wire; the vehicle's result (:func:`~.serve.serve`) plus each
    process's exit code."""
    if transport not in ("zenoh", "can"):
        raise ValueError(f"transport {transport!r}; allowed: ['zenoh', 'can']")
    wd = Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    if isinstance(spec.route, Route):
        rp = wd / "route.json"
        rp.write_text(json.dumps(spec.route.to_dict()), encoding="utf-8")
        from dataclasses import replace

        spec = replace(spec, route=str(rp))
    port = free_port()
    connect = f"tcp/127.0.0.1:{port}"
    out = wd / "vehicle.json"
    buses = can_buses() if transport == "can" else None
    stopping = []

    def on_signal(signum: int, frame: Any) -> None:
        stopping.append(signum)
        raise KeyboardInterrupt

    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old[sig] = signal.signal(sig, on_signal)
        except ValueError:  # not the main thread: the caller handles signals
            break
    try:
        with Fleet(wd) as fleet:
            vargs = rta("sim", "serve", "--connect", connect, "--mode", mode, "--rate",
                        str(rate), "--out", str(out), *transport_args(buses), *spec_args(spec))
            if buses is None:
                start_bridge(fleet, spec, port, "observation" if mode == "lockstep" else "bridge")
                start_controllers(fleet, connect)
                vehicle = fleet.start("vehicle", vargs)
            else:
                start_gateway(fleet, spec, buses, "frames" if mode == "lockstep" else "host")
                vehicle = fleet.start("vehicle", vargs)  # the side channel's router
                if not fleet.wait_line("vehicle", "rta sim serve: can on", 60.0):
                    raise RuntimeError(f"the vehicle did not start:\n{fleet.log('vehicle')}")
                start_controllers(fleet, connect, buses=buses)
            with contextlib.suppress(subprocess.TimeoutExpired):
                vehicle.wait(timeout_s)  # then stopped like the others
            codes = fleet.close()
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    if not out.exists():
        raise RuntimeError(f"the vehicle wrote no result (exit codes {codes}):\n"
                           f"{(wd / 'vehicle.log').read_text(errors='replace')[-3000:]}")
    result: dict[str, Any] = json.loads(out.read_text(encoding="utf-8"))
    result["exit_codes"] = codes
    return result
