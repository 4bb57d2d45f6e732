"""GridEstimator: the grid impedance from the converter's own measurements.

Every episode is generated independently of the estimator: the exact
circuit (``Thevenin(Rg + j w0 Lg).pcc_voltage``), the environment's source
profile (``vg_nominal (1 + 0.12 sin(2 pi t / 40 + phase) + n_t)``, ``n_t``
white with std 1 %, as ``ESSFrequencyEnv._vg``) and injections like a
frequency-support agent's: P and Q each step to a new uniform value in
[-3000, 3000] with probability 1/2, backed off (x 0.8) while the operating
point would collapse or leave 100-200 V. All seeded; the figures measured
with these seeds are in the comments (and the README).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cisopt.errors import InvalidParameterError
from cisopt.model import (
    DEFAULT_GRID_SET,
    GridEstimate,
    GridEstimator,
    GridSet,
    Thevenin,
    VSCParams,
)

W0 = 2.0 * math.pi * 50.0
VG_NOMINAL, VG_SWING, VG_PERIOD, VG_NOISE = 155.6, 0.12, 40.0, 0.01
BOX = DEFAULT_GRID_SET  # 12-32 mH, 0-0.5 Ohm
STEPS = 50


def episode(seed: int, lg, rg: float, *, n: int = STEPS, excite: bool = True,
            step_prob: float = 0.5, vg_swing: float = VG_SWING, vg_noise: float = VG_NOISE
            ) -> list[tuple[float, float, float]]:
    """Measurements ``(vd, p, q)`` of one episode; ``lg`` a float or one value per step (H)."""
    rng = np.random.default_rng(seed)
    lg_t = np.broadcast_to(np.asarray(lg, dtype=float), (n,))
    phase = rng.uniform(0.0, 2.0 * math.pi)
    noise = vg_noise * rng.standard_normal(n)
    p = q = 0.0
    out = []
    for t in range(n):
        vg = VG_NOMINAL * (1.0 + vg_swing * math.sin(2 * math.pi * t / VG_PERIOD + phase)
                           + noise[t])
        if excite and t > 0:
            if rng.random() < step_prob:
                p = float(rng.uniform(-3000.0, 3000.0))
            if rng.random() < step_prob:
                q = float(rng.uniform(-3000.0, 3000.0))
        grid = Thevenin(complex(rg, W0 * lg_t[t]))
        vd = grid.pcc_voltage(vg, p, q)
        while vd is None or not 100.0 <= vd <= 200.0:
            p, q = 0.8 * p, 0.8 * q
            vd = grid.pcc_voltage(vg, p, q)
        out.append((vd, p, q))
    return out


def run(meas: list[tuple[float, float, float]], **kw) -> list[GridEstimate]:
    est = GridEstimator(VSCParams(), **kw)
    return [est.update(*m) for m in meas]


def random_grid(seed: int) -> tuple[float, float]:
    rng = np.random.default_rng([seed, 7])
    return float(rng.uniform(BOX.lg_min, BOX.lg_max)), float(rng.uniform(BOX.rg_min, BOX.rg_max))


# ------------------------------------------------------------------ accuracy


@pytest.mark.parametrize("lg", [12e-3, 20e-3, 32e-3])
def test_error_small_after_50_excited_steps(lg: float) -> None:
    # measured |error| after 50 steps over these 100 seeds, median / 90th percentile:
    # 0.12 / 0.84 mH (12 mH), 0.39 / 1.09 mH (20 mH), 0.36 / 1.40 mH (32 mH); after 10
    # steps 0.13 / 0.40 / 0.43 mH median. The interval covers the truth in every seed.
    errs = []
    for seed in range(100):
        rg = float(np.random.default_rng([seed, 3]).uniform(BOX.rg_min, BOX.rg_max))
        est = run(episode(seed, lg, rg))[-1]
        errs.append(abs(est.Lg - lg))
        assert est.contains(lg)
    assert np.median(errs) < 0.8e-3
    assert np.percentile(errs, 90) < 2.0e-3


def test_exact_circuit_known_answer() -> None:
    """Noise-free data, a constant source: the estimate converges to the truth.

    A regression on the linearized circuit ``dvd = Rg d(p/vd) - X d(q/vd)`` is
    biased on these data (about 26 mH for a 32 mH grid): the quadrature term
    ``X p / vd`` matters at weak grids. The estimator uses the exact circuit.
    """
    lg, rg = 27e-3, 0.3
    meas = episode(11, lg, rg, n=60, vg_swing=0.0, vg_noise=0.0, step_prob=1.0)
    est = run(meas, lg_drift=0.0, rg_drift=0.0, forgetting=1.0)[-1]
    assert abs(est.Lg - lg) < 0.02e-3
    assert abs(est.Rg - rg) < 0.005
    assert abs(est.vg - VG_NOMINAL) < 0.1


# ------------------------------------------------------------------ coverage


def test_interval_covers_the_truth() -> None:
    # measured over these 200 episodes (10,000 steps): final interval 100 % (200/200),
    # every step 100 % (no miss); the (Lg, Rg) box jointly 99.9 %
    final, steps, joint = [], [], []
    for seed in range(200):
        lg, rg = random_grid(seed)
        ests = run(episode(1000 + seed, lg, rg))
        for e in ests:
            assert BOX.lg_min <= e.lg_low <= e.Lg <= e.lg_high <= BOX.lg_max
            assert BOX.rg_min <= e.rg_low <= e.Rg <= e.rg_high <= BOX.rg_max
        final.append(ests[-1].contains(lg))
        steps += [e.contains(lg) for e in ests]
        joint += [e.contains(lg, rg) for e in ests]
    assert np.mean(final) >= 0.97
    assert np.mean(steps) >= 0.99
    assert np.mean(joint) >= 0.99


def test_interval_is_informative() -> None:
    # with excitation the interval shrinks well inside the 20 mH box: measured median
    # width 5.4 mH after 50 steps
    widths = [run(episode(2000 + s, *random_grid(2000 + s)))[-1] for s in range(40)]
    assert np.median([e.lg_high - e.lg_low for e in widths]) < 8e-3


def test_no_excitation_keeps_the_prior_box() -> None:
    for seed in range(10):
        lg, rg = random_grid(3000 + seed)
        ests = run(episode(3000 + seed, lg, rg, excite=False))
        for e in ests:
            assert e.lg_high - e.lg_low >= 0.999 * (BOX.lg_max - BOX.lg_min)
            assert e.rg_high - e.rg_low >= 0.999 * (BOX.rg_max - BOX.rg_min)
            assert not e.changed
        assert ests[-1].n == STEPS


def test_before_any_measurement_the_prior_box() -> None:
    est = GridEstimator(VSCParams())
    e = est.estimate
    assert (e.lg_low, e.lg_high, e.rg_low, e.rg_high) == (12e-3, 32e-3, 0.0, 0.5)
    assert e.n == 0 and not e.changed and math.isnan(e.vg)
    for m in episode(5, 20e-3, 0.1, n=20):
        est.update(*m)
    assert est.estimate.lg_high - est.estimate.lg_low < 10e-3
    est.reset()
    assert est.estimate == e


# ------------------------------------------------------------- changes, drift


def test_line_trip_is_detected_and_the_interval_recovers() -> None:
    # line trip 15 -> 30 mH between steps 24 and 25. Measured over these 100 seeds: the
    # interval contains 30 mH from step 25 on (0 steps late) in 70 % of the episodes,
    # within 1 step in 86 %, 2 in 96 %, 3 in 98 %, 9 at worst; the change is flagged
    # at step 25 in 70 %, within 3 steps in 97 %
    lg_t = np.where(np.arange(STEPS) < 25, 15e-3, 30e-3)
    delays, flagged, before = [], [], []
    for seed in range(100):
        rg = float(np.random.default_rng([seed, 5]).uniform(BOX.rg_min, BOX.rg_max))
        ests = run(episode(4000 + seed, lg_t, rg))
        before.append(ests[24].contains(15e-3))
        after = [e.contains(30e-3) for e in ests[25:]]
        misses = [k for k, ok in enumerate(after) if not ok]
        delays.append(misses[-1] + 1 if misses else 0)
        flagged.append(any(e.changed for e in ests[25:28]))
    assert np.mean(before) >= 0.97
    assert np.median(delays) == 0
    assert np.percentile(delays, 90) <= 3
    assert max(delays) <= 15
    assert np.mean(flagged) >= 0.8


def test_slow_drift_is_tracked() -> None:
    # Lg drifts linearly 12 -> 32 mH over the 50 steps: measured coverage 99.3 % of the
    # steps, 100 % of the final intervals (100 episodes)
    lg_t = np.linspace(12e-3, 32e-3, STEPS)
    steps, final = [], []
    for seed in range(100):
        rg = float(np.random.default_rng([seed, 6]).uniform(BOX.rg_min, BOX.rg_max))
        ests = run(episode(5000 + seed, lg_t, rg))
        steps += [e.contains(lg) for e, lg in zip(ests, lg_t, strict=True)]
        final.append(ests[-1].contains(lg_t[-1]))
    assert np.mean(steps) >= 0.97
    assert np.mean(final) >= 0.9


def test_other_box() -> None:
    grids = GridSet(lg_min=5e-3, lg_max=50e-3, rg_min=0.1, rg_max=1.0)
    est = GridEstimator(VSCParams(), grids)
    ests = [est.update(*m) for m in episode(6000, 8e-3, 0.6)]
    assert all(grids.contains(e.Lg, e.Rg) for e in ests)
    assert ests[-1].contains(8e-3, 0.6)
    assert ests[-1].lg_high - ests[-1].lg_low < 0.2 * (grids.lg_max - grids.lg_min)
    sub = ests[-1].grid_set(grids)
    assert isinstance(sub, GridSet) and sub.contains(8e-3, 0.6)
    assert (sub.n_lg, sub.n_rg) == (grids.n_lg, grids.n_rg)


def test_estimate_is_frozen() -> None:
    e = GridEstimator(VSCParams()).estimate
    with pytest.raises(dataclasses.FrozenInstanceError):
        e.Lg = 1.0  # type: ignore[misc]


# ------------------------------------------------------------------ refusals


@pytest.mark.parametrize("kw,field,words", [
    ({"confidence": 0.0}, "confidence", "> 0 and <= 10"),
    ({"confidence": float("nan")}, "confidence", "got nan"),
    ({"forgetting": 1.5}, "forgetting", "> 0 and <= 1"),
    ({"forgetting": 0.0}, "forgetting", "> 0 and <= 1"),
    ({"lg_drift": -1e-3}, "lg_drift", ">= 0 and <= 1 (H per step)"),
    ({"rg_drift": float("inf")}, "rg_drift", "got inf"),
    ({"noise": 0.0}, "noise", "> 0 and <= 1000 (V)"),
    ({"noise_floor": 3.0}, "noise_floor", "at most noise"),
    ({"source_walk": -1.0}, "source_walk", ">= 0"),
    ({"detect": 0.5}, "detect", ">= 1 and <= 100"),
    ({"window": 0}, "window", "integer in [1, 50]"),
    ({"window": 2.0}, "window", "integer in [1, 50]"),
    ({"lookback": 0}, "lookback", "integer in [1, 200]"),
    ({"iterations": True}, "iterations", "integer in [1, 50]"),
])
def test_bad_arguments_refused_by_name(kw: dict, field: str, words: str) -> None:
    with pytest.raises(InvalidParameterError) as err:
        GridEstimator(VSCParams(), **kw)
    msg = str(err.value)
    assert msg.startswith(f"{field} must be") and words in msg


def test_lcl_and_wrong_types_refused() -> None:
    with pytest.raises(InvalidParameterError, match="lcl=False.*series R-L grid"):
        GridEstimator(VSCParams(lcl=True))
    with pytest.raises(InvalidParameterError, match="nominal must be a VSCParams"):
        GridEstimator({"Lg": 0.02})  # type: ignore[arg-type]
    with pytest.raises(InvalidParameterError, match="grids must be a GridSet"):
        GridEstimator(VSCParams(), (0.012, 0.032))  # type: ignore[arg-type]
    assert issubclass(InvalidParameterError, ValueError)


@pytest.mark.parametrize("vd,p,q,field", [
    (float("nan"), 0.0, 0.0, "vd"),
    (0.0, 0.0, 0.0, "vd"),
    (-150.0, 0.0, 0.0, "vd"),
    (None, 0.0, 0.0, "vd"),
    (150.0, float("inf"), 0.0, "p"),
    (150.0, 0.0, "100", "q"),
])
def test_bad_measurement_refused_by_name(vd, p, q, field: str) -> None:
    est = GridEstimator(VSCParams())
    est.update(150.0, 0.0, 0.0)
    before = est.estimate
    with pytest.raises(InvalidParameterError, match=f"^{field} must be a finite number"):
        est.update(vd, p, q)
    assert est.estimate == before  # a refused measurement changes nothing
