"""Solver fallbacks of `nlp` and `qp` per preset (issue 16, item 5).

Run:  python benchmarks/solver_fallbacks.py [--n 10000] [--systems paper dc-link ...]

On the tentative actions of ``cisopt bench projection`` (seed, action box,
vd in [100, 200] V), one action per call, every preset with a shipped
region: the number of actions whose status is ``fallback`` or
``infeasible``, and of those the ones whose reason names a solver failure
(IPOPT, OSQP, a raised solver), with the distinct reasons.
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

from cisopt.model import SYSTEMS, system_params
from cisopt.projection import Status, is_solver_failure, make_projector
from cisopt.region import load_default_region


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=list(SYSTEMS))
    ap.add_argument("--methods", nargs="+", default=["nlp", "qp"])
    args = ap.parse_args()
    print("| system | method | actions | fallback | infeasible | of them a solver failure |")
    print("|---|---|---|---|---|---|")
    for name in args.systems:
        region = load_default_region(system_params(name))
        for method in args.methods:
            p = make_projector(method, region=region)
            lim = p.limits
            rng = np.random.default_rng(args.seed)
            vd = rng.uniform(lim.v_min, lim.v_max, args.n)
            actions = rng.uniform(-1.0, 1.0, (args.n, 2)) * [lim.p_max, lim.q_max]
            n_fb = n_inf = n_solver = 0
            reasons: Counter[str] = Counter()
            for j in range(args.n):
                r = p.project(actions[j : j + 1], float(vd[j]))
                st = r.status[0]
                if st in (Status.FALLBACK, Status.INFEASIBLE):
                    n_fb += st == Status.FALLBACK
                    n_inf += st == Status.INFEASIBLE
                    why = r.reason[0]
                    reasons[why[:100]] += 1
                    n_solver += is_solver_failure(why)
            print(f"| {name} | {method} | {args.n} | {n_fb} | {n_inf} | {n_solver} |", flush=True)
            for why, k in reasons.most_common(5):
                print(f"|  |  |  |  |  | {k} × {why} |")


if __name__ == "__main__":
    main()
