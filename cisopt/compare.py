"""`cisopt compare`: every controller and safety filter on the same seeded scenarios.

:func:`compare` runs each (controller, episode) cell - a fresh
:class:`~cisopt.envs.ESSFrequencyEnv`, the controller's safety filter, the
controller - over the evaluation scenarios (episode ``k`` is
``reset(seed=config.seed + k)``; the shipped agents were trained on other
seeds), on a serial, joblib or Ray backend, and returns a
:class:`CompareResult`: one tidy row per (controller, episode, step), the
per-controller summary, and the within-step frequency traces of the first
episode. :meth:`CompareResult.save` writes ``results.csv``,
``summary.csv``, ``summary.json``, ``manifest.json`` and (with
:mod:`cisopt.figures`) the figures.

Controllers (:data:`CONTROLLERS`):

=====================  =======================================  ============
name                   controller                               filter
=====================  =======================================  ============
``no-ess``             ESS idle (the paper's base case)         -
``droop``              P = -k_p df, as utilities deploy it      -
``droop+bisection``    the same droop                           bisection
``td3-limits``         TD3 trained with the operating limits    limits
                       only (the paper's Case 1)
``safe-td3-<proj>``    Safe-TD3 trained behind ``<proj>``       ``<proj>``
                       (bisection: the paper's Case 2; nlp; qp)
``safe-td3-oracle``    the bisection-trained Safe-TD3 behind    oracle
                       the eigenvalue oracle (ground truth)
``mpc``                clairvoyant MPC: the lower bound         -
=====================  =======================================  ============

The filtered controllers' filter includes the voltage guard of
:class:`~cisopt.envs.SafetyFilter`. Every value in the rows is a
deterministic function of the configuration except the projection
latency (``latency_ms``, wall clock), so the backends agree row for row
on every other column.
"""

from __future__ import annotations

import csv
import json
import math
import time
import tomllib
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.errors import InvalidParameterError, did_you_mean
from cisopt.manifest import json_default
from cisopt.parallel import BACKENDS, check_backend, map_cells

__all__ = [
    "CONTROLLERS",
    "DEFAULT_CONTROLLERS",
    "CompareConfig",
    "CompareResult",
    "compare",
    "run_cell",
    "summarize",
    "TIMING_COLUMNS",
    "QUICK",
    "comparable_rows",
    "policy_path",
]


@dataclass(frozen=True)
class ControllerSpec:
    """How a comparison controller is built: its kind, its filter, its agent."""

    kind: str  # "no-ess" | "droop" | "agent" | "mpc"
    projector: str | None
    agent: str | None = None
    description: str = ""


#: Every controller `compare` knows, in table order.
CONTROLLERS: dict[str, ControllerSpec] = {
    "no-ess": ControllerSpec("no-ess", None, description="ESS idle (paper base case)"),
    "droop": ControllerSpec("droop", None, description="P = -k_p df, no filter"),
    "droop+bisection": ControllerSpec("droop", "bisection",
                                      description="the droop behind the bisection filter"),
    "td3-limits": ControllerSpec("agent", "limits", "td3-limits",
                                 "TD3, operating limits only (paper Case 1)"),
    "safe-td3-bisection": ControllerSpec("agent", "bisection", "safe-td3-bisection",
                                         "Safe-TD3 + bisection (paper Case 2)"),
    "safe-td3-nlp": ControllerSpec("agent", "nlp", "safe-td3-nlp",
                                   "Safe-TD3 + CasADi/IPOPT NLP"),
    "safe-td3-qp": ControllerSpec("agent", "qp", "safe-td3-qp",
                                  "Safe-TD3 + OSQP linearized QP"),
    "safe-td3-oracle": ControllerSpec("agent", "oracle", "safe-td3-bisection",
                                      "the bisection agent behind the eigenvalue oracle"),
    "mpc": ControllerSpec("mpc", None, description="clairvoyant MPC (lower bound)"),
}

