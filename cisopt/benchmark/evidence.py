"""The data behind a comparison run's figures, computed apart from any drawing.

:func:`figure_data` takes a :class:`~cisopt.benchmark.CompareResult` and
computes, on the run's own system and region model (``config.system``,
``config.region``):

* every action a stability filter changed during the run, and why
  (:func:`filter_changes`): a *stability projection* (the projector moved a
  tentative point outside the filter's stable set, S_tau for a DNN2 filter),
  a *limit clip* (the projector moved a point not outside that set but beyond
  the operating limits A_op, or zero power at a measured vd outside
  ``[v_min, v_max]``) or a *guard scaling* (the projector left the action as
  it was and the voltage guard scaled it) - with the ones near the paper's
  four slice voltages (paper Figs. 5-6);
* DNN2's probability against the eigenvalue truth on 20,000 uniform points,
  seeded by the run's seed (paper Fig. 7);
* the nonlinear time-domain response at the paper's raw unstable test point
  (another truly unstable one on a system where it is stable) and at its
  bisection projection (paper Fig. 12);
* the training logs of the agents, every seed found (paper Figs. 8 and 10).

:mod:`cisopt.benchmark.figures` draws them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.benchmark.config import make_env, system_and_region
from cisopt.benchmark.controllers import CONTROLLERS, policy_path
from cisopt.envs import condition_lg, make_filter
from cisopt.model import (
    OperatingLimits,
    SimulationResult,
    eigen_stability,
    operating_point,
    simulate,
)
from cisopt.projection import PROJECTORS, SLICE_CANDIDATES, make_projector
from cisopt.region import StabilityRegion

__all__ = ["FigureData", "FilterChanges", "figure_data", "filter_changes", "FIG12_RAW_POINT",
           "MOVE_KINDS", "PAPER_SLICE_VDS", "SLICE_TOL", "projections_at_slices",
           "stability_filtered", "raw_unstable_point", "training_logs", "time_domain",
           "roc_points"]

#: The paper's hardware test point: (vd, id, iq) = (171.5 V, 18 A, -8.7 A), unstable.
FIG12_RAW_POINT = (171.5, 18.0, -8.7)
#: The paper's slice voltages of Fig. 6, in its panel order (a)-(d) (V).
PAPER_SLICE_VDS = (159.4, 111.6, 171.5, 151.5)
#: A changed action whose measured vd is within this of a slice is drawn on it (V).
SLICE_TOL = 2.5
#: Why a stability filter changed an action (:class:`FilterChanges`), in drawing order.
MOVE_KINDS = ("stability", "guard", "limits")


@dataclass(frozen=True)
class FilterChanges:
    """Every action one stability filter changed in a run, and why.

    One entry per executed step whose filter status is not ``unchanged``
    (the rows' ``projected``), in row order.

    Attributes:
        kind: ``"stability"`` (the projector moved a tentative point outside
            its stable set: a finite ``raw_margin < 0`` at a measured vd in
            range), ``"limits"`` (the projector moved a point inside that
            set, beyond the operating limits A_op; or a point outside the
            region's domain, a box around the current rating where DNN2
            says nothing; or the measured vd was outside ``[v_min, v_max]``,
            where A_op is empty and zero power is executed) or ``"guard"``
            (the projector did not move it, the voltage guard scaled it).
        raw: Tentative operating points ``(n, 3)`` at the measured vd.
        executed: Executed operating points ``(n, 3)`` at the same vd.
        raw_margin: The filter's own stability margin of each tentative point
            (DNN2 filters: logit minus logit tau; the oracle: eigenvalue
            margin, 1/s); ``-inf`` at a measured vd out of range.
        rows: Indices of the entries in ``result.rows``.
    """

    kind: np.ndarray
    raw: np.ndarray
    executed: np.ndarray
    raw_margin: np.ndarray
    rows: np.ndarray

    def counts(self) -> dict[str, int]:
        """Changed actions per kind of :data:`MOVE_KINDS`, and their ``total``."""
        out = {k: int(np.sum(self.kind == k)) for k in MOVE_KINDS}
        out["total"] = int(self.kind.size)
        return out


@dataclass(frozen=True)
class FigureData:
    """What the figures of one run show (see the module doc).

    Attributes:
        region: The run's region model.
        slice_vds: Slice voltages of Figs. 5-6 (V): the paper's.
        projections: ``{controller: {kind: (raw, executed)}}`` operating
            points ``(n, 3)`` of the changed actions within :attr:`slice_tol`
            of a slice, drawn at that slice's vd (kinds: :data:`MOVE_KINDS`).
        roc_truth, roc_probability: Eigenvalue truth and DNN2's P(stable)
            on the uniform points of Fig. 7.
        simulations: ``{label: SimulationResult}`` of Fig. 12.
        training_logs: ``{agent: [training_log.csv of every seed found]}``.
        projection_counts: ``{controller: FilterChanges.counts()}`` over the
            whole run (every step of every episode).
        slice_tol: See :data:`SLICE_TOL` (V).
    """

    region: StabilityRegion
    slice_vds: tuple[float, ...]
    projections: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]
    roc_truth: np.ndarray
    roc_probability: np.ndarray
    simulations: dict[str, SimulationResult]
    training_logs: dict[str, list[Path]]
    projection_counts: dict[str, dict[str, int]] = field(default_factory=dict)
    slice_tol: float = SLICE_TOL


def stability_filtered(projector: str | None) -> bool:
    """Whether a controller's filter (a registered projector name, None: none) checks stability."""
    return projector is not None and PROJECTORS[projector].guarantee.enforces_stability


def _tentative_margins(cfg: dict[str, Any], params: Any, region: StabilityRegion,
                       controller: str, rows: list[dict[str, Any]]
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The filter's own stability margin of each row's tentative point, and vd in range.

    Returns ``(margin, in_range)``: ``in_range`` where the measured vd is in
    the filter's ``[v_min, v_max]`` (``margin`` is ``-inf`` elsewhere).

    The filter is rebuilt as :func:`~cisopt.benchmark.runner.run_cell` builds
    it; a filter whose region follows its grid belief (``adaptive``,
    ``informed``) is conditioned on the row's ``lg_high`` / ``lg_true`` as it
    was at that step.
    """
    spec = CONTROLLERS[controller]
    flt = make_filter(make_env(cfg, params, region), spec.projector, knowledge=spec.knowledge)
    proj = flt.projector
    vd = np.array([r["vd_before"] for r in rows], dtype=float)
    i = np.array([(r["p_raw"], r["q_raw"]) for r in rows], dtype=float).reshape(-1, 2)
    lim = proj.limits
    ok = (vd >= lim.v_min) & (vd <= lim.v_max)
    i[ok] /= vd[ok, None]
    out = np.full(vd.shape, -np.inf)
    adaptive = getattr(flt.grid, "adaptive", None)
    if adaptive is None:
        if ok.any():
            out[ok] = proj.stability_margin(vd[ok], i[ok])
        return out, ok
    key = "lg_true" if flt.grid.reads_truth else "lg_high"
    lgs = np.array([condition_lg(float(r[key]), adaptive) if ok[k] else np.nan
                    for k, r in enumerate(rows)])
    for lg in np.unique(lgs[ok]):
        sel = ok & (lgs == lg)
        proj.use_region(adaptive.at(float(lg)))
        out[sel] = proj.stability_margin(vd[sel], i[sel])
    return out, ok


def filter_changes(result: Any, region: StabilityRegion | None = None
                   ) -> dict[str, FilterChanges]:
    """Every action each stability-filtered controller's filter changed, and why.

    ``region`` is the run's region model (default: loaded from its config).
    Controllers without a stability filter are left out.
    """
    cfg = result.config.to_dict()
    params, own = system_and_region(cfg)
    region = own if region is None else region
    picked: dict[str, list[int]] = {}
    for k, r in enumerate(result.rows):
        if r["projected"] and stability_filtered(CONTROLLERS[r["controller"]].projector):
            picked.setdefault(r["controller"], []).append(k)
    out = {}
    for name, idx in picked.items():
        rows = [result.rows[k] for k in idx]
        margin, in_ranges = _tentative_margins(cfg, params, region, name, rows)
        kinds, raw, ex = [], [], []
        for r, m, in_range in zip(rows, margin, in_ranges, strict=True):
            vd = r["vd_before"]
            if r["projector_moved"]:
                # -inf in range: outside the region's domain (a box around the current
                # rating), beyond the operating limits, where the learned set says nothing
                kinds.append("stability" if in_range and np.isfinite(m) and m < 0
                             else "limits")
            else:
                kinds.append("guard" if r["guard_scaled"] else "limits")
            raw.append(operating_point(vd, r["p_raw"], r["q_raw"]))
            ex.append(operating_point(vd, r["p"], r["q"]))
        out[name] = FilterChanges(kind=np.array(kinds), raw=np.array(raw, dtype=float),
                                  executed=np.array(ex, dtype=float), raw_margin=margin,
                                  rows=np.array(idx, dtype=int))
    return out


def projections_at_slices(
    result: Any, region: StabilityRegion | None = None, vds: tuple[float, ...] = PAPER_SLICE_VDS,
    tol: float = SLICE_TOL, changes: dict[str, FilterChanges] | None = None,
) -> tuple[tuple[float, ...], dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]]:
    """The changed actions within ``tol`` of a slice of ``vds``, moved onto it.

    Returns ``(vds, {controller: {kind: (raw, executed)}})`` (kinds of
    :data:`MOVE_KINDS`; both point sets carry the slice's vd). ``changes``
    defaults to :func:`filter_changes` of ``result``.
    """
    changes = filter_changes(result, region) if changes is None else changes
    levels = np.asarray(vds, dtype=float)
    out: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    for name, ch in changes.items():
        if ch.kind.size == 0 or levels.size == 0:
            continue
        dist = np.abs(ch.raw[:, [0]] - levels[None, :])
        near = levels[np.argmin(dist, axis=1)]
        keep = dist.min(axis=1) <= tol
        out[name] = {}
        for kind in MOVE_KINDS:
            sel = keep & (ch.kind == kind)
            raw, ex = ch.raw[sel].copy(), ch.executed[sel].copy()
            raw[:, 0] = ex[:, 0] = near[sel]
            out[name][kind] = (raw, ex)
    return tuple(float(v) for v in levels), out


def roc_points(region: StabilityRegion, seed: int,
               n: int = 20_000) -> tuple[np.ndarray, np.ndarray]:
    """``(truth, probability)`` on ``n`` uniform points of the scan box (seeded)."""
    lim = OperatingLimits()  # the scan box: vd range and +-i_max on both currents
    rng = np.random.default_rng(seed)
    ops = np.column_stack([rng.uniform(lim.v_min, lim.v_max, n),
                           rng.uniform(-lim.i_max, lim.i_max, n),
                           rng.uniform(-lim.i_max, lim.i_max, n)])
    return eigen_stability(ops, region.params).stable, region.probability(ops)


def raw_unstable_point(region: StabilityRegion) -> tuple[float, float, float]:
    """Fig. 12's tentative point: the paper's (171.5 V, 18 A, -8.7 A) where it is unstable.

    On a system where that point is stable, the first truly unstable point of
    :data:`cisopt.projection.SLICE_CANDIDATES` at 171.5 V (the paper's point if none is).
    """
    vd = FIG12_RAW_POINT[0]
    cands = np.array([FIG12_RAW_POINT] + [(vd, a, b) for a, b in SLICE_CANDIDATES])
    unstable = ~eigen_stability(cands, region.params).stable
    k = int(np.argmax(unstable)) if unstable.any() else 0
    return tuple(float(x) for x in cands[k])


def time_domain(region: StabilityRegion, seconds: float = 2.0) -> dict[str, SimulationResult]:
    """The nonlinear model at a raw unstable point and at its bisection projection (Fig. 12)."""
    raw = raw_unstable_point(region)
    vd, id_, iq = raw
    res = make_projector("bisection", region=region).project([(vd * id_, vd * iq)], vd)
    target = tuple(float(x) for x in res.op[0])
    kw = {"kick": 0.0, "angle_kick": 0.05}
    return {"raw tentative action": simulate(raw, seconds, region.params, **kw),
            "projected (bisection)": simulate(target, seconds, region.params, **kw)}


_SEED_DIR = re.compile(r"seed-(\d+)$")


def agent_logs(folder: Path) -> list[Path]:
    """The training logs of one agent folder, by seed: ``seed-<k>/training_log.csv``.

    Seeds in numeric order; a folder without seed folders (the one-seed
    layout) has its own ``training_log.csv``. As
    :func:`~cisopt.agents.seed_policies` picks the policies: where seed
    folders exist, a ``training_log.csv`` beside them is not one of the runs.
    """
    folder = Path(folder)
    seeds = []
    if folder.is_dir():
        for d in folder.iterdir():
            m = _SEED_DIR.match(d.name)
            if m and d.is_dir() and (d / "training_log.csv").is_file():
                seeds.append((int(m.group(1)), d / "training_log.csv"))
    if seeds:
        return [p for _, p in sorted(seeds)]
    own = folder / "training_log.csv"
    return [own] if own.is_file() else []


def training_logs(result: Any) -> dict[str, list[Path]]:
    """The training logs of every agent in the run, every seed found, either layout.

    ``{agent: [path, ...]}`` from the run's own agents and system, where the
    run's policies are (:func:`~cisopt.benchmark.controllers.policy_path`,
    its override or the agent shipped for the system, else the paper's): the
    logs of the policy's folder, or, where that is a ``seed-<k>`` folder,
    of every seed beside it (:func:`agent_logs`). An agent without any log
    has an empty list.
    """
    cfg = result.config
    logs: dict[str, list[Path]] = {}
    for name in cfg.controllers:
        spec = CONTROLLERS[name]
        if not spec.agent or spec.agent in logs:
            continue
        folder = policy_path(spec.agent, cfg.agents, cfg.system).parent
        found = agent_logs(folder.parent) if _SEED_DIR.match(folder.name) else []
        logs[spec.agent] = found or agent_logs(folder)
    return logs


def figure_data(result: Any) -> FigureData:
    """Everything the figures of ``result`` draw (module doc)."""
    _, region = system_and_region(result.config.to_dict())
    changes = filter_changes(result, region)
    vds, projections = projections_at_slices(result, region, changes=changes)
    truth, prob = roc_points(region, result.config.seed)
    return FigureData(region=region, slice_vds=vds, projections=projections, roc_truth=truth,
                      roc_probability=prob, simulations=time_domain(region),
                      training_logs=training_logs(result),
                      projection_counts={k: v.counts() for k, v in changes.items()})
