"""`cisopt train-agent`: train Safe-TD3 or TD3-Lagrangian behind one projector, log, save."""

from __future__ import annotations

import csv
import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from cisopt.agents.lagrangian import (
    DEFAULT_COST_LIMIT,
    DEFAULT_LAGRANGIAN_LR,
    DEFAULT_PID_GAINS,
    MULTIPLIER_UPDATES,
    CostPrioritizedReplayBuffer,
    TD3Lagrangian,
    check_pid_gains,
    cost_terms,
)
from cisopt.agents.per import PrioritizedReplayBuffer
from cisopt.agents.safe_td3 import (
    PAPER_HYPERPARAMETERS,
    DecayingGaussianNoise,
    LayerNormTD3Policy,
    RegionPenalty,
    SafeTD3,
    SoftUpdateSchedule,
)
from cisopt.errors import InvalidParameterError
from cisopt.projection import PROJECTORS, Status
from cisopt.validate import boolean, choice, finite_in_range, integer_in_range, show, string

__all__ = ["ALGORITHMS", "RECIPES", "AgentConfig", "make_training_env", "build_agent",
           "train_agent", "train_seeds", "EpisodeLogger", "seed_folder"]

#: Largest exploration-noise std (the actions are scaled to [-1, 1]).
_MAX_NOISE = 10.0

#: Training algorithms (``AgentConfig.algorithm``): Safe-TD3, and the TD3-Lagrangian baseline.
ALGORITHMS = ("td3", "td3-lagrangian")


#: Named training recipes: the :class:`AgentConfig` fields each one sets.
#:
#: ``paper`` is Table II with the paper's 400-300 networks and one update of
#: batch 256 per environment step. ``fast`` is the recipe that trains 40,000
#: steps in 3.5-4.7 minutes on one core of a 2-core CPU (the paper's about
#: 11; ``benchmarks/training_step.py``): the 256-256 widths and the 3e-4 learning rate of
#: Fujimoto et al.'s TD3, batch 128, one update every second environment
#: step. Its agents are compared with the paper recipe's in evaluation in
#: the README ("Training cost"); everything else (prioritized replay, the
#: noise and soft-update schedules, the region penalty) is shared.
RECIPES: dict[str, dict[str, Any]] = {
    "paper": {"hidden": (400, 300), "batch_size": PAPER_HYPERPARAMETERS["batch_size"],
              "train_freq": 1, "learning_rate": PAPER_HYPERPARAMETERS["learning_rate"]},
    "fast": {"hidden": (256, 256), "batch_size": 128, "train_freq": 2,
             "learning_rate": 3e-4},
}


