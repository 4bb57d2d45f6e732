"""Shape figures of the stable set: geometry checked on masks with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from cisopt.model.shape import mask_shape, slice_shape


def test_ring_nonconvexity_is_the_hole_share_of_the_disk():
    g = np.linspace(-20, 20, 401)
    ID, IQ = np.meshgrid(g, g, indexing="xy")
    r = np.hypot(ID, IQ)
    ring = (r >= 8.0) & (r <= 16.0)
    nonconvex, n_st, n_un = mask_shape(ring, g)
    assert nonconvex == pytest.approx((8.0 / 16.0) ** 2, abs=0.01)
    assert (n_st, n_un) == (1, 2)  # one ring; the hole and the outside


def test_half_plane_is_convex_and_two_squares_are_two_pieces():
    g = np.linspace(-20, 20, 81)
    ID, IQ = np.meshgrid(g, g, indexing="xy")
    assert mask_shape(IQ > 0.5 * ID, g) == (0.0, 1, 1)
    two = ((np.abs(ID + 10) < 4) | (np.abs(ID - 10) < 4)) & (np.abs(IQ) < 4)
    nonconvex, n_st, _ = mask_shape(two, g)
    assert n_st == 2 and nonconvex == pytest.approx(12 / 28, abs=0.03)


def test_paper_slices_are_single_convex_pieces_with_pll_modes():
    """The paper's system: each slice is (close to) a half-plane - issue 7's motivation."""
    for vd in (151.5, 171.5):
        sh = slice_shape(vd, resolution=81)
        assert sh.stable_pieces == 1 and sh.unstable_pieces == 1
        assert sh.nonconvexity < 0.01
        assert sh.mode_bands["0.5-20 Hz"] > 0.99  # the PLL mode goes unstable
