"""`cisopt compare-projectors`: every projector on the SAME tentative actions at the SAME states.

In :func:`~cisopt.benchmark.compare` the ``safe-td3-nlp`` and ``safe-td3-qp``
rows differ from ``safe-td3-bisection`` by their training run as much as by
their projector. :func:`counterfactual` measures the projectors apart from
the agents: one *reference* controller (default ``safe-td3-bisection``) runs
behind its own safety filter along the seeded episodes exactly as
:func:`~cisopt.benchmark.run_cell` runs it (same seeds ``seed + k``, so the
same episodes as ``cisopt compare``), and at every step each listed
projector, inside a safety filter of its own with the reference filter's
knowledge of the grid, is handed the reference's tentative (raw) action at
the state the reference's filter sees.

**Only the reference controller's filter decides what executes**: the
rollout (states, SOC, frequency, the next step's measurement) is the
reference's. The other filters' outputs are counterfactual: what each *would*
have executed at that step, never fed back into the episode.

*How a counterfactual step is taken.* Each projector's filter is a
:class:`~cisopt.envs.SafetyFilter` built by :func:`~cisopt.envs.make_filter`
(so with :func:`~cisopt.projection.make_projector` and the options the
benchmark's filters use), once per episode cell, around a port that forwards
to a shallow copy of the episode's environment taken just before the
reference's step. The filter's own :meth:`~cisopt.envs.SafetyFilter.step`
then runs unchanged - the action -> power conversion, the measurement, the
projector call, the voltage guard - and the copy executes the result, so
the truth (``info["truly_stable"]``, ``info["true_margin"]``: the eigenvalues
of the point that would occur, under the step's TRUE grid) is the
environment's own. Copies share nothing mutable with the episode (a step
rebinds the copy's floats; the grid cache they share is a cache): the
rollout is untouched. The projector's own answer, before the guard, is
taken from its :meth:`~cisopt.projection.Projector.project` call inside the
filter (the call is recorded, not repeated) and, where the guard changed it,
executed on a second copy for its own truth.

Per (episode, step, projector) a row holds the filter's inputs (the raw
action, the measured vd, SOC and injection, identical for every projector),
two levels of output - the projector's (``p_proj``, ``proj_*``) and the
filter's, after the voltage guard, as the environment would execute it
(``p``, ``q``, ...) - with distance (A at the measured vd and in action
units), latency, status, fallback, membership of ``S_tau`` by the filter's
region, true stability and true margin, and the action the reference
rollout executed (``rollout_p``, ``rollout_q``). :func:`summarize_projectors`
reduces them per projector, :func:`pairwise_disagreement` per pair of
projectors.

*Conventions.* ``S_tau`` membership is judged by the filter's region (DNN2
logit minus logit tau): for the projector's answer at the measured vd, the
plane it projects in; for the executed point at the vd that then occurs,
as ``compare`` counts "outside S_tau". Latencies are each filter's own
wall times, taken one after another in one process (the first call of each
episode includes its warm-up). An agent reference plays its first training
seed's policy, as :func:`~cisopt.benchmark.run_cell` does when given none.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from cisopt.benchmark.config import CompareConfig, system_and_region
from cisopt.benchmark.controllers import CONTROLLERS
from cisopt.benchmark.output import write_csv, write_json, write_manifest
from cisopt.benchmark.runner import _agent_policies, _check_filter_regions, start_episode
from cisopt.envs import ESSFrequencyEnv, make_filter
from cisopt.errors import InvalidParameterError
from cisopt.manifest import build_manifest
from cisopt.parallel import check_backend, map_cells
from cisopt.projection import PROJECTORS, Status
from cisopt.validate import choice, finite_in_range

__all__ = ["CF_COLUMNS", "CF_TIMING_COLUMNS", "CounterfactualResult", "DEFAULT_PROJECTORS",
           "DISAGREEMENT_TOL", "QUICK_COUNTERFACTUAL", "counterfactual", "counterfactual_cell",
           "disagreement_table", "pairwise_disagreement", "projector_table",
           "summarize_projectors"]

#: The projectors :func:`counterfactual` compares by default.
DEFAULT_PROJECTORS: tuple[str, ...] = ("bisection", "nlp", "qp", "oracle", "limits", "none")
#: Two outputs "disagree" when they are farther apart than this (A, at the measured vd).
DISAGREEMENT_TOL = 0.05
#: A projector is "not nearest" when it moved farther than the oracle by more than
#: this share of the oracle's distance ...
NOT_NEAREST_REL = 0.01
#: ... and by more than this (A).
NOT_NEAREST_ABS = 1e-3
#: What ``--quick`` changes: 2 episodes of 10 steps.
QUICK_COUNTERFACTUAL: dict[str, int] = {"episodes": 2, "episode_steps": 10}

#: Columns that hold wall-clock times (not reproducible across runs).
CF_TIMING_COLUMNS = ("latency_ms", "filter_ms")
#: The columns of a counterfactual row, in file order.
CF_COLUMNS = (
    "reference", "projector", "episode", "seed", "step",
    # the filter's inputs (the same for every projector)
    "a_raw_p", "a_raw_q", "p_raw", "q_raw", "vd", "soc", "p_meas", "q_meas",
    # the step's true grid
    "lg_true", "rg_true", "vg",
    # the projector's own output, before the voltage guard
    "p_proj", "q_proj", "proj_status", "proj_moved", "proj_fallback", "proj_distance",
    "proj_distance_action", "proj_margin_hat", "proj_in_s", "proj_truly_stable",
    "proj_true_margin", "proj_collapse",
    # the filter's output (projector + guard) as the environment would execute it
    "p", "q", "status", "guard_scale", "guard_scaled", "fallback", "distance",
    "distance_action", "vd_after", "margin_hat", "in_s", "truly_stable", "true_margin",
    "collapse",
    "latency_ms", "filter_ms",
    # what the reference rollout executed at this step
    "rollout_p", "rollout_q", "rollout_dev",
)
#: The columns of a rollout row (one per reference step).
ROLLOUT_COLUMNS = ("reference", "episode", "seed", "step", "p_raw", "q_raw", "p", "q", "df",
                   "reward", "status", "truly_stable", "true_margin", "collapse")


class _CounterfactualPort(gym.Env):
    """A :class:`~cisopt.envs.interface.ConverterPort` forwarding to a copy of an episode.

    :meth:`fork` points it at a shallow copy of the episode's environment;
    a :class:`~cisopt.envs.SafetyFilter` around it measures, converts and
    steps that copy, never the episode itself. ``grid`` (the true grid) is
    forwarded for the ``informed`` yardstick filter only, as the environment
    exposes it.
    """

    metadata = {"render_modes": []}

    def __init__(self, env: ESSFrequencyEnv) -> None:
        self.target = env
        self.limits = env.limits
        self.region = env.region
        self.action_space = env.action_space
        self.observation_space = env.observation_space

    def fork(self, env: ESSFrequencyEnv) -> None:
        """Forward to a fresh shallow copy of ``env`` (its state just before its next step)."""
        self.target = copy.copy(env)

    def measure(self):
        """The copy's measurement (the episode's, at the fork)."""
        return self.target.measure()

    def action_to_power(self, action: np.ndarray) -> tuple[float, float]:
        """The environment's conversion."""
        return self.target.action_to_power(action)

    def power_to_action(self, P: float, Q: float) -> np.ndarray:
        """The environment's conversion."""
        return self.target.power_to_action(P, Q)

    def as_executed(self, P: float, Q: float) -> tuple[float, float]:
        """The environment's float32 round trip."""
        return self.target.as_executed(P, Q)

    @property
    def grid(self) -> tuple[float, float]:
        """The copy's present true grid (hidden truth: the ``informed`` yardstick's only)."""
        return self.target.grid

    def step(self, action: np.ndarray):
        """Execute ``action`` on the copy (the episode does not move)."""
        return self.target.step(action)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Nothing to reset: the episode is reset by the reference's own filter."""
        return None, {}


