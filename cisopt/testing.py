"""Public test helpers: modelling-option sets and Hypothesis strategies.

Users checking their own extensions can reuse these; Hypothesis is imported
only when a strategy is requested (``pip install cisopt[test]``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["MODEL_OPTION_SETS", "operating_points", "check_projector", "fd_jacobian"]

#: Combinations of modelling options every model check should run over.
MODEL_OPTION_SETS: list[dict[str, Any]] = [
    {},
    {"pade_order": 1},
    {"pade_order": 0},
    {"pade_order": 3, "feedforward": "filtered", "ff_cutoff_hz": 300.0},
    {"feedforward": "off", "decoupling": False},
    {"pll_input": "normalized", "Rf": 0.1, "Rg": 0.3},
    {"pll_input": "volts"},
]


def fd_jacobian(f, x0: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central finite-difference Jacobian of ``f`` at ``x0`` (relative step ``h``)."""
    cols = []
    for k in range(x0.size):
        dx = np.zeros_like(x0)
        dx[k] = h * max(1.0, abs(x0[k]))
        cols.append((f(x0 + dx) - f(x0 - dx)) / (2 * dx[k]))
    return np.stack(cols, axis=1)


def operating_points(
    vd: tuple[float, float] = (100.0, 200.0), i: tuple[float, float] = (-20.0, 20.0)
):
    """Hypothesis strategy for one operating point ``(vd, id, iq)`` (V, A, A)."""
    try:
        from hypothesis import strategies as st
    except ImportError as exc:  # pragma: no cover
        from cisopt.errors import CisoptError

        class MissingDependency(CisoptError, ImportError):
            pass

        raise MissingDependency(
            "cisopt.testing strategies need Hypothesis: pip install 'cisopt[test]'"
        ) from exc
    fin = {"allow_nan": False, "allow_infinity": False}
    return st.tuples(st.floats(*vd, **fin), st.floats(*i, **fin), st.floats(*i, **fin))


def _reference_distance(projector, action, vd):
    """Independent reference: dense polar search on the projector's own admissibility."""
    import numpy as np

    from cisopt.projection.base import Guarantee
    from cisopt.projection.reference import dense_polar_projection

    b = projector.bounds(np.array([vd]), None)
    i_u = np.asarray(action, float) / vd
    if projector.guarantee is Guarantee.BOX:
        lim = projector.limits
        clipped = np.clip(action, [-lim.p_max, -lim.q_max], [lim.p_max, lim.q_max]) / vd
        return float(np.hypot(*(clipped - i_u)))

    def admissible(pts):
        ok = b.contains(pts)
        if projector.guarantee is not Guarantee.LIMITS and ok.any():
            ok[ok] = projector._stable(np.full(int(ok.sum()), vd), pts[ok])
        return ok

    x, _ = dense_polar_projection(admissible, i_u, float(np.hypot(*i_u)) + projector.limits.i_max)
    return float("inf") if x is None else float(np.hypot(*(x - i_u)))


