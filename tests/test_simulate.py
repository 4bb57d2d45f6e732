"""Nonlinear time-domain simulation vs. the linearization's eigenvalues."""

from __future__ import annotations

import numpy as np
import pytest

from cisopt.errors import InvalidParameterError
from cisopt.model.simulate import simulate
from cisopt.model.stability import eigen_stability


@pytest.mark.parametrize("op", [(171.5, 18.0, -8.7), (171.5, 13.1, -6.3)])
def test_growth_of_a_small_kick_matches_the_rightmost_eigenvalue(op):
    res = simulate(op, 3.0, kick=0.5)
    sigma = -eigen_stability([op]).margin[0]
    assert res.growth_rate == pytest.approx(sigma, abs=0.03)
    assert np.sign(res.growth_rate) == np.sign(sigma)


def test_three_phase_waveforms_are_balanced_and_at_the_operating_point():
    res = simulate((155.6, 5.0, 0.0), 0.4, kick=0.1)
    # balanced: the three phases sum to zero
    assert np.abs(res.v_abc.sum(axis=1)).max() < 1e-9 * 155.6
    # at the end the current is back at the operating point: amplitude ~ |(5, 0)|
    last = res.t > 0.35
    assert np.abs(res.i_abc[last]).max() == pytest.approx(5.0, rel=0.02)


@pytest.mark.parametrize("kw, match", [
    ({"seconds": 0.0}, "seconds"), ({"kick": 9.0}, "kick"),
    ({"kick": 0.0, "angle_kick": 0.0}, "nothing"), ({"sample_rate": 10.0}, "sample_rate"),
])
def test_bad_input_names_the_field(kw, match):
    args = {"seconds": 0.1, **kw}
    with pytest.raises(InvalidParameterError, match=match):
        simulate((155.6, 5.0, 0.0), **args)


def test_cli_simulate(tmp_path, capsys):
    from cisopt.cli import main

    png = tmp_path / "sim.png"
    assert main(["simulate", "--vd", "171.5", "--id", "13.1", "--iq", "-6.3", "--seconds",
                 "0.5", "--plot", str(png)]) == 0
    assert png.is_file() and (tmp_path / "sim.png.manifest.json").is_file()
    assert "STABLE" in capsys.readouterr().out