class _Tap:
    """Wraps a projector's ``project``: records the inputs and the result of the last call."""

    def __init__(self, project: Callable[..., Any]) -> None:
        self.project = project
        self.args: tuple[Any, Any, Any] | None = None
        self.result: Any = None

    def __call__(self, actions: Any, vd: Any, soc: Any = None) -> Any:
        self.args = (actions, vd, soc)
        self.result = self.project(actions, vd, soc=soc)
        return self.result


def _check_projectors(projectors: Sequence[str]) -> tuple[str, ...]:
    if isinstance(projectors, str) or not isinstance(projectors, (tuple, list)):
        raise InvalidParameterError(
            f"projectors must be a list of projector names; got {projectors!r}")
    names = tuple(choice("projectors", p, PROJECTORS, ignore_case=True) for p in projectors)
    if not names:
        raise InvalidParameterError("projectors must name at least one projector; got none")
    dup = next((p for k, p in enumerate(names) if p in names[:k]), None)
    if dup is not None:
        raise InvalidParameterError(f"projectors must name each projector once; got {dup!r} "
                                    "twice")
    return names


def counterfactual_cell(cfg: dict[str, Any], reference: str, projectors: Sequence[str],
                        episode: int) -> dict[str, Any]:
    """One episode: the reference's rollout and every projector's counterfactual rows.

    ``cfg`` is :meth:`CompareConfig.to_dict`; a module-level function so
    that joblib and Ray can ship it to workers. The reference runs as in
    :func:`~cisopt.benchmark.run_cell` (same environment, filter, controller
    and seed); each projector's filter is built here, once per episode, with
    the reference filter's knowledge.
    """
    ep = start_episode(cfg, reference, episode)
    base, env, ctrl, obs, seed = ep.base, ep.env, ep.controller, ep.obs, ep.seed
    filters = []
    for name in projectors:
        port = _CounterfactualPort(base)
        filt = make_filter(port, name, knowledge=ep.knowledge)
        tap = _Tap(filt.projector.project)
        filt.projector.project = tap  # the filter's own call, recorded
        filt.reset()  # the projector's and the grid belief's state, as at the episode start
        filters.append((name, port, filt, tap))
    rows: list[dict[str, Any]] = []
    rollout: list[dict[str, Any]] = []
    head = {"reference": reference, "episode": episode, "seed": seed}
    for step in range(cfg["episode_steps"]):
        action = np.asarray(ctrl.act(obs), dtype=np.float32)
        here = [_counterfactual_row(name, port, filt, tap, base, action, {**head, "step": step})
                for name, port, filt, tap in filters]
        obs, reward, terminated, truncated, info = env.step(action)
        P, Q = (float(x) for x in info["action_executed"])
        out = info.get("projection")
        p_raw, q_raw = out.raw if out is not None else (
            float(x) for x in info["action_commanded"])
        for r in here:
            r["rollout_p"], r["rollout_q"] = P, Q
            r["rollout_dev"] = max(abs(r["p"] - P), abs(r["q"] - Q))
        rows += here
        rollout.append({
            **head, "step": step, "p_raw": float(p_raw), "q_raw": float(q_raw), "p": P, "q": Q,
            "df": float(info["df"]), "reward": float(reward),
            "status": (out.status if out is not None else Status.UNCHANGED).name.lower(),
            "truly_stable": bool(info["truly_stable"]),
            "true_margin": float(info["true_margin"]),
            "collapse": bool(info["violations"]["voltage_collapse"])})
        if terminated or truncated:
            break
    return {"rows": rows, "rollout": rollout}