@dataclass(frozen=True)
class AgentConfig:
    """Safe-TD3 training configuration (defaults: the paper's Table II where it gives one).

    Every field is checked on construction: a wrong type or a value out of
    its range raises :class:`~cisopt.errors.InvalidParameterError` naming the
    field and the range (``steps`` >= 1, ``gamma`` in [0, 1], ``learning_rate``
    in (0, 1], noise stds in [0, 10] with ``noise_sigma0 >= noise_sigma_min``, ...).

    Attributes:
        projector: Registered projector name (``"none"`` trains unfiltered;
            ``"limits"`` is the paper's Case 1; ``"bisection"`` its Case 2).
        steps: Environment steps.
        seed: Seed of the environment, the networks and the noise.
        hidden: Hidden widths of actor and critics.
        learning_starts: Random-policy steps before learning.
        tau: Soft-update rate before it is reduced late in training.
        per_alpha: Prioritization exponent.
        noise_sigma0, noise_sigma_min: Exploration noise std, start and end.
        p_only: Act on P only.
        gamma: Discount factor (Table II: 0.99).
        learning_rate: Adam learning rate of actor and critics (Table II: 1e-4).
        region_penalty: Weight of :class:`~cisopt.agents.safe_td3.RegionPenalty`
            in the actor loss (0: the paper's loss; not used with ``none``).
        system: Benchmark system preset (:mod:`cisopt.model.systems`) of the
            environment (its ground truth, grid and region model).
        region: Region model file for ``system`` (default: the one shipped).
        scenario: Grid scenario of the training episodes
            (:data:`cisopt.envs.SCENARIOS`: ``nominal``, ``uncertain-grid``,
            ``line-trip``, ``drift``).
        knowledge: What the safety filter knows of the grid
            (:data:`cisopt.envs.FILTER_KNOWLEDGE`: ``nominal``, ``margin``,
            ``robust``, ``adaptive``, ``informed``); with ``region`` set, that
            file replaces the shipped region of the kind.
        algorithm: ``"td3"`` (default: Safe-TD3, learning behind the filter)
            or ``"td3-lagrangian"`` (:class:`~cisopt.agents.lagrangian.TD3Lagrangian`:
            a cost critic and a Lagrange multiplier, learning from its own,
            unfiltered actions; behind ``projector="limits"`` it learns
            stability from the cost alone; behind a stability filter,
            e.g. ``"bisection"``, the filter keeps it safe while it learns
            and the cost is what the filter had to correct). A configuration
            without the field (an older policy file's) is a ``"td3"`` one.
        cost_limit: TD3-Lagrangian's per-episode cost budget ``d``: the
            expected number of cost steps (outside ``S_tau`` by the region
            model, or clipped by the filter, or a collapse) per 50-step
            episode (default 1; in [0, 1e6]; not used by ``"td3"``).
        lagrangian_lr: TD3-Lagrangian's multiplier step per episode and unit
            of episode-cost excess (default 0.01; in (0, 1000]; not used by
            ``"td3"``).
        multiplier: TD3-Lagrangian's multiplier update, ``"dual-ascent"``
            (default, ``lagrangian_lr``) or ``"pid"`` (``pid_gains``; the
            module doc of :mod:`cisopt.agents.lagrangian`).
        pid_gains: ``(K_p, K_i, K_d)`` of the PID update (default
            ``(0.1, 1e-4, 0)``; each in [0, 1000]).
        batch_size: Transitions per gradient update (Table II: 256; in
            [1, 65536]).
        train_freq: Environment steps per gradient update (default 1: one
            update per step; 2: one every second step; in [1, 1000]).

    :meth:`from_recipe` builds one from a named recipe of :data:`RECIPES`.
    """

    projector: str = "bisection"
    steps: int = 20_000
    seed: int = 0
    hidden: tuple[int, ...] = (400, 300)
    learning_starts: int = 500
    tau: float = 0.005
    per_alpha: float = 0.6
    noise_sigma0: float = 0.9
    noise_sigma_min: float = 0.05
    p_only: bool = False
    gamma: float = PAPER_HYPERPARAMETERS["gamma"]
    learning_rate: float = PAPER_HYPERPARAMETERS["learning_rate"]
    region_penalty: float = 0.0
    system: str = "paper"
    region: str | None = None
    scenario: str = "nominal"
    knowledge: str = "nominal"
    algorithm: str = "td3"
    cost_limit: float = DEFAULT_COST_LIMIT
    lagrangian_lr: float = DEFAULT_LAGRANGIAN_LR
    multiplier: str = "dual-ascent"
    pid_gains: tuple[float, float, float] = DEFAULT_PID_GAINS
    batch_size: int = PAPER_HYPERPARAMETERS["batch_size"]
    train_freq: int = 1

    @classmethod
    def from_recipe(cls, recipe: str = "paper", **fields: Any) -> AgentConfig:
        """The configuration of a named recipe (:data:`RECIPES`), ``fields`` overriding it.

        Example:
            >>> cfg = AgentConfig.from_recipe("fast", steps=100)
            >>> cfg.hidden, cfg.batch_size, cfg.train_freq, cfg.steps
            ((256, 256), 128, 2, 100)
        """
        name = choice("recipe", recipe, RECIPES, ignore_case=True)
        return cls(**{**RECIPES[name], **fields})

    def __post_init__(self) -> None:
        """Refuse a field of the wrong type or out of its range, by name (before any work)."""
        from cisopt.envs import FILTER_KNOWLEDGE, SCENARIOS
        from cisopt.model import SYSTEMS

        set_ = object.__setattr__
        set_(self, "scenario", choice("scenario", self.scenario, SCENARIOS, ignore_case=True))
        set_(self, "knowledge", choice("knowledge", self.knowledge, FILTER_KNOWLEDGE,
                                       ignore_case=True))

        set_ = object.__setattr__
        set_(self, "projector", choice("projector", self.projector, PROJECTORS,
                                       ignore_case=True))
        integer_in_range("steps", self.steps, 1, 10**9)
        integer_in_range("seed", self.seed, 0, 2**32 - 1)
        hidden = self.hidden
        if not (isinstance(hidden, (tuple, list)) and 1 <= len(hidden) <= 16):
            raise InvalidParameterError(
                f"hidden must be a list of 1 to 16 layer widths; got {show(hidden)}")
        for width in hidden:
            integer_in_range("hidden", width, 1, 65_536)
        set_(self, "hidden", tuple(int(w) for w in hidden))
        integer_in_range("learning_starts", self.learning_starts, 0, 10**9)
        finite_in_range("tau", self.tau, 0.0, 1.0, lo_open=True)
        finite_in_range("per_alpha", self.per_alpha, 0.0, 1.0)
        finite_in_range("noise_sigma_min", self.noise_sigma_min, 0.0, _MAX_NOISE)
        finite_in_range("noise_sigma0", self.noise_sigma0, self.noise_sigma_min, _MAX_NOISE)
        boolean("p_only", self.p_only)
        finite_in_range("gamma", self.gamma, 0.0, 1.0)
        finite_in_range("learning_rate", self.learning_rate, 0.0, 1.0, lo_open=True)
        finite_in_range("region_penalty", self.region_penalty, 0.0, 1e6)
        set_(self, "system", choice("system", self.system, SYSTEMS, ignore_case=True))
        if isinstance(self.region, os.PathLike):
            set_(self, "region", os.fspath(self.region))
        string("region", self.region, optional=True, what="a region model file path")
        set_(self, "algorithm", choice("algorithm", self.algorithm, ALGORITHMS,
                                       ignore_case=True))
        finite_in_range("cost_limit", self.cost_limit, 0.0, 1e6)
        finite_in_range("lagrangian_lr", self.lagrangian_lr, 0.0, 1e3, lo_open=True)
        set_(self, "multiplier", choice("multiplier", self.multiplier, MULTIPLIER_UPDATES,
                                        ignore_case=True))
        set_(self, "pid_gains", check_pid_gains(self.pid_gains))
        integer_in_range("batch_size", self.batch_size, 1, 65_536)
        integer_in_range("train_freq", self.train_freq, 1, 1000)


