"""`cisopt bench grid`: is a projected point truly stable when the grid is not the nominal one?

``n`` tentative operating points are drawn uniformly over the region's
domain ``(vd, id, iq)`` (as ``cisopt project`` takes them), projected by one
projector (default the paper's bisection) onto each region, and every
projected point is labelled by the closed-loop eigenvalues of each grid of a
lattice ``Lg x Rg``. A fixed region (nominal, margin, robust) projects once
for all grids; a grid-adaptive region projects twice: conditioned on the
*true* ``Lg`` of each grid (what a perfect estimate gives) and on the upper
end of its range (what it gives before the estimate has converged).

Per (region, grid): the share of projected points that are truly unstable,
the share with a true margin ``-max Re lambda`` below ``margin`` (1/s), and
the smallest true margin.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from cisopt.model import GridFollowingVSC, eigen_stability
from cisopt.projection.registry import make_projector
from cisopt.region import GridAdaptiveRegion, StabilityRegion

__all__ = ["GridBenchRow", "bench_grid", "format_grid_table", "grid_rows_as_dicts", "DEFAULT_LGS",
           "DEFAULT_RGS"]

#: Grid inductances of the lattice (H): 12 to 32 mH in 2 mH steps.
DEFAULT_LGS: tuple[float, ...] = tuple(round(x, 6) for x in np.arange(12e-3, 32.001e-3, 2e-3))
#: Grid resistances of the lattice (Ohm).
DEFAULT_RGS: tuple[float, ...] = (0.0, 0.5)


@dataclass(frozen=True)
class GridBenchRow:
    """One (region, grid) cell."""

    region: str
    lg: float
    rg: float
    n: int
    unstable_share: float
    below_margin_share: float
    min_margin: float


def _project(region: StabilityRegion, ops: np.ndarray, method: str) -> np.ndarray:
    proj = make_projector(method, region=region)
    out = np.empty_like(ops)
    for k in range(len(ops)):  # one call per point, as a filter does
        out[k] = proj.project_currents(ops[k : k + 1]).op[0]
    return out


def bench_grid(regions: dict[str, Any], *, n: int = 1500, seed: int = 0,
               lgs: tuple[float, ...] = DEFAULT_LGS, rgs: tuple[float, ...] = DEFAULT_RGS,
               method: str = "bisection", margin: float = 0.01) -> list[GridBenchRow]:
    """Rows for each region of ``regions`` (``{name: StabilityRegion | GridAdaptiveRegion}``)."""
    first = next(iter(regions.values()))
    domain = np.asarray(first.domain, dtype=float)
    nominal = first.params
    rng = np.random.default_rng([seed, 31])
    ops = domain[:, 0] + (domain[:, 1] - domain[:, 0]) * rng.random((n, 3))
    models = {(lg, rg): GridFollowingVSC(nominal.replace(Lg=lg, Rg=rg))
              for lg in lgs for rg in rgs}
    rows: list[GridBenchRow] = []

    def score(name: str, pts: np.ndarray, lg: float, rg: float) -> None:
        m = eigen_stability(pts, model=models[(lg, rg)]).margin
        rows.append(GridBenchRow(name, lg, rg, n, float((~(m > 0)).mean()),
                                 float((m < margin).mean()), float(m.min())))

    for name, region in regions.items():
        if isinstance(region, GridAdaptiveRegion):
            lo, hi = region.lg_range
            worst = _project(region.at(hi), ops, method)
            for lg in lgs:
                known = _project(region.at(min(max(lg, lo), hi)), ops, method)
                for rg in rgs:
                    score(f"{name} (Lg known)", known, lg, rg)
                    score(f"{name} (Lg unknown: {1e3 * hi:g} mH)", worst, lg, rg)
        else:
            pts = _project(region, ops, method)
            for lg in lgs:
                for rg in rgs:
                    score(name, pts, lg, rg)
    return rows


def format_grid_table(rows: list[GridBenchRow]) -> str:
    """A Markdown table: one row per region, one column per Lg (worst over Rg), unstable %."""
    names = list(dict.fromkeys(r.region for r in rows))
    lgs = sorted({r.lg for r in rows})
    head = "| region | " + " | ".join(f"{1e3 * lg:g} mH" for lg in lgs) + \
        " | min true margin (1/s) |"
    lines = [head, "|" + "---|" * (len(lgs) + 2)]
    for name in names:
        rs = [r for r in rows if r.region == name]
        cells = []
        for lg in lgs:
            worst = max((r for r in rs if r.lg == lg), key=lambda r: r.unstable_share)
            cells.append(f"{100 * worst.unstable_share:.1f} %")
        lines.append(f"| {name} | " + " | ".join(cells) +
                     f" | {min(r.min_margin for r in rs):.4f} |")
    return "\n".join(lines)


def grid_rows_as_dicts(rows: list[GridBenchRow]) -> list[dict[str, Any]]:
    """JSON-able rows."""
    return [asdict(r) for r in rows]