def _s_tau_margin(projector: Any, vd: float, P: float, Q: float) -> float:
    """DNN2 logit - logit tau of the filter's region at (vd, P/vd, Q/vd); -inf if no vd."""
    if not (math.isfinite(vd) and vd > 0):
        return float("-inf")
    op = np.array([[vd, P / vd, Q / vd]])
    return float(projector.region.margin(op, projector.tau, validate=False)[0])


def _counterfactual_row(name: str, port: _CounterfactualPort, filt: Any, tap: _Tap,
                        base: ESSFrequencyEnv, action: np.ndarray,
                        head: dict[str, Any]) -> dict[str, Any]:
    """One projector's filter on the reference's raw action at the episode's present state."""
    port.fork(base)
    _, _, _, _, info = filt.step(action)
    out = info["projection"]
    res = tap.result
    actions, vd, soc = tap.args
    p_raw, q_raw = (float(x) for x in np.asarray(actions, dtype=float).ravel())
    vd = float(vd)
    p_proj, q_proj = (float(x) for x in res.action[0])
    proj_status = Status(int(res.status[0]))
    if (p_proj, q_proj) == tuple(out.executed):
        info_u = info  # the guard left the projector's answer as it was
    else:  # the projector's own answer, executed without the guard (its own truth)
        port.fork(base)
        _, _, _, _, info_u = port.step(port.power_to_action(p_proj, q_proj))
    lim = port.limits
    P, Q = (float(x) for x in info["action_executed"])
    ex_p, ex_q = out.executed
    vd_after = float(info["vd_after"])
    lg, rg = (float(x) for x in info["grid"])
    proj_margin = _s_tau_margin(filt.projector, vd, p_proj, q_proj)
    margin = _s_tau_margin(filt.projector, vd_after, P, Q)
    return {
        **head, "projector": name,
        "a_raw_p": float(action[0]), "a_raw_q": float(action[1]) if action.size > 1 else 0.0,
        "p_raw": p_raw, "q_raw": q_raw, "vd": vd,
        "soc": float("nan") if soc is None else float(soc),
        "p_meas": float(out.measurement.p), "q_meas": float(out.measurement.q),
        "lg_true": lg, "rg_true": rg, "vg": float(info["vg"]),
        "p_proj": p_proj, "q_proj": q_proj, "proj_status": proj_status.name.lower(),
        "proj_moved": proj_status is not Status.UNCHANGED,
        "proj_fallback": proj_status in (Status.FALLBACK, Status.INFEASIBLE),
        "proj_distance": float(res.distance[0]),
        "proj_distance_action": math.hypot((p_proj - p_raw) / lim.p_max,
                                           (q_proj - q_raw) / lim.q_max),
        "proj_margin_hat": proj_margin, "proj_in_s": bool(proj_margin >= 0.0),
        "proj_truly_stable": bool(info_u["truly_stable"]),
        "proj_true_margin": float(info_u["true_margin"]),
        "proj_collapse": bool(info_u["violations"]["voltage_collapse"]),
        "p": P, "q": Q, "status": out.status_name, "guard_scale": float(out.guard_scale),
        "guard_scaled": bool(out.scaled_by_guard), "fallback": bool(out.fallback),
        "distance": float(out.distance),
        "distance_action": math.hypot((ex_p - p_raw) / lim.p_max, (ex_q - q_raw) / lim.q_max),
        "vd_after": vd_after, "margin_hat": margin, "in_s": bool(margin >= 0.0),
        "truly_stable": bool(info["truly_stable"]),
        "true_margin": float(info["true_margin"]),
        "collapse": bool(info["violations"]["voltage_collapse"]),
        "latency_ms": 1e3 * out.projector_time, "filter_ms": 1e3 * out.filter_time,
    }