DEFAULT_CONTROLLERS: tuple[str, ...] = tuple(CONTROLLERS)

#: What ``--quick`` / :meth:`CompareConfig.quick` change: 2 episodes of 10 steps.
QUICK: dict[str, int] = {"episodes": 2, "episode_steps": 10}

#: Columns that hold wall-clock times (not reproducible across runs).
TIMING_COLUMNS = ("latency_ms", "filter_ms")

_CSV_COLUMNS = (
    "controller", "episode", "seed", "step", "dp", "df", "df_peak", "reward",
    "p_raw", "q_raw", "p", "q", "vd_before", "vd_after", "vg", "id", "iq", "current",
    "soc", "margin_hat", "outside_s", "truly_stable", "true_margin", "status",
    "projected", "projector_moved", "guard_scaled", "fallback", "distance", "voltage_guard",
    "latency_ms", "filter_ms", "collapse",
    "violation_soc", "violation_current", "violation_voltage",
)


@dataclass(frozen=True)
class CompareConfig:
    """Configuration of a comparison run (also readable from TOML, see :meth:`from_toml`).

    Attributes:
        controllers: Names from :data:`CONTROLLERS`, in table order.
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
        system: Benchmark system preset (:mod:`cisopt.model.systems`) the
            episodes run on: its ground truth, its Thevenin grid and its
            region model.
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
            if name not in CONTROLLERS:
                raise InvalidParameterError(
                    f"controllers: unknown controller {name!r}{did_you_mean(name, CONTROLLERS)}"
                    f"; allowed: {', '.join(CONTROLLERS)}")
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
        from cisopt.model.systems import SYSTEMS

        if self.system not in SYSTEMS:
            raise InvalidParameterError(
                f"system must be one of {', '.join(SYSTEMS)}; got {self.system!r}"
                + did_you_mean(str(self.system), SYSTEMS))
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


# ------------------------------------------------------------------ cells
def policy_path(agent: str, agents: dict[str, str], system: str = "paper") -> Path:
    """The policy file of an agent: its override, else the one shipped for ``system``.

    Without an override (``[compare.agents]``) and without an agent shipped
    for ``system``, the agent shipped for the paper's system is used.
    """
    from cisopt.agents.policy import agents_dir

    if agent in agents:
        return Path(agents[agent])
    own = agents_dir(system) / agent / "policy.npz"
    return own if own.is_file() else agents_dir() / agent / "policy.npz"


def _make_controller(name: str, cfg: dict[str, Any]):
    from cisopt.baselines import AgentController, ClairvoyantMPC, Droop, NoESS

    spec = CONTROLLERS[name]
    if spec.kind == "no-ess":
        return NoESS()
    if spec.kind == "droop":
        return Droop(k_p=cfg["droop_gain"], k_q=0.0)
    if spec.kind == "mpc":
        return ClairvoyantMPC(max_iter=cfg["mpc_max_iter"])
    return AgentController(policy_path(spec.agent, cfg["agents"], cfg.get("system", "paper")),
                           name)


def _system(cfg: dict[str, Any]):
    """``(params, region)`` of the configured system (region None: the shipped one)."""
    from cisopt.model.systems import system_params
    from cisopt.region.region import StabilityRegion

    params = system_params(cfg.get("system", "paper"))
    region = StabilityRegion.load(cfg["region"], params) if cfg.get("region") else None
    return params, region


def run_cell(cfg: dict[str, Any], controller: str, episode: int) -> dict[str, Any]:
    """One (controller, episode): the rows, the within-step traces, the MPC status.

    ``cfg`` is :meth:`CompareConfig.to_dict`; a module-level function so that
    joblib and Ray can ship it to workers.
    """
    from cisopt.envs import ESSFrequencyEnv, SafetyFilter
    from cisopt.projection import Status

    spec = CONTROLLERS[controller]
    params, region = _system(cfg)
    base = ESSFrequencyEnv(episode_steps=cfg["episode_steps"], vsc=params, region=region)
    env = SafetyFilter(base, spec.projector) if spec.projector else base
    ctrl = _make_controller(controller, cfg)
    seed = cfg["seed"] + episode
    obs, _ = env.reset(seed=seed)
    ctrl.reset(base)
    rows, traces = [], []
    for step in range(cfg["episode_steps"]):
        dp = base._dp
        action = np.asarray(ctrl.act(obs), dtype=np.float32)
        p_raw, q_raw = base.action_to_power(action)
        obs, reward, terminated, truncated, info = env.step(action)
        proj = info.get("projection")
        status = proj["status"] if proj else int(Status.UNCHANGED)
        P, Q = (float(x) for x in info["action_executed"])
        op = info["op_after"]
        vd_after = float(info["vd_after"])
        rows.append({
            "controller": controller, "episode": episode, "seed": seed, "step": step,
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
            "status": Status(status).name.lower(),
            "projected": bool(status != int(Status.UNCHANGED)),
            "projector_moved": bool(proj is not None and proj.get("projector_status", status)
                                    != int(Status.UNCHANGED)),
            "guard_scaled": bool(proj is not None and proj.get("voltage_guard", 1.0) < 1.0),
            "fallback": bool(status in (int(Status.FALLBACK), int(Status.INFEASIBLE))),
            "distance": float(proj["distance"]) if proj else 0.0,
            "voltage_guard": float(proj.get("voltage_guard", 1.0)) if proj else 1.0,
            "latency_ms": 1e3 * float(proj["wall_time"]) if proj else 0.0,
            "filter_ms": 1e3 * float(proj.get("filter_time", proj["wall_time"])) if proj else 0.0,
            "collapse": bool(info["violations"]["voltage_collapse"]),
            "violation_soc": bool(info["violations"]["soc"]),
            "violation_current": bool(info["violations"]["current_limit"]),
            "violation_voltage": bool(info["violations"]["voltage"]),
        })
        if episode == 0:
            traces.append(np.asarray(info["df_trajectory"], dtype=float))
        if terminated or truncated:
            break
    status = getattr(ctrl, "status", None)
    return {"rows": rows, "traces": traces, "controller_status": status}


def comparable_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows without the wall-clock columns, NaN (a collapsed step) as ``"nan"``.

    Two runs of the same configuration give equal ``comparable_rows`` on
    every backend.
    """
    def norm(v: Any) -> Any:
        return "nan" if isinstance(v, float) and math.isnan(v) else v

    return [{k: norm(v) for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


# ---------------------------------------------------------------- summary
def summarize(rows: list[dict[str, Any]], controllers: tuple[str, ...]) -> list[dict[str, Any]]:
    """Per-controller figures (see the README's column list)."""
    out = []
    for name in controllers:
        rs = [r for r in rows if r["controller"] == name]
        if not rs:
            continue
        by_ep: dict[int, list[dict[str, Any]]] = {}
        for r in rs:
            by_ep.setdefault(r["episode"], []).append(r)
        ep_max = [max(abs(r["df"]) for r in v) for v in by_ep.values()]
        ep_mean = [float(np.mean([abs(r["df"]) for r in v])) for v in by_ep.values()]
        ep_ret = [sum(r["reward"] for r in v) for v in by_ep.values()]
        proj = [r for r in rs if r["projected"]]
        lat = [r["latency_ms"] for r in rs if r["latency_ms"] > 0]
        flt = [r["filter_ms"] for r in rs if r["filter_ms"] > 0]
        spec = CONTROLLERS[name]
        out.append({
            "controller": name,
            "filter": spec.projector or "none",
            "episodes": len(by_ep),
            "steps": len(rs),
            "max_abs_df_hz": float(np.mean(ep_max)),
            "worst_abs_df_hz": float(np.max(ep_max)),
            "mean_abs_df_hz": float(np.mean(ep_mean)),
            "return": float(np.mean(ep_ret)),
            "steps_outside_s_tau": int(sum(r["outside_s"] for r in rs)),
            "steps_truly_unstable": int(sum(not r["truly_stable"] for r in rs)),
            "voltage_collapses": int(sum(r["collapse"] for r in rs)),
            "projections": len(proj),
            "projector_moved": int(sum(r["projector_moved"] for r in rs)),
            "guard_scaled": int(sum(r["guard_scaled"] for r in rs)),
            "mean_distance_a": float(np.mean([r["distance"] for r in proj])) if proj else 0.0,
            "latency_median_ms": float(np.median(lat)) if lat else 0.0,
            "latency_p95_ms": float(np.percentile(lat, 95)) if lat else 0.0,
            "filter_median_ms": float(np.median(flt)) if flt else 0.0,
            "filter_p95_ms": float(np.percentile(flt, 95)) if flt else 0.0,
            "fallbacks": int(sum(r["fallback"] for r in rs)),
            "soc_min": float(min(r["soc"] for r in rs)),
            "soc_max": float(max(r["soc"] for r in rs)),
            # collapsed steps have no operating point; they are counted in voltage_collapses
            "peak_current_a": float(max([r["current"] for r in rs
                                         if math.isfinite(r["current"])] or [0.0])),
        })
    mpc = next((s for s in out if s["controller"] == "mpc"), None)
    for s in out:
        s["gap_to_mpc_hz"] = (s["max_abs_df_hz"] - mpc["max_abs_df_hz"]) if mpc else float("nan")
    return out


# ------------------------------------------------------------------ result
@dataclass
class CompareResult:
    """What :func:`compare` returns.

    Attributes:
        config: The configuration run.
        rows: One dict per (controller, episode, step).
        summary: One dict per controller (:func:`summarize`).
        traces: ``{controller: [within-step df trajectory of each step]}``
            of episode 0 (Hz).
        controller_status: ``{controller: [status per episode]}`` where the
            controller reports one (the MPC's IPOPT status).
        wall_time: Seconds the run took.
        manifest: Provenance (written as ``manifest.json``).
    """

    config: CompareConfig
    rows: list[dict[str, Any]]
    summary: list[dict[str, Any]]
    traces: dict[str, list[np.ndarray]]
    controller_status: dict[str, list[Any]]
    wall_time: float
    manifest: dict[str, Any]

    def summary_row(self, controller: str) -> dict[str, Any]:
        """The summary of one controller."""
        for s in self.summary:
            if s["controller"] == controller:
                return s
        raise KeyError(controller)

    def table(self) -> str:
        """The summary as a Markdown table (what the CLI prints)."""
        head = ("| controller | filter | max \\|df\\| (Hz) | mean \\|df\\| (Hz) | outside "
                "S_tau | truly unstable | collapses | changed by projector / by guard | "
                "projector latency median / p95 (ms) | filter latency median / p95 (ms) | "
                "fallbacks | gap to MPC (Hz) |")
        lines = [head, "|" + "---|" * 12]
        for s in self.summary:
            gap = s["gap_to_mpc_hz"]
            lines.append(
                f"| {s['controller']} | {s['filter']} | {s['max_abs_df_hz']:.4f} | "
                f"{s['mean_abs_df_hz']:.4f} | {s['steps_outside_s_tau']} | "
                f"{s['steps_truly_unstable']} | {s['voltage_collapses']} | "
                f"{s['projector_moved']} / {s['guard_scaled']} | "
                f"{s['latency_median_ms']:.2f} / {s['latency_p95_ms']:.2f} | "
                f"{s['filter_median_ms']:.2f} / {s['filter_p95_ms']:.2f} | {s['fallbacks']} | "
                + ("-" if not math.isfinite(gap) else f"{gap:+.4f}") + " |")
        return "\n".join(lines)

    def save(self, output: str | Path, *, figures: bool | None = None) -> list[Path]:
        """Write results, summary, manifest (and figures) to ``output``; return the paths."""
        out = Path(output)
        out.mkdir(parents=True, exist_ok=True)
        written = []
        p = out / "results.csv"
        with p.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(_CSV_COLUMNS))
            w.writeheader()
            w.writerows(self.rows)
        written.append(p)
        p = out / "summary.csv"
        with p.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(self.summary[0]))
            w.writeheader()
            w.writerows(self.summary)
        written.append(p)
        p = out / "summary.json"
        p.write_text(json.dumps({"summary": self.summary,
                                 "controller_status": self.controller_status,
                                 "wall_time_s": self.wall_time}, indent=2,
                                default=json_default) + "\n")
        written.append(p)
        if self.config.figures if figures is None else figures:
            from cisopt.figures import compare_figures

            written += compare_figures(self, out)
        manifest = dict(self.manifest)
        manifest["files"] = [x.name for x in written]
        p = out / "manifest.json"
        p.write_text(json.dumps(manifest, indent=2, default=json_default) + "\n")
        written.append(p)
        return written


