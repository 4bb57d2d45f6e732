"""`cisopt bench projection`: every projector side by side, in one run.

On ``n`` tentative actions drawn uniformly over the action box
``[-Pmax, Pmax] x [-Qmax, Qmax]`` with vd uniform in ``[v_min, v_max]``:

* ``in S∩A_op``: share of outputs in ``S_tau ∩ A_op`` (final DNN2 check);
* ``truly stable``: share of outputs stable by closed-loop eigenvalues;
* distance ratio to the exact projection onto ``S_tau ∩ A_op`` (a dense
  polar search on DNN2, :mod:`cisopt.projection.reference`), median and max
  over the actions that needed a projection;
* latency per action for single calls - median, p95 and p99 over the actions
  that needed a projection, and the median over all - and for one batched
  call; evaluations per action (DNN2; eigen-solves for the oracle);
  fallbacks.

The oracle (thousands of eigen-solves per action) runs on the first
``oracle_n`` actions only, as stated in its row.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from cisopt.model import eigen_stability
from cisopt.projection.base import Guarantee, Status
from cisopt.projection.reference import dense_polar_projection
from cisopt.projection.registry import PROJECTORS, make_projector
from cisopt.region import StabilityRegion

__all__ = ["BenchRow", "C_BACKEND_ROW", "C_BACKEND_ROWS", "bench_actions", "NLP_C_BACKEND_ROW",
           "QP_C_BACKEND_ROW",
           "CFilterRow",
           "Dnn2Cost", "PAPER_ROW", "bench_c_filter",
           "bench_projection", "dnn2_cost", "format_c_row", "format_table", "exact_distances",
           "is_solver_failure",
           "rows_to_dicts", "slice_projections", "SLICE_CANDIDATES", "SLICE_METHODS"]


@dataclass(frozen=True)
class BenchRow:
    """One projector's figures."""

    method: str
    n: int
    in_safe_set: float
    truly_stable: float
    ratio_median: float
    ratio_max: float
    not_nearest: float
    n_projected: int
    latency_median_us: float
    latency_p95_us: float
    latency_p99_us: float
    latency_all_median_us: float
    batched_us_per_action: float
    evals_per_action: float
    fallbacks: int
    infeasible: int
    #: Median latency of projected actions in multiples of one DNN2 evaluation
    #: (batch 1) measured in the same run.
    latency_dnn2_evals: float = float("nan")
    #: Batch size of the batched figures.
    batch: int = 0
    #: Actions per second projected in calls of ``batch`` actions.
    batched_actions_per_s: float = float("nan")
    #: Largest |batched - one at a time| of the executed currents (A) and the
    #: number of actions whose status differs.
    batch_max_diff: float = float("nan")
    batch_status_diff: int = 0
    #: Projected actions that fell back because a solver (IPOPT, OSQP) failed.
    solver_fallbacks: int = 0
    #: The yardstick, measured in the same run: one DNN2 evaluation of one point (µs),
    #: and per point in calls of ``batch`` points (µs).
    dnn2_single_us: float = float("nan")
    dnn2_batched_us_per_point: float = float("nan")


@dataclass(frozen=True)
class Dnn2Cost:
    """The yardstick of the latency figures: one DNN2 evaluation, measured in the same run."""

    single_us: float  #: median time of one point, one call (numpy, batch 1)
    batched_us_per_point: float  #: time per point in calls of ``batch`` points
    batch: int


