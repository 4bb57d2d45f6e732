"""The benchmark's configuration: :class:`CompareConfig` (keyword arguments or TOML)."""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from cisopt.benchmark.controllers import CONTROLLERS
from cisopt.envs import ESSFrequencyEnv
from cisopt.errors import InvalidParameterError, did_you_mean
from cisopt.model import SYSTEMS, VSCParams, system_params
from cisopt.parallel import BACKENDS
from cisopt.region import StabilityRegion, load_default_region
from cisopt.validate import (
    boolean,
    choice,
    finite_in_range,
    integer_in_range,
    n_jobs,
    show,
    string,
)

__all__ = ["CompareConfig", "DEFAULT_CONTROLLERS", "SEED_DESIGNS", "UNCERTAINTY_CONTROLLERS",
           "CROSS_AGENTS", "CROSS_FILTERS", "crossed_controllers", "QUICK", "with_overrides",
           "system_and_region", "default_controllers", "make_env"]

#: What a run of the ``nominal`` scenario without ``controllers`` runs, in table order.
DEFAULT_CONTROLLERS: tuple[str, ...] = (
    "no-ess", "droop", "droop+bisection", "td3-limits", "td3-lagrangian", "td3-lagrangian-pid",
    "safe-td3-bisection", "safe-td3-nlp", "safe-td3-qp", "safe-td3-lagrangian",
    "safe-td3-safety-layer", "safe-td3-oracle", "mpc")
#: What a run of another scenario (an uncertain grid) without ``controllers`` runs.
UNCERTAINTY_CONTROLLERS: tuple[str, ...] = (
    "no-ess", "droop", "droop+bisection", "droop+margin", "droop+robust", "droop+adaptive",
    "droop+informed", "td3-limits", "td3-limits-ug", "safe-td3-bisection",
    "safe-td3-robust+nominal", "safe-td3-robust", "safe-td3-robust+adaptive",
    "safe-td3-robust+informed", "mpc")


def default_controllers(scenario: str) -> tuple[str, ...]:
    """The controllers a run of ``scenario`` compares when none are named."""
    return DEFAULT_CONTROLLERS if scenario == "nominal" else UNCERTAINTY_CONTROLLERS

#: The agents and the filters of the crossed comparison (``cisopt compare --cross``).
CROSS_AGENTS: tuple[str, ...] = ("td3-limits", "td3-lagrangian", "safe-td3-bisection",
                                 "safe-td3-nlp", "safe-td3-qp")
CROSS_FILTERS: tuple[str, ...] = ("limits", "bisection", "nlp", "qp", "safety-layer",
                                  "oracle")


def crossed_controllers(agents: tuple[str, ...] = CROSS_AGENTS,
                        filters: tuple[str, ...] = CROSS_FILTERS) -> tuple[str, ...]:
    """Every agent behind every filter: ``<agent>@<filter>``, agent by agent.

    The agents x filters table separates what a projector does from how its
    agent was trained: along a row one trained agent meets every filter,
    down a column one filter meets every agent.
    """
    return tuple(f"{a}@{f}" for a in agents for f in filters)


#: How the training seeds of an agent share the evaluation episodes (``seed_design``).
SEED_DESIGNS = ("split", "crossed")

#: What ``--quick`` / :meth:`CompareConfig.quick` change: 2 episodes of 10 steps.
QUICK: dict[str, int] = {"episodes": 2, "episode_steps": 10}


