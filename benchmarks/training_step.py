"""Where a training step's time goes, and the floor the paper's networks set on this CPU.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/training_step.py [--projector bisection] [--n 300]

Builds the shipped recipe's Safe-TD3 (LayerNorm 400-300 actor and twin
critics, batch 256, prioritized replay), fills the buffer with 2,000
environment steps, then times on one torch thread, side by side in one run:

* one environment step behind the filter (the eigenvalue truth, the guard,
  the DNN2 calls), and the actor's action;
* one gradient update (``SafeTD3.train(1, 256)``: critic step every update,
  actor step every second update, soft updates, priorities);
* one 256 x 400 x 300 matrix product (the measured throughput of the
  largest layer, GFLOP/s);

and prints the floor: the multiply-adds one update needs at the paper's
widths (forward and backward of the critics, the target networks, the
delayed actor step) divided by that throughput, times 40,000 steps.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _median_ms(fn, n: int) -> float:
    fn()
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(t))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--projector", default="bisection")
    ap.add_argument("--n", type=int, default=300, help="timed repetitions of each part")
    args = ap.parse_args()

    import torch as th

    from cisopt.agents import AgentConfig, build_agent, make_training_env

    th.set_num_threads(1)
    cfg = AgentConfig(projector=args.projector, steps=40_000, learning_starts=2_000,
                      region_penalty=1.0)
    env = make_training_env(cfg)
    model = build_agent(cfg, env)
    model.learn(total_timesteps=2_000)  # random actions fill the buffer; no update yet
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)

    def env_step():
        nonlocal obs
        a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            obs, _ = env.reset()

    def act():
        model.predict(obs, deterministic=False)

    def update():
        model.train(gradient_steps=1, batch_size=256)

    x, w = th.randn(256, 400), th.nn.Linear(400, 300)
    with th.no_grad():
        gemm = _median_ms(lambda: w(x), 3 * args.n)
    t_env = _median_ms(env_step, args.n)
    t_act = _median_ms(act, args.n)
    t_upd = _median_ms(update, args.n)

    obs_dim = int(np.prod(env.observation_space.shape))
    act_dim = int(np.prod(env.action_space.shape))
    h1, h2 = cfg.hidden

    def net(n_in, n_out):
        return n_in * h1 + h1 * h2 + h2 * n_out

    b = 256
    actor, critic = b * net(obs_dim, act_dim), b * net(obs_dim + act_dim, 1)
    # critic step: target actor + 2 target critics + 2 critics forward, 2 critics backward (x2)
    # actor step every 2nd update: actor fwd + q1 fwd + q1 input-grad + actor backward (x2)
    macs = actor + 2 * critic + 2 * critic + 4 * critic + (actor + 2 * critic + 2 * actor) / 2
    gflops = 2 * b * 400 * 300 / (gemm * 1e-3) / 1e9
    floor_ms = 2 * macs / (gflops * 1e9) * 1e3
    step = t_env + t_act + t_upd
    print(f"one torch thread, projector {args.projector}, median of {args.n}")
    print(f"  environment step (filter, truth, guard): {t_env:7.2f} ms")
    print(f"  actor action (SB3 predict):             {t_act:7.2f} ms")
    print(f"  gradient update (critic + actor/2):     {t_upd:7.2f} ms")
    print(f"  = one training step:                    {step:7.2f} ms -> 40,000 steps "
          f"{40_000 * step / 6e4:.1f} min")
    print(f"  256x400x300 product: {gemm:.3f} ms = {gflops:.0f} GFLOP/s")
    print(f"  multiply-adds per update at widths {h1}-{h2}, batch {b}: {macs / 1e6:.0f} M -> "
          f"floor {floor_ms:.1f} ms per update, {40_000 * floor_ms / 6e4:.1f} min per 40,000 "
          f"steps for the updates alone (update measured / floor: {t_upd / floor_ms:.2f})")


if __name__ == "__main__":
    main()
