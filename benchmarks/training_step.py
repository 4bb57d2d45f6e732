"""Where a training step's time goes, per recipe, and the floor the networks set on this CPU.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/training_step.py [--recipes paper fast]
        [--projector bisection] [--n 300] [--learn 2000]

For each named recipe (:data:`cisopt.agents.RECIPES`: ``paper`` is Table II
with 400-300 networks, batch 256 and an update every step; ``fast`` is
256-256, batch 128, an update every second step), side by side in one run
on one torch thread:

* builds that recipe's Safe-TD3 (LayerNorm actor and twin critics,
  prioritized replay, the region penalty) behind ``--projector`` and fills
  the buffer with 2,000 random environment steps;
* times the parts of a step: one environment step behind the filter (the
  eigenvalue truth, the guard, the DNN2 calls), the actor's action, one
  gradient update (critic step every update, actor step every second
  update, soft updates, priorities);
* times ``--learn`` steps of ``model.learn`` end to end, with the training
  run's callbacks (``cisopt.agents.train.training_callbacks``: the episode
  logger, the soft-update schedule): everything a training step costs,
  SB3's own loop included;
* prints the minutes per 40,000 steps from each, the floor (the
  multiply-adds of one update at the recipe's widths and batch, divided by
  the measured throughput of a 256 x 400 x 300 matrix product) and, last,
  each recipe's end-to-end time as a ratio to the first recipe's.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

STEPS = 40_000


def _median_ms(fn, n: int) -> float:
    fn()
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(t))


def _update_macs(obs_dim: int, act_dim: int, hidden: tuple[int, ...], batch: int) -> float:
    """Multiply-adds of one update: critic step every update, actor step every second."""
    def net(n_in: int, n_out: int) -> int:
        widths = [n_in, *hidden, n_out]
        return sum(a * b for a, b in zip(widths[:-1], widths[1:], strict=True))

    actor, critic = batch * net(obs_dim, act_dim), batch * net(obs_dim + act_dim, 1)
    # critic step: target actor + 2 target critics + 2 critics forward, 2 critics backward (x2)
    # actor step every 2nd update: actor fwd + q1 fwd + q1 input-grad + actor backward (x2)
    return actor + 2 * critic + 2 * critic + 4 * critic + (actor + 2 * critic + 2 * actor) / 2


def measure(recipe: str, projector: str, n: int, learn: int, gflops: float) -> dict:
    """The parts and the end-to-end step of one recipe (ms), and its floor."""
    from cisopt.agents import AgentConfig, build_agent, make_training_env
    from cisopt.agents.train import training_callbacks

    cfg = AgentConfig.from_recipe(recipe, projector=projector, steps=STEPS,
                                  learning_starts=2_000, region_penalty=1.0)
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
        model.train(gradient_steps=1, batch_size=cfg.batch_size)

    t_env = _median_ms(env_step, n)
    t_act = _median_ms(act, n)
    t_upd = _median_ms(update, n)
    _, callbacks = training_callbacks(cfg)  # what train_agent runs with
    t0 = time.perf_counter()
    model.learn(total_timesteps=learn, callback=callbacks, reset_num_timesteps=False)
    t_learn = 1e3 * (time.perf_counter() - t0) / learn
    obs_dim = int(np.prod(env.observation_space.shape))
    act_dim = int(np.prod(env.action_space.shape))
    macs = _update_macs(obs_dim, act_dim, cfg.hidden, cfg.batch_size)
    return {"recipe": recipe, "cfg": cfg, "env": t_env, "act": t_act, "update": t_upd,
            "parts": t_env + t_act + t_upd / cfg.train_freq, "learn": t_learn,
            "macs": macs, "floor": 2 * macs / (gflops * 1e9) * 1e3}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recipes", nargs="+", default=["paper", "fast"])
    ap.add_argument("--projector", default="bisection")
    ap.add_argument("--n", type=int, default=300, help="timed repetitions of each part")
    ap.add_argument("--learn", type=int, default=2_000,
                    help="steps of model.learn timed end to end after the parts")
    args = ap.parse_args()

    import torch as th

    th.set_num_threads(1)
    x, w = th.randn(256, 400), th.nn.Linear(400, 300)
    with th.no_grad():
        gemm = _median_ms(lambda: w(x), 3 * args.n)
    gflops = 2 * 256 * 400 * 300 / (gemm * 1e-3) / 1e9
    rows = [measure(r, args.projector, args.n, args.learn, gflops) for r in args.recipes]
    print(f"one torch thread, projector {args.projector}, median of {args.n}; "
          f"256x400x300 product {gemm:.3f} ms = {gflops:.0f} GFLOP/s")
    for r in rows:
        c = r["cfg"]
        widths = "-".join(str(h) for h in c.hidden)
        print(f"recipe {r['recipe']}: widths {widths}, batch {c.batch_size}, an update every "
              f"{c.train_freq} step(s), learning rate {c.learning_rate:g}")
        print(f"  environment step (filter, truth, guard): {r['env']:7.2f} ms")
        print(f"  actor action (SB3 predict):             {r['act']:7.2f} ms")
        print(f"  gradient update (critic + actor/2):     {r['update']:7.2f} ms "
              f"(floor {r['floor']:.2f} ms: {r['macs'] / 1e6:.0f} M multiply-adds; "
              f"measured / floor {r['update'] / r['floor']:.2f})")
        print(f"  parts per step (update / {c.train_freq}):           {r['parts']:7.2f} ms -> "
              f"{STEPS:,} steps {STEPS * r['parts'] / 6e4:.1f} min")
        print(f"  model.learn end to end ({args.learn} steps):  {r['learn']:7.2f} ms -> "
              f"{STEPS:,} steps {STEPS * r['learn'] / 6e4:.1f} min")
    base = rows[0]
    for r in rows[1:]:
        print(f"recipe {r['recipe']} / recipe {base['recipe']}, end to end: "
              f"{r['learn'] / base['learn']:.2f}")


if __name__ == "__main__":
    main()
