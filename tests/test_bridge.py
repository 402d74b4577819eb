from __future__ import annotations

import json
import signal
import threading
import time

import pytest

zenoh = pytest.importorskip("zenoh")

from zenoh_helpers import (  # noqa: E402
    client,
    cmd_msg,
    free_port,
    obs_msg,
    start_bridge,
    status,
    wait_for,
    write_config,
)


class Drive:
    """A vehicle at 50 Hz and two controllers at 50 Hz, in threads, over real sessions."""

    def __init__(self, port: int) -> None:
        self.veh = client(port)
        self.ctrl = {c: client(port) for c in ("performant", "safety")}
        self.out: list[dict] = []
        self.sub_s = client(port)
        self.sub = self.sub_s.declare_subscriber(
            "rta/actuator/command", lambda s: self.out.append(json.loads(s.payload.to_bytes()))
        )
        self.alive = {"performant": True, "safety": True, "vehicle": True}
        self.monitors = {"occlusion": "OK"}
        self.stop = threading.Event()
        self.threads = [threading.Thread(target=self._veh, daemon=True)] + [
            threading.Thread(target=self._ctl, args=(c,), daemon=True) for c in self.ctrl
        ]
        time.sleep(0.3)
        for t in self.threads:
            t.start()

    def _veh(self) -> None:
        i = 0
        t0 = time.monotonic()
        while not self.stop.is_set():
            if self.alive["vehicle"]:
                self.veh.put(
                    "rta/vehicle/observation",
                    obs_msg(i, time.monotonic() - t0, speed=3.0, monitors=self.monitors),
                )
                i += 1
            time.sleep(0.02)

    def _ctl(self, c: str) -> None:
        i = 0
        while not self.stop.is_set():
            if self.alive[c]:
                self.ctrl[c].put(f"rta/controller/{c}/command", cmd_msg(c, i, who=c))
                i += 1
            time.sleep(0.02)

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=1)
        self.sub.undeclare()
        for s in [self.veh, self.sub_s, *self.ctrl.values()]:
            s.close()


def recent(out: list[dict], n: int = 10) -> set:
    return {(m["controller"], m["fallback"]) for m in out[-n:]}


AGE_MS = 250.0  # command maximum age in this test: generous for a loaded 2-core machine


@pytest.fixture
def bridge(tmp_path):
    port = free_port()
    p = start_bridge(write_config(tmp_path, port, command_max_age_ms=AGE_MS))
    yield port, p, tmp_path
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=10)


def test_arbitration_staleness_recovery_and_bad_payloads(bridge) -> None:
    port, proc, tmp = bridge
    d = Drive(port)
    try:
        assert wait_for(lambda: recent(d.out) == {("performant", False)}), d.out[-5:]
        # the safety controller's commands arrive too, and are suppressed
        assert wait_for(lambda: status(d.veh)["counts"].get("suppressed:safety", 0) > 3)
        assert status(d.veh)["forward"] == "performant"
        # the performant controller's publisher dies: stale -> safety within the maximum age
        d.alive["performant"] = False
        t_kill = time.monotonic()
        assert wait_for(lambda: recent(d.out, 3) == {("safety", False)}), d.out[-5:]
        took = time.monotonic() - t_kill
        assert took < (AGE_MS + 20 + 150) / 1e3, took  # max age + one tick + delivery slack
        # recovery: it comes back, the greedy reverse switch hands over after the warm-up
        d.alive["performant"] = True
        assert wait_for(lambda: recent(d.out, 5) == {("performant", False)}), d.out[-5:]
        # the safety controller dies while not in charge: nothing changes
        d.alive["safety"] = False
        time.sleep(0.3)
        assert recent(d.out, 5) == {("performant", False)}
        # a critical alarm: safety in charge, its commands stale -> fallback published
        d.monitors = {"occlusion": "CRITICAL"}
        assert wait_for(lambda: recent(d.out, 5) == {(None, True)}), d.out[-5:]
        assert status(d.veh)["fallback_active"] is True
        d.monitors = {"occlusion": "OK"}
        d.alive["safety"] = True
        # bad payloads: rejected, counted per reason, never a crash
        bad = client(port)
        for payload in (
            b"not json",
            b"[1,2]",
            json.dumps({"v": 9}).encode(),
            b'{"v":1,"seq":1,"stamp_ns":1,"t_s":"x","speed_mps":1,"features":{}}',
            b'{"v":1,"seq":1,"stamp_ns":1,"t_s":NaN,"speed_mps":1,"features":{}}',
            b"x" * 70000,
        ):
            bad.put("rta/vehicle/observation", payload)
        bad.put("rta/controller/performant/command", cmd_msg("safety", 10**9))
        bad.put("rta/controller/performant/command", cmd_msg("performant", 0))  # out of order
        time.sleep(0.3)
        rej = status(bad)["rejected"]
        for reason in (
            "observation:malformed",
            "observation:unknown-version",
            "observation:wrong-type",
            "observation:nan",
            "observation:oversized",
            "command:wrong-controller",
            "command:out-of-order",
        ):
            assert rej.get(reason, 0) >= 1, (reason, rej)
        bad.close()
        # the vehicle goes silent: observation stale -> safety
        d.alive["vehicle"] = False
        assert wait_for(lambda: status(d.veh)["faults"].get("stale-input", 0) >= 1)
        assert status(d.veh)["forward"] == "safety"
        assert proc.poll() is None
    finally:
        d.close()
    # clean shutdown on SIGTERM, records flushed
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "records flushed" in out, err
    recs = [json.loads(x) for x in (tmp / "records.jsonl").read_text().splitlines()]
    assert any(r["reason"] == "stale-input" for r in recs)


