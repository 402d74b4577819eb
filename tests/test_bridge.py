from __future__ import annotations

import json
import signal
import threading
import time

import pytest

zenoh = pytest.importorskip("zenoh")

from zenoh_helpers import (  # noqa: E402
    DEFAULTS_FULL_SEARCH,
    GREEDY,
    blocking_put,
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

    def since(self, n: int) -> list[dict]:
        return self.out[n:]

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=1)
        self.sub.undeclare()
        for s in [self.veh, self.sub_s, *self.ctrl.values()]:
            s.close()


def recent(out: list[dict], n: int = 10) -> set:
    return {(m["controller"], m["fallback"]) for m in out[-n:]}


def read_records(path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()]


AGE_MS = 250.0  # command maximum age in this test: generous for a loaded 2-core machine
WAIT_S = 30.0  # upper bound of every wait below; conditions, not sleeps, end them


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
        assert wait_for(lambda: recent(d.out) == {("performant", False)}, WAIT_S), d.out[-5:]
        # the safety controller's commands arrive too, and are suppressed
        assert wait_for(lambda: status(d.veh)["counts"].get("suppressed:safety", 0) > 3)
        assert status(d.veh)["controller"] == "performant"
        # the performant controller's publisher dies: stale -> safety
        d.alive["performant"] = False
        assert wait_for(lambda: recent(d.out, 3) == {("safety", False)}, WAIT_S), d.out[-5:]
        # ... at the first step after the maximum age, as the bridge measured it (the age
        # at the forced switch is in its record; a step comes with every observation)
        forced = [r for r in read_records(tmp / "records.jsonl") if r["reason"] == "check-failed"]
        age = forced[-1]["input_ages_ms"]["command:performant"]
        assert AGE_MS < age < AGE_MS + 150, age
        # recovery: it comes back, the greedy reverse switch hands over after the warm-up
        d.alive["performant"] = True
        assert wait_for(lambda: recent(d.out, 5) == {("performant", False)}, WAIT_S)
        # the safety controller dies while not in charge: nothing changes, even once its
        # commands are stale
        d.alive["safety"] = False
        assert wait_for(lambda: status(d.veh)["command_age_ms"]["safety"] > 2 * AGE_MS, WAIT_S)
        n = len(d.out)
        assert wait_for(lambda: len(d.out) > n + 10)
        assert recent(d.since(n), 10**6) == {("performant", False)}
        # a critical alarm: safety in charge, its commands stale -> fallback published
        d.monitors = {"occlusion": "CRITICAL"}
        assert wait_for(lambda: recent(d.out, 5) == {(None, True)}, WAIT_S), d.out[-5:]
        assert status(d.veh)["fallback_active"] is True
        d.monitors = {"occlusion": "OK"}
        d.alive["safety"] = True
        # bad payloads: rejected, counted per reason, never a crash
        bad = client(port)
        put = blocking_put(bad)  # what arrives is what is tested: no drops on the way
        for payload in (
            b"not json",
            b"[1,2]",
            json.dumps({"v": 9}).encode(),
            b'{"v":1,"seq":1,"stamp_ns":1,"t_s":"x","speed_mps":1,"features":{}}',
            b'{"v":1,"seq":1,"stamp_ns":1,"t_s":1,"speed_mps":1e999,"features":{}}',
            b'{"v": 1, "seq": ' + b"1" * 5000 + b"}",  # issue 14: ended the process
            b"x" * 70000,
        ):
            put("rta/vehicle/observation", payload)
        put("rta/controller/performant/command", b"[" * 5000)  # issue 14: ended it too
        put("rta/controller/performant/command", cmd_msg("safety", 10**9))
        # out of order, within one session of its own: the controller's own last command may
        # be older than its maximum age by now on a loaded machine (a stale-reset, accepted)
        # (a lower seq more than the maximum age after the last one is a stale-reset, accepted:
        # three back-to-back pairs, so that a scheduler stall between one pair's two messages
        # does not leave the rule unchecked)
        for hi in (7, 9, 11):
            put("rta/controller/performant/command", cmd_msg("performant", hi, session="probe"))
            put("rta/controller/performant/command", cmd_msg("performant", hi - 1, session="probe"))
        put("rta/controller/nobody/command", cmd_msg("nobody", 1))
        want = {
            "observation:malformed": 2,
            "observation:unknown-version": 1,
            "observation:wrong-type": 1,
            "observation:out-of-range": 2,
            "observation:oversized": 1,
            "command:too-deep": 1,
            "command:wrong-controller": 1,
            "command:out-of-order": 1,
        }

        def counted() -> bool:
            st = status(bad)
            rej = st["rejected"]
            return all(rej.get(k, 0) >= v for k, v in want.items()) and (
                st["unknown_keys"]["keys"].get("rta/controller/nobody/command") == 1
            )

        def missing() -> dict[str, object]:
            st = status(bad)
            rej = st["rejected"]
            return {"rejected, short": {k: (rej.get(k, 0), v) for k, v in want.items()
                                        if rej.get(k, 0) < v},
                    "unknown keys": st["unknown_keys"]["keys"]}

        assert wait_for(counted, WAIT_S), missing()
        bad.close()
        assert proc.poll() is None
        # the vehicle goes silent: observation stale -> safety
        d.alive["vehicle"] = False

        def stale() -> bool:
            st = status(d.veh)
            return st["reason"] == "stale-input" and st["observation_age_ms"] > 200

        assert wait_for(stale, WAIT_S)
        assert status(d.veh)["controller"] == "safety"
        assert proc.poll() is None
    finally:
        d.close()
    # clean shutdown on SIGTERM, records flushed, nothing raised at exit (issue 14)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "records flushed" in out, err
    assert "Traceback" not in err and "Error" not in err, err
    recs = read_records(tmp / "records.jsonl")
    assert any(r["reason"] == "stale-input" for r in recs)
    ts = [r["t_s"] for r in recs]  # one clock: the bridge's, from its start
    assert ts == sorted(ts) and 0 <= ts[0] < ts[-1] < 600