# ------------------------------------------------------------------ reductions
def _by_step(rows: list[dict[str, Any]]) -> dict[tuple[int, int], dict[str, dict[str, Any]]]:
    out: dict[tuple[int, int], dict[str, dict[str, Any]]] = {}
    for r in rows:
        out.setdefault((r["episode"], r["step"]), {})[r["projector"]] = r
    return out


def _stats(x: list[float]) -> tuple[float, float, float]:
    """Median, 95th percentile and maximum (NaN for an empty sample)."""
    if not x:
        return math.nan, math.nan, math.nan
    a = np.asarray(x, dtype=float)
    return float(np.median(a)), float(np.percentile(a, 95)), float(a.max())


def pairwise_disagreement(rows: list[dict[str, Any]], a: str, b: str, *,
                          tol: float = DISAGREEMENT_TOL) -> dict[str, Any]:
    """How far apart the outputs of projectors ``a`` and ``b`` are, step by step.

    At each step both saw, ``|(P_a, Q_a) - (P_b, Q_b)| / vd`` (A, at the
    measured vd), for the projectors' own outputs (``proj_*``) and for the
    filters' executed outputs (``exec_*``): median, 95th percentile, maximum
    and the share of steps farther apart than ``tol`` (A).
    """
    d_proj, d_exec = [], []
    for by in _by_step(rows).values():
        if a in by and b in by:
            ra, rb = by[a], by[b]
            d_proj.append(math.hypot(ra["p_proj"] - rb["p_proj"], ra["q_proj"] - rb["q_proj"])
                          / ra["vd"])
            d_exec.append(math.hypot(ra["p"] - rb["p"], ra["q"] - rb["q"]) / ra["vd"])
    out: dict[str, Any] = {"a": a, "b": b, "steps": len(d_proj), "tol_a": float(tol)}
    for key, d in (("proj", d_proj), ("exec", d_exec)):
        med, p95, mx = _stats(d)
        out[f"{key}_median_a"], out[f"{key}_p95_a"], out[f"{key}_max_a"] = med, p95, mx
        out[f"{key}_share_above_tol"] = float(np.mean(np.asarray(d) > tol)) if d else math.nan
    return out


