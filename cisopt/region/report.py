"""A region model's recorded metrics as text (what ``cisopt region`` and ``train-region`` print)."""

from __future__ import annotations

from cisopt.region.region import StabilityRegion

__all__ = ["metrics_lines"]


def metrics_lines(region: StabilityRegion) -> list[str]:
    """One line per recorded figure: tau, calibration, falsification, evaluation, DNN1, timings."""
    out: list[str] = []
    m = region.metadata.get("metrics", {})
    ev = m.get("evaluation", {})
    cal = m.get("calibration", {})
    out.append(f"tau = {region.tau:.6g} (calibrated: no truly unstable calibration point "
               "at or above it)")
    if cal:
        out.append(f"calibration ({cal['n']} uniform + {cal.get('n_boundary', 0)} boundary "
                   "points): stable share given up "
                   f"{100 * cal['stable_share_given_up']:.3f} % at tau vs "
                   f"{100 * cal['stable_share_given_up_at_0.5']:.3f} % at 0.5")
        fal = cal.get("falsification")
        if fal:
            found = ", ".join(str(r["unstable"]) for r in fal["rounds"])
            out.append(f"falsification on the learned boundary ({fal['n_points_per_round']} "
                       f"points per round): truly unstable found per round {found}; tau "
                       f"{fal['tau_in']:.6g} -> {fal['tau_out']:.6g}")
    for key in ("at_tau", "at_0.5"):
        r = ev.get(key)
        if not r:
            continue
        where = "at tau" if key == "at_tau" else "at 0.5"
        out.append(
            f"evaluation {where} "
            f"({r['n']} uniform held-out points, eigenvalue truth): accuracy "
            f"{100 * r['accuracy']:.3f} %, ROC AUC {r['roc_auc']:.6f}, AP "
            f"{r['average_precision']:.6f}, false-safe {100 * r['false_safe_rate']:.3f} % of "
            f"unstable ({100 * r['false_safe_share']:.3f} % of all), band |margin| < "
            f"{ev.get('band_margin_per_s')} 1/s: {r.get('band_n', 0)} points, accuracy "
            f"{100 * r.get('band_accuracy', float('nan')):.2f} %, false-safe "
            f"{100 * r.get('band_false_safe_rate', float('nan')):.2f} %")
    be = m.get("boundary_evaluation")
    if be:
        out.append(f"held-out points within ~0.05 A of the true boundary ({be['n']}, "
                   f"{be['n_unstable']} unstable): false-safe "
                   f"{100 * be['false_safe_rate_at_tau']:.3f} % of unstable at tau "
                   f"({100 * be['false_safe_rate_at_0.5']:.3f} % at 0.5)")
    d1 = m.get("dnn1")
    if d1:
        out.append("DNN1 (held-out scan points): |Z| rel. error median "
                   f"{100 * d1['mag_rel_err_median']:.2f} %, p95 "
                   f"{100 * d1['mag_rel_err_p95']:.2f} %; phase error median "
                   f"{d1['phase_err_deg_median']:.2f} deg, p95 {d1['phase_err_deg_p95']:.2f} deg")
    lab = m.get("dnn1_gnc_labels")
    if lab:
        out.append(f"paper's labels (GNC on DNN1) vs eigenvalues ({lab['n']} points): agreement "
                   f"{100 * lab['agreement']:.2f} %, false-safe "
                   f"{100 * lab['false_safe_share']:.2f} %, false-unsafe "
                   f"{100 * lab['false_unsafe_share']:.2f} %")
    t = region.metadata.get("timings")
    if t:
        out.append("timings: " + ", ".join(f"{k} {v:.1f}" for k, v in t.items()))
    return out