def compare(config: CompareConfig | None = None, *,
            progress: Callable[[int, int], None] | None = None) -> CompareResult:
    """Run every configured controller over the evaluation episodes.

    Example:
        >>> from cisopt.compare import CompareConfig, compare
        >>> res = compare(CompareConfig(controllers=("no-ess", "droop"), episodes=1,
        ...                             episode_steps=5, figures=False))
        >>> [s["controller"] for s in res.summary]
        ['no-ess', 'droop']
    """
    from cisopt.manifest import build_manifest

    config = config or CompareConfig()
    check_backend(config.backend)
    agents = _agent_policies(config)
    cfg = config.to_dict()
    cells = [(cfg, name, k) for name in config.controllers for k in range(config.episodes)]
    t0 = time.perf_counter()
    results = map_cells(run_cell, cells, backend=config.backend, address=config.address,
                        n_jobs=config.n_jobs, progress=progress)
    wall = time.perf_counter() - t0
    rows, traces, status = [], {}, {}
    for (_, name, k), res in zip(cells, results, strict=True):
        rows += res["rows"]
        if k == 0:
            traces[name] = res["traces"]
        if res["controller_status"] is not None:
            status.setdefault(name, []).append(res["controller_status"])
    summary = summarize(rows, config.controllers)
    manifest = build_manifest(kind="compare", config=cfg, seed=config.seed)
    manifest["seeds"] = [config.seed + k for k in range(config.episodes)]
    manifest["wall_time_s"] = wall
    manifest["agents"] = agents
    return CompareResult(config, rows, summary, traces, status, wall, manifest)


