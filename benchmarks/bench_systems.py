"""Projection benchmark per system preset (issue 7, item 5).

Run:  python benchmarks/bench_systems.py [--n 2000] [--systems paper pq-lcl ...]
                                         [--output docs/bench_systems.json]

For every preset with a shipped region model, the same tentative actions as
``cisopt bench projection`` (seed, action box, vd in [100, 200] V) are
projected by bisection, the NLP and the QP (and, with ``--multistart``, by the
NLP and QP with a second start from the bisection answer). Reported per
method: share in ``S_tau ∩ A_op``, share truly stable (eigenvalues), distance
ratio to the dense polar search on DNN2 (median, max), the share that is not
the nearest safe point (ratio > 1.01), the median latency of projected
actions and its multiple of one DNN2 evaluation (all measured side by side in
one run) and the fallbacks (those caused by a solver failure in brackets).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from cisopt.manifest import build_manifest, write_sidecar
from cisopt.model import SYSTEMS, system_params
from cisopt.projection import bench_projection, rows_to_dicts
from cisopt.region import RegionFileError, load_default_region


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=list(SYSTEMS))
    ap.add_argument("--multistart", action="store_true",
                    help="add nlp and qp rows with a second start from the bisection answer")
    ap.add_argument("--output", help="JSON file of all rows (with a manifest sidecar)")
    args = ap.parse_args()
    print("| system | method | in S∩A_op | truly stable | ratio median | ratio max | not nearest "
          "(ratio > 1.01) | latency of projected actions, median (ms) | ÷ one DNN2 evaluation | "
          "fallbacks (solver) |")
    print("|---" * 10 + "|")
    out = {}
    for name in args.systems:
        try:
            region = load_default_region(system_params(name))
        except RegionFileError as exc:
            print(f"| {name} | (skipped: {exc}) |||||||")
            continue
        rows = bench_projection(n=args.n, seed=args.seed, methods=("bisection", "nlp", "qp"),
                                region=region, multistart=args.multistart, paper=False)
        out[name] = rows_to_dicts(rows)
        for r in rows:
            print(f"| {name} | {r.method} | {100 * r.in_safe_set:.2f} % | "
                  f"{100 * r.truly_stable:.2f} % | {r.ratio_median:.4f} | {r.ratio_max:.3f} | "
                  f"{100 * r.not_nearest:.2f} % | {r.latency_median_us / 1e3:.3f} | "
                  f"{r.latency_dnn2_evals:.1f} | {r.fallbacks} ({r.solver_fallbacks}) |",
                  flush=True)
    if args.output:
        path = Path(args.output)
        path.write_text(json.dumps(out, indent=2) + "\n")
        write_sidecar(path, build_manifest(kind="bench-systems", seed=args.seed, config={
            "n": args.n, "systems": args.systems, "multistart": args.multistart}))
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
