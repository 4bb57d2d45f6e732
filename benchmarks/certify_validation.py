"""What the certificate rests on: the linear model, checked near the boundary by a third truth.

Two tables. **Delay frame, linear model**: on uniform random points of the
operating box, how many change their eigenvalue verdict when the delay
moves from the controller frame (the default, ``VSCParams.delay_frame``) to
the stationary frame, and the median shift of the margin.

**Simulation vs eigenvalues**: for every preset, operating points just inside
and just outside the true stability boundary (``--delta`` A either side along
a ray from the origin of the (id, iq) plane, at random vd) are simulated by
the independent stationary-frame model with an exact transport delay
(:mod:`cisopt.model.timedomain`), with the delay in each frame, and compared
with the linear model's rightmost eigenvalue *in the same frame*: how many
points the two classify alike (the simulation calls a point unstable when its
deviation grows, diverges or leaves the small signal, 1 A) and how far the
simulated growth rate lies from ``max Re(lambda)`` where the response stayed
small; the last row per preset compares the stationary-frame simulation with
the default (controller-frame) model.

    python benchmarks/certify_validation.py [--points 4] [--delta 1.0] [--seconds 4]
        [--uniform 20000] [--seed 0] [--output docs/results/certify_validation.json]

Takes about 2 minutes per preset on one core.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from cisopt.manifest import build_manifest, json_default
from cisopt.model import eigen_stability, system_names, system_params
from cisopt.model.timedomain import DELAY_FRAMES, simulate_stationary


def boundary_points(params, k: int, delta: float, rng: np.random.Generator) -> np.ndarray:
    """``2 k`` points: ``delta`` A inside and outside the boundary along random rays."""
    out = []
    tries = 0
    while len(out) < 2 * k and tries < 50 * k:
        tries += 1
        vd = rng.uniform(110.0, 190.0)
        ang = rng.uniform(0, 2 * np.pi)
        u = np.array([np.cos(ang), np.sin(ang)])
        r = np.linspace(0.0, 20.0, 201)
        ops = np.column_stack([np.full(r.size, vd), r[:, None] * u[None]])
        st = eigen_stability(ops, params).stable
        if not st[0] or st.all():
            continue
        j = int(np.argmin(st))  # first unstable radius
        lo, hi = r[j - 1], r[j]
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if eigen_stability([(vd, *(mid * u))], params).stable[0]:
                lo = mid
            else:
                hi = mid
        rb = 0.5 * (lo + hi)
        if rb - delta <= 0 or rb + delta > 20.0:
            continue
        out += [(vd, *((rb - delta) * u)), (vd, *((rb + delta) * u))]
    return np.array(out)


def main(argv: list[str] | None = None) -> int:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=4, help="boundary points per preset")
    ap.add_argument("--delta", type=float, default=1.0, help="offset either side (A)")
    ap.add_argument("--seconds", type=float, default=4.0, help="simulated time (s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--uniform", type=int, default=20_000,
                    help="uniform points of the delay-frame table")
    ap.add_argument("--systems", nargs="*", default=list(system_names()))
    ap.add_argument("--output", default="docs/results/certify_validation.json")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    rows, frames = [], []
    t0 = time.perf_counter()
    n_uni = args.uniform
    print(f"Delay frame, linear model ({n_uni} uniform points of the box, seed {args.seed}):\n")
    print("| system | stable (controller) | stable (stationary) | verdicts that change | "
          "margin shift, median (1/s) |")
    print("|---|---|---|---|---|")
    for name in args.systems:
        params = system_params(name)
        pts = np.column_stack([rng.uniform(100, 200, n_uni), rng.uniform(-20, 20, (n_uni, 2))])
        mc = eigen_stability(pts, params).margin
        ms = eigen_stability(pts, params.replace(delay_frame="stationary")).margin
        frames.append({"system": name, "stable_controller": float((mc > 0).mean()),
                       "stable_stationary": float((ms > 0).mean()),
                       "changed": float(((mc > 0) != (ms > 0)).mean()),
                       "shift_median": float(np.median(ms - mc))})
        f = frames[-1]
        print(f"| {name} | {100 * f['stable_controller']:.2f} % | "
              f"{100 * f['stable_stationary']:.2f} % | {100 * f['changed']:.2f} % | "
              f"{f['shift_median']:+.3f} |", flush=True)
    print(f"\nSimulation (exact delay) vs eigenvalues, {2 * args.points} points per preset "
          f"{args.delta} A inside/outside the boundary, {args.seconds} s:\n")
    print("| system | simulation | model | same verdict | "
          "growth - max Re(lambda) of the small-signal runs, median / max (1/s) | "
          "max Re(lambda) range (1/s) |")
    print("|---|---|---|---|---|---|")
    for name in args.systems:
        params = system_params(name)
        ops = boundary_points(params, args.points, args.delta, rng)
        lam = {fr: -eigen_stability(ops, params.replace(delay_frame=fr)).margin
               for fr in DELAY_FRAMES}
        sims = {fr: simulate_stationary(ops, params, delay_frame=fr, seconds=args.seconds)
                for fr in DELAY_FRAMES}
        for sim_fr, mod_fr in (("controller", "controller"), ("stationary", "stationary"),
                               ("stationary", "controller")):
            res, lm = sims[sim_fr], lam[mod_fr]
            g = res.growth_rate
            same = res.unstable == (lm > 0)
            # the growth rate measures the linear model only while the response is small
            fin = res.linear
            err = np.abs(g - lm)[fin] if fin.any() else np.array([np.nan])
            rows.append({"system": name, "simulation": sim_fr, "model": mod_fr, "ops": ops,
                         "max_re": lm, "growth": g, "same": same})
            div = f" ({int((~fin).sum())} left the small signal)" if (~fin).any() else ""
            print(f"| {name} | {sim_fr} | {mod_fr} | {int(same.sum())}/{len(ops)}{div} | "
                  f"{np.median(err):.3f} / {err.max():.3f} | "
                  f"{lm.min():+.3f} ... {lm.max():+.3f} |", flush=True)
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    manifest = build_manifest(kind="certify-validation", seed=args.seed,
                              config=vars(args) | {"seconds_wall": time.perf_counter() - t0})
    out.write_text(json.dumps({"manifest": manifest, "delay_frame": frames, "rows": rows},
                              indent=1,
                              default=json_default) + "\n")
    print(f"wrote {out} in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