def summarize_projectors(rows: list[dict[str, Any]], projectors: Sequence[str],
                         reference_projector: str | None = None) -> list[dict[str, Any]]:
    """Per-projector figures of counterfactual rows.

    Distances are over the steps where that output moved the raw action
    (``proj_*``: the projector's own; the others: projector and guard),
    leaving out the infeasible steps (a measured vd outside ``[v_min,
    v_max]``: zero power for every projector, counted as fallbacks);
    ``projector_moved`` counts them, as :func:`~cisopt.benchmark.compare`
    does. Latencies are over every step. Truth counts the executed (guarded) point
    and, as ``proj_truly_unstable``, the projector's own answer executed
    without the guard. ``not_nearest``: share of the steps where the
    projector or the oracle moved on which the projector moved farther than
    the oracle (by 1 % and 1e-3 A) - the oracle's answer is the nearest
    *truly* stable admissible point of the nominal model, so this counts the
    conservatism of ``S_tau`` as well as suboptimality; NaN where not
    meaningful (no oracle in the run, the oracle itself, or a projector that
    does not enforce stability). ``rollout_max_dev_w``: for the reference's
    own projector, the largest difference to what the rollout executed (W).
    """
    by = _by_step(rows)
    out = []
    for name in projectors:
        rs = [r for r in rows if r["projector"] == name]
        if not rs:
            continue
        # the projector's own moves; zero power at a measured vd out of range (infeasible,
        # the same for every projector) is a fallback, not a projection
        moved = [r for r in rs if r["proj_moved"] and r["proj_status"] != "infeasible"]
        changed = [r for r in rs if r["distance"] > 0.0 and r["status"] != "infeasible"]
        tm = np.array([r["true_margin"] for r in rs], dtype=float)
        ptm = np.array([r["proj_true_margin"] for r in rs], dtype=float)
        lat = [r["latency_ms"] for r in rs]
        flt = [r["filter_ms"] for r in rs]
        cls = PROJECTORS[name]
        nn, nn_steps = math.nan, 0
        if ("oracle" in projectors and name != "oracle"
                and cls.guarantee.enforces_stability):
            pairs = [(s[name]["proj_distance"], s["oracle"]["proj_distance"])
                     for s in by.values() if name in s and "oracle" in s]
            pairs = [(d, o) for d, o in pairs if d > 0.0 or o > 0.0]
            nn_steps = len(pairs)
            if pairs:
                nn = float(np.mean([d > o + max(NOT_NEAREST_REL * o, NOT_NEAREST_ABS)
                                    for d, o in pairs]))
        s: dict[str, Any] = {
            "projector": name, "guarantee": cls.guarantee.value, "steps": len(rs),
            "projector_moved": len(moved), "guard_scaled": int(sum(r["guard_scaled"] for r in rs)),
        }
        for key, sel, col in (("proj_distance", moved, "proj_distance"),
                              ("proj_distance_action", moved, "proj_distance_action"),
                              ("distance", changed, "distance"),
                              ("distance_action", changed, "distance_action")):
            med, p95, mx = _stats([r[col] for r in sel])
            s[f"{key}_median"], s[f"{key}_p95"], s[f"{key}_max"] = med, p95, mx
        s.update({
            "latency_median_ms": float(np.median(lat)),
            "latency_p95_ms": float(np.percentile(lat, 95)),
            "filter_median_ms": float(np.median(flt)),
            "filter_p95_ms": float(np.percentile(flt, 95)),
            "proj_outside_s": int(sum(not r["proj_in_s"] for r in rs)),
            "outside_s": int(sum(not r["in_s"] for r in rs)),
            "proj_truly_unstable": int(sum(not r["proj_truly_stable"] for r in rs)),
            "truly_unstable": int(sum(not r["truly_stable"] for r in rs)),
            "truly_unstable_share": float(np.mean([not r["truly_stable"] for r in rs])),
            "true_margin_min": float(tm.min()),
            # an element of the sample (no interpolation: a collapse stays -inf)
            "true_margin_p1": float(np.percentile(tm, 1, method="lower")),
            "proj_true_margin_min": float(ptm.min()),
            "collapses": int(sum(r["collapse"] for r in rs)),
            "proj_collapses": int(sum(r["proj_collapse"] for r in rs)),
            "proj_fallbacks": int(sum(r["proj_fallback"] for r in rs)),
            "fallbacks": int(sum(r["fallback"] for r in rs)),
            "not_nearest": nn, "not_nearest_steps": nn_steps,
            "rollout_max_dev_w": float(max(r["rollout_dev"] for r in rs))
            if name == reference_projector else math.nan,
        })
        out.append(s)
    return out


