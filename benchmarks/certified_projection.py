"""The cost of certified projection, measured side by side in one run.

For ``--n`` uniform tentative actions at uniform measured vd (the
``cisopt bench projection`` draw), one action per call:

* the median latency of a whole ``project`` call for ``none`` (the machinery
  alone), ``bisection`` (S_tau) and ``certified``, over the actions each
  one moved;
* the median time of the certified projection itself: the rectangles at the
  measured vd and the exact nearest point of their union (A_op included);
* the ratios, and how many executed points are truly unstable (eigenvalues).

    python benchmarks/certified_projection.py [--n 2000] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cisopt.model import eigen_stability
from cisopt.projection import Status, make_projector


def main(argv: list[str] | None = None) -> int:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    projs = {m: make_projector(m) for m in ("none", "bisection", "certified")}
    lim = projs["none"].limits
    vd = rng.uniform(lim.v_min, lim.v_max, args.n)
    a = rng.uniform(-1.0, 1.0, (args.n, 2)) * [lim.p_max, lim.q_max]
    med = {}
    for name, p in projs.items():
        lat, moved, ops = np.empty(args.n), np.zeros(args.n, bool), np.empty((args.n, 3))
        for k in range(args.n):
            t0 = time.perf_counter()
            r = p.project(a[k:k + 1], vd[k])
            lat[k] = time.perf_counter() - t0
            moved[k] = r.status[0] != Status.UNCHANGED
            ops[k] = r.op[0]
        sel = moved if moved.any() else np.ones(args.n, bool)
        med[name] = float(np.median(lat[sel]) * 1e6)
        bad = int((~eigen_stability(ops[sel]).stable).sum()) if name != "none" else None
        print(f"{name:10s} median latency of moved actions {med[name]:8.1f} us "
              f"({int(moved.sum())} moved)" + ("" if bad is None else
                                                 f", truly unstable executed: {bad}"))
    cert = projs["certified"]
    b = cert.bounds(vd, None).shrunk(cert.current_margin)
    hook = np.empty(args.n)
    for k in range(args.n):
        t0 = time.perf_counter()
        cert._nearest(a[k] / vd[k], b[k])
        hook[k] = time.perf_counter() - t0
    h = float(np.median(hook) * 1e6)
    print(f"certified nearest point alone (rectangles at vd + exact nearest): {h:.1f} us median")
    print(f"ratios: certified / bisection {med['certified'] / med['bisection']:.3f}, "
          f"certified / none {med['certified'] / med['none']:.2f}, "
          f"nearest point / none {h / med['none']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
