"""Speed of DNN2: probability for a batch of 1 and of 1,000 points, numpy and torch.

Run:  python benchmarks/bench_region.py [--model FILE]

Uses the shipped region model by default. The training time from scan to
saved model is printed by `cisopt train-region` (timings) and recorded in the
model's metadata; this script prints the recorded one too.
"""

from __future__ import annotations

import argparse
import timeit

import numpy as np
import torch

from cisopt.region import StabilityRegion, load_default_region


def per_call(fn, number: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=5)) / number


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model")
    args = ap.parse_args()
    region = StabilityRegion.load(args.model) if args.model else load_default_region()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    ops = np.column_stack([rng.uniform(100, 200, 1000), rng.uniform(-20, 20, 1000),
                           rng.uniform(-20, 20, 1000)])
    net = region.torch_module()
    rows = []
    for n in (1, 1000):
        x = ops[:n]
        xt = torch.as_tensor(x)
        t_np = per_call(lambda x=x: region.probability(x), 2000 if n == 1 else 200)

        def torch_prob(xt=xt):
            with torch.no_grad():
                return torch.sigmoid(net(xt))

        t_torch = per_call(torch_prob, 2000 if n == 1 else 200)
        rows.append((n, t_np, t_torch))
    print("DNN2 probability (one thread)")
    print(f"{'batch':>6} {'numpy':>12} {'torch':>12} {'numpy per point':>16}")
    for n, a, b in rows:
        print(f"{n:>6} {a * 1e6:>10.1f}us {b * 1e6:>10.1f}us {a * 1e6 / n:>14.3f}us")
    t = region.metadata.get("timings", {})
    if t:
        print("recorded training time (scan -> saved model): "
              + ", ".join(f"{k} {v:.1f}" for k, v in t.items()))


if __name__ == "__main__":
    main()