def test_default_config_hands_back_after_commands_come_back(tmp_path) -> None:
    """Issue 14, point 3, with the default arbiter (dynamic-simplex, ONNX surrogate, MCTS),
    its planner given the time for all its iterations (see DEFAULTS_FULL_SEARCH)."""
    port = free_port()
    p = start_bridge(
        write_config(tmp_path, port, arbiter=DEFAULTS_FULL_SEARCH, command_max_age_ms=AGE_MS)
    )
    d = Drive(port)
    try:
        # start-up: the safety controller first, then planner + warm-up hand over
        assert wait_for(lambda: len(d.out) > 0, WAIT_S)
        assert d.out[0]["controller"] in ("safety", None)
        assert wait_for(lambda: recent(d.out, 5) == {("performant", False)}, WAIT_S)
        d.alive["performant"] = False
        assert wait_for(lambda: recent(d.out, 3) == {("safety", False)}, WAIT_S)
        n_rec = len(read_records(tmp_path / "records.jsonl"))
        d.alive["performant"] = True
        assert wait_for(lambda: recent(d.out, 5) == {("performant", False)}, WAIT_S), status(d.veh)
        back = read_records(tmp_path / "records.jsonl")[n_rec:]
        assert "monitor" in back[0]["events"], back[0]
        done = [r for r in back if r["reason"] == "handover-done"]
        asked = [r for r in back if r["reason"] == "reverse-requested"]
        assert done and asked and done[-1]["t_s"] - asked[-1]["t_s"] >= 1.0  # the warm-up
        assert status(d.veh)["switches"] == 3
    finally:
        d.close()
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=10)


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
        # nothing received yet: fail closed, and say why (issue 14: it said invalid-observation)
        assert (st["v"], st["controller"], st["reason"], st["detail"]) == (
            1,
            "safety",
            "stale-input",
            "no observation received yet",
        )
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
        # 16 s: if the planner's first answer after the occlusion is "keep safety" (its
        # budget is wall-clock time, so a loaded machine answers differently), the next
        # timer event (10 s) decides again; in 10 s a CI run once saw no hand-back
        [sys.executable, str(ex), "--seconds", "16"], capture_output=True, text=True, timeout=150
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    order = summary["order"]
    # safety first, then performant, the occlusion (2 s) hands over to safety, then back
    # to performant (the default arbiter: planner and a 1 s warm-up each way back)
    assert order.index("safety") < order.index("performant")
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


def test_secure_config_denies_status_and_liveliness_spoofing(tmp_path) -> None:
    """Issue 14, point 4: a guest's queryable on rta/bridge/status answered clients, and a
    guest could declare rta/bridge/alive. Now only the bridge serves under rta/bridge/**."""
    port = free_port()
    p = secure_bridge(tmp_path, port)
    sessions = {}
    try:
        sessions = {u: client(port, user=USERS[u]) for u in ("guest", "vehicle")}
        g, v = sessions["guest"], sessions["vehicle"]

        def spoof(q) -> None:
            q.reply(q.key_expr, b'{"v":1,"controller":"SPOOFED"}')

        qs = [g.declare_queryable(k, spoof) for k in ("rta/bridge/status", "rta/bridge/extra")]
        tokens = [
            g.liveliness().declare_token(k) for k in ("rta/bridge/alive", "rta/bridge/alive/x")
        ]
        # the guest's session is live and its declarations reached the router: it does
        # receive what it may read (the status the bridge publishes)
        got = []
        sub = g.declare_subscriber("rta/bridge/status", lambda smp: got.append(1))
        assert wait_for(lambda: len(got) >= 3, WAIT_S)
        replies = [
            json.loads(r.ok.payload.to_bytes())
            for r in v.get(
                "rta/bridge/status", timeout=2.0, consolidation=zenoh.ConsolidationMode.NONE
            )
            if r.ok is not None
        ]
        assert replies and all(r.get("controller") != "SPOOFED" for r in replies), replies
        assert [r.ok for r in v.get("rta/bridge/extra", timeout=1.0) if r.ok is not None] == []
        alive = [
            str(r.ok.key_expr)
            for r in v.liveliness().get("rta/bridge/**", timeout=2.0)
            if r.ok is not None
        ]
        assert alive == ["rta/bridge/alive"], alive  # the bridge's own token, once
        # and the bridge's liveliness: the guest's token does not keep it "alive"
        sub.undeclare()
        for t in tokens:
            t.undeclare()
        for q in qs:
            q.undeclare()
    finally:
        for s in sessions.values():
            s.close()
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=10)


