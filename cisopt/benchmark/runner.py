"""The episode runner: one (controller, episode) cell, and :func:`compare` over all of them.

Each cell builds a fresh :class:`~cisopt.envs.ESSFrequencyEnv` of the
configured system, wraps it in the controller's
:class:`~cisopt.envs.SafetyFilter` (if it has one), runs the controller
over the seeded episode (episode ``k`` is ``reset(seed=config.seed + k)``;
the shipped agents were trained on other seeds) and returns tidy rows. The
cells run on a serial, joblib or Ray backend (:mod:`cisopt.parallel`).
Every value in the rows is a deterministic function of the configuration
except the wall-clock columns (:data:`~cisopt.benchmark.summary.TIMING_COLUMNS`),
so the backends agree row for row on every other column.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from cisopt.agents import load_policy, seed_policies
from cisopt.benchmark.config import CompareConfig, make_env, system_and_region
from cisopt.benchmark.controllers import CONTROLLERS, agent_location, make_controller
from cisopt.benchmark.output import CompareResult
from cisopt.benchmark.summary import differences, score_tables, summarize
from cisopt.envs import ConverterView, ESSFrequencyEnv, make_filter
from cisopt.errors import InvalidParameterError
from cisopt.manifest import build_manifest
from cisopt.parallel import check_backend, map_cells
from cisopt.projection import Status

__all__ = ["EpisodeStart", "compare", "run_cell", "start_episode"]


@dataclass
class EpisodeStart:
    """One (controller, episode) set up and reset, as :func:`run_cell` runs it.

    Attributes:
        base: The environment (the converter-grid plant, its hidden truth).
        env: ``base`` behind the controller's safety filter (``base`` if none).
        controller: The controller, reset on what it may see (a
            :class:`~cisopt.envs.ConverterView` of ``base``; ``base`` itself
            only for a labelled clairvoyant bound).
        obs: The first observation.
        seed: The episode's seed, ``cfg["seed"] + episode``.
        knowledge: The filter's grid knowledge (the controller spec's).
    """

    base: ESSFrequencyEnv
    env: Any
    controller: Any
    obs: np.ndarray
    seed: int
    knowledge: str


def start_episode(cfg: dict[str, Any], controller: str, episode: int,
                  policy: str | None = None) -> EpisodeStart:
    """The environment, filter and controller of one episode, reset (see :class:`EpisodeStart`).

    The one place :func:`run_cell` and the counterfactual comparison set an
    episode up, so both see the same seed, filter and controller. An agent
    controller runs the policy file ``policy`` (default: its first seed).
    """
    spec = CONTROLLERS.get_or_raise(controller, "controllers")
    if policy is not None and spec.agent:
        cfg = {**cfg, "agents": {**cfg["agents"], spec.agent: policy}}
    base = make_env(cfg)
    env = make_filter(base, spec.projector, knowledge=spec.knowledge) if spec.projector \
        else base
    ctrl = make_controller(controller, cfg)
    seed = cfg["seed"] + episode
    obs, _ = env.reset(seed=seed)
    # a causal controller sees what a converter can know; only a labelled bound sees the truth
    ctrl.reset(base if getattr(ctrl, "clairvoyant", False) else ConverterView(base))
    return EpisodeStart(base, env, ctrl, obs, seed, spec.knowledge)


def run_cell(cfg: dict[str, Any], controller: str, episode: int,
             train_seed: int | None = None, policy: str | None = None) -> dict[str, Any]:
    """One (controller, episode): the rows, the within-step traces, the controller status.

    ``cfg`` is :meth:`CompareConfig.to_dict`; a module-level function so that
    joblib and Ray can ship it to workers. An agent controller runs the
    policy file ``policy`` (its training seed ``train_seed``; default: the
    agent's first seed).
    """
    ep = start_episode(cfg, controller, episode, policy)
    base, env, ctrl, obs, seed = ep.base, ep.env, ep.controller, ep.obs, ep.seed
    rows, traces = [], []
    for step in range(cfg["episode_steps"]):
        dp = base.disturbance
        action = np.asarray(ctrl.act(obs), dtype=np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        out = info.get("projection")
        if out is not None:
            p_raw, q_raw = out.raw
        else:
            p_raw, q_raw = (float(x) for x in info["action_commanded"])
        status = out.status if out is not None else Status.UNCHANGED
        P, Q = (float(x) for x in info["action_executed"])
        op = info["op_after"]
        vd_after = float(info["vd_after"])
        lg_true, rg_true = (float(x) for x in info["grid"])
        belief = out.grid if out is not None else {}
        rows.append({
            "controller": controller, "episode": episode, "seed": seed,
            "train_seed": train_seed, "step": step,
            "dp": float(dp), "df": float(info["df"]), "df_peak": float(info["df_peak"]),
            "reward": float(reward), "p_raw": p_raw, "q_raw": q_raw, "p": P, "q": Q,
            "vd_before": float(info["vd_before"]), "vd_after": vd_after,
            "vg": float(info["vg"]), "id": float(op[1]), "iq": float(op[2]),
            "current": float(math.hypot(P, Q) / vd_after) if math.isfinite(vd_after)
            else float("inf"),
            "soc": float(info["soc"]), "margin_hat": float(info["margin_hat"]),
            "outside_s": bool(not info["margin_hat"] >= 0.0),
            "truly_stable": bool(info["truly_stable"]),
            "true_margin": float(info["true_margin"]),
            "status": status.name.lower(),
            "projected": bool(status is not Status.UNCHANGED),
            "projector_moved": bool(out is not None and out.moved_by_projector),
            "guard_scaled": bool(out is not None and out.scaled_by_guard),
            "fallback": bool(out is not None and out.fallback),
            "distance": out.distance if out is not None else 0.0,
            "voltage_guard": out.guard_scale if out is not None else 1.0,
            "latency_ms": 1e3 * out.projector_time if out is not None else 0.0,
            "filter_ms": 1e3 * out.filter_time if out is not None else 0.0,
            "collapse": bool(info["violations"]["voltage_collapse"]),
            "violation_soc": bool(info["violations"]["soc"]),
            "violation_current": bool(info["violations"]["current_limit"]),
            "violation_voltage": bool(info["violations"]["voltage"]),
            "lg_true": lg_true, "rg_true": rg_true,
            "lg_estimate": float(belief.get("lg_estimate", math.nan)),
            "lg_low": float(belief.get("lg_low", math.nan)),
            "lg_high": float(belief.get("lg_high", math.nan)),
        })
        if episode == 0:
            traces.append(np.asarray(info["df_trajectory"], dtype=float))
        if terminated or truncated:
            break
    status_ctrl = getattr(ctrl, "status", None)
    return {"rows": rows, "traces": traces, "controller_status": status_ctrl}


def compare(config: CompareConfig | None = None, *,
            progress: Callable[[int, int], None] | None = None) -> CompareResult:
    """Run every configured controller over the evaluation episodes.

    Example:
        >>> from cisopt.benchmark import CompareConfig, compare
        >>> res = compare(CompareConfig(controllers=("no-ess", "droop"), episodes=1,
        ...                             episode_steps=5, figures=False))
        >>> [s["controller"] for s in res.summary]
        ['no-ess', 'droop']
    """
    config = config or CompareConfig()
    check_backend(config.backend)
    _check_filter_regions(config)
    agents = _agent_policies(config)
    cfg = config.to_dict()
    seeds = {name: info["seeds"] for name, info in agents.items()}
    cells = _cells(cfg, config, seeds)
    t0 = time.perf_counter()
    results = map_cells(run_cell, cells, backend=config.backend, address=config.address,
                        n_jobs=config.n_jobs, progress=progress)
    wall = time.perf_counter() - t0
    rows, traces, status = [], {}, {}
    for (_, name, k, *_), res in zip(cells, results, strict=True):
        rows += res["rows"]
        if k == 0 and name not in traces:
            traces[name] = res["traces"]
        if res["controller_status"] is not None:
            status.setdefault(name, []).append(res["controller_status"])
    scores = score_tables(rows, config.controllers)
    summary = summarize(rows, config.controllers, margin=config.margin, seed=config.seed,
                        scores=scores)
    diffs = differences(rows, config.controllers, seed=config.seed, scores=scores)
    manifest = build_manifest(kind="compare", config=cfg, seed=config.seed)
    manifest["seeds"] = [config.seed + k for k in range(config.episodes)]
    manifest["wall_time_s"] = wall
    manifest["agents"] = agents
    _, region = system_and_region(cfg)
    manifest["region"] = {"path": cfg.get("region") or "shipped", "sha256": region.sha256,
                          "tau": region.tau, "system": config.system}
    return CompareResult(config, rows, summary, traces, status, wall, manifest, diffs)


def _cells(cfg: dict[str, Any], config: CompareConfig,
           seeds: dict[str, list[tuple[int, str]]]) -> list[tuple[Any, ...]]:
    """``(cfg, controller, episode, train_seed, policy)`` of every cell, in table order.

    A controller that is not trained plays every episode. An agent
    controller with ``S`` training seeds plays, in the ``split`` design,
    episode ``e`` with seed number ``e % S`` (each agent runs ``episodes``
    episodes in all, as a one-seed agent did); in the ``crossed`` design
    every seed plays every episode (``S`` times the cells).
    """
    cells: list[tuple[Any, ...]] = []
    for name in config.controllers:
        runs = seeds.get(name)
        for k in range(config.episodes):
            if not runs:
                cells.append((cfg, name, k, None, None))
            elif config.seed_design == "split":
                s, path = runs[k % len(runs)]
                cells.append((cfg, name, k, s, path))
            else:
                cells += [(cfg, name, k, s, path) for s, path in runs]
    return cells


def _check_filter_regions(config: CompareConfig) -> None:
    """Refuse, before any episode, a filter whose shipped region does not exist for the system."""
    from cisopt.envs import FILTER_KNOWLEDGE
    from cisopt.model import system_params
    from cisopt.region import default_region_path

    params = system_params(config.system)
    for name in config.controllers:
        spec = CONTROLLERS[name]
        kind = FILTER_KNOWLEDGE.get(spec.knowledge, ("nominal",))[0]
        if spec.projector and kind != "nominal":
            path = default_region_path(params, kind=kind)
            if not path.is_file():
                raise InvalidParameterError(
                    f"controllers: {name} needs the shipped {kind} region ({path.name}), which "
                    "is missing; train it with `cisopt train-region`")


def _agent_policies(config: CompareConfig) -> dict[str, Any]:
    """Load every agent controller's policies once: check they fit, return their provenance.

    An agent has one policy per training seed (:func:`~cisopt.agents.seed_policies`:
    ``<agent>/seed-<k>/policy.npz``, or one ``policy.npz``), restricted to
    ``config.agent_seeds`` when given. Fails before any episode runs if a
    policy is missing, refused by :func:`~cisopt.agents.load_policy` or does
    not map the environment's 6 observations to (P, Q). The ``sha256``
    recorded for each is :attr:`~cisopt.agents.Policy.sha256`, computed from
    the content as loaded (never a field copied from the file), and
    ``trained_on`` comes from the hashed training configuration.
    """
    out = {}
    for name in config.controllers:
        spec = CONTROLLERS[name]
        if not spec.agent:
            continue
        location = agent_location(spec.agent, config.agents, config.system)
        runs = seed_policies(location)
        if not runs and not location.is_dir():
            load_policy(location)  # raises the policy file's own error (missing, not a policy)
        if not runs:
            raise InvalidParameterError(
                f"agents: {spec.agent} has no policy at {location} (policy.npz or "
                "seed-<k>/policy.npz); train it with `cisopt train-agent`")
        if config.agent_seeds is not None:
            have = [k for k, _ in runs]
            missing = [k for k in config.agent_seeds if k not in have]
            if missing:
                raise InvalidParameterError(
                    f"agent_seeds: {spec.agent} has training seeds {have}; got "
                    f"{list(config.agent_seeds)} (missing {missing})")
            runs = [(k, p) for k, p in runs if k in config.agent_seeds]
        own = spec.agent in config.agents
        seeds, shas, first = [], {}, None
        for k, path in runs:
            pol = load_policy(path)
            shas[str(k)] = pol.sha256
            if (pol.obs_dim, pol.action_dim) != (6, 2):
                raise InvalidParameterError(
                    f"agents: {spec.agent} ({path if own else 'shipped'}) maps {pol.obs_dim} "
                    f"observations to {pol.action_dim} actions; compare needs 6 -> 2 (P and "
                    "Q; a --p-only policy does not fit)")
            seeds.append((k, str(path)))
            first = first or pol
        trained = first.config
        out[name] = {"policy": seeds[0][1], "seeds": seeds,
                     "sha256": shas[str(seeds[0][0])], "sha256_by_seed": shas,
                     "trained_behind": first.projector, "run_behind": spec.projector,
                     "trained_on": trained.get("system", "paper"), "run_on": config.system,
                     "trained_scenario": trained.get("scenario", "nominal"),
                     "run_scenario": config.scenario,
                     "trained_knowledge": trained.get("knowledge", "nominal"),
                     "run_knowledge": spec.knowledge}
    return out
