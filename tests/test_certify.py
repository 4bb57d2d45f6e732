"""The certified region: the structure the proof rests on, its soundness, the file, the projector.

Every soundness check here compares the certificate with an independent
truth: the eigenvalues of the closed loop at random points inside the
cells (never the certifier's own arithmetic).
"""

from __future__ import annotations

import numpy as np
import pytest

from cisopt.errors import InvalidParameterError
from cisopt.model import CellCertifier, GridFollowingVSC, Verdict, eigen_stability, system_params
from cisopt.projection import Status, make_projector, nearest_in_rectangles
from cisopt.region import (
    Certificate,
    CertificateFileError,
    certify_region,
    load_default_certificate,
    merge_boxes,
    sample_cells,
)

PRESETS = ["paper", "dc-link", "pq", "pq-lcl", "lcl"]
#: A corner of the operating box that holds stable, unstable and boundary cells.
SUB = ((160.0, 180.0), (0.0, 20.0), (-20.0, 0.0))


# ---------------------------------------------------------------- structure
@pytest.mark.parametrize("system", PRESETS)
def test_closed_loop_matrix_is_quadratic_in_the_operating_point(system):
    """Degree <= 2: along any line, third differences vanish (to round-off)."""
    model = GridFollowingVSC(system_params(system))
    rng = np.random.default_rng(3)
    for _ in range(5):
        x0 = np.array([rng.uniform(110, 190), rng.uniform(-15, 15), rng.uniform(-15, 15)])
        d = rng.normal(size=3) * np.array([20.0, 5.0, 5.0])
        A = model.closed_loop_matrix(x0 + np.arange(4)[:, None] * d[None])
        third = A[3] - 3 * A[2] + 3 * A[1] - A[0]
        scale = np.abs(A).max()
        assert np.abs(third).max() <= 1e-9 * scale


@pytest.mark.parametrize("system", PRESETS)
def test_curvature_is_the_constant_second_derivative(system):
    """S_k from the whole box equals the second difference at any other point and step."""
    cert = CellCertifier(system_params(system), verify=False)
    rng = np.random.default_rng(4)
    x0 = np.array([rng.uniform(120, 180), rng.uniform(-10, 10), rng.uniform(-10, 10)])
    for k, step in enumerate((7.0, 3.0, 2.5)):
        e = np.zeros(3)
        e[k] = step
        A = cert.model.closed_loop_matrix(np.array([x0 - e, x0, x0 + e]))
        second = (A[0] - 2 * A[1] + A[2]) / (2 * step ** 2)
        assert np.allclose(second, cert.S[k], rtol=1e-6, atol=1e-8 * np.abs(A).max())


def test_normalized_pll_and_bad_margins_are_refused():
    with pytest.raises(InvalidParameterError, match="pll_input"):
        CellCertifier(system_params("paper", ["pll_input=normalized"]))
    with pytest.raises(InvalidParameterError, match="sigma"):
        CellCertifier(sigma=-1.0)
    with pytest.raises(InvalidParameterError, match="shape"):
        CellCertifier(verify=False).certify(np.zeros((2, 3)), np.zeros((3, 3)))


# ---------------------------------------------------------------- verdicts
def test_cell_verdicts_agree_with_eigenvalues_at_their_points():
    """Small cells far from the boundary are decided, and as the eigenvalues say."""
    rng = np.random.default_rng(5)
    c = rng.uniform([110, -18, -18], [190, 18, 18], size=(60, 3))
    h = np.array([0.5, 0.1, 0.1])
    res = CellCertifier().certify(c - h, c + h)
    truth = eigen_stability(c).stable
    dec = res.verdict != Verdict.UNKNOWN
    assert dec.mean() > 0.7
    assert np.all((res.verdict[dec] == Verdict.STABLE) == truth[dec])
    assert res.verified[dec].all()


def test_a_cell_across_the_boundary_is_never_decided():
    """A cell that holds stable and unstable points is unknown at any size the BnB tries."""
    op = np.array([171.5, 18.0, -8.7])  # unstable; (171.5, 13.1, -6.3) is stable
    lo = np.array([[171.0, 13.1, -8.7]])
    hi = np.array([[172.0, 18.0, -6.3]])
    inside = np.array([[171.5, 13.1, -6.3], op])
    assert eigen_stability(inside).stable.tolist() == [True, False]
    assert CellCertifier().certify(lo, hi).verdict.tolist() == [Verdict.UNKNOWN]


@pytest.fixture(scope="module")
def small_cert():
    return certify_region(domain=SUB, grid=(2, 4, 4), min_width=(2.5, 0.3125, 0.3125))


