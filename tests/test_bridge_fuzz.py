"""Fuzzing the bridge's input path: generated and mutated messages, in-process.

Every message goes through :meth:`BridgeCore.offer_observation` / ``offer_command`` /
``service``, the functions Zenoh's callbacks and the worker call, so it meets the wire
decoder, the session/seq rule, the arbiter and the output encoder. The generator is a seeded
mutation engine (bit flips, token insertions, splices, truncations, deep nesting, huge and
non-finite numbers, wrong types, field swaps) over valid seeds, plus freshly generated valid
messages so that the arbiter and the forwarding rules are reached too. Seeded, so a failure
reproduces; hypothesis covers the decoder's structure separately (tests/test_wire.py).

Invariants after every message: nothing escapes; every output is a v1 message of a ladder
controller or the fallback, carrying a JSON object; everything offered is accounted for
(accepted, rejected by reason, or dropped); the arbiter never saw an observation it
rejects (no invalid-observation, no internal fault), and the bridge logged no internal error.
"""

from __future__ import annotations

import json
import random

import pytest

pytest.importorskip("orjson")

from rta_sdk import av_schema, load_config
from rta_sdk._clock import ManualClock
from rta_sdk._config import config_from_toml
from rta_sdk.integrations.zenoh.config import load_bridge_config
from rta_sdk.integrations.zenoh.core import BridgeCore
from rta_sdk.testing import nominal_av_features

GREEDY = 'strategy = "greedy-simplex"\n[surrogate]\nkind = "table"\n[switching]\nwarmup_s = 0.1\n'
SCHEMA = av_schema()
TOKENS = [
    b"[", b"]", b"{", b"}", b'"', b",", b":", b"-", b"0", b"1e999", b"-1e999", b"NaN",
    b"Infinity", b"null", b"true", b"\\u0000", b"\\ud800", b"\xff", b"\xc3", b"9" * 400,
    b'"v":2', b'"seq":-1', b'"seq":18446744073709551616', b"[" * 2000, b"{\"a\":" * 600,
]  # fmt: skip
VERDICTS = ["OK", "WARNING", "CRITICAL", "UNKNOWN"]


def valid_features(rng: random.Random, calm: bool) -> dict[str, object]:
    if calm or rng.random() < 0.8:
        return dict(nominal_av_features())
    f = {}
    for x in SCHEMA.features:
        v = rng.uniform(x.low, x.high)
        f[x.name] = float(round(v)) if x.integer else v
        if x.integer and rng.random() < 0.3:
            f[x.name] = round(v)
    return f


def valid_observation(
    rng: random.Random, seq: int, session: str | None, calm: bool
) -> dict[str, object]:
    m: dict[str, object] = {
        "v": 1,
        "seq": seq,
        "stamp_ns": rng.randrange(2**63),
        "speed_mps": rng.uniform(0, 12),
        "features": valid_features(rng, calm),
    }
    if calm or rng.random() < 0.97:
        m["monitors"] = {"occlusion": "OK" if calm or rng.random() < 0.9 else rng.choice(VERDICTS)}
    if session is not None:
        m["session"] = session
    if rng.random() < 0.2:
        m["segment"], m["segment_remaining_m"] = rng.randrange(5), rng.uniform(0, 100)
    return m


def valid_command(rng: random.Random, c: str, seq: int, session: str | None) -> dict[str, object]:
    m: dict[str, object] = {
        "v": 1,
        "controller": c,
        "seq": seq,
        "stamp_ns": rng.randrange(2**63),
        "command": {"throttle": rng.random(), "steer": rng.uniform(-1, 1), "tag": [c, seq]},
    }
    if session is not None:
        m["session"] = session
    return m


def random_value(rng: random.Random, depth: int = 0) -> object:
    r = rng.random()
    if depth > 3 or r < 0.3:
        return rng.choice(
            [None, True, False, 0, -1, 2**63, 2**64, 1.5, -0.0, 1e308, "", "OK", "x" * 100]
        )
    if r < 0.6:
        return [random_value(rng, depth + 1) for _ in range(rng.randrange(4))]
    return {rng.choice(["v", "seq", "a", "features", ""]): random_value(rng, depth + 1)}


def mutate(rng: random.Random, data: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randrange(1, 4)):
        op = rng.randrange(8)
        i = rng.randrange(len(b) + 1) if b else 0
        if op == 0 and b:  # bit flip
            j = min(i, len(b) - 1)
            b[j] ^= 1 << rng.randrange(8)
        elif op == 1:  # insert an interesting token
            b[i:i] = rng.choice(TOKENS)
        elif op == 2 and b:  # delete a range
            del b[i : i + rng.randrange(1, 20)]
        elif op == 3 and b:  # duplicate a range
            b[i:i] = b[i : i + rng.randrange(1, 40)]
        elif op == 4:  # truncate
            del b[i:]
        elif op == 5:  # replace a number with a huge or odd one
            j = b.find(b":", i)
            if j >= 0:
                b[j + 1 : j + 2] = rng.choice([b"1" * 5000, b"-7", b"1e400", b"0.5", b'"s"'])
        elif op == 6:  # random bytes
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 16)))
        else:  # a value swapped for a generated one
            j = b.find(b":", i)
            if j >= 0:
                k = b.find(b",", j)
                b[j + 1 : k if k > 0 else len(b)] = json.dumps(random_value(rng)).encode()
    return bytes(b)


