"""What one NLP solver call costs before any DNN2 work (issue 16, the nlp latency target).

Run:  python benchmarks/nlp_floor.py [--calls 300]

The smallest problem of the `nlp` projector's shape - two variables, a
quadratic objective ``|x - p|^2`` and one nonlinear constraint ``|x|^2 <= 1``
(no network) - solved repeatedly through CasADi, side by side in one run:

* IPOPT (the `nlp` projector's solver, with its print options), also cut off
  after 0 and 1 iterations: its fixed cost per call, and that of the one
  iteration the `nlp` projector's call takes from its KKT warm start;
* CasADi's own ``sqpmethod`` with its ``qrqp`` QP solver (for comparison).

It prints the median wall time per call, IPOPT's iterations, and the
ratio to the `nlp` target of issue 16 (1 ms per projected action) and to one
numpy DNN2 evaluation of one point measured in the same run. The IPOPT
figure is a floor for any projector that calls IPOPT once per action: the
`nlp` projector does (from the search's local solution, warm-started), so
its latency cannot fall below it.
"""

from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np

from cisopt.projection.bench import dnn2_cost
from cisopt.region import load_default_region

TARGET_US = 1000.0


def _per_call(solver, calls: int) -> tuple[float, int, bool]:
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        out = solver(x0=[0.1, 0.1], p=[1.0, 2.0], lbg=-np.inf, ubg=1.0)
        times.append(time.perf_counter() - t0)
    st = solver.stats()
    x = np.asarray(out["x"], dtype=float).ravel()
    right = bool(np.allclose(x, np.array([1.0, 2.0]) / np.sqrt(5.0), atol=1e-6))
    return 1e6 * float(np.median(times)), int(st.get("iter_count", -1)), right


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=300, help="solver calls per row (default 300)")
    args = ap.parse_args()
    x, p = ca.MX.sym("x", 2), ca.MX.sym("p", 2)
    prob = {"x": x, "p": p, "f": ca.sumsqr(x - p), "g": ca.sumsqr(x)}
    quiet = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False}
    solvers = {
        "IPOPT": ca.nlpsol("floor_ipopt", "ipopt", prob, quiet),
        # what one call costs before its first iteration, and with the one iteration the
        # nlp projector's call takes from the search's KKT point
        "IPOPT, max_iter 0 (set-up and return)": ca.nlpsol(
            "floor_ipopt0", "ipopt", prob, {**quiet, "ipopt.max_iter": 0}),
        "IPOPT, max_iter 1": ca.nlpsol("floor_ipopt1", "ipopt", prob,
                                       {**quiet, "ipopt.max_iter": 1}),
        "sqpmethod + qrqp": ca.nlpsol("floor_sqp", "sqpmethod", prob, {
            "qpsol": "qrqp", "print_time": False, "print_header": False,
            "print_iteration": False, "print_status": False,
            "qpsol_options": {"print_iter": False, "print_header": False,
                              "print_info": False, "error_on_fail": False}}),
    }
    cost = dnn2_cost(load_default_region())
    print(f"one numpy DNN2 evaluation (one point): {cost.single_us:.1f} µs")
    print("| solver | per call, median (µs) | iterations | × one DNN2 evaluation "
          "| ÷ the nlp target (1 ms) | right answer |")
    print("|---|---|---|---|---|---|")
    for name, solver in solvers.items():
        us, iters, right = _per_call(solver, args.calls)
        print(f"| {name} | {us:.0f} | {iters} | {us / cost.single_us:.0f} | "
              f"{us / TARGET_US:.2f} | "
              f"{'cut off' if 'max_iter' in name else ('yes' if right else 'NO')} |")


if __name__ == "__main__":
    main()
