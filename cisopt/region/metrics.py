"""Classification metrics for the stability classifier (numpy only).

``roc_auc`` is the Mann-Whitney statistic (ties counted one half);
``average_precision`` is the step-wise area under the precision-recall curve
(sum over thresholds of precision times the recall increment), the
definition scikit-learn uses. The positive class is *stable*.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import rankdata

__all__ = ["roc_auc", "average_precision", "roc_curve", "pr_curve", "classification_report"]


def roc_auc(y: np.ndarray, score: np.ndarray) -> float:
    """Area under the ROC curve of ``score`` for labels ``y`` (1 = positive)."""
    y = np.asarray(y).astype(bool)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(score)
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def _sorted_counts(y: np.ndarray, score: np.ndarray):
    y = np.asarray(y).astype(bool)
    order = np.argsort(-np.asarray(score), kind="mergesort")
    s, ys = np.asarray(score)[order], y[order]
    distinct = np.r_[np.flatnonzero(np.diff(s)), ys.size - 1]
    tp = np.cumsum(ys)[distinct]
    fp = (distinct + 1) - tp
    return tp, fp, s[distinct], int(y.sum()), int((~y).sum())


def roc_curve(y: np.ndarray, score: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(fpr, tpr, thresholds)`` with a leading (0, 0)."""
    tp, fp, thr, P, N = _sorted_counts(y, score)
    return np.r_[0.0, fp / max(N, 1)], np.r_[0.0, tp / max(P, 1)], np.r_[np.inf, thr]


def pr_curve(y: np.ndarray, score: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(precision, recall, thresholds)`` by decreasing threshold."""
    tp, fp, thr, P, _ = _sorted_counts(y, score)
    return tp / (tp + fp), tp / max(P, 1), thr


def average_precision(y: np.ndarray, score: np.ndarray) -> float:
    """Step-wise area under the precision-recall curve."""
    prec, rec, _ = pr_curve(y, score)
    return float(np.sum(np.diff(np.r_[0.0, rec]) * prec))


def classification_report(
    truth: np.ndarray, prob: np.ndarray, tau: float, band: np.ndarray | None = None
) -> dict[str, float]:
    """Accuracy, AUC, AP and false-safe rates at threshold ``tau``.

    ``false_safe_rate`` is the share of truly unstable points classified safe
    (``prob >= tau``); ``false_safe_share`` the same count over all points.
    ``band`` (a mask of points near the true boundary) adds ``band_*`` keys.
    """
    truth = np.asarray(truth).astype(bool)
    pred = np.asarray(prob) >= tau
    out = {
        "n": int(truth.size),
        "stable_share": float(truth.mean()),
        "accuracy": float((pred == truth).mean()),
        "roc_auc": roc_auc(truth, prob),
        "average_precision": average_precision(truth, prob),
        "false_safe_rate": float((pred & ~truth).sum() / max(int((~truth).sum()), 1)),
        "false_safe_share": float((pred & ~truth).mean()),
        "false_unsafe_rate": float((~pred & truth).sum() / max(int(truth.sum()), 1)),
    }
    if band is not None and band.any():
        b = np.asarray(band).astype(bool)
        out.update(
            band_n=int(b.sum()),
            band_accuracy=float((pred[b] == truth[b]).mean()),
            band_false_safe_rate=float(
                (pred[b] & ~truth[b]).sum() / max(int((~truth[b]).sum()), 1)
            ),
        )
    return out