@pytest.mark.parametrize("sigma", [0.0, 0.8])
def test_certified_cells_hold_at_random_points_by_eigenvalues(sigma, small_cert):
    cert = small_cert if sigma == 0.0 else certify_region(
        sigma=sigma, domain=SUB, grid=(2, 4, 4), min_width=(2.5, 0.3125, 0.3125))
    assert cert.sigma == sigma
    sh = cert.shares()
    assert sh["stable"] > (0.3 if sigma == 0.0 else 0.1) and sh["unstable"] > 0.02
    rng = np.random.default_rng(11)
    for verdict, want in ((Verdict.STABLE, True), (Verdict.UNSTABLE, False)):
        pts = sample_cells(cert, verdict, 4000, rng)
        margin = eigen_stability(pts, cert.params).margin
        assert np.all((margin > sigma) == want), verdict


def test_a_wrong_enclosure_is_caught_by_the_soundness_check():
    """Enclose each cell by its centre alone (a wrong bound): eigenvalues find violations."""

    class CentreOnly(CellCertifier):
        def certify(self, lo, hi):
            c = (np.asarray(lo) + np.asarray(hi)) / 2
            return super().certify(c, c)

    wrong = certify_region(domain=SUB, grid=(2, 4, 4), min_width=(5.0, 1.25, 1.25),
                           certifier=CentreOnly(verify=False))
    pts = sample_cells(wrong, Verdict.STABLE, 20_000, np.random.default_rng(2))
    assert (~eigen_stability(pts).stable).any()


# ---------------------------------------------------------------- the file
def test_certificate_file_round_trip_and_corruption(tmp_path, small_cert):
    path = tmp_path / "cert.npz"
    sha = small_cert.save(path)
    back = Certificate.load(path)
    assert back.sha256 == sha == small_cert.sha256
    assert np.array_equal(back.verdict, small_cert.verdict)
    assert back.params == small_cert.params and back.sigma == small_cert.sigma
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    bad = tmp_path / "bad.npz"
    bad.write_bytes(bytes(raw))
    with pytest.raises(CertificateFileError, match="bad.npz"):
        Certificate.load(bad)
    with pytest.raises(CertificateFileError, match="missing.npz"):
        Certificate.load(tmp_path / "missing.npz")


def test_merged_boxes_are_the_same_union(small_cert):
    s = small_cert.verdict == Verdict.STABLE
    lo, hi = merge_boxes(small_cert.lo[s], small_cert.hi[s])
    assert lo.shape[0] < s.sum()
    vol = lambda a, b: float(np.prod(b - a, axis=1).sum())  # noqa: E731
    assert vol(lo, hi) == pytest.approx(vol(small_cert.lo[s], small_cert.hi[s]), rel=1e-12)
    rng = np.random.default_rng(8)
    pts = rng.uniform([160, 0, -20], [180, 20, 0], size=(3000, 3))
    in_cells = np.array([np.any(np.all((small_cert.lo[s] <= p) & (p <= small_cert.hi[s]),
                                       axis=1)) for p in pts])
    assert np.array_equal(small_cert.contains(pts), in_cells)


# ---------------------------------------------------------------- projection
def test_nearest_in_rectangles_against_a_dense_search():
    rng = np.random.default_rng(9)
    for _ in range(30):
        lo = rng.uniform(-20, 15, size=(6, 2))
        hi = lo + rng.uniform(0.5, 8, size=(6, 2))
        r = rng.uniform(8, 20)
        x = rng.uniform(-25, 25, size=2)
        p, d = nearest_in_rectangles(x, lo, hi, r)
        g = np.stack(np.meshgrid(np.linspace(-25, 25, 801), np.linspace(-25, 25, 801)), -1)
        g = g.reshape(-1, 2)
        ok = (np.hypot(*g.T) <= r) & np.any(
            np.all((g[:, None] >= lo[None]) & (g[:, None] <= hi[None]), axis=2), axis=1)
        if not ok.any():
            assert p is None
            continue
        best = np.hypot(*(g[ok] - x).T).min()
        assert p is not None and np.hypot(*p) <= r + 1e-9
        assert np.any(np.all((lo - 1e-9 <= p) & (p <= hi + 1e-9), axis=1))
        assert d <= best + 1e-9  # nearer than every feasible grid point, and feasible


