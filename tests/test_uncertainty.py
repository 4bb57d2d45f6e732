"""Stability with margin and over a box of grids (cisopt.model.uncertainty), checked independently.

Every reference here is computed in the test from the closed-loop matrix with
``np.linalg.eigvals`` (never through :func:`eigen_stability`), per grid of the
lattice for the robust truth.

What the worst-case report finds on the paper's system (seeded random points over
vd 100-200 V, id and iq -20..20 A; Lg 12-32 mH, Rg 0-0.5 Ohm):

* plain stability shrinks as Lg grows (about 97 % of points at 12 mH, 84-85 %
  at 20 mH, 66-69 % at 32 mH) and the stable sets are nested (no exception in
  20,000 points): a point stable at 32 mH is stable at 20 and 12 mH, one
  stable at 20 mH is stable at 12 mH;
* the worst margin over the 6 x 2 lattice lies at an end of the Lg range for
  all but 0.07 % (20,000 points) to 0.3 % (1,500 points) of points; where an
  interior grid is strictly worse than both ends it is by at most ~2e-3 1/s (a
  flat, Lg-insensitive mode), and the plain robust label never differs from the
  one judged at the two ends only;
* the worst grid is the largest Lg for every point that is not robustly
  stable, but for about 70 % of the robustly stable points it is the
  *smallest* Lg: a well-damped point's slowest mode decays slower on a stiffer
  grid. Sets *with margin* are therefore not nested in Lg: at sigma = 4 1/s,
  19-21 % of points meet the margin at 12 mH and 36-37 % at 32 mH (16-17 % of
  points meet it at 32 mH and not at 12 mH; at sigma = 2, 0.1 %). The robust
  truth must check the whole lattice, not only the weakest grid.
"""

from __future__ import annotations

import numpy as np
import pytest

from cisopt.errors import InvalidParameterError
from cisopt.model import (
    DEFAULT_GRID_SET,
    GridFollowingVSC,
    GridSet,
    GroundTruth,
    StabilityRequirement,
    VSCParams,
    min_damping,
)

PAPER = VSCParams()


def _ops(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(100, 200, n), rng.uniform(-20, 20, n),
                            rng.uniform(-20, 20, n)])


def _poles(params: VSCParams, ops: np.ndarray) -> np.ndarray:
    return np.linalg.eigvals(GridFollowingVSC(params).closed_loop_matrix(ops))


def _margin(poles: np.ndarray) -> np.ndarray:
    return -poles.real.max(axis=1)


def _damping(poles: np.ndarray) -> np.ndarray:
    """Smallest -Re/|lambda| over the poles with a non-zero imaginary part (1 if none)."""
    out = np.ones(poles.shape[0])
    for i, row in enumerate(poles):
        osc = row[np.abs(row.imag) > 1e-9 * np.abs(row)]
        if osc.size:
            out[i] = np.min(-osc.real / np.abs(osc))
    return out


