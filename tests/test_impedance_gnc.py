"""Impedance three ways and the generalized Nyquist criterion vs eigenvalues."""

from __future__ import annotations

import numpy as np
import pytest

from cisopt.model import GridFollowingVSC, VSCParams
from cisopt.model.gnc import count_ray_crossings, gnc_band, gnc_full
from cisopt.model.impedance import (
    impedance_analytic,
    impedance_by_injection,
    impedance_time_domain,
)
from cisopt.model.scan import GRID_PRESETS
from cisopt.model.stability import eigen_stability
from cisopt.testing import MODEL_OPTION_SETS

OPS = [(155.6, 5.0, 5.0), (171.5, 13.1, -6.3), (120.0, -10.0, 10.0)]
FREQS = np.array([1.0, 7.0, 30.0, 50.0, 76.0, 100.0, 1000.0])


def _rel(Z, Zref):
    return np.abs(Z - Zref) / np.linalg.norm(Zref, axis=(-2, -1), keepdims=True)


def _finite_impedance(opts):
    # Without delay, the ideal voltage feed-forward cancels a d-axis PCC
    # voltage exactly: Yc has a zero column and Zdq is infinite (singular Yc).
    p = VSCParams(**opts)
    return not (p.pade_order == 0 and p.feedforward == "ideal")


def test_ideal_feedforward_without_delay_cancels_the_d_voltage():
    from cisopt.model.impedance import admittance_analytic

    Y = admittance_analytic(OPS, FREQS, VSCParams(pade_order=0))
    assert np.abs(Y[..., :, 0]).max() < 1e-12  # no current from a d-axis voltage
    assert np.abs(Y[..., :, 1]).max() > 1e-6  # the PLL still reacts to vq


@pytest.mark.parametrize("opts", [o for o in MODEL_OPTION_SETS if _finite_impedance(o)])
def test_analytic_equals_two_voltage_injections(opts):
    p = VSCParams(**opts)
    Za = impedance_analytic(OPS, FREQS, p)
    Zi = impedance_by_injection(OPS, FREQS, p, injection="voltage")
    # Zdq is near-singular where the converter is almost an ideal current
    # source, so the round-off bound scales with its condition number; the
    # admittances agree to round-off outright.
    cond = np.linalg.cond(Za)[..., None, None]
    assert (_rel(Zi, Za) < 1e-11 * cond).all()
    assert _rel(np.linalg.inv(Zi), np.linalg.inv(Za)).max() < 1e-9


def test_analytic_equals_two_current_injections_away_from_f0():
    f = FREQS[FREQS != 50.0]
    Za = impedance_analytic(OPS, f)
    Zi = impedance_by_injection(OPS, f, injection="current")
    assert _rel(np.linalg.inv(Zi), np.linalg.inv(Za)).max() < 1e-9


@pytest.mark.parametrize("decoupling", [True, False])
def test_closed_form_impedance_of_a_plain_pi_current_loop(decoupling):
    # No delay, no feed-forward, PLL frozen (gains 0): from
    # Lf di/dt = -(kp + ki/s) i - v - Rf i - w0 Lf J i (+ w0 Lf J i if decoupled)
    # the impedance is Z = (s Lf + Rf + kp + ki/s) I + (1 - dec) w0 Lf J.
    p = VSCParams(pade_order=0, feedforward="off", kp_pll=0.0, ki_pll=0.0,
                  decoupling=decoupling, Rf=0.2)
    f = np.array([3.0, 40.0, 400.0])
    s = 2j * np.pi * f
    Z = impedance_analytic(OPS, f, p)
    J = np.array([[0.0, -1.0], [1.0, 0.0]])
    diag = s * p.Lf + p.Rf + p.kp_i + p.ki_i / s
    expected = diag[:, None, None] * np.eye(2) + (0.0 if decoupling else p.w0 * p.Lf) * J
    assert np.allclose(Z, expected[None], rtol=1e-9, atol=1e-9)