@dataclass(frozen=True)
class CompareConfig:
    """Configuration of a comparison run (also readable from TOML, see :meth:`from_toml`).

    Attributes:
        controllers: Names from :data:`~cisopt.benchmark.CONTROLLERS`, in table order.
        episodes: Evaluation episodes per controller.
        seed: Seed of episode 0; episode ``k`` uses ``seed + k``.
        episode_steps: Decision steps per episode (the paper's 50).
        backend: ``serial``, ``joblib`` (default: local processes) or ``ray``.
        address: Ray cluster address (``None``: a local instance).
        n_jobs: joblib workers (-1: all cores).
        droop_gain: k_p of the droop controllers (W/Hz).
        agents: Policy files replacing shipped agents, ``{agent name: path}``.
            Without one, an agent shipped for ``system``
            (``cisopt/data/agents/<system>/<name>/``) is used, else the one
            trained on the paper's system.
        mpc_max_iter: IPOPT iteration limit of the MPC bound.
        figures: Write the figures.
        system: Benchmark system preset (:data:`cisopt.model.SYSTEMS`) the
            episodes run on: its ground truth, its Thevenin grid, its region
            model, and the figures drawn from them.
        scenario: Grid scenario of the episodes (:data:`cisopt.envs.SCENARIOS`:
            ``nominal``, ``uncertain-grid``, ``line-trip``, ``drift``); the
            frequency disturbances of a seed are the same in every scenario.
        margin: Stability margin ``sigma`` (1/s) the executed points are
            counted against (``steps_below_margin``); 0: plain stability.
        region: Region model file for ``system`` (default: the one shipped for
            it). Agents are those shipped for ``system`` where there are
            any, else the paper's, unless ``agents`` names others; the
            manifest records where each was trained (``trained_on``).
        seed_design: How an agent's training seeds share the episodes:
            ``split`` (default: episode ``k`` is played by seed number
            ``k % S``, so each agent runs ``episodes`` episodes in all) or
            ``crossed`` (every seed plays every episode: ``S`` times the cells).
        agent_seeds: Training seeds to run (default: every seed an agent has).
    """

    controllers: tuple[str, ...] | None = None
    episodes: int = 20
    seed: int = 1000
    episode_steps: int = 50
    backend: str = "joblib"
    address: str | None = None
    n_jobs: int = -1
    droop_gain: float = 10_000.0
    agents: dict[str, str] = field(default_factory=dict)
    mpc_max_iter: int = 3000
    figures: bool = True
    system: str = "paper"
    region: str | None = None
    scenario: str = "nominal"
    margin: float = 0.0
    seed_design: str = "split"
    agent_seeds: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        """Refuse a field of the wrong type or out of its range, by name (before any work)."""
        from cisopt.envs import SCENARIOS

        set_ = object.__setattr__
        set_(self, "scenario", choice("scenario", self.scenario, SCENARIOS, ignore_case=True))
        set_(self, "margin", finite_in_range("margin", self.margin, 0.0, 1e4, unit="1/s"))
        if self.controllers is None:
            set_(self, "controllers", default_controllers(self.scenario))
        controllers = self.controllers
        if isinstance(controllers, str) or not isinstance(controllers, (tuple, list)):
            raise InvalidParameterError(
                f"controllers must be a list of controller names; got {show(controllers)}")
        if not controllers:
            raise InvalidParameterError("controllers must name at least one controller; got "
                                        "none")
        set_(self, "controllers", tuple(_controller(name) for name in controllers))
        for name, lo, hi in (("episodes", 1, 10_000), ("episode_steps", 1, 10_000),
                             ("mpc_max_iter", 1, 1_000_000)):
            integer_in_range(name, getattr(self, name), lo, hi)
        integer_in_range("seed", self.seed, 0, 2**32 - 1 - 10_000)
        set_(self, "droop_gain", finite_in_range("droop_gain", self.droop_gain, 0.0, 1e9,
                                                 unit="W/Hz"))
        n_jobs("n_jobs", self.n_jobs)
        set_(self, "seed_design", choice("seed_design", self.seed_design, SEED_DESIGNS,
                                         ignore_case=True))
        seeds = self.agent_seeds
        if seeds is not None:
            if isinstance(seeds, (str, bytes)) or not isinstance(seeds, (tuple, list)) or \
                    not seeds:
                raise InvalidParameterError(
                    f"agent_seeds must be a non-empty list of training seeds; got {show(seeds)}")
            for k in seeds:
                integer_in_range("agent_seeds", k, 0, 2**32 - 1)
            if len(set(seeds)) != len(seeds):
                raise InvalidParameterError(f"agent_seeds must not repeat; got {list(seeds)}")
            set_(self, "agent_seeds", tuple(sorted(int(k) for k in seeds)))
        choice("backend", self.backend, BACKENDS)
        string("address", self.address, optional=True, what="a Ray cluster address (a string)")
        boolean("figures", self.figures)
        set_(self, "system", choice("system", self.system, SYSTEMS, ignore_case=True))
        if isinstance(self.region, os.PathLike):
            set_(self, "region", os.fspath(self.region))
        string("region", self.region, optional=True, what="a region model file path")
        agents = self.agents
        if not isinstance(agents, Mapping):
            raise InvalidParameterError(
                f"agents must be a table of agent name = policy file; got {show(agents)}")
        known = sorted({s.agent for s in CONTROLLERS.values() if s.agent})
        out = {}
        for k, v in agents.items():
            if k not in known:
                raise InvalidParameterError(
                    f"agents must map a known agent ({', '.join(known)}) to a policy file; got "
                    f"unknown agent {show(k)}{did_you_mean(str(k), known)}")
            if isinstance(v, os.PathLike):
                v = os.fspath(v)
            out[k] = string(f"agents.{k}", v, what="a policy file path")
        set_(self, "agents", out)

    def check_files(self, where: str = "") -> None:
        """Refuse an agent policy or region file that does not exist, naming the field."""
        for k, v in self.agents.items():
            _existing(f"agents.{k}", v, where, agent_folder=True)
        if self.region is not None:
            _existing("region", self.region, where)

    @classmethod
    def quick(cls, **overrides: Any) -> CompareConfig:
        """A small run for CI and notebooks: 2 episodes of 10 steps, every controller."""
        return cls(**{**QUICK, **overrides})

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> CompareConfig:
        """Read ``[compare]`` (or, without that table, the top level) of a TOML file.

        Refused, by field and file: a missing or invalid file, unknown keys,
        other top-level keys next to a ``[compare]`` table, a field of the
        wrong type or out of range, and a policy or region file that does not
        exist.
        """
        path = Path(path)
        where = f"in {path.name}"
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise InvalidParameterError(f"the config file must be an existing TOML file; got "
                                        f"{str(path)!r} (config file not found)") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise InvalidParameterError(f"the config file must be a readable UTF-8 TOML file; "
                                        f"got {str(path)!r} ({exc})") from None
        except tomllib.TOMLDecodeError as exc:
            raise InvalidParameterError(f"{path.name} must be valid TOML; got {exc}") from None
        if "compare" in data:
            others = [k for k in data if k != "compare"]
            if others:
                raise InvalidParameterError(
                    f"{others[0]} must be inside the [compare] table ({where}); got a "
                    f"top-level key next to [compare] (keys: {', '.join(others)})")
            data = data["compare"]
            where = f"[compare] {where}"
            if not isinstance(data, dict):
                raise InvalidParameterError(
                    f"compare must be a table of CompareConfig fields ({path.name}); got "
                    f"{show(data)}")
        names = [f.name for f in fields(cls)]
        for k in data:
            if k not in names:
                raise InvalidParameterError(
                    f"{k} must be a CompareConfig field, one of {', '.join(names)} ({where}); "
                    f"got unknown key {k!r}{did_you_mean(k, names)}")
        try:
            cfg = cls(**{**data, **overrides})
            cfg.check_files()
        except InvalidParameterError as exc:
            raise InvalidParameterError(f"{exc} ({where})") from None
        return cfg

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (for manifests and worker processes)."""
        d = asdict(self)
        d["controllers"] = list(self.controllers)
        if self.agent_seeds is not None:
            d["agent_seeds"] = list(self.agent_seeds)
        return d


def _controller(name: Any) -> str:
    """A registered controller name, or ``<controller>@<filter>`` (checked by the registry)."""
    if isinstance(name, str) and "@" in name:
        CONTROLLERS.get_or_raise(name.lower(), "controllers")
        return name.lower()
    return choice("controllers", name, CONTROLLERS, ignore_case=True)


def _existing(name: str, path: str, where: str, *, agent_folder: bool = False) -> None:
    p = Path(path)
    if agent_folder and p.is_dir() and any(p.glob("seed-*/policy.npz")):
        return
    if not p.is_file():
        why = "a folder" if p.is_dir() else "does not exist"
        ctx = f" ({where})" if where else ""
        alt = " (or a folder of seed-<k>/policy.npz)" if agent_folder else ""
        raise InvalidParameterError(f"{name} must be an existing file{alt}{ctx}; got {path!r} "
                                    f"({why})")


def with_overrides(config: CompareConfig, **kw: Any) -> CompareConfig:
    """``config`` with the non-None keyword arguments replaced."""
    return replace(config, **{k: v for k, v in kw.items() if v is not None})


def system_and_region(cfg: dict[str, Any]) -> tuple[VSCParams, StabilityRegion]:
    """``(params, region)`` of a run's system (what its episodes and its figures use).

    The preset's parameters, and ``region`` (a file) or the region shipped for them.
    """
    params = system_params(cfg.get("system", "paper"))
    if cfg.get("region"):
        return params, StabilityRegion.load(cfg["region"], params)
    return params, load_default_region(params)


def make_env(cfg: dict[str, Any], params: Any = None, region: Any = None) -> ESSFrequencyEnv:
    """The configured environment (``cfg`` is :meth:`CompareConfig.to_dict`).

    ``params`` and ``region`` default to :func:`system_and_region` of ``cfg``.
    """
    if params is None or region is None:
        params, region = system_and_region(cfg)
    return ESSFrequencyEnv(episode_steps=cfg["episode_steps"], vsc=params, region=region,
                           scenario=cfg.get("scenario", "nominal"))