def dnn2_cost(region: StabilityRegion, batch: int = 1024, reps: int = 2000,
              seed: int = 0) -> Dnn2Cost:
    """Time one DNN2 evaluation (batch 1, median of ``reps``) and per point at ``batch``."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(region.domain, dtype=float).T
    pts = rng.uniform(lo, hi, (max(batch, 1), 3))
    one = pts[:1]
    for _ in range(50):
        region.logit_trusted(one)
    ts = np.empty(reps)
    for k in range(reps):
        t0 = time.perf_counter()
        region.logit_trusted(one)
        ts[k] = time.perf_counter() - t0
    tb = []
    for _ in range(20):
        t0 = time.perf_counter()
        region.logit_trusted(pts)
        tb.append(time.perf_counter() - t0)
    return Dnn2Cost(float(np.median(ts) * 1e6), float(np.median(tb) / len(pts) * 1e6),
                    len(pts))


def exact_distances(region: StabilityRegion, actions: np.ndarray, vd: np.ndarray,
                    projector) -> np.ndarray:
    """Distance of each action to ``S_tau ∩ A_op`` by dense polar search on DNN2."""
    b = projector.bounds(vd, None)
    out = np.empty(len(actions))
    for k in range(len(actions)):
        bk = b[k]
        i_u = actions[k] / vd[k]

        def adm(pts, bk=bk):
            ok = bk.contains(pts)
            if ok.any():
                ok[ok] = projector.margin(np.full(int(ok.sum()), bk.vd[0]), pts[ok]) >= 0.0
            return ok

        x, _ = dense_polar_projection(adm, i_u, float(np.hypot(*i_u)) + projector.limits.i_max)
        out[k] = np.inf if x is None else np.hypot(*(x - i_u))
    return out


#: Row label of the paper's Algorithm 1 as printed (``bisection`` with ``search="paper"``),
#: added beside ``bisection`` for comparison.
PAPER_ROW = "bisection (paper search)"
#: Row label of ``bisection`` with the compiled search (``backend="c"``,
#: :mod:`cisopt.projection.cbackend`), added beside ``bisection`` where a C compiler is found.
C_BACKEND_ROW = "bisection (C backend)"
#: Row label of ``qp`` with the compiled search (``backend="c"``), added beside ``qp``.
QP_C_BACKEND_ROW = "qp (C backend)"
#: Row label of ``nlp`` with the compiled search and IPOPT's functions JIT-compiled.
NLP_C_BACKEND_ROW = "nlp (C search, JIT IPOPT)"
#: The methods with a compiled backend: the label of its row and the options of its projector.
C_BACKEND_ROWS = {"bisection": (C_BACKEND_ROW, {"backend": "auto"}),
                  "qp": (QP_C_BACKEND_ROW, {"backend": "auto"}),
                  "nlp": (NLP_C_BACKEND_ROW, {"backend": "auto", "jit": True})}


def bench_actions(limits, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The benchmark's tentative actions: ``(actions (n, 2), vd (n,))`` from ``seed``.

    vd uniform in ``[v_min, v_max]``, then the actions uniform over the action box
    ``[-Pmax, Pmax] x [-Qmax, Qmax]`` (in that order of draws).
    """
    rng = np.random.default_rng(seed)
    vd = rng.uniform(limits.v_min, limits.v_max, n)
    return rng.uniform(-1.0, 1.0, (n, 2)) * [limits.p_max, limits.q_max], vd


