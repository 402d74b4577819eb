"""The whole malformed-log corpus of issue 30 through ``replay``: outcomes per format and
mutation, hangs, tracebacks (raised or printed) and silent acceptances of certainly broken
files (tests/can_fuzz.py defines them).

    python benchmarks/fuzz_logs.py [--files 10000] [--seed 0] [--limit-s 20]
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import can_fuzz as cf
from tqdm import tqdm

from rta_sdk.integrations.can.dbc import load_dbc
from rta_sdk.integrations.can.mapping import load_map, resolve, shipped_map
from rta_sdk.integrations.can.replay import replay


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--limit-s", type=float, default=20.0)
    args = ap.parse_args()
    smap = load_map(shipped_map("toyota_speed"))
    db, _ = load_dbc(resolve(smap, smap.dbc.path), strict=smap.dbc.strict)
    by: collections.Counter[tuple[str, str, str]] = collections.Counter()
    examples: dict[tuple[str, str, str], str] = {}
    slowest = (0.0, "")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        for p, case in tqdm(cf.corpus(Path(d), args.files, args.seed), total=args.files,
                            desc="malformed logs", unit="file"):
            t = time.perf_counter()
            o, detail = cf.classify(p, case.kind, args.limit_s,
                                    lambda q: replay(q, smap, db, use_kalman=False))
            dt = time.perf_counter() - t
            if dt > slowest[0]:
                slowest = (dt, f"{case.name}{case.suffix}")
            key = (case.suffix, case.name.split("=")[0], o)
            by[key] += 1
            examples.setdefault(key, detail)
    total: collections.Counter[str] = collections.Counter()
    for (_, _, o), n in by.items():
        total[o] += n
    print(f"# {args.files} malformed logs (seed {args.seed}) in {time.perf_counter() - t0:.0f} s;"
          f" slowest {slowest[0]:.2f} s ({slowest[1]})\n")
    print("| outcome | files |\n|---|---|")
    for o in ("refused", "reported", "clean", "silent", "traceback", "hang"):
        print(f"| {o} | {total.get(o, 0)} |")
    print("\n| format | mutation | refused | reported | clean | silent | traceback | hang |")
    print("|---|---|---|---|---|---|---|---|")
    rows = sorted({(s, m) for s, m, _ in by})
    for s, m in rows:
        cells = [str(by.get((s, m, o), 0)) for o in
                 ("refused", "reported", "clean", "silent", "traceback", "hang")]
        print(f"| {s} | {m} | " + " | ".join(cells) + " |")
    worst = [(k, v) for k, v in examples.items() if k[2] in ("silent", "traceback", "hang")]
    for (s, m, o), v in worst[:20]:
        print(f"\n{o}: {m}{s}: {v}")


if __name__ == "__main__":
    main()
