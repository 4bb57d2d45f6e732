"""Public test helpers: modelling-option sets, Hypothesis strategies and conformance checks.

Users checking their own extensions can reuse these; Hypothesis is imported
only when a strategy is requested (``pip install cisopt[test]``).

**Projector checks.** Each ``check_*`` function below tests one property of a
:class:`~cisopt.projection.Projector` through its public API only and raises
``AssertionError`` with one message that names the check, the offending input
and what was expected (in the style of gymnasium's ``env_checker``).
:func:`check_projector` runs the projector checks, in this order, and
returns the measured figures:

==========================================  ===================================================
check                                       property
==========================================  ===================================================
:func:`check_output_admissible`             every output satisfies the projector's guarantee
                                            (its own :meth:`admissible` and the guarantee's
                                            definition: box, A_op, DNN2 >= tau) unless INFEASIBLE
:func:`check_result_consistent`             the result's shapes, ``action = vd * (id, iq)``,
                                            ``distance = |i - i_u|``, statuses in the closed set,
                                            reasons, ``wall_time >= 0``, ``method == name``,
                                            for ``project`` and ``project_currents``
:func:`check_admissible_unchanged`          an admissible input comes back UNCHANGED, distance 0
:func:`check_idempotent`                    projecting an output again moves nothing
:func:`check_near_optimal`                  distance moved <= ``max_factor`` x (median:
                                            ``median_factor`` x) a dense polar reference search
:func:`check_batch_equals_single`           a batch and the same actions one by one agree
:func:`check_bad_input_rejected`            NaN, inf, wrong shape, vd <= 0, NaN vd, soc out of
                                            range raise ``InvalidOperatingPointError``
:func:`check_out_of_range_vd_infeasible`    vd just outside [v_min, v_max]: INFEASIBLE,
                                            exactly zero power, a reason naming the range
:func:`check_soc_bounds`                    near ``soc_min`` no more discharge, near ``soc_max``
                                            no more charge than ``deliverable_power`` allows
:func:`check_projector`                     all of the above in this order; returns the figures
:func:`check_controller`                    a :class:`~cisopt.baselines.Controller` accepts
                                            ``reset(env)``, acts with finite float arrays of the
                                            action space's shape in [-1, 1], deterministically
:func:`check_safety_filter`                 a :class:`~cisopt.envs.SafetyFilter` reports what it
                                            executes (a typed outcome), UNCHANGED is untouched,
                                            INFEASIBLE is zero power, and the executed point is
                                            in the projector's set (after the action, with the
                                            voltage guard)
==========================================  ===================================================

:func:`check_controller` runs on an :class:`~cisopt.envs.ESSFrequencyEnv` episode
unless given another environment; :func:`check_safety_filter` on the filter it is given.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "MODEL_OPTION_SETS",
    "operating_points",
    "fd_jacobian",
    "sample_inputs",
    "reference_distance",
    "check_output_admissible",
    "check_result_consistent",
    "check_admissible_unchanged",
    "check_idempotent",
    "check_near_optimal",
    "check_batch_equals_single",
    "check_bad_input_rejected",
    "check_out_of_range_vd_infeasible",
    "check_soc_bounds",
    "check_projector",
    "check_controller",
    "check_safety_filter",
]

#: Combinations of modelling options every model check should run over.
MODEL_OPTION_SETS: list[dict[str, Any]] = [
    {},
    {"pade_order": 1},
    {"pade_order": 0},
    {"pade_order": 3, "feedforward": "filtered", "ff_cutoff_hz": 300.0},
    {"feedforward": "off", "decoupling": False},
    {"pll_input": "normalized", "Rf": 0.1, "Rg": 0.3},
    {"pll_input": "volts"},
    {"delay_frame": "stationary"},
    {"delay_frame": "stationary", "pade_order": 0, "Rg": 0.2},
    {"delay_frame": "stationary", "pade_order": 3, "feedforward": "filtered",
     "ff_cutoff_hz": 300.0},
]

#: Distance (A) below which a point counts as not moved.
_MOVE_TOL = 1e-9
#: Tolerance (A) of the independent A_op membership test (Bounds.contains uses 1e-7).
_AOP_TOL = 1e-6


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


# ----------------------------------------------------------------------------- helpers


def _fail(check: str, projector: Any, what: str) -> AssertionError:
    """The one message format: ``check_x failed for projector 'name': what``."""
    return AssertionError(f"{check} failed for projector {getattr(projector, 'name', '?')!r}: "
                          f"{what}")


def _pq(action: np.ndarray) -> str:
    return f"(P, Q) = ({float(action[0]):.6g} W, {float(action[1]):.6g} var)"


def _reset(projector: Any) -> None:
    """Call the projector's ``reset()`` if it has one (its fallback chain is not reset)."""
    reset = getattr(projector, "reset", None)
    if callable(reset):
        reset()