def bench_projection(
    *,
    n: int = 10_000,
    seed: int = 0,
    methods: tuple[str, ...] | None = None,
    oracle_n: int = 200,
    region: StabilityRegion | None = None,
    progress=None,
    multistart: bool = False,
    batch: int = 1024,
    paper: bool = True,
    extra: dict | None = None,
    c_backend: bool = True,
) -> list[BenchRow]:
    """Run the benchmark; returns one row per method (each carries the DNN2 yardstick).

    ``multistart`` adds ``nlp`` and ``qp`` rows with a second start from the bisection answer
    (:attr:`~cisopt.projection.base.PointwiseProjector.multistart`). ``paper`` adds the
    row :data:`PAPER_ROW` beside ``bisection``, ``c_backend`` the rows of
    :data:`C_BACKEND_ROWS` beside ``bisection``, ``qp`` and ``nlp`` (where a C compiler
    is found; each library is built into the cache on first use).
    ``batch`` is the size of the batched calls (throughput, and equality with the
    one-at-a-time answers). ``extra`` maps row
    labels to further projectors (objects with ``project``, ``bounds``, ``margin``,
    ``guarantee`` and ``region`` like a :class:`~cisopt.projection.Projector`).
    """
    methods = tuple(PROJECTORS) if methods is None else tuple(methods)
    kw = {"region": region} if region else {}
    projs = {m: make_projector(m, **kw) for m in methods}
    if paper and "bisection" in methods:
        projs[PAPER_ROW] = make_projector("bisection", search="paper", **kw)
    for m, (label, options) in C_BACKEND_ROWS.items():
        if not (c_backend and m in methods):
            continue
        import warnings

        from cisopt.errors import CisoptError

        if options.get("jit"):
            from cisopt.projection.export_c import find_c_compiler

            if find_c_compiler() is None:
                continue
        try:  # "auto": no row where no compiler is found or the region is not exportable
            pc = make_projector(m, **options, **kw)
        except (CisoptError, OSError) as exc:  # the build or the cache folder failed
            warnings.warn(f"no {label!r} row: {exc}", stacklevel=2)
        else:
            if pc.backend_used == "c":
                projs[label] = pc
    projs.update(extra or {})
    if multistart:
        for m in ("nlp", "qp"):
            if m in methods:
                projs[f"{m} (multi-start)"] = make_projector(
                    m, multistart=True, **({"region": region} if region else {}))
    any_p = next(iter(projs.values()))
    actions, vd = bench_actions(any_p.limits, n, seed)
    ref_proj = make_projector("bisection", region=any_p.region)
    d_ref = exact_distances(any_p.region, actions, vd, ref_proj)
    rows = []
    for m, p in projs.items():
        # the yardstick beside each row (the machine's speed drifts within a run)
        cost = dnn2_cost(any_p.region, batch=batch, seed=seed)
        k = min(n, oracle_n) if m == "oracle" else n
        a, v = actions[:k], vd[:k]
        if hasattr(p, "reset"):
            p.reset()
        lat = np.empty(k)
        singles = []
        for j in range(k):
            aj, vj = a[j : j + 1], float(v[j])
            t0 = time.perf_counter()
            singles.append(p.project(aj, vj))
            lat[j] = time.perf_counter() - t0
        if hasattr(p, "reset"):
            p.reset()
        nb = max(1, min(batch, k))
        t_batch = 0.0
        batched = []
        for j in range(0, k, nb):
            t0 = time.perf_counter()
            batched.append(p.project(a[j : j + nb], v[j : j + nb]))
            t_batch += time.perf_counter() - t0
        op = np.concatenate([r.op for r in singles])
        status = np.concatenate([r.status for r in singles])
        op_b = np.concatenate([r.op for r in batched])
        status_b = np.concatenate([r.status for r in batched])
        reasons = [why for r in singles for why in r.reason]
        dist = np.concatenate([r.distance for r in singles])
        evals = np.concatenate([r.evals for r in singles])
        b = p.bounds(v, None)
        in_limits = b.contains(op[:, 1:3])
        in_safe = in_limits & (p.margin(v, op[:, 1:3]) >= 0.0)
        truth = eigen_stability(op, p.region.params).stable
        need = d_ref[:k] > 1e-9
        if p.guarantee in (Guarantee.STABILITY, Guarantee.TRUTH, Guarantee.CERTIFIED):
            ratio = dist[need] / d_ref[:k][need]
        else:
            ratio = np.array([np.nan])
        rows.append(BenchRow(
            method=m,
            n=k,
            in_safe_set=float(in_safe.mean()),
            truly_stable=float(truth.mean()),
            ratio_median=float(np.median(ratio)),
            ratio_max=float(np.max(ratio)),
            not_nearest=float(np.mean(ratio > 1.01)) if need.any() else float("nan"),
            n_projected=int(need.sum()),
            latency_median_us=float(np.median(lat[need]) * 1e6) if need.any() else 0.0,
            latency_p95_us=float(np.percentile(lat[need], 95) * 1e6) if need.any() else 0.0,
            latency_p99_us=float(np.percentile(lat[need], 99) * 1e6) if need.any() else 0.0,
            latency_all_median_us=float(np.median(lat) * 1e6),
            batched_us_per_action=float(t_batch / k * 1e6),
            evals_per_action=float(evals.mean()),
            fallbacks=int((status == Status.FALLBACK).sum()),
            infeasible=int((status == Status.INFEASIBLE).sum()),
            latency_dnn2_evals=(float(np.median(lat[need]) * 1e6 / cost.single_us)
                                if need.any() else float("nan")),
            batch=nb,
            batched_actions_per_s=float(k / t_batch),
            batch_max_diff=float(np.max(np.abs(op_b[:, 1:3] - op[:, 1:3]))),
            batch_status_diff=int((status_b != status).sum()),
            dnn2_single_us=cost.single_us,
            dnn2_batched_us_per_point=cost.batched_us_per_point,
            solver_fallbacks=sum(1 for st, why in zip(status, reasons, strict=True)
                                 if st == Status.FALLBACK and is_solver_failure(why)),
        ))
        if progress is not None:
            progress(len(rows), len(projs))
    return rows


@dataclass(frozen=True)
class CFilterRow:
    """The exported C filter (``cisopt export-c``) beside its Python projector, same actions.

    The figures are those of :attr:`network`, the default form of
    :func:`~cisopt.projection.export_c.export_c`; :attr:`others` holds the same
    figures of the other forms measured in the same run.
    """

    n: int
    n_projected: int
    us_per_action: float  #: mean over all actions (µs)
    us_per_projected: float  #: mean over the actions the filter moved (µs)
    dnn2_evals: float  #: ``us_per_projected`` in multiples of one DNN2 evaluation (Python)
    max_diff: float  #: largest |C - Python| of the executed currents (A)
    status_diff: int  #: actions whose status differs from the Python projector's
    network: str = "dense"  #: the network form of these figures (``export_c``'s default)
    #: The other forms measured: ``{"network", "us_per_action", "us_per_projected",
    #: "max_diff", "status_diff"}`` each.
    others: tuple[dict, ...] = ()