def check_output(raw: bytes) -> None:
    m = json.loads(raw)
    assert m["v"] == 1 and isinstance(m["command"], dict)
    assert m["controller"] in ("performant", "safety", None)
    assert m["fallback"] is (m["controller"] is None)
    assert m["trigger"] in ("observation", "command", "tick")


def fuzz(n: int, seed: int, arbiter_toml: str | None) -> dict:
    rng = random.Random(seed)
    clock = ManualClock(autojump_ns=20_000)  # the planner's deadlines expire on this clock too
    outs = [0]

    def out(raw: bytes) -> None:
        check_output(raw)
        outs[0] += 1

    cfg = load_config() if arbiter_toml is None else config_from_toml(arbiter_toml)
    core = BridgeCore(load_bridge_config(None), cfg, out, clock=clock)
    seq = {"observation": 0, "performant": 0, "safety": 0}
    session: dict[str, str | None] = {k: None for k in seq}
    offered = {"observation": 0, "command": 0}
    unknown = 0
    seeds = [
        json.dumps(valid_observation(rng, 1, None, False)).encode(),
        json.dumps(valid_command(rng, "performant", 1, "s")).encode(),
    ]
    for i in range(n):
        # calm phases (valid nominal inputs among garbage) let a reverse switch complete;
        # stormy ones throw everything
        calm = (i // 1500) % 2 == 1
        clock.advance_ns(rng.choice([0, 100_000, 1_000_000, 2_000_000, 5_000_000]))
        target = rng.choice(["observation", "observation", "performant", "safety", "unknown"])
        r = rng.random()
        key = target if target != "unknown" else "observation"
        if r < 0.05 and not calm:  # a client restart: a new session, seq from 0
            session[key] = f"s{rng.randrange(10**6)}" if rng.random() < 0.7 else None
            seq[key] = 0
        seq[key] += 1 if calm else rng.choice([1, 1, 1, 2, 0, -1, 10**6])
        s = max(seq[key], 0)
        if target in ("observation", "unknown"):
            msg = valid_observation(rng, s, session[key], calm)
        else:
            msg = valid_command(rng, target, s, session[key])
        data = json.dumps(msg).encode()
        if r > (0.8 if calm else 0.4):
            data = mutate(rng, data if rng.random() < 0.8 else rng.choice(seeds))
        if target == "unknown":
            core.offer_command(rng.choice(["intruder", "Performant", ""]), data)
            unknown += 1
        elif target == "observation":
            core.offer_observation(data)
            offered["observation"] += 1
        else:
            core.offer_command(target, data)
            offered["command"] += 1
        if i % 50 == 0:
            core.service()
    core.service()
    st = json.loads(json.dumps(core.status()))
    # accounting: every message offered is accepted, rejected with a reason, or dropped
    acc = {
        k: sum(
            v for n_, v in t.items() if n_ in ("first", "new-session", "stale-reset", "in-order")
        )
        for k, t in st["sequence"].items()
    }
    rej_obs = sum(v for k, v in st["rejected"].items() if k.startswith("observation:"))
    rej_cmd = sum(v for k, v in st["rejected"].items() if k.startswith("command:"))
    assert (
        acc["observation"] + rej_obs + st["dropped"].get("observation", 0) == offered["observation"]
    )
    assert acc["performant"] + acc["safety"] + rej_cmd == offered["command"]
    assert st["unknown_keys"]["count"] == unknown
    assert st["errors"] == [], st["errors"]
    assert "internal-error" not in " ".join(st["rejected"])
    assert "invalid-observation" not in st["faults"] and "internal-fault" not in st["faults"]
    assert st["counts"]["outputs"] == outs[0]
    return {"accepted": acc, "rejected": st["rejected"], "outputs": outs[0], "status": st}


def test_fuzz_6k_default_config() -> None:
    r = fuzz(6_000, seed=1, arbiter_toml=None)
    # the generator reaches every stage: accepted inputs, switches, forwarded outputs, and
    # many kinds of rejection
    assert r["accepted"]["observation"] > 1000 and r["accepted"]["performant"] > 500
    assert len(r["rejected"]) >= 10, r["rejected"]
    st = r["status"]
    assert st["switches"] >= 2 and st["counts"].get("forwarded:performant", 0) > 100, st["counts"]


@pytest.mark.slow
def test_fuzz_120k() -> None:
    """10^5 messages and more: 100,000 on a fast arbiter, 10,000 on the default one (the
    planner's share of the time; benchmarks/ has the longer runs)."""
    r = fuzz(100_000, seed=2, arbiter_toml=GREEDY)
    assert r["status"]["switches"] > 5 and r["outputs"] > 20_000
    r = fuzz(10_000, seed=3, arbiter_toml=None)
    assert r["status"]["switches"] >= 2
