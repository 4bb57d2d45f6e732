"""The converter-grid model checked against itself and against physics."""

from __future__ import annotations

import cmath
import math

import control
import numpy as np
import pytest
from hypothesis import given, settings

from cisopt.errors import InvalidOperatingPointError
from cisopt.model import GridFollowingVSC, VSCParams
from cisopt.model.stability import eigen_stability
from cisopt.model.vsc import pade_realization
from cisopt.testing import MODEL_OPTION_SETS as OPTION_SETS
from cisopt.testing import fd_jacobian, operating_points

OPS = [(155.6, 10.0, 0.0), (171.5, 13.1, -6.3), (120.0, -15.0, 12.0), (190.0, 5.0, -18.0)]


# ------------------------------------------------------------ steady state
@pytest.mark.parametrize("opts", OPTION_SETS)
@pytest.mark.parametrize("op", OPS)
def test_equilibrium_is_a_fixed_point(opts, op):
    m = GridFollowingVSC(VSCParams(**opts))
    ss = m.steady_state(op)
    dx, v = m.closed_loop_dynamics(ss.x, ss.vg, ss.i)
    assert np.allclose(v, [op[0], 0.0], atol=1e-9)
    assert np.abs(dx).max() < 1e-6


def test_grid_voltage_from_phasors():
    # Independent: v = vg + j w0 Lg i as complex phasors in the global frame.
    p = VSCParams()
    vd, id_, iq = 171.5, 18.0, -8.7
    ss = GridFollowingVSC(p).steady_state((vd, id_, iq))
    vg = vd - 1j * p.w0 * p.Lg * complex(id_, iq)
    assert math.isclose(ss.vg_amplitude, abs(vg), rel_tol=1e-12)
    assert math.isclose(ss.delta, -cmath.phase(vg), rel_tol=1e-12)
    assert ss.P == vd * id_ and ss.Q == vd * iq


# ------------------------------------------------------- linearization
@pytest.mark.parametrize("opts", OPTION_SETS)
@pytest.mark.parametrize("op", OPS)
def test_linearization_matches_finite_differences(opts, op):
    m = GridFollowingVSC(VSCParams(**opts))
    ss = m.steady_state(op)
    A, B, C = m.linearize(op)
    Afd = fd_jacobian(lambda x: m.converter_dynamics(x, ss.v, ss.i), ss.x)
    Bfd = fd_jacobian(lambda v: m.converter_dynamics(ss.x, v, ss.i), ss.v)
    scale = np.abs(A[0]).max()
    assert np.abs(A[0] - Afd).max() < 1e-7 * scale
    assert np.abs(B[0] - Bfd).max() < 1e-7 * max(1.0, np.abs(B[0]).max())
    Acl = m.closed_loop_matrix(op)[0]
    Acl_fd = fd_jacobian(lambda x: m.closed_loop_dynamics(x, ss.vg, ss.i)[0], ss.x)
    assert np.abs(Acl - Acl_fd).max() < 1e-7 * np.abs(Acl).max()


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_pade_realization_matches_python_control(order):
    Td = 1.5e-4
    A, B, C, D = pade_realization(Td, order)
    num, den = control.pade(Td, order)
    for w in (10.0, 1e3, 5e3):
        s = 1j * w
        h_ss = (C @ np.linalg.solve(s * np.eye(order) - A, B))[0, 0] + D
        h_tf = np.polyval(num, s) / np.polyval(den, s)
        assert abs(h_ss - h_tf) < 1e-9
        assert math.isclose(abs(h_ss), 1.0, rel_tol=1e-9)  # all-pass
    # low-frequency phase is the delay
    s = 1j * 100.0
    h = (C @ np.linalg.solve(s * np.eye(order) - A, B))[0, 0] + D
    assert math.isclose(cmath.phase(h), -100.0 * Td, rel_tol=1e-3)


# -------------------------------------------------------- ground truth
def test_batched_eigenvalues_match_python_control(random_ops):
    m = GridFollowingVSC()
    sel = random_ops[:25]
    r = eigen_stability(sel, model=m, return_poles=True)
    for k, op in enumerate(sel):
        poles = m.closed_loop_state_space(op).poles()
        assert np.allclose(
            np.sort_complex(poles), np.sort_complex(r.poles[k]), rtol=1e-8, atol=1e-6
        )
        assert (poles.real.max() < 0) == r.stable[k]
        assert math.isclose(-poles.real.max(), r.margin[k], rel_tol=1e-8, abs_tol=1e-8)


def test_stiff_grid_is_stable_over_the_box(random_ops):
    r = eigen_stability(random_ops, VSCParams(Lg=1e-6))
    assert r.stable.all()


def test_region_shrinks_and_nests_as_grid_weakens(random_ops):
    fractions, prev = [], None
    for Lg in (5e-3, 10e-3, 20e-3, 30e-3):
        s = eigen_stability(random_ops, VSCParams(Lg=Lg)).stable
        fractions.append(s.mean())
        if prev is not None:
            assert not (s & ~prev).any(), "a weaker grid made a point stable"
        prev = s
    assert fractions[0] >= fractions[1] > fractions[2] > fractions[3]


def test_static_pll_limit(random_ops):
    # Quasi-static PLL loop: d vq_c / d theta = -(vd + w0 Lg iq) (Rg = 0), so
    # vd + w0 Lg iq < 0 is a real-eigenvalue (static) instability.
    p = VSCParams()
    r = eigen_stability(random_ops, p)
    x = random_ops[:, 0] + p.w0 * p.Lg * random_ops[:, 2]
    beyond = x < -0.5
    assert beyond.sum() > 20
    assert not r.stable[beyond].any()
    assert np.all(r.critical_hz[beyond] == 0.0)


def test_papers_hardware_facts():
    r = eigen_stability([(171.5, 18.0, -8.7), (171.5, 13.1, -6.3)])
    assert r.stable.tolist() == [False, True]


def test_volts_pll_contradicts_the_hardware():
    # With the PLL's PI acting on vq in volts (a ~100 Hz PLL) this grid is
    # unstable even at the measured stable point: the gains are per unit.
    r = eigen_stability([(171.5, 13.1, -6.3), (155.6, 0.0, 0.0)], VSCParams(pll_input="volts"))
    assert not r.stable.any()


# ------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    "ops,needle",
    [
        ([(0.0, 1.0, 1.0)], "vd must be a finite float > 0 V (row 0)"),
        ([(150.0, 1.0, 1.0), (-5.0, 1.0, 1.0)], "vd must be a finite float > 0 V (row 1)"),
        ([(150.0, float("nan"), 1.0)], "id must be a finite number (row 0)"),
        ([(150.0, 1.0, float("inf"))], "iq must be a finite number (row 0)"),
        ([(150.0, 1.0)], "shape (n, 3)"),
    ],
)
def test_bad_operating_points_are_rejected(ops, needle):
    with pytest.raises(InvalidOperatingPointError) as exc:
        eigen_stability(ops)
    assert needle in str(exc.value)


@settings(max_examples=40, deadline=None)
@given(op=operating_points())
def test_single_equals_batched(op):
    m = GridFollowingVSC()
    batch = np.array([op, (150.0, 0.0, 0.0), (171.5, 18.0, -8.7)])
    r_batch = eigen_stability(batch, model=m)
    r_one = eigen_stability(op, model=m)
    assert r_one.stable[0] == r_batch.stable[0]
    assert math.isclose(r_one.margin[0], r_batch.margin[0], rel_tol=1e-9, abs_tol=1e-9)