def bench_c_filter(projector, n: int = 10_000, seed: int = 0, repeat: int = 20,
                   out_dir=None, networks: tuple[str, ...] = ("dense", "mx"),
                   rounds: int = 5) -> CFilterRow | None:
    """Export ``projector`` to C, compile it and measure it on the benchmark's actions.

    Returns None where no C compiler is found. The actions are those of
    :func:`bench_projection` (same ``n`` and ``seed``); the Python answers come
    from one call per action. ``networks``: the network forms to measure
    (:data:`~cisopt.projection.export_c.NETWORK_FORMS`), the first one the row's
    figures, the others in :attr:`CFilterRow.others`; every form is timed on the
    same two sets (all actions, and those the first form moved), in ``rounds``
    interleaved rounds of ``repeat // rounds`` passes each, and the figures are
    the fastest round's (the least disturbed on a shared machine). ``out_dir``:
    where to write the C of the first form (default: a temporary directory,
    removed afterwards; the others always go to one).
    """
    import tempfile
    from pathlib import Path

    from cisopt.projection.export_c import compile_c, export_c, find_c_compiler, run_c, time_c

    if find_c_compiler() is None:
        return None
    if not networks:
        from cisopt.errors import InvalidParameterError

        raise InvalidParameterError("networks must name at least one network form; got ()")
    actions, vd = bench_actions(projector.limits, n, seed)
    py = [projector.project(actions[j : j + 1], float(vd[j])) for j in range(n)]
    py_act = np.concatenate([r.action for r in py])
    py_st = np.concatenate([r.status for r in py])
    figures = []
    moved = None
    rounds = max(1, min(int(rounds), int(repeat)))
    per = max(1, int(repeat) // rounds)
    with tempfile.TemporaryDirectory() as tmp:
        harnesses = []
        for k, form in enumerate(networks):
            where = out_dir if (k == 0 and out_dir) else Path(tmp) / form
            harness = compile_c(export_c(projector, where, network=form))
            c_act, c_st = run_c(harness, actions, vd)
            if moved is None:
                moved = c_st != Status.UNCHANGED
            harnesses.append(harness)
            figures.append({"network": form, "us_per_action": np.inf,
                            "us_per_projected": np.inf if moved.any() else float("nan"),
                            "max_diff": float(np.max(np.abs(c_act - py_act) / vd[:, None])),
                            "status_diff": int((c_st != py_st).sum())})
        for _ in range(rounds):
            for harness, fig in zip(harnesses, figures, strict=True):
                t = time_c(harness, actions, vd, repeat=per) / 1e3
                fig["us_per_action"] = min(fig["us_per_action"], t)
                if moved.any():
                    t = time_c(harness, actions[moved], vd[moved], repeat=per) / 1e3
                    fig["us_per_projected"] = min(fig["us_per_projected"], t)
    cost = dnn2_cost(projector.region, seed=seed)
    head = figures[0]
    return CFilterRow(n=n, n_projected=int(moved.sum()), us_per_action=head["us_per_action"],
                      us_per_projected=head["us_per_projected"],
                      dnn2_evals=head["us_per_projected"] / cost.single_us,
                      max_diff=head["max_diff"], status_diff=head["status_diff"],
                      network=head["network"], others=tuple(figures[1:]))


def format_c_row(row: CFilterRow | None, method: str = "bisection") -> str:
    """One line on the C filter (or why there is none), with the other network forms'."""
    if row is None:
        return f"C filter ({method}): no C compiler (cc, gcc or clang) on PATH; not measured"
    text = (f"C filter ({method}, `cisopt export-c`, {row.network} network): "
            f"{row.us_per_action:.2f} µs per action over all {row.n} actions, "
            f"{row.us_per_projected:.2f} µs per projected action ({row.n_projected}; "
            f"{row.dnn2_evals:.2f} × one numpy DNN2 evaluation); equal to the Python projector "
            f"to {row.max_diff:.1e} A, {row.status_diff} statuses differ")
    for o in row.others:
        text += (f"; {o['network']} network: {o['us_per_action']:.2f} µs per action, "
                 f"{o['us_per_projected']:.2f} µs per projected action (to "
                 f"{o['max_diff']:.1e} A, {o['status_diff']} statuses differ)")
    return text


def is_solver_failure(reason: str) -> bool:
    """Whether a fallback's reason names a solver failure (IPOPT, OSQP, a raised solver)."""
    return any(w in reason for w in ("IPOPT", "OSQP", "raised", "Error"))


def format_table(rows: list[BenchRow]) -> str:
    """Markdown table of the benchmark rows, and a line with the DNN2 yardstick."""
    head = ("| method | n | in S∩A_op | truly stable | ratio median / max | not nearest "
            "(ratio > 1.01) | latency of projected actions, median / p95 / p99 (µs) | "
            "median ÷ one DNN2 evaluation | latency, all actions, median (µs) | "
            "batched (actions/s) | batched = one at a time (max diff, A) | evals/action | "
            "fallbacks (solver) |")
    sep = "|" + "---|" * 13
    lines = [head, sep]
    for r in rows:
        has_ratio = not np.isnan(r.ratio_median)
        ratio = f"{r.ratio_median:.4f} / {r.ratio_max:.3f}" if has_ratio else "—"
        nn = f"{100 * r.not_nearest:.2f} %" if has_ratio else "—"
        mult = "—" if np.isnan(r.latency_dnn2_evals) else f"{r.latency_dnn2_evals:.1f}"
        same = ("—" if np.isnan(r.batch_max_diff) else
                f"{r.batch_max_diff:.1e}" + (f" ({r.batch_status_diff} statuses differ)"
                                             if r.batch_status_diff else ""))
        lines.append(
            f"| {r.method} | {r.n} | {100 * r.in_safe_set:.2f} % | {100 * r.truly_stable:.2f} % | "
            f"{ratio} | {nn} | {r.latency_median_us:.0f} / {r.latency_p95_us:.0f} / "
            f"{r.latency_p99_us:.0f} | {mult} | {r.latency_all_median_us:.0f} | "
            f"{r.batched_actions_per_s:,.0f} | {same} | {r.evals_per_action:.1f} | "
            f"{r.fallbacks} ({r.solver_fallbacks}) |"
        )
    if rows and not np.isnan(rows[0].dnn2_single_us):
        r = rows[0]
        lines.append("")
        single = [x.dnn2_single_us for x in rows]
        per_pt = [x.dnn2_batched_us_per_point for x in rows]
        lines.append(f"One DNN2 evaluation (numpy, this machine, measured before each row): "
                     f"{min(single):.1f}–{max(single):.1f} µs for one point; "
                     f"{min(per_pt):.2f}–{max(per_pt):.2f} µs per point in calls of {r.batch}. "
                     f"Batched figures: calls of {r.batch} actions.")
    return "\n".join(lines)


def rows_to_dicts(rows: list[BenchRow]) -> list[dict]:
    """Rows as plain dictionaries."""
    return [asdict(r) for r in rows]


#: Tentative points tried per slice by :func:`slice_projections`: the paper's
#: unstable corner (high id, negative iq), then the islands and far boundaries
#: of the other presets.
SLICE_CANDIDATES = ((18.0, -8.7), (16.0, -16.0), (19.0, 4.0), (8.0, -18.0), (3.0, -12.0),
                    (-12.0, 16.0), (0.0, -9.0), (-18.0, -18.0))


#: Methods :func:`slice_projections` draws by default.
SLICE_METHODS = ("bisection", "nlp", "qp", "oracle")


def slice_projections(region: StabilityRegion, vds: tuple[float, ...] | list[float],
                      methods: tuple[str, ...] | list[str] | None = None, *,
                      per_slice: int = 3) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Truly unstable tentative points on each slice and each method's projection of them.

    Returns ``{method: (raw, projected)}`` operating points ``(n, 3)``, what
    :func:`cisopt.region.plot.plot_slices` draws (``cisopt region --plot
    --projections``). Up to ``per_slice`` of :data:`SLICE_CANDIDATES` per
    slice, those unstable by eigenvalues.
    """
    raw = []
    for vd in vds:
        cand = np.array([(vd, a, b) for a, b in SLICE_CANDIDATES])
        bad = cand[~eigen_stability(cand, region.params).stable]
        raw.append(bad[:per_slice])
    pts = np.concatenate(raw) if raw else np.zeros((0, 3))
    methods = SLICE_METHODS if methods is None else methods
    return {m: (pts, make_projector(m, region=region).project_currents(pts).op)
            for m in methods}
