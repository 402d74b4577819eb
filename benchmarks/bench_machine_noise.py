"""How often this machine stalls a busy Python loop: the floor under every p99 here.

python benchmarks/bench_machine_noise.py [--seconds 5]
"""

from __future__ import annotations

import argparse
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0)
    a = ap.parse_args()
    t = time.perf_counter()
    end = t + a.seconds
    gaps = []
    last = t
    while last < end:
        now = time.perf_counter()
        if now - last > 0.001:
            gaps.append((now - last) * 1e3)
        last = now
    gaps.sort()
    print(
        f"{len(gaps)} stalls > 1 ms in {a.seconds:g} s of a busy loop; "
        f"longest: {', '.join(f'{g:.1f}' for g in gaps[-5:])} ms"
    )


if __name__ == "__main__":
    main()