# ------------------------------------------------------------------ tables
def _f(x: float, fmt: str = ".3f") -> str:
    if isinstance(x, float) and math.isnan(x):
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "-inf" if x < 0 else "inf"
    return format(x, fmt)


def projector_table(summary: list[dict[str, Any]]) -> str:
    """The per-projector summary as a Markdown table (what the CLI prints first)."""
    head = ("| projector | steps | moved by projector / scaled by guard | projector distance "
            "median / p95 (A) | executed distance median / p95 (A) | projector latency "
            "median / p95 (ms) | filter latency median / p95 (ms) | outside S_tau "
            "(projector / executed) | truly unstable: executed (share) / projector alone, "
            "unguarded (its voltage collapses) | true margin min / p1 (1/s) | fallbacks "
            "(projector / filter) | not nearest vs oracle | max dev. to rollout (W) |")
    lines = [head, "|" + "---|" * 13]
    for s in summary:
        nn = s["not_nearest"]
        lines.append(
            f"| {s['projector']} | {s['steps']} | {s['projector_moved']} / "
            f"{s['guard_scaled']} | {_f(s['proj_distance_median'])} / "
            f"{_f(s['proj_distance_p95'])} | {_f(s['distance_median'])} / "
            f"{_f(s['distance_p95'])} | {_f(s['latency_median_ms'], '.2f')} / "
            f"{_f(s['latency_p95_ms'], '.2f')} | {_f(s['filter_median_ms'], '.2f')} / "
            f"{_f(s['filter_p95_ms'], '.2f')} | {s['proj_outside_s']} / {s['outside_s']} | "
            f"{s['truly_unstable']} ({100 * s['truly_unstable_share']:.1f} %) / "
            f"{s['proj_truly_unstable']} ({s['proj_collapses']}) | {_f(s['true_margin_min'])} / "
            f"{_f(s['true_margin_p1'])} | {s['proj_fallbacks']} / {s['fallbacks']} | "
            + ("-" if math.isnan(nn) else f"{100 * nn:.1f} % of {s['not_nearest_steps']}")
            + f" | {_f(s['rollout_max_dev_w'], '.2e')} |")
    return "\n".join(lines)


def disagreement_table(pairs: list[dict[str, Any]]) -> str:
    """The pairwise disagreement as a Markdown table (what the CLI prints second)."""
    tol = pairs[0]["tol_a"] if pairs else DISAGREEMENT_TOL
    head = (f"| pair | steps | projector outputs median / p95 / max (A) | > {tol:g} A | "
            f"executed median / p95 / max (A) | > {tol:g} A |")
    lines = [head, "|" + "---|" * 6]
    for d in pairs:
        lines.append(
            f"| {d['a']} vs {d['b']} | {d['steps']} | {_f(d['proj_median_a'], '.4f')} / "
            f"{_f(d['proj_p95_a'], '.4f')} / {_f(d['proj_max_a'], '.4f')} | "
            f"{_f(100 * d['proj_share_above_tol'], '.1f')} % | "
            f"{_f(d['exec_median_a'], '.4f')} / {_f(d['exec_p95_a'], '.4f')} / "
            f"{_f(d['exec_max_a'], '.4f')} | {_f(100 * d['exec_share_above_tol'], '.1f')} % |")
    return "\n".join(lines)


