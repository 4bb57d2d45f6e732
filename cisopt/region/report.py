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
    gt = region.metadata.get("ground_truth")
    if isinstance(gt, dict):
        req = gt.get("requirement") or {}
        grids = gt.get("grids")
        txt = (f"ground truth: max Re(lambda) <= -{req.get('sigma', 0):g} 1/s"
               if req.get("sigma") else "ground truth: max Re(lambda) < 0")
        if req.get("zeta_min"):
            txt += f", damping ratio >= {req['zeta_min']:g}"
        if isinstance(grids, dict) and "lg_min" in grids:
            txt += (f"; for every grid of Lg {1e3 * grids['lg_min']:g}-{1e3 * grids['lg_max']:g} "
                    f"mH x Rg {grids['rg_min']:g}-{grids['rg_max']:g} Ohm "
                    f"({grids['n_lg']} x {grids['n_rg']} lattice)")
        elif isinstance(grids, dict) and "lg_slices" in grids:
            sl = grids["lg_slices"]
            txt += (f"; grid-adaptive: Lg input over {1e3 * sl[0]:g}-{1e3 * sl[-1]:g} mH "
                    f"({len(sl)} label slices), robust over Rg {grids['rg_range'][0]:g}-"
                    f"{grids['rg_range'][1]:g} Ohm")
        out.append(txt)
    wc = m.get("worst_case")
    if wc:
        out.append(f"worst grid over the lattice ({wc['n']} points): largest Lg "
                   f"{100 * wc['worst_at_lg_max']:.1f} %, smallest Lg "
                   f"{100 * wc['worst_at_lg_min']:.1f} %, interior "
                   f"{100 * wc['worst_interior']:.2f} %; a label the ends alone would get wrong: "
                   f"{100 * wc['label_differs_from_ends_only']:.2f} %")
    if cal and "n" not in cal:
        out.append(f"calibration on {cal.get('n_slices')} Lg slices: stable share given up "
                   f"{100 * cal.get('stable_share_given_up', float('nan')):.3f} % at tau")
        fal = cal.get("falsification") or []
        if fal:
            found = sum(r["rounds"][0]["unstable"] for r in fal if r.get("rounds"))
            out.append(f"falsification on the learned boundary of every slice: {found} truly "
                       f"unstable found in the first rounds; tau -> {cal['tau']:.6g}")
    elif cal:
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
