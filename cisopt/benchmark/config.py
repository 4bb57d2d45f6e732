"""The benchmark's configuration: :class:`CompareConfig` (keyword arguments or TOML)."""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from cisopt.benchmark.controllers import CONTROLLERS
from cisopt.errors import InvalidParameterError, did_you_mean
from cisopt.model import SYSTEMS, VSCParams, system_params
from cisopt.parallel import BACKENDS
from cisopt.region import StabilityRegion, load_default_region

__all__ = ["CompareConfig", "DEFAULT_CONTROLLERS", "QUICK", "with_overrides", "system_and_region"]

#: The built-in controllers, in table order: what a run without ``controllers`` runs.
DEFAULT_CONTROLLERS: tuple[str, ...] = CONTROLLERS.builtins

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
        region: Region model file for ``system`` (default: the one shipped for
            it). Agents are those shipped for ``system`` where there are
            any, else the paper's, unless ``agents`` names others; the
            manifest records where each was trained (``trained_on``).
    """

    controllers: tuple[str, ...] = DEFAULT_CONTROLLERS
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

    def __post_init__(self) -> None:
        object.__setattr__(self, "controllers", tuple(self.controllers))
        if not self.controllers:
            raise InvalidParameterError("controllers must name at least one controller")
        for name in self.controllers:
            CONTROLLERS.get_or_raise(name, "controllers")
        for name, lo, hi in (("episodes", 1, 10_000), ("episode_steps", 1, 10_000),
                             ("mpc_max_iter", 1, 1_000_000)):
            v = getattr(self, name)
            if not (isinstance(v, int) and lo <= v <= hi):
                raise InvalidParameterError(f"{name} must be an integer in [{lo}, {hi}]; got {v!r}")
        if not (isinstance(self.seed, int) and 0 <= self.seed < 2**32 - 10_000):
            raise InvalidParameterError(f"seed must be an integer in [0, 2**32 - 10000); "
                                        f"got {self.seed!r}")
        if not (math.isfinite(self.droop_gain) and self.droop_gain >= 0):
            raise InvalidParameterError(f"droop_gain must be a finite number >= 0 (W/Hz); "
                                        f"got {self.droop_gain!r}")
        if not isinstance(self.n_jobs, int) or self.n_jobs == 0:
            raise InvalidParameterError(f"n_jobs must be a non-zero integer; got {self.n_jobs!r}")
        if self.backend not in BACKENDS:
            raise InvalidParameterError(
                f"backend must be one of {', '.join(BACKENDS)}; got {self.backend!r}"
                + did_you_mean(self.backend, BACKENDS))
        SYSTEMS.get_or_raise(self.system, "system")
        object.__setattr__(self, "agents", {str(k): str(v) for k, v in dict(self.agents).items()})
        known = {s.agent for s in CONTROLLERS.values() if s.agent}
        for k in self.agents:
            if k not in known:
                raise InvalidParameterError(
                    f"agents: unknown agent {k!r}{did_you_mean(k, known)}; allowed: "
                    f"{', '.join(sorted(known))}")

    @classmethod
    def quick(cls, **overrides: Any) -> CompareConfig:
        """A small run for CI and notebooks: 2 episodes of 10 steps, every controller."""
        return cls(**{**QUICK, **overrides})

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> CompareConfig:
        """Read ``[compare]`` (or the top level) of a TOML file; unknown keys are refused."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError as exc:
            raise InvalidParameterError(f"config file not found: {path}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise InvalidParameterError(f"{path}: not valid TOML: {exc}") from exc
        data = data.get("compare", data)
        names = [f.name for f in fields(cls)]
        for k in data:
            if k not in names:
                raise InvalidParameterError(
                    f"{path}: unknown key {k!r}{did_you_mean(k, names)}; allowed: "
                    f"{', '.join(names)}")
        return cls(**{**data, **overrides})

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (for manifests and worker processes)."""
        d = asdict(self)
        d["controllers"] = list(self.controllers)
        return d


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
