"""Per-controller figures of a comparison run, and the rows' reproducible part.

:func:`summarize` reduces the tidy rows of :func:`~cisopt.benchmark.compare`
to one dict per controller (the README's columns); :func:`markdown_table`
prints them as the README's table; :func:`comparable_rows` strips the
wall-clock columns, so that two runs of one configuration compare equal.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cisopt.benchmark.controllers import CONTROLLERS
from cisopt.benchmark.stats import Bootstrap, Scores

__all__ = ["summarize", "differences", "score_tables", "comparable_rows", "markdown_table",
           "differences_table", "cross_table", "text_table", "text_differences_table",
           "text_cross_table", "fixed_width", "TIMING_COLUMNS",
           "CSV_COLUMNS", "SCORED"]

#: Columns that hold wall-clock times (not reproducible across runs).
TIMING_COLUMNS = ("latency_ms", "filter_ms")

CSV_COLUMNS = (
    "controller", "episode", "seed", "train_seed", "step", "dp", "df", "df_peak", "reward",
    "p_raw", "q_raw", "p", "q", "vd_before", "vd_after", "vg", "id", "iq", "current",
    "soc", "margin_hat", "outside_s", "truly_stable", "true_margin", "status",
    "projected", "projector_moved", "guard_scaled", "fallback", "distance", "voltage_guard",
    "latency_ms", "filter_ms", "collapse",
    "violation_soc", "violation_current", "violation_voltage",
    "lg_true", "rg_true", "lg_estimate", "lg_low", "lg_high",
)


def comparable_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows without the wall-clock columns, NaN (a collapsed step) as ``"nan"``.

    Two runs of the same configuration give equal ``comparable_rows`` on
    every backend.
    """
    def norm(v: Any) -> Any:
        return "nan" if isinstance(v, float) and math.isnan(v) else v

    return [{k: norm(v) for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


#: Per-(seed, episode) scores that get a mean, a 95 % interval and an IQM in the summary.
SCORED = ("max_abs_df_hz", "mean_abs_df_hz", "return")


def _units(rs: list[dict[str, Any]]) -> dict[tuple[Any, int], list[dict[str, Any]]]:
    """A controller's rows by (training seed, episode)."""
    by: dict[tuple[Any, int], list[dict[str, Any]]] = {}
    for r in rs:
        by.setdefault((r.get("train_seed"), r["episode"]), []).append(r)
    return by


def _unit_scores(unit: list[dict[str, Any]]) -> dict[str, float]:
    return {"max_abs_df_hz": max(abs(r["df"]) for r in unit),
            "mean_abs_df_hz": float(np.mean([abs(r["df"]) for r in unit])),
            "return": float(sum(r["reward"] for r in unit))}


def score_tables(rows: list[dict[str, Any]], controllers: tuple[str, ...] | list[str]
                 ) -> tuple[dict[str, dict[str, Scores]], np.ndarray | None]:
    """``{metric: {controller: Scores}}`` over (training seed, episode), and the episodes.

    The episode numbers of the columns are returned for the ``split``
    design (no agent's episode played by two seeds: seed ``e % S`` of an
    ``S``-seed agent played episode ``e``), None for the ``crossed`` one
    (:class:`~cisopt.benchmark.stats.Bootstrap`'s ``episodes``). Controllers
    that run the same trained agent share a seed group.
    """
    present = [c for c in controllers if any(r["controller"] == c for r in rows)]
    episodes = sorted({r["episode"] for r in rows if r["controller"] in present})
    col = {e: j for j, e in enumerate(episodes)}
    tables: dict[str, dict[str, Scores]] = {m: {} for m in SCORED}
    split, most = True, 1
    for name in present:
        units = _units([r for r in rows if r["controller"] == name])
        seeds = sorted({s for s, _ in units}, key=lambda s: -1 if s is None else s)
        most = max(most, len(seeds))
        row = {s: i for i, s in enumerate(seeds)}
        vals = {m: np.full((len(seeds), len(episodes)), np.nan) for m in SCORED}
        for (s, e), unit in units.items():
            for m, v in _unit_scores(unit).items():
                vals[m][row[s], col[e]] = v
        played = np.isfinite(vals[SCORED[0]])
        split = split and bool((played.sum(axis=0) <= 1).all())
        spec = CONTROLLERS.get(name)
        group = spec.agent if spec is not None and spec.agent else None
        for m in SCORED:
            tables[m][name] = Scores(vals[m], group)
    return tables, (np.array(episodes) if split and most > 1 else None)


def summarize(rows: list[dict[str, Any]], controllers: tuple[str, ...], *,
              margin: float = 0.0, seed: int = 0,
              scores: tuple[dict[str, dict[str, Scores]], np.ndarray | None] | None = None
              ) -> list[dict[str, Any]]:
    """Per-controller figures (see the README's column list).

    The scores (:data:`SCORED`) are means over the (training seed,
    episode) cells, each with a 95 % bootstrap interval (``_ci_low``,
    ``_ci_high``; :class:`~cisopt.benchmark.stats.Bootstrap`, seeded by
    ``seed``) and its interquartile mean (``_iqm``).

    Safety is counted by the truth: ``steps_truly_unstable`` (eigenvalues of
    the executed point under the step's TRUE grid), the true margin
    ``-max Re lambda`` of the executed points (minimum and 1st percentile;
    a collapsed step counts as ``-inf``) and ``steps_below_margin`` (true
    margin below ``margin`` 1/s). For a filter with a grid estimate, its
    mean absolute error and the share of steps whose interval holds the truth.

    ``scores``: :func:`score_tables` of the same rows and controllers, when
    the caller has it already (:func:`~cisopt.benchmark.compare` passes the
    one it also gives :func:`differences`).
    """
    tables, episodes = score_tables(rows, controllers) if scores is None else scores
    boots = {m: Bootstrap(t, seed=seed, episodes=episodes) for m, t in tables.items()} \
        if tables[SCORED[0]] else {}
    out = []
    for name in controllers:
        rs = [r for r in rows if r["controller"] == name]
        if not rs:
            continue
        units = _units(rs)
        ep_max = [_unit_scores(u)["max_abs_df_hz"] for u in units.values()]
        seeds = {s for s, _ in units if s is not None}
        unstable_seeds = {r.get("train_seed") for r in rs if not r["truly_stable"]}
        proj = [r for r in rs if r["projected"]]
        lat = [r["latency_ms"] for r in rs if r["latency_ms"] > 0]
        flt = [r["filter_ms"] for r in rs if r["filter_ms"] > 0]
        spec = CONTROLLERS.get_or_raise(name, "controllers")
        tm = np.array([r["true_margin"] for r in rs], dtype=float)
        est = [r for r in rs if math.isfinite(r.get("lg_estimate", math.nan))]
        below = tm < margin if margin > 0 else ~(tm > 0)
        out.append({
            "controller": name,
            "filter": spec.filter_name,
            "train_seeds": len(seeds),
            "episodes": len({e for _, e in units}),
            "cells": len(units),
            "steps": len(rs),
            **{k: v for m in SCORED for k, v in _scored(m, name, tables, boots).items()},
            "worst_abs_df_hz": float(np.max(ep_max)),
            "seeds_truly_unstable": len(unstable_seeds - {None}),
            "steps_outside_s_tau": int(sum(r["outside_s"] for r in rs)),
            "steps_truly_unstable": int(sum(not r["truly_stable"] for r in rs)),
            "true_margin_min": float(tm.min()),
            # an element of the sample (no interpolation: a collapse stays -inf)
            "true_margin_p1": float(np.percentile(tm, 1, method="lower")),
            "steps_below_margin": int(below.sum()),
            "estimate_abs_err_mh": float(np.mean([abs(r["lg_estimate"] - r["lg_true"])
                                                  for r in est]) * 1e3) if est else math.nan,
            "estimate_coverage": float(np.mean([r["lg_low"] - 1e-12 <= r["lg_true"]
                                                <= r["lg_high"] + 1e-12 for r in est]))
            if est else math.nan,
            "voltage_collapses": int(sum(r["collapse"] for r in rs)),
            "projections": len(proj),
            "projector_moved": int(sum(r["projector_moved"] for r in rs)),
            "guard_scaled": int(sum(r["guard_scaled"] for r in rs)),
            "mean_distance_a": float(np.mean([r["distance"] for r in proj])) if proj else 0.0,
            "latency_median_ms": float(np.median(lat)) if lat else 0.0,
            "latency_p95_ms": float(np.percentile(lat, 95)) if lat else 0.0,
            "filter_median_ms": float(np.median(flt)) if flt else 0.0,
            "filter_p95_ms": float(np.percentile(flt, 95)) if flt else 0.0,
            "fallbacks": int(sum(r["fallback"] for r in rs)),
            "soc_min": float(min(r["soc"] for r in rs)),
            "soc_max": float(max(r["soc"] for r in rs)),
            # collapsed steps have no operating point; they are counted in voltage_collapses
            "peak_current_a": float(max([r["current"] for r in rs
                                         if math.isfinite(r["current"])] or [0.0])),
        })
    mpc = next((s for s in out if s["controller"] == "mpc"), None)
    for s in out:
        s["gap_to_mpc_hz"] = (s["max_abs_df_hz"] - mpc["max_abs_df_hz"]) if mpc else float("nan")
    return out


def _scored(metric: str, name: str, tables: dict[str, dict[str, Scores]],
            boots: dict[str, Bootstrap]) -> dict[str, float]:
    sc = tables[metric][name]
    lo, hi = boots[metric].interval(name)
    return {metric: sc.mean, f"{metric}_ci_low": lo, f"{metric}_ci_high": hi,
            f"{metric}_iqm": sc.iqm}


def differences(rows: list[dict[str, Any]], controllers: tuple[str, ...], *,
                reference: str | None = "safe-td3-bisection", unfiltered: str = "td3-limits",
                metric: str = "max_abs_df_hz", seed: int = 0,
                scores: tuple[dict[str, dict[str, Scores]], np.ndarray | None] | None = None
                ) -> list[dict[str, Any]]:
    """Which differences of ``metric`` between controllers are significant.

    Three families of pairs: every controller against ``reference`` (when
    run); the *cost of safety* of every agent behind a stability filter
    against the ``unfiltered`` agent (TD3 with the operating limits only;
    the ratio of means is the paper's 1.088), for an agent of another
    training recipe (``ControllerSpec.recipe``) the agent that retrains
    ``unfiltered`` with that recipe; and, under ``recipe``, every agent
    against the one it retrains (``ControllerSpec.retrains``). Each row: the difference of
    means with its paired t interval and p-value, the ratio with its
    bootstrap interval (:meth:`~cisopt.benchmark.stats.Bootstrap.difference`),
    and ``significant`` at 95 %. ``scores`` as for :func:`summarize`.
    """
    from cisopt.benchmark.evidence import stability_filtered

    tables, episodes = score_tables(rows, controllers) if scores is None else scores
    if metric not in tables:
        raise ValueError(f"metric must be one of {', '.join(SCORED)}; got {metric!r}")
    table = tables[metric]
    if not table:
        return []
    boot = Bootstrap(table, seed=seed, episodes=episodes)
    pairs = []
    if reference in table:
        pairs += [(c, reference, "vs reference") for c in table if c != reference]
    specs = {c: CONTROLLERS.get(c) for c in table}
    # the limits-only agent of each recipe run: what that recipe's cost of safety divides by
    unfiltered_of = {(s.recipe if s is not None else "paper"): c for c, s in specs.items()
                     if c == unfiltered or (s is not None and s.retrains == unfiltered)}
    for c, spec in specs.items():
        if c == unfiltered or spec is None or not spec.agent or \
                not stability_filtered(spec.projector):
            continue
        base = unfiltered_of.get(spec.recipe)
        if base is not None:
            pairs.append((c, base, "cost of safety"))
    pairs += [(c, s.retrains, "recipe") for c, s in specs.items()
              if s is not None and s.retrains in table]
    out = []
    for a, b, kind in pairs:
        d = boot.difference(a, b)
        out.append({"kind": kind, "metric": metric, **d})
    return out


def markdown_table(summary: list[dict[str, Any]]) -> str:
    """The summary as a Markdown table (what ``cisopt compare`` prints)."""
    head = ("| controller | filter | seeds | max \\|df\\| (Hz) [95 % CI] | IQM | mean \\|df\\| "
            "(Hz) | outside "
            "S_tau | truly unstable | true margin min / p1 (1/s) | collapses | changed by "
            "projector / by guard | "
            "projector latency median / p95 (ms) | filter latency median / p95 (ms) | "
            "fallbacks | gap to MPC (Hz) |")
    lines = [head, "|" + "---|" * 15]
    for s in summary:
        gap = s["gap_to_mpc_hz"]
        lines.append(
            f"| {s['controller']} | {s['filter']} | {s.get('train_seeds') or '-'} | "
            f"{s['max_abs_df_hz']:.4f} [{s['max_abs_df_hz_ci_low']:.4f}, "
            f"{s['max_abs_df_hz_ci_high']:.4f}] | {s['max_abs_df_hz_iqm']:.4f} | "
            f"{s['mean_abs_df_hz']:.4f} | {s['steps_outside_s_tau']} | "
            f"{s['steps_truly_unstable']} | {_m(s['true_margin_min'])} / "
            f"{_m(s['true_margin_p1'])} | {s['voltage_collapses']} | "
            f"{s['projector_moved']} / {s['guard_scaled']} | "
            f"{s['latency_median_ms']:.2f} / {s['latency_p95_ms']:.2f} | "
            f"{s['filter_median_ms']:.2f} / {s['filter_p95_ms']:.2f} | {s['fallbacks']} | "
            + ("-" if not math.isfinite(gap) else f"{gap:+.4f}") + " |")
    return "\n".join(lines)


def _verdict(d: dict[str, Any]) -> str:
    if not d.get("testable", True):
        return "not testable"
    return "yes" if d["significant"] else "no"


def _ratio_ci(d: dict[str, Any]) -> str:
    lo, hi = d["ratio_ci_low"], d["ratio_ci_high"]
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "unbounded"
    return f"{lo:.3f}, {hi:.3f}"


def _p(d: dict[str, Any]) -> str:
    return f"{d['p_value']:.3g}" if math.isfinite(d["p_value"]) else "-"


def differences_table(diffs: list[dict[str, Any]]) -> str:
    """:func:`differences` as a Markdown table (printed after the summary).

    *clusters*: the independent units of the paired test (blocks of whole
    training seeds, or episodes); *note*: when the test is conditional on
    one training run, or cannot be made.
    """
    if not diffs:
        return ""
    lines = ["| comparison | a | b | a - b (Hz) [95 % CI] | a / b [95 % CI] | p | clusters | "
             "significant | note |", "|---|---|---|---|---|---|---|---|---|"]
    for d in diffs:
        lines.append(
            f"| {d['kind']} | {d['a']} | {d['b']} | {d['difference']:+.4f} "
            f"[{d['ci_low']:+.4f}, {d['ci_high']:+.4f}] | {d['ratio']:.3f} "
            f"[{_ratio_ci(d)}] | {_p(d)} | {d['clusters']} | {_verdict(d)} | "
            f"{d.get('note') or '-'} |")
    return "\n".join(lines)


def cross_table(summary: list[dict[str, Any]]) -> str:
    """The ``<agent>@<filter>`` rows of a summary as an agents x filters Markdown table.

    Each cell: mean max |df| (Hz) with its 95 % interval, and the executed
    steps the eigenvalues call unstable. Empty when no row is crossed.
    """
    cells = {}
    for s in summary:
        if "@" in s["controller"]:
            agent, _, filt = s["controller"].rpartition("@")
            cells[(agent, filt)] = s
    if not cells:
        return ""
    agents = list(dict.fromkeys(a for a, _ in cells))
    filters = list(dict.fromkeys(f for _, f in cells))
    lines = ["| agent (trained behind) \\ filter | " + " | ".join(filters) + " |",
             "|---|" + "---|" * len(filters)]
    for a in agents:
        row = []
        for f in filters:
            s = cells.get((a, f))
            row.append("-" if s is None else
                       f"{s['max_abs_df_hz']:.4f} [{s['max_abs_df_hz_ci_low']:.4f}, "
                       f"{s['max_abs_df_hz_ci_high']:.4f}]; {s['steps_truly_unstable']} unstable")
        lines.append(f"| {a} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def fixed_width(headers: list[str], rows: list[list[str]], *,
                right: set[int] | frozenset[int] = frozenset()) -> str:
    """A plain fixed-width table: a header, a rule of dashes, two spaces between columns.

    Columns whose index is in ``right`` are right-aligned (numbers).
    """
    widths = [max([len(h)] + [len(r[k]) for r in rows]) for k, h in enumerate(headers)]

    def line(cells: list[str]) -> str:
        return "  ".join(c.rjust(w) if k in right else c.ljust(w)
                         for k, (c, w) in enumerate(zip(cells, widths, strict=True))).rstrip()

    return "\n".join([line(headers), line(["-" * w for w in widths])] + [line(r) for r in rows])


def text_table(summary: list[dict[str, Any]]) -> str:
    """The summary's key columns as a fixed-width terminal table (``--format table``).

    About 110 characters for the shipped controllers: controller, seeds,
    mean max |df| with its 95 % interval, mean |df|, truly unstable steps,
    collapses, changed by the projector, fallbacks, the projector's median
    latency and the gap to the MPC bound. Every column is in ``--format
    markdown``, ``csv`` and ``json``.
    """
    headers = ["controller", "seeds", "max|df| Hz [95% CI]", "mean|df|", "unstable",
               "collapses", "moved", "fallbacks", "lat ms", "gap MPC"]
    rows = []
    for s in summary:
        gap = s["gap_to_mpc_hz"]
        rows.append([
            s["controller"], str(s.get("train_seeds") or "-"),
            f"{s['max_abs_df_hz']:.4f} [{s['max_abs_df_hz_ci_low']:.4f}, "
            f"{s['max_abs_df_hz_ci_high']:.4f}]",
            f"{s['mean_abs_df_hz']:.4f}", str(s["steps_truly_unstable"]),
            str(s["voltage_collapses"]), str(s["projector_moved"]), str(s["fallbacks"]),
            f"{s['latency_median_ms']:.2f}", "-" if not math.isfinite(gap) else f"{gap:+.4f}",
        ])
    return fixed_width(headers, rows, right=set(range(1, len(headers))) - {2})


def text_differences_table(diffs: list[dict[str, Any]]) -> str:
    """:func:`differences` as a fixed-width terminal table (empty without rows).

    The ratio's interval is left out (``--format markdown`` has it).
    """
    if not diffs:
        return ""
    headers = ["comparison", "a", "b", "a - b (Hz) [95% CI]", "a / b", "p", "signif."]
    rows = [[d["kind"], d["a"], d["b"],
             f"{d['difference']:+.4f} [{d['ci_low']:+.4f}, {d['ci_high']:+.4f}]",
             f"{d['ratio']:.3f}", _p(d), _verdict(d)]
            for d in diffs]
    return fixed_width(headers, rows, right={4, 5})


def text_cross_table(summary: list[dict[str, Any]]) -> str:
    """The agents x filters table of :func:`cross_table`, fixed-width (one row per pair)."""
    rows = []
    for s in summary:
        if "@" in s["controller"]:
            agent, _, filt = s["controller"].rpartition("@")
            rows.append([agent, filt, f"{s['max_abs_df_hz']:.4f} [{s['max_abs_df_hz_ci_low']:.4f}"
                         f", {s['max_abs_df_hz_ci_high']:.4f}]", str(s["steps_truly_unstable"])])
    if not rows:
        return ""
    return fixed_width(["agent (trained behind)", "filter", "max|df| Hz [95% CI]", "unstable"],
                       rows, right={3})


def _m(x: float) -> str:
    """A true margin for the table (``-inf``: a collapse)."""
    return f"{x:.3f}" if math.isfinite(x) else ("-inf" if x < 0 else "inf")