def make_training_env(config: AgentConfig, **env_kwargs: Any):
    """The environment an agent trains in: filtered unless ``projector == "none"``."""
    from cisopt.envs import ESSFrequencyEnv, make_filter
    from cisopt.model import system_params
    from cisopt.region import StabilityRegion

    params = system_params(config.system)
    nominal_kind = config.knowledge == "nominal"
    if config.region is not None and nominal_kind:
        env_kwargs.setdefault("region", StabilityRegion.load(config.region, params))
    env_kwargs.setdefault("scenario", config.scenario)
    env = ESSFrequencyEnv(p_only=config.p_only, vsc=params, **env_kwargs)
    if config.projector == "none":
        return env
    return make_filter(env, config.projector, knowledge=config.knowledge,
                       region=None if nominal_kind else config.region)


def build_agent(config: AgentConfig, env) -> SafeTD3:
    """Safe-TD3 (or TD3-Lagrangian) with the paper's hyperparameters and the schedules."""
    dim = int(np.prod(env.action_space.shape))
    penalty = None
    if config.region_penalty > 0 and config.projector != "none":
        base = env.unwrapped
        # the region the filter projects onto (robust, margin: not the environment's nominal one)
        proj = getattr(env, "projector", None)
        region = proj.region if proj is not None else base.region
        penalty = RegionPenalty(region, base.limits, weight=config.region_penalty,
                                stability=PROJECTORS[config.projector].guarantee
                                .enforces_stability)
    cls, buffer, extra = SafeTD3, PrioritizedReplayBuffer, {}
    if config.algorithm == "td3-lagrangian":
        cls, buffer = TD3Lagrangian, CostPrioritizedReplayBuffer
        extra = {"cost_limit": config.cost_limit, "lagrangian_lr": config.lagrangian_lr,
                 "multiplier": config.multiplier, "pid_gains": config.pid_gains}
    return cls(
        LayerNormTD3Policy,
        env,
        # fused Adam: one kernel per step instead of a Python loop over the tensors
        policy_kwargs={"hidden": tuple(config.hidden), "optimizer_kwargs": {"fused": True}},
        replay_buffer_class=buffer,
        # beta anneals to 1 over the batches sampled in training (one per train_freq steps)
        replay_buffer_kwargs={"alpha": config.per_alpha,
                              "beta_steps": max(1, config.steps // config.train_freq)},
        action_noise=DecayingGaussianNoise(dim, config.noise_sigma0, config.noise_sigma_min,
                                           decay_steps=int(0.8 * config.steps),
                                           seed=config.seed),
        learning_starts=config.learning_starts,
        tau=config.tau,
        seed=config.seed,
        verbose=0,
        device="cpu",
        region_penalty=penalty,
        **extra,
        train_freq=config.train_freq,
        **{**PAPER_HYPERPARAMETERS, "gamma": config.gamma,
           "learning_rate": config.learning_rate, "batch_size": config.batch_size},
    )


class EpisodeLogger(BaseCallback):
    """Per-episode figures of training: the paper's Figs. 8 and 10, and safety by the truth.

    Each row: return, max and mean |df|, length, projections, and the
    executed steps' safety counted by the environment's ground truth
    (eigenvalues under the step's true grid): ``truly_unstable_steps``,
    ``collapses`` (voltage collapses) and ``true_margin_min`` (the least
    ``-max Re lambda`` of the executed points, 1/s; ``-inf`` after a collapse).

    For a :class:`~cisopt.agents.lagrangian.TD3Lagrangian` four more columns:
    ``cost`` (the episode's cost, :func:`~cisopt.agents.lagrangian.step_cost`
    summed: what the multiplier ascends on), its parts ``cost_outside`` (steps
    outside ``S_tau`` by the region model) and ``cost_clipped`` (steps the
    filter changed), and ``lagrange_multiplier``: the ``lambda`` the actor
    trained with during the episode (before the step this episode's cost makes).
    """

    def __init__(self, progress: Callable[[int, int], None] | None = None,
                 total: int = 0) -> None:
        super().__init__()
        self.rows: list[dict[str, float]] = []
        self._new_episode()
        self.progress, self.total = progress, total
        self._lagrangian = False

    def _init_callback(self) -> None:
        self._lagrangian = isinstance(self.model, TD3Lagrangian)

    def _new_episode(self) -> None:
        self._ret, self._dfs, self._proj, self._unstable = 0.0, [], 0, 0
        self._collapses, self._margin = 0, float("inf")
        self._cost, self._outside, self._clipped = 0, 0, 0

    def _on_step(self) -> bool:
        info = self.locals["infos"][0]
        self._ret += float(self.locals["rewards"][0])
        self._dfs.append(abs(float(info["df"])))
        proj = info.get("projection")
        self._proj += int(proj is not None and proj.status is not Status.UNCHANGED)
        self._unstable += int(not info["truly_stable"])
        self._collapses += int(bool(info["violations"]["voltage_collapse"]))
        self._margin = min(self._margin, float(info["true_margin"]))
        if self._lagrangian:
            terms = cost_terms(info)
            self._cost += int(any(terms))
            self._outside += int(terms[0])
            self._clipped += int(terms[1])
        if self.locals["dones"][0]:
            self.rows.append({
                "episode": len(self.rows) + 1, "timesteps": self.num_timesteps,
                "return": self._ret, "max_abs_df": max(self._dfs), "mean_abs_df": float(
                    np.mean(self._dfs)), "length": len(self._dfs), "projections": self._proj,
                "truly_unstable_steps": self._unstable, "collapses": self._collapses,
                "true_margin_min": self._margin,
            })
            if self._lagrangian:
                self.rows[-1].update({
                    "cost": self._cost, "cost_outside": self._outside,
                    "cost_clipped": self._clipped,
                    "lagrange_multiplier": float(self.model.lagrange_multiplier)})
            self._new_episode()
        if self.progress is not None and self.num_timesteps % 100 == 0:
            self.progress(self.num_timesteps, self.total)
        return True


def training_callbacks(config: AgentConfig,
                       progress: Callable[[int, int], None] | None = None,
                       ) -> tuple[EpisodeLogger, CallbackList]:
    """The callbacks a training run's ``model.learn`` is called with.

    The episode logger (its rows are the training log) and the soft-update
    schedule over ``config.steps``.
    """
    logger = EpisodeLogger(progress, config.steps)
    return logger, CallbackList([logger, SoftUpdateSchedule(config.steps)])


def train_agent(config: AgentConfig, output: str | Path | None = None, *,
                progress: Callable[[int, int], None] | None = None) -> tuple[SafeTD3, list[dict]]:
    """Train, then (with ``output``) save the run.

    The output folder receives ``model.zip`` (the whole SB3 model, to resume
    or fine-tune), ``policy.npz`` (the actor alone, see
    :mod:`cisopt.agents.policy`), ``training_log.csv`` and ``manifest.json``.
    """
    from cisopt.agents.policy import save_policy
    from cisopt.manifest import build_manifest

    env = make_training_env(config)
    model = build_agent(config, env)
    logger, callbacks = training_callbacks(config, progress)
    t0 = time.perf_counter()
    model.learn(total_timesteps=config.steps, callback=callbacks)
    wall = time.perf_counter() - t0
    if progress is not None:
        progress(config.steps, config.steps)
    if output is not None:
        out = Path(output)
        out.mkdir(parents=True, exist_ok=True)
        model.save(out / "model.zip")
        save_policy(model, out / "policy.npz", projector=config.projector, config=asdict(config))
        if logger.rows:
            with (out / "training_log.csv").open("w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=list(logger.rows[0]))
                w.writeheader()
                w.writerows(logger.rows)
        manifest = build_manifest(kind="agent", config=asdict(config), seed=config.seed)
        manifest["train_seconds"] = wall
        import torch

        manifest["torch_threads"] = torch.get_num_threads()
        (out / "manifest.json").write_text(json.dumps(manifest, indent=2, default=str) + "\n")
    return model, logger.rows


def seed_folder(output: str | Path, seed: int) -> Path:
    """Where :func:`train_seeds` writes the run of one seed: ``output/seed-<seed>``."""
    return Path(output) / f"seed-{int(seed)}"


def train_seeds(config: AgentConfig, seeds: tuple[int, ...] | list[int], output: str | Path, *,
                backend: str = "joblib", n_jobs: int = -1, address: str | None = None,
                progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    """Train ``config`` once per seed, in parallel, each into :func:`seed_folder`.

    Every run is :func:`train_agent` with ``config``'s fields and its own
    ``seed``, on one torch thread (one core per run: the runs are the
    parallelism), on a backend of :mod:`cisopt.parallel`. A run's result does
    not depend on the backend or on the other seeds.

    Returns:
        One dict per seed, in ``seeds`` order: ``seed``, ``output``,
        ``episodes``, ``train_seconds``, the training-safety totals
        (``truly_unstable_steps``, ``collapses``, ``true_margin_min``) and
        the last ten episodes' mean ``return`` and ``max_abs_df``; for
        ``td3-lagrangian`` also ``cost`` (total), ``last10_cost`` and the
        final ``lagrange_multiplier``.
    """
    from cisopt.parallel import map_cells

    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise InvalidParameterError("seeds must name at least one seed; got none")
    for s in seeds:
        integer_in_range("seeds", s, 0, 2**32 - 1)
    if len(set(seeds)) != len(seeds):
        raise InvalidParameterError(f"seeds must not repeat; got {list(seeds)}")
    cells = [(asdict(config), s, str(seed_folder(output, s))) for s in seeds]
    jobs = len(cells) if n_jobs == -1 else min(n_jobs, len(cells))
    return map_cells(_train_seed_cell, cells, backend=backend, address=address,
                     n_jobs=max(1, jobs), progress=progress)


def _train_seed_cell(fields: dict[str, Any], seed: int, output: str) -> dict[str, Any]:
    """One seed of :func:`train_seeds` (module level: the backends pickle it)."""
    import torch

    torch.set_num_threads(1)
    config = AgentConfig(**{**fields, "seed": seed})
    t0 = time.perf_counter()
    model, rows = train_agent(config, output)
    last = rows[-10:]
    extra = {}
    if isinstance(model, TD3Lagrangian):  # its own cost and the final multiplier
        extra = {"cost": int(sum(r["cost"] for r in rows)),
                 "last10_cost": float(np.mean([r["cost"] for r in last])) if last else np.nan,
                 "lagrange_multiplier": float(model.lagrange_multiplier)}
    return {
        "seed": seed, "output": output, "episodes": len(rows),
        "train_seconds": time.perf_counter() - t0,
        "truly_unstable_steps": int(sum(r["truly_unstable_steps"] for r in rows)),
        "collapses": int(sum(r["collapses"] for r in rows)),
        "true_margin_min": float(min((r["true_margin_min"] for r in rows), default=np.inf)),
        "last10_return": float(np.mean([r["return"] for r in last])) if last else np.nan,
        "last10_max_abs_df": float(np.mean([r["max_abs_df"] for r in last])) if last
        else np.nan,
        **extra,
    }
