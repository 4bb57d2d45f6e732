"""The data behind a comparison run's figures, computed apart from any drawing.

:func:`figure_data` takes a :class:`~cisopt.benchmark.CompareResult` and
computes, on the run's own system and region model (``config.system``,
``config.region``):

* the projections the stability filters made during the run, grouped at
  four slice voltages (paper Figs. 5-6);
* DNN2's probability against the eigenvalue truth on 20,000 uniform points,
  seeded by the run's seed (paper Fig. 7);
* the nonlinear time-domain response at the paper's raw unstable test point
  (another truly unstable one on a system where it is stable) and at its
  bisection projection (paper Fig. 12);
* where the agents' training logs are (paper Figs. 8 and 10).

:mod:`cisopt.benchmark.figures` draws them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.benchmark.config import system_and_region
from cisopt.benchmark.controllers import CONTROLLERS, policy_path
from cisopt.model import (
    OperatingLimits,
    SimulationResult,
    eigen_stability,
    operating_point,
    simulate,
)
from cisopt.projection import PROJECTORS, SLICE_CANDIDATES, make_projector
from cisopt.region import StabilityRegion

__all__ = ["FigureData", "figure_data", "FIG12_RAW_POINT", "stability_filtered",
           "raw_unstable_point"]

#: The paper's hardware test point: (vd, id, iq) = (171.5 V, 18 A, -8.7 A), unstable.
FIG12_RAW_POINT = (171.5, 18.0, -8.7)


@dataclass(frozen=True)
class FigureData:
    """What the figures of one run show (see the module doc).

    Attributes:
        region: The run's region model.
        slice_vds: Slice voltages of Figs. 5-6 (V).
        projections: ``{controller: (raw, executed)}`` operating points
            ``(n, 3)`` drawn at their nearest slice's vd.
        roc_truth, roc_probability: Eigenvalue truth and DNN2's P(stable)
            on the uniform points of Fig. 7.
        simulations: ``{label: SimulationResult}`` of Fig. 12.
        training_logs: ``{agent: path of training_log.csv}``.
    """

    region: StabilityRegion
    slice_vds: tuple[float, ...]
    projections: dict[str, tuple[np.ndarray, np.ndarray]]
    roc_truth: np.ndarray
    roc_probability: np.ndarray
    simulations: dict[str, SimulationResult]
    training_logs: dict[str, Path]


def stability_filtered(projector: str | None) -> bool:
    """Whether a controller's filter (a registered projector name, None: none) checks stability."""
    return projector is not None and PROJECTORS[projector].guarantee.enforces_stability


def projections_at_slices(result: Any) -> tuple[tuple[float, ...],
                                                dict[str, tuple[np.ndarray, np.ndarray]]]:
    """The stability filters' projections of a run, each at its nearest of four slices."""
    proj: dict[str, tuple[list, list]] = {}
    for r in result.rows:
        spec = CONTROLLERS[r["controller"]]
        if not r["projected"] or not stability_filtered(spec.projector):
            continue
        vd = r["vd_before"]
        raw = operating_point(vd, r["p_raw"], r["q_raw"])
        ex = operating_point(vd, r["p"], r["q"])
        proj.setdefault(r["controller"], ([], []))
        proj[r["controller"]][0].append(raw)
        proj[r["controller"]][1].append(ex)
    if not proj:
        return (), {}
    allv = np.concatenate([np.asarray(v[0])[:, 0] for v in proj.values()])
    levels = np.unique(np.round(np.quantile(allv, [0.125, 0.375, 0.625, 0.875]), 0))
    arrays = {}
    for name, (raw, ex) in proj.items():
        raw, ex = np.asarray(raw), np.asarray(ex)
        near = levels[np.argmin(np.abs(raw[:, [0]] - levels[None, :]), axis=1)]
        keep = np.abs(raw[:, 0] - near) <= 2.5
        raw, ex = raw[keep].copy(), ex[keep].copy()
        raw[:, 0] = ex[:, 0] = near[keep]
        arrays[name] = (raw, ex)
    return tuple(float(v) for v in levels), arrays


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


def training_logs(result: Any) -> dict[str, Path]:
    """The training log of every agent in the run, from the run's own agents and system."""
    cfg = result.config
    logs: dict[str, Path] = {}
    for name in cfg.controllers:
        spec = CONTROLLERS[name]
        if spec.agent:
            path = policy_path(spec.agent, cfg.agents, cfg.system)
            logs.setdefault(spec.agent, path.parent / "training_log.csv")
    return logs


def figure_data(result: Any) -> FigureData:
    """Everything the figures of ``result`` draw (module doc)."""
    _, region = system_and_region(result.config.to_dict())
    vds, projections = projections_at_slices(result)
    truth, prob = roc_points(region, result.config.seed)
    return FigureData(region=region, slice_vds=vds, projections=projections, roc_truth=truth,
                      roc_probability=prob, simulations=time_domain(region),
                      training_logs=training_logs(result))