@dataclass
class CounterfactualResult:
    """What :func:`counterfactual` returns.

    Attributes:
        config: The run's configuration (plain data, as in the manifest).
        rows: One dict per (episode, step, projector) (:data:`CF_COLUMNS`).
        rollout: One dict per reference step: what the reference executed.
        summary: One dict per projector (:func:`summarize_projectors`).
        disagreement: One dict per pair of projectors (:func:`pairwise_disagreement`).
        wall_time: Seconds the episodes took.
        manifest: Provenance (written as ``manifest.json``).
    """

    config: dict[str, Any]
    rows: list[dict[str, Any]]
    rollout: list[dict[str, Any]]
    summary: list[dict[str, Any]]
    disagreement: list[dict[str, Any]]
    wall_time: float
    manifest: dict[str, Any]

    def table(self) -> str:
        """Both tables, Markdown: per projector, then per pair."""
        return projector_table(self.summary) + "\n\n" + disagreement_table(self.disagreement)

    def save(self, output: str | Path) -> list[Path]:
        """Write results, rollout, summary, disagreement and manifest to ``output``."""
        out = Path(output)
        out.mkdir(parents=True, exist_ok=True)
        written = [write_csv(out / "results.csv", self.rows, CF_COLUMNS),
                   write_csv(out / "rollout.csv", self.rollout, ROLLOUT_COLUMNS),
                   write_csv(out / "summary.csv", self.summary),
                   write_csv(out / "disagreement.csv", self.disagreement),
                   write_json(out / "summary.json", {
                       "summary": self.summary, "disagreement": self.disagreement,
                       "wall_time_s": self.wall_time})]
        written.append(write_manifest(out, self.manifest, written))
        return written


def counterfactual(reference: str = "safe-td3-bisection",
                   projectors: Sequence[str] = DEFAULT_PROJECTORS, *, episodes: int = 20,
                   seed: int = 1000, episode_steps: int = 50, system: str = "paper",
                   scenario: str = "nominal", backend: str = "joblib", n_jobs: int = -1,
                   address: str | None = None, region: str | None = None,
                   agents: dict[str, str] | None = None, tol: float = DISAGREEMENT_TOL,
                   progress: Callable[[int, int], None] | None = None
                   ) -> CounterfactualResult:
    """Every projector on the reference's tentative actions at the reference's states.

    The reference controller runs behind its own filter over episodes
    ``seed .. seed + episodes - 1`` (those of ``cisopt compare`` with the
    same seed); at each of its steps every projector in ``projectors``,
    inside a filter with the reference filter's knowledge, is handed the
    same raw action at the same measured state. Only the reference's filter
    decides what executes: the others' outputs are counterfactual (module
    doc). One cell per episode on the ``backend`` (:mod:`cisopt.parallel`).

    Example:
        >>> res = counterfactual(projectors=("bisection", "none"), episodes=1,
        ...                      episode_steps=3, backend="serial")
        >>> [s["projector"] for s in res.summary]
        ['bisection', 'none']
    """
    names = _check_projectors(projectors)
    tol = finite_in_range("tol", tol, 0.0, 1e3, unit="A")
    config = CompareConfig(controllers=(reference,), episodes=episodes, seed=seed,
                           episode_steps=episode_steps, system=system, scenario=scenario,
                           backend=backend, n_jobs=n_jobs, address=address, region=region,
                           agents=agents or {}, figures=False)
    config.check_files()
    check_backend(config.backend)
    _check_filter_regions(config)
    agent_info = _agent_policies(config)
    reference = config.controllers[0]
    cfg = config.to_dict()
    cells = [(cfg, reference, names, k) for k in range(config.episodes)]
    t0 = time.perf_counter()
    results = map_cells(counterfactual_cell, cells, backend=config.backend,
                        address=config.address, n_jobs=config.n_jobs, progress=progress)
    wall = time.perf_counter() - t0
    rows = [r for res in results for r in res["rows"]]
    rollout = [r for res in results for r in res["rollout"]]
    spec = CONTROLLERS[reference]
    summary = summarize_projectors(rows, names, spec.projector)
    pairs = [pairwise_disagreement(rows, a, b, tol=tol)
             for k, a in enumerate(names) for b in names[k + 1:]]
    run = {**cfg, "reference": reference, "projectors": list(names), "tol_a": tol,
           "knowledge": spec.knowledge}
    manifest = build_manifest(kind="compare-projectors", config=run, seed=config.seed)
    manifest["seeds"] = [config.seed + k for k in range(config.episodes)]
    manifest["wall_time_s"] = wall
    manifest["agents"] = agent_info
    manifest["decides"] = (f"{reference} (its own filter: {spec.filter_name}); the projectors' "
                           "outputs are counterfactual, never executed in the episode")
    _, reg = system_and_region(cfg)
    manifest["region"] = {"path": cfg.get("region") or "shipped", "sha256": reg.sha256,
                          "tau": reg.tau, "system": config.system}
    return CounterfactualResult(run, rows, rollout, summary, pairs, wall, manifest)