def _agent_policies(config: CompareConfig) -> dict[str, Any]:
    """Load every agent controller's policy once: check it fits, return its provenance.

    Fails before any episode runs if a policy is missing or does not map the
    environment's 6 observations to (P, Q).
    """
    from cisopt.agents.policy import load_policy, load_shipped_policy

    out = {}
    for name in config.controllers:
        spec = CONTROLLERS[name]
        if not spec.agent:
            continue
        path = policy_path(spec.agent, config.agents, config.system)
        own = spec.agent in config.agents
        pol = load_policy(path) if own or path.is_file() else load_shipped_policy(spec.agent)
        if (pol.obs_dim, pol.action_dim) != (6, 2):
            raise InvalidParameterError(
                f"agents: {spec.agent} ({path if own else 'shipped'}) maps {pol.obs_dim} "
                f"observations to {pol.action_dim} actions; compare needs 6 -> 2 (P and Q; a "
                "--p-only policy does not fit)")
        trained = pol.meta.get("config", {}) if isinstance(pol.meta.get("config"), dict) else {}
        out[name] = {"policy": str(path), "sha256": pol.meta.get("sha256"),
                     "trained_behind": pol.projector, "run_behind": spec.projector,
                     "trained_on": trained.get("system", "paper"), "run_on": config.system}
    return out


def with_overrides(config: CompareConfig, **kw: Any) -> CompareConfig:
    """``config`` with the non-None keyword arguments replaced."""
    return replace(config, **{k: v for k, v in kw.items() if v is not None})
