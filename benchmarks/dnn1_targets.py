"""DNN1 with log-magnitude vs the paper's linear-magnitude targets.

Run:  python benchmarks/dnn1_targets.py [--epochs 20] [--points 5000]

Trains DNN1 on the default `charging` scan with each target type (same seed,
same split) and prints the held-out fit and the agreement of the paper's
labels (GNC on DNN1's impedance) with the eigenvalue truth.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from cisopt.model import eigen_stability, get_grid, run_scan
from cisopt.region import DNN1Config, dnn1_gnc_labels, train_dnn1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, default=DNN1Config().epochs)
    ap.add_argument("--points", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    scan = run_scan(get_grid("charging"), gnc_labels=False)
    rng = np.random.default_rng(args.seed)
    n = args.points
    ops = np.column_stack([rng.uniform(100, 200, n), rng.uniform(-20, 20, n),
                           rng.uniform(-20, 20, n)])
    truth = eigen_stability(ops).stable
    print(f"{'targets':>8} {'|Z| err med':>12} {'|Z| err p95':>12} {'phase med':>10} "
          f"{'phase p95':>10} {'labels agree':>13} {'false-safe':>11} {'train s':>8}")
    for mag in ("log", "linear"):
        cfg = dataclasses.replace(DNN1Config(), magnitude=mag, epochs=args.epochs)
        fit = train_dnn1(scan.ops, scan.freqs, scan.Z, cfg, seed=args.seed)
        lab = dnn1_gnc_labels(fit.net, ops, magnitude=mag)
        m = fit.metrics
        print(f"{mag:>8} {100 * m['mag_rel_err_median']:>11.2f}% "
              f"{100 * m['mag_rel_err_p95']:>11.2f}% {m['phase_err_deg_median']:>9.2f}d "
              f"{m['phase_err_deg_p95']:>9.2f}d {100 * (lab == truth).mean():>12.2f}% "
              f"{100 * (lab & ~truth).mean():>10.2f}% {m['train_seconds']:>8.1f}")


if __name__ == "__main__":
    main()