def test_liveliness_and_status_queryable(bridge) -> None:
    port, _, _ = bridge
    s = client(port)
    try:
        alive = [
            str(r.ok.key_expr)
            for r in s.liveliness().get("rta/bridge/alive", timeout=2.0)
            if r.ok is not None
        ]
        assert alive == ["rta/bridge/alive"]
        st = status(s)
        assert st["v"] == 1 and st["forward"] == "safety"  # nothing received yet: fail closed
    finally:
        s.close()


def test_fails_fast_when_it_cannot_listen_and_restarts(tmp_path) -> None:
    port = free_port()
    cfg = write_config(tmp_path, port)
    p1 = start_bridge(cfg)
    try:
        import subprocess
        import sys

        p2 = subprocess.run(
            [sys.executable, "-m", "rta_sdk.integrations.zenoh", "--config", str(cfg)],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert p2.returncode == 2 and "cannot open the zenoh session" in p2.stderr
        assert "Traceback" not in p2.stderr
    finally:
        p1.send_signal(signal.SIGINT)
        p1.wait(timeout=10)
    assert p1.returncode == 0
    p3 = start_bridge(cfg)  # restart on the same port picks up again
    s = client(port)
    try:
        assert status(s)["v"] == 1
    finally:
        s.close()
        p3.send_signal(signal.SIGTERM)
        p3.wait(timeout=10)


def test_example_runs_vehicle_and_two_controllers() -> None:
    import subprocess
    import sys
    from pathlib import Path

    ex = Path(__file__).resolve().parents[1] / "examples" / "zenoh" / "run_example.py"
    r = subprocess.run(
        [sys.executable, str(ex), "--seconds", "6"], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    order = summary["order"]
    # performant drives, the occlusion (2-4 s) hands over to safety, then back to performant
    i = order.index("performant")
    assert "safety" in order[i:] and "performant" in order[order.index("safety", i) :]
    assert summary["outputs"] > 100


def secure_bridge(tmp_path, port: int, zenoh_json5: str | None = None):
    import shutil
    from pathlib import Path

    src = Path(__file__).resolve().parents[1] / "examples" / "zenoh" / "secure"
    d = tmp_path / "secure"
    shutil.copytree(src, d)
    if zenoh_json5 is not None:
        (d / "zenoh.json5").write_text(zenoh_json5)
    cfg = write_config(d, port, extra='config_file = "zenoh.json5"')
    return start_bridge(cfg)


USERS = {
    u: (u, f"{u}-example-password")
    for u in ("vehicle", "performant", "safety", "actuator", "guest")
}


def test_secure_config_denies_unauthorised_publishers(tmp_path) -> None:
    port = free_port()
    p = secure_bridge(tmp_path, port)
    sessions = {}
    try:
        sessions = {u: client(port, user=cred) for u, cred in USERS.items()}
        seen = []
        sub = sessions["actuator"].declare_subscriber(
            "rta/actuator/command", lambda s: seen.append(json.loads(s.payload.to_bytes()))
        )
        time.sleep(0.5)
        # the guest is authenticated but not authorised: its command and output puts are denied
        for i in range(20):
            sessions["vehicle"].put("rta/vehicle/observation", obs_msg(i, i * 0.02))
            sessions["guest"].put(
                "rta/controller/performant/command", cmd_msg("performant", 10**6 + i, who="guest")
            )
            sessions["guest"].put("rta/actuator/command", b'{"v":1,"controller":"guest"}')
            sessions["performant"].put(
                "rta/controller/performant/command", cmd_msg("performant", i, who="performant")
            )
            sessions["safety"].put(
                "rta/controller/safety/command", cmd_msg("safety", i, who="safety")
            )
            time.sleep(0.02)
        time.sleep(0.3)
        st = status(sessions["vehicle"])
        # the denial is observed: the guest's commands (seq >= 1e6) never reached the bridge, so
        # the performant's own sequence numbers were never rejected as out of order
        assert st["rejected"].get("command:out-of-order", 0) == 0
        assert seen and all(m.get("controller") != "guest" for m in seen)
        assert all(m["command"].get("who") != "guest" for m in seen if not m["fallback"])
        assert {m["controller"] for m in seen} <= {"performant", "safety", None}
        # an authorised controller cannot publish on another's key either
        sessions["performant"].put("rta/controller/safety/command", cmd_msg("safety", 10**7))
        time.sleep(0.1)
        for i in range(20, 25):
            sessions["safety"].put("rta/controller/safety/command", cmd_msg("safety", i))
            time.sleep(0.02)
        time.sleep(0.2)
        assert status(sessions["vehicle"])["rejected"].get("command:out-of-order", 0) == 0
        # a wrong password does not even connect
        with pytest.raises(zenoh.ZError):
            client(port, user=("guest", "wrong"))
        sub.undeclare()
    finally:
        for s in sessions.values():
            s.close()
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=10)


def test_tls_and_mutual_tls(tmp_path) -> None:
    import shutil
    import subprocess

    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to generate test certificates")
    d = tmp_path

    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True, cwd=d)

    run(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "1",
        "-subj",
        "/CN=rta-test-ca",
    )
    (d / "san.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for name in ("server", "client"):
        run(
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            f"{name}.key",
            "-out",
            f"{name}.csr",
            "-subj",
            f"/CN={name}",
        )
        run(
            "x509",
            "-req",
            "-in",
            f"{name}.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            f"{name}.pem",
            "-days",
            "1",
            "-extfile",
            "san.ext",
        )
    port = free_port()
    (d / "tls.json5").write_text(
        '{ transport: { link: { tls: { root_ca_certificate: "${CONFIG_DIR}/ca.pem", '
        'listen_private_key: "${CONFIG_DIR}/server.key", '
        'listen_certificate: "${CONFIG_DIR}/server.pem", '
        "enable_mtls: true } } } }"
    )
    cfg = write_config(d, port, extra='config_file = "tls.json5"')
    cfg.write_text(cfg.read_text().replace(f"tcp/127.0.0.1:{port}", f"tls/127.0.0.1:{port}"))
    p = start_bridge(cfg)
    try:
        tls = {
            "root_ca_certificate": str(d / "ca.pem"),
            "connect_private_key": str(d / "client.key"),
            "connect_certificate": str(d / "client.pem"),
            "enable_mtls": True,
        }
        s = client(port, tls=tls)
        try:
            assert status(s)["v"] == 1  # a query answered over mutual TLS
        finally:
            s.close()
        with pytest.raises(zenoh.ZError):  # no client certificate: refused
            client(port, tls={"root_ca_certificate": str(d / "ca.pem")})
    finally:
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=10)
