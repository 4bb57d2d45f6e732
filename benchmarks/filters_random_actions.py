"""Filters under a moving grid, driven by uniform random actions (harsher than any agent).

    python benchmarks/filters_random_actions.py [--episodes 40] [--seed 500]

For each grid knowledge (robust, adaptive, informed, and nominal / margin for
contrast) and each non-nominal scenario: executed steps, truly unstable steps
(eigenvalues of the TRUE grid of the step), PCC-voltage collapses and the
smallest true margin. Uniform random actions in the action box, seeded.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from cisopt.envs import ESSFrequencyEnv, make_filter


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=500)
    args = ap.parse_args()
    print("| knowledge | scenario | steps | truly unstable | collapses | min true margin (1/s) |")
    print("|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    for knowledge in ("nominal", "margin", "robust", "adaptive", "informed"):
        for scenario in ("uncertain-grid", "line-trip", "drift"):
            f = make_filter(ESSFrequencyEnv(scenario=scenario), "bisection", knowledge=knowledge)
            rng = np.random.default_rng(args.seed)
            n = unstable = collapses = 0
            low = math.inf
            for ep in range(args.episodes):
                f.reset(seed=args.seed + ep)
                for _ in range(50):
                    a = rng.uniform(-1.0, 1.0, 2).astype(np.float32)
                    _, _, term, trunc, info = f.step(a)
                    n += 1
                    unstable += not info["truly_stable"]
                    collapses += info["violations"]["voltage_collapse"]
                    low = min(low, info["true_margin"])
                    if term or trunc:
                        break
            print(f"| {knowledge} | {scenario} | {n} | {unstable} | {collapses} | {low:.4f} |")
    last = args.seed + args.episodes - 1
    print(f"\n{args.episodes} episodes per cell, seeds {args.seed}-{last}; "
          f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
