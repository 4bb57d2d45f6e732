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

__all__ = ["summarize", "comparable_rows", "markdown_table", "TIMING_COLUMNS", "CSV_COLUMNS"]

#: Columns that hold wall-clock times (not reproducible across runs).
TIMING_COLUMNS = ("latency_ms", "filter_ms")

CSV_COLUMNS = (
    "controller", "episode", "seed", "step", "dp", "df", "df_peak", "reward",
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


def summarize(rows: list[dict[str, Any]], controllers: tuple[str, ...], *,
              margin: float = 0.0) -> list[dict[str, Any]]:
    """Per-controller figures (see the README's column list).

    Safety is counted by the truth: ``steps_truly_unstable`` (eigenvalues of
    the executed point under the step's TRUE grid), the true margin
    ``-max Re lambda`` of the executed points (minimum and 1st percentile;
    a collapsed step counts as ``-inf``) and ``steps_below_margin`` (true
    margin below ``margin`` 1/s). For a filter with a grid estimate, its
    mean absolute error and the share of steps whose interval holds the truth.
    """
    out = []
    for name in controllers:
        rs = [r for r in rows if r["controller"] == name]
        if not rs:
            continue
        by_ep: dict[int, list[dict[str, Any]]] = {}
        for r in rs:
            by_ep.setdefault(r["episode"], []).append(r)
        ep_max = [max(abs(r["df"]) for r in v) for v in by_ep.values()]
        ep_mean = [float(np.mean([abs(r["df"]) for r in v])) for v in by_ep.values()]
        ep_ret = [sum(r["reward"] for r in v) for v in by_ep.values()]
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
            "episodes": len(by_ep),
            "steps": len(rs),
            "max_abs_df_hz": float(np.mean(ep_max)),
            "worst_abs_df_hz": float(np.max(ep_max)),
            "mean_abs_df_hz": float(np.mean(ep_mean)),
            "return": float(np.mean(ep_ret)),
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


def markdown_table(summary: list[dict[str, Any]]) -> str:
    """The summary as a Markdown table (what ``cisopt compare`` prints)."""
    head = ("| controller | filter | max \\|df\\| (Hz) | mean \\|df\\| (Hz) | outside "
            "S_tau | truly unstable | true margin min / p1 (1/s) | collapses | changed by "
            "projector / by guard | "
            "projector latency median / p95 (ms) | filter latency median / p95 (ms) | "
            "fallbacks | gap to MPC (Hz) |")
    lines = [head, "|" + "---|" * 13]
    for s in summary:
        gap = s["gap_to_mpc_hz"]
        lines.append(
            f"| {s['controller']} | {s['filter']} | {s['max_abs_df_hz']:.4f} | "
            f"{s['mean_abs_df_hz']:.4f} | {s['steps_outside_s_tau']} | "
            f"{s['steps_truly_unstable']} | {_m(s['true_margin_min'])} / "
            f"{_m(s['true_margin_p1'])} | {s['voltage_collapses']} | "
            f"{s['projector_moved']} / {s['guard_scaled']} | "
            f"{s['latency_median_ms']:.2f} / {s['latency_p95_ms']:.2f} | "
            f"{s['filter_median_ms']:.2f} / {s['filter_p95_ms']:.2f} | {s['fallbacks']} | "
            + ("-" if not math.isfinite(gap) else f"{gap:+.4f}") + " |")
    return "\n".join(lines)


def _m(x: float) -> str:
    """A true margin for the table (``-inf``: a collapse)."""
    return f"{x:.3f}" if math.isfinite(x) else ("-inf" if x < 0 else "inf")