def _status_name(s: int) -> str:
    from cisopt.projection import Status

    try:
        return Status(int(s)).name
    except ValueError:
        return f"<unknown status {int(s)}>"


def sample_inputs(projector: Any, n: int = 60, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(actions (n, 2), vd (n,))``: uniform over the action box and 20 % beyond, vd in range."""
    lim = projector.limits
    rng = np.random.default_rng(seed)
    vd = rng.uniform(lim.v_min, lim.v_max, n)
    actions = rng.uniform(-1.2, 1.2, (n, 2)) * [lim.p_max, lim.q_max]
    return actions, vd


def _inputs(projector: Any, actions: Any, vd: Any, n: int, seed: int):
    if actions is None:
        return sample_inputs(projector, n, seed)
    a = np.atleast_2d(np.asarray(actions, dtype=float))
    return a, np.broadcast_to(np.asarray(vd, dtype=float), (a.shape[0],)).copy()


def _project(projector: Any, actions: np.ndarray, vd: np.ndarray, soc: Any = None):
    _reset(projector)
    return projector.project(actions, vd, soc)


def _definition_violations(projector: Any, res: Any, soc: Any) -> tuple[np.ndarray, str]:
    """Outputs outside the guarantee's definition, tested without the projector's own check.

    BOX: the action box; otherwise A_op from :attr:`limits` (box, current
    disc, SOC power), and for STABILITY the learned set ``DNN2 >= tau``.
    """
    from cisopt.projection import Guarantee

    lim = projector.limits
    a, v, i = res.action, res.op[:, 0], res.op[:, 1:3]
    tol = _AOP_TOL * v  # in W/var: the current tolerance at each vd
    in_box = (np.abs(a[:, 0]) <= lim.p_max + tol) & (np.abs(a[:, 1]) <= lim.q_max + tol)
    if projector.guarantee is Guarantee.BOX:
        return ~in_box, "the action box |P| <= p_max, |Q| <= q_max"
    ok = in_box & (np.hypot(i[:, 0], i[:, 1]) <= lim.i_max + _AOP_TOL)
    if soc is not None:
        p_ch, p_dis = lim.deliverable_power(np.broadcast_to(np.asarray(soc, float), v.shape))
        ok &= (a[:, 0] <= p_dis + tol) & (-a[:, 0] <= p_ch + tol)
    what = "A_op (box, current limit, SOC power)"
    if projector.guarantee is Guarantee.STABILITY and ok.any():
        ok[ok] = projector.region.is_safe(res.op[ok], tau=projector.tau)
        what = "A_op and the learned set DNN2 >= tau"
    return ~ok, what


# ----------------------------------------------------------------------------- checks


def check_output_admissible(projector: Any, actions: Any = None, vd: Any = None,
                            soc: Any = None, *, n: int = 60, seed: int = 0) -> Any:
    """Every output satisfies the projector's guarantee unless its status is INFEASIBLE.

    Tested twice: by the projector's own :meth:`admissible` (the final check
    it claims to apply) and by the guarantee's definition computed here from
    :attr:`limits` and the region (so a stubbed ``admissible`` or ``stable``
    is caught for DNN2 filters). Returns the :class:`ProjectionResult`.
    """
    from cisopt.projection import Status

    name = "check_output_admissible"
    actions, vd = _inputs(projector, actions, vd, n, seed)
    res = _project(projector, actions, vd, soc)
    live = res.status != Status.INFEASIBLE
    bad = live & ~np.asarray(projector.admissible(res.op[:, 0], res.op[:, 1:3], soc), bool)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise _fail(name, projector, (
            f"input {_pq(actions[k])} at vd {vd[k]:.6g} V gave {_pq(res.action[k])} with "
            f"status {_status_name(res.status[k])}, which the projector's own admissible() "
            f"rejects; expected an output satisfying guarantee {projector.guarantee.name}"))
    bad, what = _definition_violations(projector, res, soc)
    bad &= live
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise _fail(name, projector, (
            f"input {_pq(actions[k])} at vd {vd[k]:.6g} V gave {_pq(res.action[k])} with "
            f"status {_status_name(res.status[k])}, outside {what}; expected guarantee "
            f"{projector.guarantee.name} to hold"))
    return res


def _result_problem(projector: Any, actions: np.ndarray, vd: np.ndarray, res: Any) -> str:
    """What is wrong with ``res`` as the result of projecting ``actions`` at ``vd`` ('' if fine)."""
    from cisopt.projection import Status

    m = actions.shape[0]
    fields = {"action": (m, 2), "op": (m, 3), "raw_op": (m, 3), "status": (m,),
              "distance": (m,), "evals": (m,), "iterations": (m,)}
    for f, shape in fields.items():
        if np.shape(getattr(res, f)) != shape:
            return f"result.{f} has shape {np.shape(getattr(res, f))}; expected {shape}"
    if len(res.reason) != m or not all(isinstance(r, str) for r in res.reason):
        return f"result.reason must be {m} strings; got {res.reason!r}"
    scale = max(projector.limits.p_max, projector.limits.q_max)
    checks = [
        ("op[:, 0] (executed vd)", res.op[:, 0], vd, 0.0),
        ("raw_op[:, 0] (measured vd)", res.raw_op[:, 0], vd, 0.0),
        ("raw_op[:, 1:3] * vd (tentative action)", res.raw_op[:, 1:3] * vd[:, None], actions,
         1e-9 * scale),
        ("action", res.action, res.op[:, 1:3] * res.op[:, 0:1], 1e-9 * scale),
        ("distance", res.distance, np.hypot(*(res.op[:, 1:3] - res.raw_op[:, 1:3]).T), 1e-9),
    ]
    for label, got, want, tol in checks:
        err = np.abs(np.asarray(got, float) - want).reshape(m, -1).max(axis=1)
        if (err > tol).any():
            k = int(np.argmax(err))
            return (f"{label} of input {_pq(actions[k])} at vd {vd[k]:.6g} V is "
                    f"{np.asarray(got)[k]}; expected {want[k]} (error {err[k]:.3g} > {tol:.3g})")
    known = np.isin(res.status, [int(s) for s in Status])
    if not known.all():
        k = int(np.flatnonzero(~known)[0])
        return (f"status {res.status[k]!r} of input {_pq(actions[k])} is not in "
                f"{[s.name for s in Status]}")
    zero = (res.status != Status.INFEASIBLE) | np.all(res.action == 0.0, axis=1)
    if not zero.all():
        k = int(np.flatnonzero(~zero)[0])
        return (f"INFEASIBLE input {_pq(actions[k])} executes {_pq(res.action[k])}; "
                "expected exactly zero power")
    for k in np.flatnonzero(np.isin(res.status, [Status.FALLBACK, Status.INFEASIBLE])):
        if not res.reason[k]:
            return (f"input {_pq(actions[k])} at vd {vd[k]:.6g} V has status "
                    f"{_status_name(res.status[k])} but an empty reason; expected why")
    if not (np.isfinite(res.wall_time) and res.wall_time >= 0):
        return f"wall_time {res.wall_time!r}; expected a float >= 0"
    if res.method != projector.name:
        return f"method {res.method!r}; expected {projector.name!r}"
    return ""


def check_result_consistent(projector: Any, actions: Any = None, vd: Any = None, *,
                            result: Any = None, n: int = 60, seed: int = 0) -> None:
    """The :class:`ProjectionResult` is self-consistent, from ``project`` and ``project_currents``.

    Shapes ``(n, 2)``/``(n, 3)``/``(n,)``; ``op[:, 0]`` and ``raw_op[:, 0]``
    are the measured vd; ``action == op[:, 1:3] * vd`` and
    ``raw_op[:, 1:3] * vd == actions`` to round-off;
    ``distance == |op - raw_op|`` in currents; statuses in the closed set;
    INFEASIBLE executes exactly zero power; FALLBACK and INFEASIBLE give a
    reason; ``wall_time >= 0``; ``method == projector.name``. The same holds
    for ``project_currents`` on the first points given as ``(vd, id, iq)``.
    ``result`` is the projection of ``actions`` if already computed.
    """
    name = "check_result_consistent"
    actions, vd = _inputs(projector, actions, vd, n, seed)
    res = _project(projector, actions, vd) if result is None else result
    problem = _result_problem(projector, actions, vd, res)
    if problem:
        raise _fail(name, projector, f"project(): {problem}")
    ops = np.column_stack([vd[:5], actions[:5] / vd[:5, None]])
    _reset(projector)
    problem = _result_problem(projector, ops[:, 1:3] * ops[:, 0:1], ops[:, 0],
                              projector.project_currents(ops))
    if problem:
        raise _fail(name, projector, f"project_currents(): {problem}")


def check_admissible_unchanged(projector: Any, actions: Any = None, vd: Any = None, *,
                               n: int = 60, seed: int = 0) -> int:
    """An input the projector's :meth:`admissible` accepts comes back UNCHANGED, distance 0.

    The candidates are the given actions and the same actions at a quarter of
    their size (more of which are admissible). Returns how many were tested.
    """
    from cisopt.projection import Status

    name = "check_admissible_unchanged"
    actions, vd = _inputs(projector, actions, vd, n, seed)
    cand = np.concatenate([actions, 0.25 * actions])
    v = np.concatenate([vd, vd])
    ok = np.asarray(projector.admissible(v, cand / v[:, None]), bool)
    lim = projector.limits
    ok &= (v >= lim.v_min) & (v <= lim.v_max)
    if not ok.any():
        return 0
    cand, v = cand[ok], v[ok]
    res = _project(projector, cand, v)
    bad = (res.status != Status.UNCHANGED) | (res.distance > _MOVE_TOL)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise _fail(name, projector, (
            f"admissible input {_pq(cand[k])} at vd {v[k]:.6g} V came back as "
            f"{_pq(res.action[k])}, status {_status_name(res.status[k])}, distance "
            f"{res.distance[k]:.3g} A; expected status UNCHANGED and distance 0"))
    return int(ok.sum())


def check_idempotent(projector: Any, actions: Any = None, vd: Any = None, *,
                     result: Any = None, n: int = 60, seed: int = 0) -> None:
    """Projecting an output again moves nothing (status UNCHANGED, distance 0).

    Applies to every output that is not INFEASIBLE (FALLBACK outputs too).
    ``result`` is the projection of ``actions`` if already computed.
    """
    from cisopt.projection import Status

    name = "check_idempotent"
    actions, vd = _inputs(projector, actions, vd, n, seed)
    first = _project(projector, actions, vd) if result is None else result
    live = np.flatnonzero(first.status != Status.INFEASIBLE)
    if live.size == 0:
        return
    again = _project(projector, first.action[live], vd[live])
    bad = (again.distance > _MOVE_TOL) | (again.status != Status.UNCHANGED)
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        k = live[j]
        raise _fail(name, projector, (
            f"input {_pq(actions[k])} at vd {vd[k]:.6g} V was projected to "
            f"{_pq(first.action[k])}; projecting that again gave {_pq(again.action[j])} "
            f"(status {_status_name(again.status[j])}, moved {again.distance[j]:.3g} A); "
            "expected it unchanged"))


def reference_distance(projector: Any, action: Any, vd: float, soc: float | None = None) -> float:
    """Independent reference distance (A): the nearest point :meth:`admissible` accepts.

    A dense polar search (:func:`cisopt.projection.dense_polar_projection`) on
    the projector's own admissibility; the action box in closed form for
    guarantee BOX. ``inf`` if the search finds no admissible point.
    """
    from cisopt.projection import Guarantee, dense_polar_projection

    a = np.asarray(action, dtype=float).reshape(2)
    i_u = a / vd
    if projector.guarantee is Guarantee.BOX:
        clipped = projector.limits.clip_box(a[None])[0] / vd
        return float(np.hypot(*(clipped - i_u)))

    def admissible(pts: np.ndarray) -> np.ndarray:
        return np.asarray(projector.admissible(np.full(len(pts), vd), pts, soc), bool)

    r_max = float(np.hypot(*i_u)) + projector.limits.i_max
    x, _ = dense_polar_projection(admissible, i_u, r_max)
    return float("inf") if x is None else float(np.hypot(*(x - i_u)))


def check_near_optimal(projector: Any, actions: Any = None, vd: Any = None, *,
                       result: Any = None, max_factor: float = 2.0,
                       median_factor: float = 1.05, n: int = 60, seed: int = 0) -> np.ndarray:
    """The distance moved is near the reference's, for every PROJECTED point.

    Each distance is at most ``max_factor`` times (plus 1e-6 A) that of
    :func:`reference_distance`; the median ratio is at most
    ``median_factor``. Returns the ratios (points whose reference distance
    is ~0 or infinite give none).
    """
    from cisopt.projection import Status

    name = "check_near_optimal"
    actions, vd = _inputs(projector, actions, vd, n, seed)
    res = _project(projector, actions, vd) if result is None else result
    ratios = []
    for k in np.flatnonzero(res.status == Status.PROJECTED):
        d_ref = reference_distance(projector, actions[k], vd[k])
        if not np.isfinite(d_ref):
            continue
        if res.distance[k] > max_factor * d_ref + 1e-6:
            raise _fail(name, projector, (
                f"input {_pq(actions[k])} at vd {vd[k]:.6g} V moved {res.distance[k]:.4g} A; "
                f"expected at most {max_factor:g} x the reference {d_ref:.4g} A"))
        if d_ref > 1e-9:
            ratios.append(res.distance[k] / d_ref)
    ratios_a = np.asarray(ratios, dtype=float)
    if ratios_a.size and np.median(ratios_a) > median_factor:
        raise _fail(name, projector, (
            f"median distance ratio to the reference {np.median(ratios_a):.4f} over "
            f"{ratios_a.size} projected inputs; expected at most {median_factor:g}"))
    return ratios_a


def check_batch_equals_single(projector: Any, actions: Any = None, vd: Any = None, *,
                              k: int = 10, n: int = 60, seed: int = 0) -> None:
    """The first ``k`` actions as one batch and one by one give the same actions and statuses.

    A projector with a ``reset()`` is reset before the batch and before each
    single call (state such as anchors or random streams starts equal).
    """
    name = "check_batch_equals_single"
    actions, vd = _inputs(projector, actions, vd, n, seed)
    a, v = actions[:k], vd[:k]
    batch = _project(projector, a, v)
    tol = 1e-6 * max(projector.limits.p_max, projector.limits.q_max)
    for j in range(a.shape[0]):
        one = _project(projector, a[j : j + 1], v[j])
        diff = float(np.abs(one.action[0] - batch.action[j]).max())
        if diff > tol or one.status[0] != batch.status[j]:
            raise _fail(name, projector, (
                f"input {_pq(a[j])} at vd {v[j]:.6g} V (row {j} of {a.shape[0]}) gave "
                f"{_pq(batch.action[j])} ({_status_name(batch.status[j])}) in the batch but "
                f"{_pq(one.action[0])} ({_status_name(one.status[0])}) alone; expected the "
                f"same (difference {diff:.3g} > {tol:.3g})"))


def check_bad_input_rejected(projector: Any) -> None:
    """NaN or inf actions, a wrong shape, vd <= 0, non-finite vd and soc out of range raise.

    Each must raise :class:`~cisopt.errors.InvalidOperatingPointError` (any
    other exception, or none, fails the check).
    """
    from cisopt.errors import InvalidOperatingPointError

    name = "check_bad_input_rejected"
    lim = projector.limits
    v_ok = 0.5 * (lim.v_min + lim.v_max)
    zero = np.zeros((1, 2))
    cases = [
        ("NaN P", np.array([[np.nan, 0.0]]), v_ok, None),
        ("inf Q", np.array([[0.0, np.inf]]), v_ok, None),
        ("-inf P", np.array([[-np.inf, 0.0]]), v_ok, None),
        ("shape (2, 3)", np.zeros((2, 3)), v_ok, None),
        ("shape (1, 2, 1)", np.zeros((1, 2, 1)), v_ok, None),
        ("vd = 0", zero, 0.0, None),
        ("vd < 0", zero, -v_ok, None),
        ("NaN vd", zero, float("nan"), None),
        ("inf vd", zero, float("inf"), None),
        ("soc above soc_max", zero, v_ok, lim.soc_max + 0.05),
        ("soc below soc_min", zero, v_ok, lim.soc_min - 0.05),
        ("NaN soc", zero, v_ok, float("nan")),
    ]
    for label, a, v, soc in cases:
        where = f"{label}: actions {a.tolist()}, vd {v}, soc {soc}"
        try:
            projector.project(a, v, soc)
        except InvalidOperatingPointError:
            continue
        except Exception as exc:
            raise _fail(name, projector, f"{where} raised {type(exc).__name__}: {exc}; "
                                         "expected InvalidOperatingPointError") from exc
        raise _fail(name, projector, f"{where} was accepted; expected "
                                     "InvalidOperatingPointError")


def check_out_of_range_vd_infeasible(projector: Any) -> None:
    """A finite vd just above ``v_max`` or just below ``v_min`` is INFEASIBLE, not an error.

    Those points (in a batch with an in-range one) get status INFEASIBLE,
    exactly zero power, and a reason naming the range ``[v_min, v_max]``.
    """
    from cisopt.projection import Status

    name = "check_out_of_range_vd_infeasible"
    lim = projector.limits
    span = lim.v_max - lim.v_min
    v_lo = max(lim.v_min - 0.01 * span, 0.5 * lim.v_min)
    vd = np.array([0.5 * (lim.v_min + lim.v_max), lim.v_max + 0.01 * span, v_lo, v_lo])
    a = np.array([[0.0, 0.0], [0.5 * lim.p_max, -0.5 * lim.q_max], [0.0, 0.0],
                  [-0.3 * lim.p_max, 0.3 * lim.q_max]])
    try:
        res = _project(projector, a, vd)
    except Exception as exc:
        raise _fail(name, projector, f"vd {vd.tolist()} raised {type(exc).__name__}: {exc}; "
                                     "expected INFEASIBLE results for the out-of-range vd"
                    ) from exc
    for k in range(1, len(vd)):
        where = f"input {_pq(a[k])} at vd {vd[k]:.6g} V outside [{lim.v_min:g}, {lim.v_max:g}]"
        if res.status[k] != Status.INFEASIBLE:
            raise _fail(name, projector, f"{where} has status {_status_name(res.status[k])}; "
                                         "expected INFEASIBLE")
        if not np.all(res.action[k] == 0.0):
            raise _fail(name, projector, f"{where} executes {_pq(res.action[k])}; "
                                         "expected exactly zero power")
        reason = res.reason[k]
        if f"{lim.v_min:g}" not in reason or f"{lim.v_max:g}" not in reason:
            raise _fail(name, projector, f"{where} has reason {reason!r}; expected it to name "
                                         f"the range [{lim.v_min:g}, {lim.v_max:g}]")


def check_soc_bounds(projector: Any, actions: Any = None, vd: Any = None, *,
                     n: int = 60, seed: int = 0) -> None:
    """Near ``soc_min`` no output discharges, near ``soc_max`` none charges, beyond the SOC.

    At a SOC where ``limits.deliverable_power(soc)`` allows a quarter of
    ``p_max`` of discharge (then of charge), and at ``soc_min`` and
    ``soc_max`` themselves, every output has ``P <= p_dis_max`` and
    ``-P <= p_ch_max``. Projectors with guarantee BOX promise no SOC bound
    and pass trivially.
    """
    from cisopt.projection import Guarantee

    name = "check_soc_bounds"
    if projector.guarantee is Guarantee.BOX:
        return
    actions, vd = _inputs(projector, actions, vd, n, seed)
    lim = projector.limits
    quarter = 0.25 * lim.p_max * lim.dt / lim.energy
    mid = 0.5 * (lim.soc_min + lim.soc_max)
    socs = [min(lim.soc_min + quarter / lim.eta_d, mid), lim.soc_min,
            max(lim.soc_max - quarter * lim.eta_c, mid), lim.soc_max]
    for soc in socs:
        p_ch, p_dis = lim.deliverable_power(float(soc))
        res = _project(projector, actions, vd, soc)
        p = res.action[:, 0]
        tol = _AOP_TOL * vd
        bad = (p > p_dis + tol) | (-p > p_ch + tol)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise _fail(name, projector, (
                f"input {_pq(actions[k])} at vd {vd[k]:.6g} V and soc {soc:.6g} gave "
                f"{_pq(res.action[k])} ({_status_name(res.status[k])}); expected "
                f"-{p_ch:.6g} W <= P <= {p_dis:.6g} W (limits.deliverable_power)"))


def check_projector(
    projector,
    *,
    n: int = 60,
    seed: int = 0,
    max_factor: float = 2.0,
    median_factor: float = 1.05,
) -> dict[str, Any]:
    """Conformance suite for any :class:`~cisopt.projection.Projector`: every check above.

    Runs, on ``n`` random tentative actions over the action box (and 20 %
    beyond it) with vd in [v_min, v_max] (:func:`sample_inputs`), in order:
    :func:`check_output_admissible`, :func:`check_result_consistent`,
    :func:`check_admissible_unchanged`, :func:`check_idempotent`,
    :func:`check_near_optimal`, :func:`check_batch_equals_single`,
    :func:`check_bad_input_rejected`, :func:`check_out_of_range_vd_infeasible`
    and :func:`check_soc_bounds`.

    Returns the measured figures: ``n``, ``projected`` (points with status
    PROJECTED), ``median_ratio`` and ``max_ratio`` (distance over the
    reference's; 1.0 if none) and ``statuses`` (counts per status). Raises
    ``AssertionError`` naming the failed check and the offending input.
    """
    from cisopt.projection import Status

    actions, vd = sample_inputs(projector, n, seed)
    res = check_output_admissible(projector, actions, vd)
    check_result_consistent(projector, actions, vd, result=res)
    check_admissible_unchanged(projector, actions, vd)
    check_idempotent(projector, actions, vd, result=res)
    ratios = check_near_optimal(projector, actions, vd, result=res, max_factor=max_factor,
                                median_factor=median_factor)
    check_batch_equals_single(projector, actions, vd)
    check_bad_input_rejected(projector)
    check_out_of_range_vd_infeasible(projector)
    check_soc_bounds(projector, actions, vd)
    return {
        "n": n,
        "projected": int((res.status == Status.PROJECTED).sum()),
        "median_ratio": float(np.median(ratios)) if ratios.size else 1.0,
        "max_ratio": float(np.max(ratios)) if ratios.size else 1.0,
        "statuses": res.counts(),
    }


# ----------------------------------------------------------------------------- controllers


def _controller_episode(controller: Any, env: Any, steps: int, seed: int) -> list[np.ndarray]:
    """One episode of at most ``steps`` steps; checks every action, returns them."""
    name = f"check_controller failed for controller {getattr(controller, 'name', '?')!r}"
    obs, _ = env.reset(seed=seed)
    try:
        controller.reset(getattr(env, "unwrapped", env))
    except Exception as exc:
        raise AssertionError(f"{name}: reset(env) raised {type(exc).__name__}: {exc}; "
                             "expected it to accept the environment") from exc
    shape = env.action_space.shape
    out = []
    for t in range(steps):
        a = controller.act(obs)
        where = f"{name}: act() at step {t} (seed {seed}) returned {a!r}"
        if not isinstance(a, np.ndarray) or not np.issubdtype(a.dtype, np.floating):
            raise AssertionError(f"{where}; expected a float numpy array")
        if a.shape != shape:
            raise AssertionError(f"{where} of shape {a.shape}; expected the action space's "
                                 f"shape {shape}")
        if not np.all(np.isfinite(a)):
            raise AssertionError(f"{where}; expected finite values")
        if np.any(np.abs(a) > 1.0):
            raise AssertionError(f"{where}; expected a normalized action in [-1, 1]")
        out.append(a.copy())
        obs, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            break
    return out


def check_controller(controller: Any, env: Any = None, *, steps: int = 20,
                     seed: int = 0) -> None:
    """Conformance check for a :class:`~cisopt.baselines.Controller`.

    On ``env`` (default ``ESSFrequencyEnv(episode_steps=steps)``): ``reset(env)``
    is accepted (with the unwrapped environment); every ``act(obs)`` is a
    finite float array of the action space's shape within [-1, 1]; and the
    same seed, with the controller reset again, gives the same action
    sequence (determinism). Raises ``AssertionError`` starting
    ``check_controller`` with the step and the offending action.
    """
    if env is None:
        from cisopt.envs import ESSFrequencyEnv

        env = ESSFrequencyEnv(episode_steps=steps)
    first = _controller_episode(controller, env, steps, seed)
    second = _controller_episode(controller, env, steps, seed)
    name = f"check_controller failed for controller {getattr(controller, 'name', '?')!r}"
    if len(first) != len(second):
        raise AssertionError(f"{name}: the same seed {seed} gave episodes of {len(first)} and "
                             f"{len(second)} steps; expected determinism")
    for t, (a, b) in enumerate(zip(first, second, strict=True)):
        if not np.array_equal(a, b):
            raise AssertionError(f"{name}: step {t} with seed {seed} gave {a!r}, then {b!r} "
                                 "after reset; expected the same action (determinism)")


# ------------------------------------------------------------- safety filter
def _filter_name(env: Any) -> str:
    return f"check_safety_filter failed for filter {getattr(env.projector, 'name', '?')!r}"


def _filter_problem(env: Any, info: dict[str, Any], raw_action: np.ndarray) -> str:
    """What is wrong with one filtered step ('' when nothing is)."""
    from cisopt.envs import FilterOutcome
    from cisopt.projection import Guarantee, Status

    out = info.get("projection")
    if not isinstance(out, FilterOutcome):
        return f"info['projection'] is {type(out).__name__}; expected a FilterOutcome"
    port = env.unwrapped
    m = out.measurement
    if out.method != env.projector.name:
        return f"outcome.method {out.method!r} is not the projector's {env.projector.name!r}"
    if out.raw != port.action_to_power(raw_action):
        return f"outcome.raw {out.raw} is not the agent's action {raw_action.tolist()} in W/var"
    # what the environment executed is what the filter reports (after the float32 round trip)
    executed = port.as_executed(*out.executed)
    if not np.allclose(info["action_commanded"], executed, rtol=0.0, atol=1e-9):
        return (f"the environment received {info['action_commanded'].tolist()} but the filter "
                f"reports {list(executed)} (executed)")
    if not np.array_equal(info["action_applied"], port.power_to_action(*out.executed)):
        return "info['action_applied'] is not the normalized executed action"
    d = float(np.hypot(out.raw[0] - out.executed[0], out.raw[1] - out.executed[1]) / m.vd)
    if not np.isclose(out.distance, d, rtol=1e-9, atol=1e-12):
        return f"distance {out.distance} A; expected |executed - raw| / vd = {d} A"
    if not (0.0 <= out.projector_time <= out.filter_time):
        return f"times: projector {out.projector_time} s, filter {out.filter_time} s"
    if not 0.0 <= out.guard_scale <= 1.0:
        return f"guard_scale {out.guard_scale} outside [0, 1]"
    if out.status is Status.UNCHANGED and (out.executed != out.raw or out.guard_scale != 1.0):
        return f"status UNCHANGED but executed {out.executed} != raw {out.raw}"
    if out.status is Status.INFEASIBLE:
        if out.executed != (0.0, 0.0):
            return f"status INFEASIBLE but executed {out.executed}; expected zero power"
        return ""
    lim = env.projector.limits
    if not lim.v_min <= m.vd <= lim.v_max:
        return f"measured vd {m.vd} V out of range but status {out.status_name}"
    if env.projector.guarantee is Guarantee.BOX:
        return ""
    if not getattr(env, "voltage_guard", False):
        # without the guard the filter promises the projector's set at the measured vd
        i = np.array([[executed[0] / m.vd, executed[1] / m.vd]])
        if not env.projector.admissible(m.vd, i, m.soc)[0]:
            return f"executed {executed} is not admissible at the measured vd {m.vd} V"
        return ""
    # with the guard: the operating point that actually occurs is admissible
    op = info["op_after"]
    if not np.all(np.isfinite(op)):
        return f"the executed action {executed} collapsed the PCC voltage"
    if not env.projector.admissible(op[0], op[None, 1:3])[0]:
        return (f"the operating point that occurred, {op.round(4).tolist()}, is not in the "
                f"{env.projector.guarantee.value} set of the projector")
    return ""


def check_safety_filter(env: Any, *, steps: int = 40, seed: int = 0) -> dict[str, int]:
    """Conformance check for a :class:`~cisopt.envs.SafetyFilter` (or a subclass).

    Rolls out ``steps`` uniform random actions (seeded) and checks, at every
    step: ``info["projection"]`` is a :class:`~cisopt.envs.FilterOutcome`
    of this projector; its ``raw`` is the agent's action in W/var; the
    environment received exactly the ``executed`` action (after the float32
    round trip) and ``info["action_applied"]`` is its normalized form; the
    distance, the times and the guard's scale are consistent; ``UNCHANGED``
    means untouched and ``INFEASIBLE`` means zero power; and what was
    executed is admissible — with the voltage guard, the operating point that
    actually occurs satisfies the projector's guarantee
    (:meth:`~cisopt.projection.Projector.admissible`); without it, the
    executed point at the measured vd does. Returns the status counts.

    The environment under the filter must report what it executed and what
    occurred, as :class:`~cisopt.envs.ESSFrequencyEnv` does: ``info`` keys
    ``action_commanded`` (W, var) and ``op_after`` (vd, id, iq).

    Raises ``AssertionError`` starting ``check_safety_filter`` with the step.
    """
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    counts: dict[str, int] = {}
    for t in range(steps):
        a = rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
        _, _, terminated, truncated, info = env.step(a)
        why = _filter_problem(env, info, a)
        if why:
            raise AssertionError(f"{_filter_name(env)}: step {t} (seed {seed}): {why}")
        name = info["projection"].status_name
        counts[name] = counts.get(name, 0) + 1
        if terminated or truncated:
            env.reset()
    return counts