def check_projector(
    projector,
    *,
    n: int = 60,
    seed: int = 0,
    max_factor: float = 2.0,
    median_factor: float = 1.05,
) -> dict[str, Any]:
    """Conformance suite for any :class:`~cisopt.projection.Projector`.

    Checks, on ``n`` random tentative actions over the action box (and 20 %
    beyond it) and vd in [v_min, v_max]:

    1. an admissible input is returned unchanged (status ``UNCHANGED``);
    2. every output satisfies the projector's guarantee (A_op and S_tau for
       stability filters, eigenvalue stability for the oracle, A_op for
       ``limits``, the box for ``none``) unless its status is ``INFEASIBLE``;
    3. projecting an output again changes nothing;
    4. the distance moved is at most ``max_factor`` times (median:
       ``median_factor`` times) that of an independent reference, a dense
       polar-grid search on the same admissible set;
    5. a batch and the same actions one by one agree (projectors with a
       ``reset()`` are reset before each run);
    6. NaN, inf, a wrong shape and an out-of-range vd raise
       :class:`~cisopt.errors.InvalidOperatingPointError`.

    Returns the measured figures; raises ``AssertionError`` naming the failed
    check and the offending input.
    """
    import numpy as np

    from cisopt.errors import InvalidOperatingPointError
    from cisopt.projection.base import Guarantee, Status

    lim = projector.limits
    rng = np.random.default_rng(seed)
    vd = rng.uniform(lim.v_min, lim.v_max, n)
    actions = rng.uniform(-1.2, 1.2, (n, 2)) * [lim.p_max, lim.q_max]
    reset = getattr(projector, "reset", None)

    def admissible(res):
        i = res.op[:, 1:3]
        if projector.guarantee is Guarantee.BOX:
            return (np.abs(res.action[:, 0]) <= lim.p_max + 1e-9) & (
                np.abs(res.action[:, 1]) <= lim.q_max + 1e-9)
        b = projector.bounds(res.op[:, 0], None)
        ok = b.contains(i)
        if projector.guarantee is not Guarantee.LIMITS:
            ok &= projector._stable(res.op[:, 0], i)
        return ok

    if reset:
        reset()
    res = projector.project(actions, vd)
    feas = admissible(res)
    bad = ~feas & (res.status != Status.INFEASIBLE)
    assert not bad.any(), (
        f"check 2 (feasible output) failed at action {actions[bad][0]}, vd {vd[bad][0]}"
    )
    # 1. admissible inputs unchanged: feed the (admissible) outputs back
    res2 = projector.project(res.action, vd)
    ok_out = feas
    moved = ok_out & (res2.distance > 1e-9)
    assert not moved.any(), (
        f"check 3 (idempotence) failed: {res.action[moved][0]} at vd {vd[moved][0]} moved "
        f"{res2.distance[moved][0]:.3g} A"
    )
    unchanged = ok_out & (res2.status != Status.UNCHANGED)
    assert not unchanged.any(), "check 1 (admissible input unchanged) failed: status not UNCHANGED"
    # 4. distance against the reference
    proj = np.flatnonzero(res.status == Status.PROJECTED)
    ratios = []
    for k in proj:
        d_ref = _reference_distance(projector, actions[k], vd[k])
        if d_ref > 1e-9:
            ratios.append(res.distance[k] / d_ref)
            assert res.distance[k] <= max_factor * d_ref + 1e-6, (
                f"check 4 (distance) failed: {res.distance[k]:.4g} A vs reference {d_ref:.4g} A "
                f"for action {actions[k]} at vd {vd[k]:.4g}"
            )
    if ratios:
        assert np.median(ratios) <= median_factor, (
            f"check 4 (distance) failed: median ratio {np.median(ratios):.4f} > {median_factor}"
        )
    # 5. batch vs one by one
    if reset:
        reset()
    batch = projector.project(actions[:10], vd[:10])
    singles = []
    for k in range(10):
        if reset:
            reset()
        singles.append(projector.project(actions[k : k + 1], vd[k]).action[0])
    diff = np.abs(np.asarray(singles) - batch.action).max()
    assert diff <= 1e-6 * max(lim.p_max, lim.q_max), (
        f"check 5 (batch vs single) failed: max difference {diff:.3g}"
    )
    # 6. bad inputs
    bad_inputs = [
        (np.array([[np.nan, 0.0]]), 150.0),
        (np.array([[0.0, np.inf]]), 150.0),
        (np.zeros((2, 3)), 150.0),
        (np.zeros((1, 2)), lim.v_max + 1.0),
        (np.zeros((1, 2)), float("nan")),
    ]
    for a, v in bad_inputs:
        try:
            projector.project(a, v)
        except InvalidOperatingPointError:
            continue
        raise AssertionError(f"check 6 (bad input) failed: {a.tolist()} at vd {v} was accepted")
    return {
        "n": n,
        "projected": int(proj.size),
        "median_ratio": float(np.median(ratios)) if ratios else 1.0,
        "max_ratio": float(np.max(ratios)) if ratios else 1.0,
        "statuses": res.counts(),
    }
