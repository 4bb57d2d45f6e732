"""Speed of the ground truth: batched eigenvalue labels and the full GNC.

Run:  python benchmarks/bench_model.py [--points 100000] [--repeat 3]

Prints microseconds per point for eigenvalue labels of random operating
points, and milliseconds per point for the full generalized Nyquist
criterion on the paper's 18,081-point grid, with the issue's targets.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from cisopt.model import GRID_PRESETS, GridFollowingVSC, eigen_stability, gnc_full


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    n = args.points
    ops = np.column_stack(
        [rng.uniform(100, 200, n), rng.uniform(-20, 20, n), rng.uniform(-20, 20, n)]
    )
    model = GridFollowingVSC()
    print(f"machine: {platform.processor() or platform.machine()}, numpy {np.__version__}")
    t = best_of(lambda: eigen_stability(ops, model=model), args.repeat)
    print(f"eigenvalue labels: {n} random points in {t:.2f} s = "
          f"{1e6 * t / n:.1f} us/point (target <= 20 us/point)")
    grid = GRID_PRESETS["paper-count"].operating_points()
    t = best_of(lambda: gnc_full(grid, model=model), 1)
    print(f"full GNC: {grid.shape[0]} points of the paper grid in {t:.1f} s = "
          f"{1e3 * t / grid.shape[0]:.3f} ms/point (target <= 2 ms/point)")


if __name__ == "__main__":
    main()
