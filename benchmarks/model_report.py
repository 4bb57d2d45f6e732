"""The model facts quoted in the README: hardware points, boundary, GNC agreement.

Run:  python benchmarks/model_report.py

Prints (1) the paper's two hardware points at vd = 171.5 V under each
reading of the PLL gains, (2) where the stability boundary lies on the ray
through the unstable hardware point, (3) the agreement of the full GNC and
of the paper's band-limited GNC with the eigenvalue ground truth, on the
paper grid and on 5,000 random points, with the kind of every error.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq

from cisopt.model import (
    GRID_PRESETS,
    GridFollowingVSC,
    VSCParams,
    eigen_stability,
    gnc_band,
    gnc_full,
)

HW = [(171.5, 18.0, -8.7), (171.5, 13.1, -6.3)]


def hardware() -> None:
    print("== hardware points at vd = 171.5 V (paper: first unstable, second stable)")
    for pll in ("per_unit", "normalized", "volts"):
        r = eigen_stability(HW, VSCParams(pll_input=pll))
        cells = ", ".join(
            f"({o[1]:g}, {o[2]:g}) A: {'stable' if s else 'UNSTABLE'} "
            f"(margin {m:+.3f} 1/s, mode {f:.2f} Hz)"
            for o, s, m, f in zip(HW, r.stable, r.margin, r.critical_hz, strict=True)
        )
        print(f"  pll_input={pll:10s} {cells}")


def ray() -> None:
    model = GridFollowingVSC()
    vd, id_, iq = HW[0]

    def margin(s: float) -> float:
        return float(eigen_stability((vd, s * id_, s * iq), model=model).margin[0])

    s_star = brentq(margin, 0.5, 1.0, xtol=1e-10)
    s_proj = np.hypot(13.1, -6.3) / np.hypot(id_, iq)
    print("== boundary on the ray from (0, 0) through (18.0, -8.7) A at vd = 171.5 V")
    print(f"  boundary at s = {s_star:.4f} of the unstable point: "
          f"(id, iq) = ({s_star * id_:.2f}, {s_star * iq:.2f}) A, |i| = "
          f"{s_star * np.hypot(id_, iq):.2f} A")
    off = np.degrees(np.arctan2(-6.3, 13.1) - np.arctan2(iq, id_))
    print(f"  the paper's projected point (13.1, -6.3) A lies at s = {s_proj:.4f} "
          f"(angle {off:+.2f} deg off the ray), "
          f"{(s_star - s_proj) * np.hypot(id_, iq):.2f} A inside the boundary")


def agreement() -> None:
    model = GridFollowingVSC()
    rng = np.random.default_rng(20261213)
    n = 5000
    rand = np.column_stack(
        [rng.uniform(100, 200, n), rng.uniform(-20, 20, n), rng.uniform(-20, 20, n)]
    )
    sets = {
        "paper grid (18,081)": GRID_PRESETS["paper-count"].operating_points(),
        "5,000 random, id in [-20, 20]": rand,
    }
    print("== label agreement with eigenvalues")
    for name, ops in sets.items():
        e = eigen_stability(ops, model=model)
        g = gnc_full(ops, model=model)
        b = gnc_band(ops, model=model)
        print(f"  {name}: {100 * e.stable.mean():.2f} % stable")
        dis = g.stable != e.stable
        print(f"    full GNC: {100 * (1 - dis.mean()):.3f} % agree "
              f"({dis.sum()} disagree, max |eig margin| of those "
              f"{np.abs(e.margin[dis]).max() if dis.any() else 0:.3g} 1/s; "
              f"{(~g.resolved).sum()} unresolved)")
        fs = b.stable & ~e.stable
        fu = ~b.stable & e.stable
        static = e.critical_hz == 0
        osc = fs & ~static
        print(f"    band-limited GNC (1-100 Hz, 1 Hz steps): {100 * (1 - (fs | fu).mean()):.2f} % "
              f"agree; {fs.sum()} unstable called stable ({(fs & static).sum()} static "
              f"real-mode, {osc.sum()} oscillatory at "
              f"{e.critical_hz[osc].min() if osc.any() else 0:.1f}-"
              f"{e.critical_hz[osc].max() if osc.any() else 0:.1f} Hz with margin >= "
              f"{e.margin[osc].min() if osc.any() else 0:.2f} 1/s); "
              f"{fu.sum()} stable called unstable")


if __name__ == "__main__":
    hardware()
    ray()
    agreement()
