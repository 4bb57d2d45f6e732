"""Wall time of one comparison on each backend, side by side in one run.

Run:  python benchmarks/bench_backends.py [--episodes 4] [--backends serial joblib ray]

Runs the same `compare` (no figures) on each backend, checks that the rows
are identical (apart from the latency column) and prints the wall times and
their ratio to the serial run.
"""

from __future__ import annotations

import argparse
import time

from cisopt.benchmark import CompareConfig, comparable_rows, compare


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--backends", nargs="+", default=["serial", "joblib", "ray"])
    args = ap.parse_args()
    ctrls = ("no-ess", "droop+bisection", "safe-td3-bisection", "safe-td3-nlp", "safe-td3-qp",
             "mpc")
    ref, t_ref = None, None
    print("| backend | wall time (s) | ratio to serial | rows equal to serial |")
    print("|---|---|---|---|")
    for b in args.backends:
        cfg = CompareConfig(controllers=ctrls, episodes=args.episodes, backend=b, figures=False)
        t0 = time.perf_counter()
        res = compare(cfg)
        wall = time.perf_counter() - t0
        rows = comparable_rows(res.rows)
        if ref is None:
            ref, t_ref = rows, wall
        print(f"| {b} | {wall:.1f} | {wall / t_ref:.2f} | {rows == ref} |")


if __name__ == "__main__":
    main()