def test_time_domain_matches_analytic():
    # >= 3 operating points x >= 5 frequencies, nonlinear averaged model.
    f = np.array([10.0, 30.0, 55.0, 75.0, 100.0])
    for op in OPS:
        td = impedance_time_domain(op, f, settle=0.6, window=0.4)
        Za = impedance_analytic([op], f)[0]
        assert td.max_modulation < 1.0
        big = np.abs(Za) >= 0.01 * np.abs(Za).max(axis=(-2, -1), keepdims=True)
        mag_err = np.abs(np.abs(td.Z) - np.abs(Za)) / np.abs(Za)
        ph_err = np.degrees(np.abs(np.angle(td.Z / Za)))
        assert mag_err[big].max() < 0.03, (op, mag_err)
        assert ph_err[big].max() < 3.0, (op, ph_err)
        # entries that are ~0 (e.g. Zqd) agree in absolute terms
        assert (_rel(td.Z, Za)[~big] < 0.01).all()


def test_ray_crossing_count_of_a_known_circle():
    # A circle of radius 0.5 about -1, traversed counter-clockwise once over
    # w >= 0 (mirrored: twice over the full axis).
    t = np.linspace(0, 2 * np.pi, 200)
    circle = -1 + 0.5 * np.exp(1j * t)
    lam = np.stack([circle, np.full_like(circle, 0.1)], axis=-1)[None]
    assert count_ray_crossings(lam)[0] == 1
    assert count_ray_crossings(lam[:, ::-1])[0] == -1


def _check_agreement(ops, model):
    e = eigen_stability(ops, model=model)
    g = gnc_full(ops, model=model)
    dis = e.stable != g.stable
    rate = 1.0 - dis.mean()
    return e, g, dis, rate


def test_full_gnc_agrees_with_eigenvalues_on_random_points(random_ops):
    e, g, dis, rate = _check_agreement(random_ops, GridFollowingVSC())
    assert rate >= 0.999
    assert g.resolved[~dis].mean() > 0.99
    # any disagreement sits at the boundary
    assert np.all(np.abs(e.margin[dis]) < 0.5)


def test_full_gnc_agrees_with_eigenvalues_on_the_paper_grid():
    ops = GRID_PRESETS["paper-count"].operating_points()
    assert ops.shape[0] == 18081
    e, g, dis, rate = _check_agreement(ops, GridFollowingVSC())
    assert 0.05 < e.stable.mean() < 0.995  # both classes are present
    assert rate >= 0.999
    assert np.all(np.abs(e.margin[dis]) < 0.5)


@pytest.mark.parametrize("opts", MODEL_OPTION_SETS[1:6])
def test_full_gnc_agrees_under_modelling_options(opts, random_ops):
    _, _, dis, rate = _check_agreement(random_ops[:600], GridFollowingVSC(VSCParams(**opts)))
    assert rate >= 0.995


def test_band_limited_gnc_errs_only_towards_safe(random_ops):
    # The paper's 1-100 Hz sweep at 1 Hz steps cannot see encirclements
    # below 1 Hz (static PLL instability) nor resolve the sharp loop of a
    # lightly damped PLL mode, so it calls some unstable points stable; it
    # never calls a stable point unstable on this system.
    m = GridFollowingVSC()
    e = eigen_stability(random_ops, model=m)
    b = gnc_band(random_ops, model=m)
    false_safe = b.stable & ~e.stable
    false_unsafe = ~b.stable & e.stable
    assert false_unsafe.sum() == 0
    assert false_safe.sum() > 0
    # every miss is a static (0 Hz, real) instability or a weakly unstable
    # oscillatory mode below 10 Hz
    static = e.critical_hz == 0.0
    osc = false_safe & ~static
    assert np.all(e.critical_hz[osc] < 10.0)
    assert np.all(e.margin[osc] > -2.0)


def test_hardware_facts_by_gnc():
    g = gnc_full([(171.5, 18.0, -8.7), (171.5, 13.1, -6.3)])
    assert g.stable.tolist() == [False, True]
    assert g.resolved.all()


def test_full_gnc_counts_open_loop_unstable_poles(random_ops):
    # With Lf = 1 mH and no feed-forward the current loop is unstable on a
    # stiff grid (crossover ~13 krad/s against a 150 us delay): L has P = 4
    # RHP poles, yet the grid's Lg slows the loop and most points are stable.
    # The GNC must count N = P encirclements there.
    m = GridFollowingVSC(VSCParams(Lf=1e-3, feedforward="off"))
    ops = random_ops[:1500]
    e = eigen_stability(ops, model=m)
    g = gnc_full(ops, model=m)
    assert np.all(g.open_loop_rhp == 4)
    assert e.stable.mean() > 0.5
    assert np.array_equal(g.encirclements[e.stable], np.full(e.stable.sum(), 4))
    assert (g.stable == e.stable).mean() >= 0.999
