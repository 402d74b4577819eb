"""A long fault soak of the testbed over the wire (issue 30): episodes back to back for
``--minutes``, DS with the envelope over Zenoh, free-running (the simulator at its real
10 Hz, every process on its own clock), each episode with a random plan of faults:

- SIGKILL and restart of the learned policy, of the safety controller (IDM) and of the
  bridge (each 0-2 times per episode, restarted 0.5-3 s later);
- a relay on the bridge's inputs with delays (50-200 ms +-50 ms), drops (5-30 %) and
  duplicates (0-30 %), switched on and off in windows of 2-10 s.

Per episode: the exit code of every process (a crash is an exit other than 0 that the plan
did not cause), collision and who drove at the time, completion; IDM alone on the same
route and seed in process beside it; the bridge's decision records (every line must parse;
a SIGKILL may cut at most the line being written: counted per kill). Verdicts: 0 crashes,
0 unparseable record lines beyond one per bridge kill, 0 collisions with IDM in charge that
IDM alone does not have.

    python benchmarks/soak_sim_wire.py --minutes 30 --out docs/results/soak_sim_wire
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from rta_sdk.lab.sim.launch import FaultPlan, launch
from rta_sdk.lab.sim.relay import RelayFaults
from rta_sdk.lab.sim.testbed import Episode, EpisodeSpec, models_for

TARGETS = ("learned", "idm", "bridge")


def random_plan(rng: random.Random, horizon_s: float) -> tuple[FaultPlan, dict[str, Any]]:
    """Kills and restarts of every process and relay windows, at random times in the
    episode's first ``horizon_s`` seconds (episodes last 2-5 minutes)."""
    actions: list[tuple[float, str, str]] = []
    kills = {t: 0 for t in TARGETS}
    for target in TARGETS:
        t = rng.uniform(2.0, 20.0)
        for _ in range(rng.randint(0, 2)):
            if t > horizon_s:
                break
            actions += [(t, "kill", target), (t + rng.uniform(0.5, 3.0), "start", target)]
            kills[target] += 1
            t += rng.uniform(10.0, 60.0)
    relay = RelayFaults(delay_ms=rng.uniform(50, 200), jitter_ms=50.0,
                        drop=rng.uniform(0.05, 0.3), duplicate=rng.uniform(0.0, 0.3),
                        seed=rng.randrange(1 << 30))
    t, windows = rng.uniform(2.0, 15.0), 0
    while t < horizon_s:
        d = rng.uniform(2.0, 10.0)
        actions += [(t, "toggle", "relay"), (t + d, "toggle", "relay")]
        windows += 1
        t += d + rng.uniform(5.0, 40.0)
    actions.sort()
    info = {"kills": kills, "relay_windows": windows, "delay_ms": round(relay.delay_ms),
            "drop": round(relay.drop, 2), "duplicate": round(relay.duplicate, 2)}
    return FaultPlan("soak", tuple(actions), relay), info


def record_lines(path: Path) -> tuple[int, int]:
    """(lines that parse, lines that do not) of the bridge's records."""
    good = bad = 0
    if not path.exists():
        return 0, 0
    for line in path.read_bytes().splitlines():
        if not line.strip():
            continue
        try:
            json.loads(line)
            good += 1
        except ValueError:
            bad += 1
    return good, bad


def episode(seed: int, rng: random.Random, timeout_s: float) -> dict[str, Any]:
    route = f"random-{seed}"
    spec = EpisodeSpec(config="DS", seed=seed, route=route)
    alone = Episode(EpisodeSpec(config="idm", seed=seed, route=route), models_for(None)).run()
    plan, info = random_plan(rng, 120.0)  # most episodes run longer than 2 minutes
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as wd:
        try:
            r = launch(spec, wd, transport="zenoh", mode="free", faults=plan,
                       timeout_s=timeout_s)
            err = ""
        except Exception as exc:  # reported, never hidden
            r, err = {}, f"{type(exc).__name__}: {exc}"[:300]
        good, bad = record_lines(Path(wd) / "records.jsonl")
    row = r.get("row", {})
    codes, killed = r.get("exit_codes", {}), set(r.get("killed", []))
    crashes = [n for n, c in codes.items() if c not in (0, None) and not (n in killed and c == -9)]
    last = row.get("last_controller")
    collided = bool(row.get("collision"))
    return {
        "seed": seed, "route": route, "wall_s": round(time.monotonic() - t0, 1),
        "error": err, "crashes": len(crashes) + (1 if err else 0), "crashed": ";".join(crashes),
        "completed": row.get("completed"), "collision": collided, "last_controller": last,
        "idm_alone_collision": alone.collision,
        "idm_collision_not_alone": collided and last == "idm" and not alone.collision,
        "steps": row.get("steps"), "time_idm_s": row.get("time_idm_s"),
        "fallback_s": round(r.get("wire", {}).get("fallback_steps", 0) * 0.1, 1),
        "records": good, "records_bad_lines": bad,
        "records_bad_beyond_kills": max(bad - info["kills"]["bridge"], 0),
        **{f"kills_{k}": v for k, v in info["kills"].items()},
        "relay_windows": info["relay_windows"], "delay_ms": info["delay_ms"],
        "drop": info["drop"], "duplicate": info["duplicate"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--first-seed", type=int, default=70000)
    ap.add_argument("--seed", type=int, default=0, help="the fault plans' random seed")
    ap.add_argument("--out", default="docs/results/soak_sim_wire")
    args = ap.parse_args()
    from tqdm import tqdm

    rng = random.Random(args.seed)
    end = time.monotonic() + args.minutes * 60.0
    rows: list[dict[str, Any]] = []
    load0 = os.getloadavg()
    with tqdm(total=round(args.minutes * 60), desc="soak [s]", file=sys.stderr) as bar:
        seed = args.first_seed
        while time.monotonic() < end:
            t = time.monotonic()
            rows.append(episode(seed, rng, timeout_s=900.0))  # the last one runs to its end
            bar.update(round(min(time.monotonic(), end) - t))
            bar.set_postfix_str(f"episodes {len(rows)}, crashes "
                                f"{sum(r['crashes'] for r in rows)}")
            seed += 1
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    total = {
        "minutes": round(sum(r["wall_s"] for r in rows) / 60.0, 1),
        "episodes": len(rows),
        "kills": {k: sum(r[f"kills_{k}"] for r in rows) for k in ("learned", "idm", "bridge")},
        "relay_windows": sum(r["relay_windows"] for r in rows),
        "crashes": sum(r["crashes"] for r in rows),
        "collisions": sum(r["collision"] for r in rows),
        "collisions_idm_in_charge_not_alone": sum(r["idm_collision_not_alone"] for r in rows),
        "completed": sum(bool(r["completed"]) for r in rows),
        "records": sum(r["records"] for r in rows),
        "records_bad_lines": sum(r["records_bad_lines"] for r in rows),
        "records_bad_beyond_kills": sum(r["records_bad_beyond_kills"] for r in rows),
        "loadavg_before": load0, "loadavg_after": os.getloadavg(),
    }
    out.with_suffix(".json").write_text(json.dumps({"total": total, "rows": rows}, indent=1))
    print(json.dumps(total, indent=1))


if __name__ == "__main__":
    main()
