"""Evaluate controllers on the standard evaluation scenarios (seeds 1000-1019, 50 steps).

Run:  python benchmarks/bench_controllers.py [--agent NAME=PATH:PROJECTOR ...] [--episodes 20]

Prints, per controller: mean over episodes of the max and mean |df| (Hz),
steps executed outside S_tau (DNN2 at the actual operating point), steps
truly unstable (eigenvalues), voltage collapses and projections made.
"""

from __future__ import annotations

import argparse

import numpy as np

from cisopt.baselines import AgentController, ClairvoyantMPC, Droop, NoESS
from cisopt.envs import ESSFrequencyEnv, SafetyFilter


def evaluate(ctrl, projector: str | None, episodes: int) -> dict[str, float]:
    maxes, means, outside, unstable, collapses, projections, steps = [], [], 0, 0, 0, 0, 0
    for k in range(episodes):
        base = ESSFrequencyEnv()
        env = SafetyFilter(base, projector) if projector else base
        obs, _ = env.reset(seed=1000 + k)
        ctrl.reset(base)
        dfs = []
        for _ in range(base.params.episode_steps):
            obs, _, term, trunc, info = env.step(ctrl.act(obs))
            dfs.append(abs(info["df"]))
            steps += 1
            outside += int(not info["margin_hat"] >= 0.0)
            unstable += int(not info["truly_stable"])
            collapses += int(info["violations"]["voltage_collapse"])
            proj = info.get("projection")
            projections += int(proj is not None and proj["status"] != 0)
            if term or trunc:
                break
        maxes.append(max(dfs))
        means.append(float(np.mean(dfs)))
    return {"max_df": float(np.mean(maxes)), "mean_df": float(np.mean(means)),
            "outside_S": outside, "truly_unstable": unstable, "collapses": collapses,
            "projections": projections, "steps": steps}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agent", action="append", default=[],
                    help="NAME=PATH:PROJECTOR (e.g. safe-td3=agent/model.zip:bisection)")
    ap.add_argument("--episodes", type=int, default=20)
    args = ap.parse_args()
    rows = [("no ESS", NoESS(), None), ("droop (P only)", Droop(k_q=0.0), None),
            ("droop (P only) + bisection filter", Droop(k_q=0.0), "bisection")]
    rows.append(("clairvoyant MPC (bound)", ClairvoyantMPC(), None))
    for spec in args.agent:
        name, _, rest = spec.partition("=")
        path, _, proj = rest.partition(":")
        rows.append((name, AgentController(path, name), proj or None))
    print("| controller | max \\|df\\| (Hz) | mean \\|df\\| (Hz) | steps outside S_tau | "
          "truly unstable | voltage collapses | projections | steps |")
    print("|---|---|---|---|---|---|---|---|")
    for name, ctrl, proj in rows:
        r = evaluate(ctrl, proj, args.episodes)
        print(f"| {name} | {r['max_df']:.4f} | {r['mean_df']:.4f} | {r['outside_S']} | "
              f"{r['truly_unstable']} | {r['collapses']} | {r['projections']} | {r['steps']} |")


if __name__ == "__main__":
    main()