def test_secure_config_lets_a_client_mode_bridge_serve_behind_a_router(tmp_path) -> None:
    """The `bridge` user's rules: a bridge in client mode behind a router that enforces the
    example's access control still publishes outputs and answers the status query."""
    import shutil
    from pathlib import Path

    src = Path(__file__).resolve().parents[1] / "examples" / "zenoh" / "secure"
    d = tmp_path / "secure"
    shutil.copytree(src, d)
    port = free_port()
    text = (d / "zenoh.json5").read_text().replace("${CONFIG_DIR}", str(d))
    rc = zenoh.Config.from_json5(text)
    rc.insert_json5("mode", '"router"')
    rc.insert_json5("scouting/multicast/enabled", "false")
    rc.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    router = zenoh.open(rc)
    (d / "bridge-client.json5").write_text(
        '{ transport: { auth: { usrpwd: { user: "bridge", '
        'password: "bridge-example-password" } } } }'
    )
    (d / "arbiter.toml").write_text(GREEDY)
    (d / "bridge.toml").write_text(
        '[zenoh]\nmode = "client"\nlisten = []\n'
        f'connect = ["tcp/127.0.0.1:{port}"]\nconfig_file = "bridge-client.json5"\n'
        '[arbiter]\nconfig = "arbiter.toml"\n'
    )
    p = start_bridge(d / "bridge.toml")
    sessions = {}
    try:
        sessions = {u: client(port, user=USERS[u]) for u in ("vehicle", "performant", "guest")}
        seen: list[dict] = []
        sub = sessions["guest"].declare_subscriber(
            "rta/actuator/command", lambda smp: seen.append(json.loads(smp.payload.to_bytes()))
        )
        i = 0

        def drive() -> bool:
            nonlocal i
            i += 1
            sessions["performant"].put(
                "rta/controller/performant/command", cmd_msg("performant", i)
            )
            sessions["vehicle"].put("rta/vehicle/observation", obs_msg(i, i * 0.02))
            time.sleep(0.02)
            return any(m["controller"] == "performant" for m in seen)

        assert wait_for(drive, WAIT_S), seen[-3:]
        st = status(sessions["guest"])
        assert st["controller"] == "performant" and st["rejected"] == {}
        alive = [
            str(r.ok.key_expr)
            for r in sessions["guest"].liveliness().get("rta/bridge/**", timeout=2.0)
            if r.ok is not None
        ]
        assert alive == ["rta/bridge/alive"]
        sub.undeclare()
    finally:
        for s in sessions.values():
            s.close()
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=10)
        router.close()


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


def docs_client_snippet() -> str:
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "bridge.md").read_text()
    section = doc.split("## A client from this page alone", 1)[1]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_docs_client_snippet_runs_as_written(tmp_path) -> None:
    """Issue 14, point 5: the snippet only printed fallbacks and never exited."""
    import os
    import subprocess
    import sys

    port = free_port()
    p = start_bridge(write_config(tmp_path, port, arbiter=DEFAULTS_FULL_SEARCH))
    try:
        (tmp_path / "client.py").write_text(docs_client_snippet())
        r = subprocess.run(
            [sys.executable, str(tmp_path / "client.py")],
            capture_output=True,
            text=True,
            timeout=120,
            env={**os.environ, "RTA_BRIDGE": f"tcp/127.0.0.1:{port}"},
        )
        assert r.returncode == 0, r.stderr
        line = r.stdout.strip().splitlines()[-1]
        # the safety controller first, then the performant one after planner and warm-up
        turns = line.split("in charge in turn: ")[1]
        assert turns in ("fallback -> safety -> performant", "safety -> performant"), line
        s = client(port)
        try:
            assert status(s)["out_of_order"] == {"observation": 0, "performant": 0, "safety": 0}
        finally:
            s.close()
    finally:
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=10)