# ------------------------------------------------------------------ StabilityRequirement
def test_margin_and_damping_match_eigvals():
    ops = _ops(300, 1)
    ref = _poles(PAPER, ops)
    res = StabilityRequirement(sigma=1.0, zeta_min=0.02).evaluate(ops)
    np.testing.assert_allclose(res.margin, _margin(ref), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(res.damping, _damping(ref), rtol=1e-9, atol=1e-12)
    want = (_margin(ref) >= 1.0) & (_damping(ref) >= 0.02)
    assert np.array_equal(res.ok, want)
    # the paper's slowest mode is lightly damped: stable damping ratios lie in (0, 0.1]
    stable = _margin(ref) > 0
    assert stable.any() and (~stable).any()
    assert 0.0 < _damping(ref)[stable].min() and _damping(ref)[stable].max() <= 0.1
    assert _margin(ref)[stable].max() < 15.0


def test_damping_not_computed_without_zeta_min():
    res = StabilityRequirement(sigma=1.0).evaluate(_ops(5, 2))
    assert np.isnan(res.damping).all()


def test_holds_strict_at_zero_sigma_inclusive_above():
    plain = StabilityRequirement()
    assert plain.plain
    assert plain.holds(np.array([0.0, 1e-12, -1e-3, 5.0])).tolist() == [False, True, False, True]
    two = StabilityRequirement(sigma=2.0)
    assert not two.plain
    assert two.holds(np.array([2.0, 2.0 - 1e-9, 3.0, 0.0])).tolist() == [True, False, True, False]


def test_holds_at_a_points_own_margin():
    pt = np.array([[171.5, 13.1, -6.3]])
    m = float(_margin(_poles(PAPER, pt))[0])
    assert 0.0 < m < 1.0  # a lightly damped, barely stable point
    assert StabilityRequirement().evaluate(pt).ok[0]
    assert StabilityRequirement(sigma=m * (1 - 1e-6)).evaluate(pt).ok[0]
    assert not StabilityRequirement(sigma=m * (1 + 1e-6)).evaluate(pt).ok[0]


def test_holds_damping():
    r = StabilityRequirement(zeta_min=0.05)
    assert r.holds(np.array([1.0, 1.0, -1.0]), np.array([0.05, 0.0499, 0.9])).tolist() == [
        True, False, False]
    with pytest.raises(InvalidParameterError, match="damping ratio"):
        r.holds(np.array([1.0]))


@pytest.mark.parametrize("kw,needle", [
    ({"sigma": -1.0}, "sigma must be a finite number >= 0 and < 10000; got -1.0"),
    ({"sigma": float("nan")}, "sigma must be a finite number"),
    ({"sigma": float("inf")}, "sigma must be a finite number"),
    ({"sigma": True}, "sigma must be a finite number"),
    ({"zeta_min": 1.0}, "zeta_min must be a finite number >= 0 and < 1; got 1.0"),
    ({"zeta_min": -0.1}, "zeta_min must be a finite number >= 0 and < 1"),
])
def test_requirement_refuses_bad_values(kw, needle):
    with pytest.raises(InvalidParameterError, match=needle.replace("(", r"\(")) as info:
        StabilityRequirement(**kw)
    assert isinstance(info.value, ValueError)


def test_describe_and_to_dict():
    assert StabilityRequirement().describe() == "max Re(lambda) < 0"
    r = StabilityRequirement(sigma=2, zeta_min=0.05)
    assert r.describe() == "max Re(lambda) <= -2 1/s, damping ratio >= 0.05"
    assert r.to_dict() == {"sigma": 2.0, "zeta_min": 0.05}
    assert isinstance(r.sigma, float)


# ------------------------------------------------------------------------- min_damping
def test_min_damping_on_synthetic_poles():
    poles = np.array([
        [-1.0 + 0j, -2.0 + 10.0j, -2.0 - 10.0j],  # one oscillatory pair
        [-1.0 + 0j, -3.0 + 0j, -5.0 + 0j],  # real poles only: 1
        [0.0 + 5.0j, 0.0 - 5.0j, -100.0 + 0j],  # undamped pair: 0, the real pole ignored
        [1.0 + 1.0j, 1.0 - 1.0j, -4.0 + 3.0j],  # unstable pair: negative
        [-0.1 + 0j, -3.0 + 4.0j, -6.0 + 8.0j],  # two pairs, same ratio 0.6
    ])
    want = [2.0 / np.sqrt(104.0), 1.0, 0.0, -1.0 / np.sqrt(2.0), 0.6]
    np.testing.assert_allclose(min_damping(poles), want, rtol=1e-12, atol=1e-15)


# ----------------------------------------------------------------------------- GridSet
@pytest.mark.parametrize("kw,needle", [
    ({"lg_min": 0.0}, "0 < lg_min <= lg_max <= 10 H"),
    ({"lg_min": 40e-3}, "0 < lg_min <= lg_max <= 10 H"),
    ({"lg_max": 11.0}, "0 < lg_min <= lg_max <= 10 H"),
    ({"lg_min": -1e-3}, "lg_min must be a finite number >= 0"),
    ({"lg_max": float("nan")}, "lg_max must be a finite number >= 0"),
    ({"rg_min": -0.1}, "rg_min must be a finite number >= 0"),
    ({"rg_min": 1.0}, "0 <= rg_min <= rg_max <= 1000 Ohm"),
    ({"rg_max": 2e3}, "0 <= rg_min <= rg_max <= 1000 Ohm"),
    ({"n_lg": 0}, r"n_lg must be an integer in \[1, 200\]; got 0"),
    ({"n_rg": 2.0}, r"n_rg must be an integer in \[1, 200\]; got 2.0"),
    ({"n_lg": True}, r"n_lg must be an integer in \[1, 200\]"),
    ({"n_lg": 201}, r"n_lg must be an integer in \[1, 200\]"),
])
def test_grid_set_refuses_bad_fields(kw, needle):
    with pytest.raises(InvalidParameterError, match=needle) as info:
        GridSet(**kw)
    assert isinstance(info.value, ValueError)


def test_grid_set_lattice_includes_the_ends():
    g = GridSet(lg_min=10e-3, lg_max=30e-3, rg_min=0.1, rg_max=0.4, n_lg=5, n_rg=3)
    lat = g.lattice()
    assert len(lat) == 15 and len(set(lat)) == 15
    lgs = sorted({a for a, _ in lat})
    rgs = sorted({b for _, b in lat})
    assert lgs[0] == 10e-3 and lgs[-1] == 30e-3 and len(lgs) == 5
    assert rgs[0] == 0.1 and rgs[-1] == 0.4 and len(rgs) == 3
    np.testing.assert_allclose(np.diff(lgs), 5e-3)
    assert all(g.contains(a, b) for a, b in lat)
    # one level per axis: the weakest grid (largest Lg and Rg)
    assert GridSet(n_lg=1, n_rg=1).lattice() == [(32e-3, 0.5)]
    assert GridSet.from_dict(g.to_dict()) == g
    assert g.params_for(PAPER, 25e-3, 0.2).Lg == 25e-3


def test_grid_set_contains_and_draw():
    g = DEFAULT_GRID_SET
    assert g.contains(12e-3, 0.0) and g.contains(32e-3, 0.5) and g.contains(20e-3)
    assert not g.contains(11.9e-3, 0.0) and not g.contains(32.1e-3, 0.0)
    assert not g.contains(20e-3, 0.51) and not g.contains(20e-3, -0.01)
    draws = [g.draw(np.random.default_rng(7)) for _ in range(2)]
    assert draws[0] == draws[1]  # seeded
    rng = np.random.default_rng(0)
    pts = np.array([g.draw(rng) for _ in range(500)])
    assert all(g.contains(a, b) for a, b in pts)
    assert pts[:, 0].min() < 13e-3 and pts[:, 0].max() > 31e-3  # spans the box


# ------------------------------------------------------------------------- GroundTruth
def test_ground_truth_nominal_is_the_requirement():
    ops = _ops(200, 3)
    req = StabilityRequirement(sigma=0.5, zeta_min=0.03)
    ref = _poles(PAPER, ops)
    want = (_margin(ref) >= 0.5) & (_damping(ref) >= 0.03)
    assert np.array_equal(GroundTruth(PAPER, req).stable(ops), want)


def test_ground_truth_robust_is_and_over_the_lattice():
    ops = _ops(300, 4)
    grids = GridSet(n_lg=3, n_rg=2)
    req = StabilityRequirement(sigma=1.0, zeta_min=0.01)
    truth = GroundTruth(PAPER, req, grids)
    assert len(truth.systems) == 6
    per_grid_ok, margins, dampings = [], [], []
    for lg, rg in grids.lattice():
        ev = _poles(PAPER.replace(Lg=lg, Rg=rg), ops)
        margins.append(_margin(ev))
        dampings.append(_damping(ev))
        per_grid_ok.append((margins[-1] >= 1.0) & (dampings[-1] >= 0.01))
    per_grid_ok = np.array(per_grid_ok)
    res = truth.evaluate(ops)
    assert np.array_equal(res.ok, per_grid_ok.all(axis=0))
    np.testing.assert_allclose(res.margin, np.min(margins, axis=0), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(res.damping, np.min(dampings, axis=0), rtol=1e-9, atol=1e-12)
    # the AND is not trivial here: some points pass one grid and fail another
    some = per_grid_ok.any(axis=0) & ~per_grid_ok.all(axis=0)
    assert some.any() and res.ok.any()


def test_worst_case_report_needs_a_grid_set():
    with pytest.raises(InvalidParameterError, match="grid set"):
        GroundTruth(PAPER).worst_case_report(_ops(3, 0))


def test_worst_case_report_on_the_paper_system():
    """The stable set shrinks as Lg grows; the worst case is (almost always) an end."""
    ops = _ops(1500, 5)
    truth = GroundTruth(PAPER, grids=DEFAULT_GRID_SET)
    rep = truth.worst_case_report(ops)
    assert rep["n"] == 1500 and len(rep["grids"]) == 12
    assert rep["worst_at_lg_max"] + rep["worst_at_lg_min"] + rep["worst_interior"] == (
        pytest.approx(1.0))
    assert rep["worst_interior"] <= 0.01
    assert rep["interior_strictly_worse_than_ends"] <= 0.01
    assert rep["label_differs_from_ends_only"] == 0.0  # plain labels: the ends decide
    # the worst grid is the largest Lg wherever a point is not robustly stable ...
    margins = np.stack([_margin(_poles(p, ops)) for p in truth.systems], axis=1)
    lgs = np.array([p.Lg for p in truth.systems])
    worst_lg = lgs[np.argmin(margins, axis=1)]
    robust = margins.min(axis=1) > 0
    assert (worst_lg[~robust] == lgs.max()).all()
    # ... but for most robustly stable points the smallest Lg has the smaller margin
    assert (worst_lg[robust] == lgs.min()).mean() > 0.5
    assert rep["worst_at_lg_min"] > 0.3


def test_stable_sets_nested_in_lg_but_margin_sets_not():
    ops = _ops(2000, 6)
    m = {lg: _margin(_poles(PAPER.replace(Lg=lg), ops)) for lg in (12e-3, 20e-3, 32e-3)}
    stable = {lg: v > 0 for lg, v in m.items()}
    share = [stable[lg].mean() for lg in (12e-3, 20e-3, 32e-3)]
    assert share[0] > share[1] > share[2] > 0.5  # the stable set shrinks as Lg grows
    assert not (stable[32e-3] & ~stable[12e-3]).any()
    assert not (stable[32e-3] & ~stable[20e-3]).any()
    assert not (stable[20e-3] & ~stable[12e-3]).any()
    # with a decay-rate margin the order reverses: a stiff grid slows the best points down
    four = StabilityRequirement(sigma=4.0)
    ok = {lg: four.holds(v) for lg, v in m.items()}
    assert ok[32e-3].mean() > ok[12e-3].mean()
    assert (ok[32e-3] & ~ok[12e-3]).any()
