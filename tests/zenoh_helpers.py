from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from rta_sdk.testing import nominal_av_features

ROOT = Path(__file__).resolve().parents[1]
NOMINAL = nominal_av_features()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def client(
    port: int, user: tuple[str, str] | None = None, tls: dict | None = None
) -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    proto = "tls" if tls else "tcp"
    c.insert_json5("connect/endpoints", json.dumps([f"{proto}/127.0.0.1:{port}"]))
    if user:
        c.insert_json5("transport/auth/usrpwd/user", json.dumps(user[0]))
        c.insert_json5("transport/auth/usrpwd/password", json.dumps(user[1]))
    if tls:
        for k, v in tls.items():
            c.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    return zenoh.open(c)


def blocking_put(session: zenoh.Session) -> Callable[..., None]:
    """``session.put`` that blocks instead of dropping: zenoh's default congestion control
    for put (Drop) may discard a 70 kB message's fragments and the small messages queued
    behind it when the sender is starved (eclipse-zenoh/zenoh#2258; a CI run lost eight).
    For tests about what a bridge does with what arrives."""

    def put(key: str, payload: bytes, **kw: Any) -> None:
        session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK, **kw)

    return put


GREEDY = (
    'strategy = "greedy-simplex"\n[surrogate]\nkind = "table"\n'
    "[switching]\nwarmup_s = 0.2\nhandover_speed_mps = 20.0\n"
)
DEFAULTS = "# the default arbiter configuration (dynamic-simplex, shipped ONNX models)\n"
# The defaults with a planning budget that always reaches max_iterations (the paper's 500):
# with the default 20 ms the planner gets 40-50 iterations on this shared machine, fewer
# under load, and its reverse answer at start-up then varies with the load (sometimes
# "keep", and a constant scene makes no later event). Tests that need one answer use this.
DEFAULTS_FULL_SEARCH = DEFAULTS + "[planning]\nbudget_ms = 1000.0\nslice_ms = 5.0\n"


def write_config(
    tmp: Path,
    port: int,
    extra: str = "",
    arbiter: str | None = None,
    command_max_age_ms: float = 100.0,
    observation_max_age_ms: float = 200.0,
) -> Path:
    """A bridge TOML (router on 127.0.0.1:port, records in tmp) and its arbiter TOML
    (``arbiter``; default: greedy-simplex with the example table, a fast warm-up)."""
    arb = tmp / "arbiter.toml"
    arb.write_text(GREEDY if arbiter is None else arbiter)
    cfg = tmp / "bridge.toml"
    cfg.write_text(
        f'[zenoh]\nmode = "router"\nlisten = ["tcp/127.0.0.1:{port}"]\n{extra}\n'
        f"[limits]\nrate_hz = 50.0\nobservation_max_age_ms = {observation_max_age_ms}\n"
        f"command_max_age_ms = {command_max_age_ms}\nstatus_hz = 20.0\n"
        f'[arbiter]\nconfig = "{arb.name}"\nrecords_path = "{tmp / "records.jsonl"}"\n'
    )
    return cfg


def start_bridge(cfg: Path) -> subprocess.Popen[str]:
    p = subprocess.Popen(
        [sys.executable, "-m", "rta_sdk.integrations.zenoh", "--config", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    assert p.stdout is not None
    line = p.stdout.readline()
    if "rta bridge:" not in line:
        p.kill()
        raise RuntimeError(f"bridge did not start: {line!r} {p.stderr.read() if p.stderr else ''}")
    return p


def obs_msg(seq: int, t: float, **over) -> bytes:
    f = dict(NOMINAL)
    f.update({k: v for k, v in over.items() if k in f})
    m = {
        "v": 1,
        "seq": seq,
        "stamp_ns": time.time_ns(),
        "t_s": t,
        "speed_mps": over.get("speed", 5.0),
        "features": f,
        "monitors": over.get("monitors", {"occlusion": "OK"}),
    }
    if "session" in over:
        m["session"] = over["session"]
    return json.dumps(m).encode()


def cmd_msg(controller: str, seq: int, session: str | None = None, **cmd) -> bytes:
    m = {
        "v": 1,
        "controller": controller,
        "seq": seq,
        "stamp_ns": time.time_ns(),
        "command": cmd or {"throttle": 0.3},
    }
    if session is not None:
        m["session"] = session
    return json.dumps(m).encode()


def status(s: zenoh.Session) -> dict:
    for r in s.get("rta/bridge/status", timeout=2.0):
        if r.ok is not None:
            return json.loads(r.ok.payload.to_bytes())
    raise AssertionError("no status reply")


def wait_for(cond, timeout: float = 10.0) -> bool:
    """Poll ``cond`` until it holds or ``timeout`` [s] passes (generous: the machine is shared;
    a condition that holds returns at once, so only failures wait this long)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            if cond():
                return True
        except (AssertionError, KeyError, IndexError):
            pass  # e.g. a status query that timed out under load: ask again
        time.sleep(0.01)
    return bool(cond())