@pytest.mark.parametrize("system", ["paper", "dc-link"])
@pytest.mark.parametrize("name", ["certified", "bisection+gate"])
def test_certified_filters_execute_only_truly_stable_points(name, system):
    from cisopt.region import load_default_region

    region = load_default_region(system_params(system))
    proj = make_projector(name, region=region)
    assert proj.certificate.params == region.params
    rng = np.random.default_rng(10)
    ops = rng.uniform([105, -20, -20], [195, 20, 20], size=(120, 3))
    res = proj.project_currents(ops)
    assert (res.status != Status.INFEASIBLE).all()
    assert proj.certificate.contains(res.op).all()
    assert eigen_stability(res.op, region.params).stable.all()
    if name == "bisection+gate":
        fell = res.status == Status.FALLBACK
        assert all("certified gate" in res.reason[k] for k in np.flatnonzero(fell))


@pytest.mark.parametrize("name", ["certified", "bisection+gate"])
def test_a_certificate_that_returns_nan_admits_nothing(name, monkeypatch):
    proj = make_projector(name)
    nan = np.full((3, 2), np.nan)
    monkeypatch.setattr(proj.certificate._index, "at", lambda vd: (nan, nan))
    # every membership test compares with NaN boxes: False
    monkeypatch.setattr(proj.certificate._index, "contains",
                        lambda o: np.zeros(np.asarray(o).shape[0], dtype=bool))
    res = proj.project_currents([(171.5, 18.0, -8.7), (150.0, 2.0, 1.0)])
    assert np.all(res.status == Status.INFEASIBLE) and np.all(res.action == 0.0)


@pytest.mark.parametrize(("system", "share"), [("paper", 0.95), ("dc-link", 0.90)])
def test_the_shipped_certificates_cover_most_of_the_stable_volume(system, share):
    cert = load_default_certificate(system_params(system))
    assert cert.metadata["verified"] is True and cert.sigma == 0.0
    pts = np.random.default_rng(13).uniform([100, -20, -20], [200, 20, 20], size=(20_000, 3))
    truth = eigen_stability(pts, cert.params).stable.mean()  # independent of the file
    assert cert.shares()["stable"] / truth >= share


@pytest.mark.slow
@pytest.mark.parametrize("which", ["paper", "non-convex"])
def test_shipped_certificates_hold_at_1e5_random_points(which):
    from cisopt.region import default_certificate_path

    params = system_params("paper" if which == "paper" else "dc-link")
    path = default_certificate_path(params)
    if which != "paper" and not path.is_file():
        params = system_params("pq-lcl")
        path = default_certificate_path(params)
    cert = Certificate.load(path)
    pts = sample_cells(cert, Verdict.STABLE, 100_000, np.random.default_rng(12))
    assert (eigen_stability(pts, cert.params).margin > cert.sigma).all()


# ---------------------------------------------------------------- the third truth
def test_stationary_frame_simulation_with_exact_delay_matches_the_eigenvalues():
    """An independent model (alpha-beta, exact delay) grows as the linear model's poles say."""
    from cisopt.model.timedomain import simulate_stationary

    ops = np.array([(171.5, 18.0, -8.7), (171.5, 13.1, -6.3)])
    lam = -eigen_stability(ops).margin  # +0.899 and -0.205 1/s
    res = simulate_stationary(ops, seconds=1.6)
    assert res.growth_rate[0] > 0 > res.growth_rate[1]
    assert np.abs(res.growth_rate - lam).max() < 0.06


def test_stationary_frame_simulation_refuses_bad_input():
    from cisopt.model.timedomain import simulate_stationary

    with pytest.raises(InvalidParameterError, match="delay_frame"):
        simulate_stationary([(150.0, 1.0, 0.0)], delay_frame="rotating")
    with pytest.raises(InvalidParameterError, match="seconds"):
        simulate_stationary([(150.0, 1.0, 0.0)], seconds=0.0)


def test_rectangles_at_a_vd_are_exactly_the_boxes_that_contain_it():
    """The per-bin index against brute force, bin edges included, with and without margin."""
    cert = load_default_certificate()
    vds = np.concatenate([np.random.default_rng(14).uniform(100, 200, 200),
                          np.linspace(100, 200, 201)])
    for margin in (0.0, 1e-5):
        d = np.array([margin, margin])
        for vd in vds:
            lo, hi = cert.rectangles(vd, margin)
            sel = (cert.boxes_lo[:, 0] <= vd) & (vd <= cert.boxes_hi[:, 0])
            want_lo, want_hi = cert.boxes_lo[sel, 1:] + d, cert.boxes_hi[sel, 1:] - d
            ok = np.all(want_hi >= want_lo, axis=1)
            got = {tuple(r) for r in np.column_stack([lo, hi])}
            assert got == {tuple(r) for r in np.column_stack([want_lo[ok], want_hi[ok]])}, vd
