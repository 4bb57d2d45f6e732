r"""DNN1: the dq-impedance surrogate Zdq(o, fp) (paper Sec. III-C-1-a).

Input ``x = [vd, id, iq, fp]``; output the 8-vector of the magnitudes and
phases of the four entries of ``Zdq`` (order ``dd, dq, qd, qq``), inputs and
outputs standardized, two sigmoid hidden layers, linear output, MSE, Adam.

``|Zdq|`` spans about 15 decades over the scan (1e-3 Ohm for ``Zqd`` at some
points, 1e12 Ohm for ``Zdq`` at 1 Hz where the converter is an almost ideal
current source), so besides the paper's linear magnitudes
(``magnitude="linear"``) DNN1 offers ``magnitude="log"`` (targets
``log10 |Z|``); both are reported. Phases are unwrapped along frequency for
each operating point and entry, starting from the principal value at the
lowest frequency.

The paper's labels (:func:`dnn1_gnc_labels`) apply the generalized Nyquist
criterion to DNN1's impedance with ``Zg,dq``. Because DNN1 only knows the
scanned band, the criterion is band-limited; two improvements over a 1 Hz
eigenlocus sweep make it usable, both measured in the README:

* the surrogate is smooth in ``fp``, so it is evaluated on a fine grid
  (default 0.05 Hz steps) - a 1 Hz grid steps over the sharp loop of the
  lightly damped PLL mode;
* the encirclements are counted on ``Delta = det(I + L) =
  det(Zdq + Zg) / det(Zdq)`` (no inverse of the ill-conditioned ``Zdq``),
  with the phase at both band edges snapped to the nearest multiple of pi
  ("end closure"): it assumes ``Delta`` is near its real DC and high-frequency
  limits at the band edges, which recovers the static (0 Hz) instabilities a
  plain band sweep cannot see. ``P = 0`` (the converter is stable on a stiff
  grid) is assumed, as a black-box converter offers no other information.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from cisopt.model import VSCParams, grid_impedance
from cisopt.region.nets import StandardizedMLP

__all__ = [
    "DNN1Config",
    "impedance_targets",
    "targets_to_impedance",
    "train_dnn1",
    "predict_impedance",
    "dnn1_gnc_labels",
    "det_closure_stable",
]

_ENTRIES = ((0, 0), (0, 1), (1, 0), (1, 1))


@dataclass(frozen=True)
class DNN1Config:
    """Training configuration of DNN1.

    Attributes:
        hidden: Widths of the two hidden layers.
        magnitude: ``"log"`` (log10 |Z| targets) or ``"linear"`` (the paper's).
        epochs: Passes over the training samples.
        batch_size: Mini-batch size.
        lr: Adam learning rate.
        val_fraction: Share of operating points held out (all their
            frequencies) for validation.
    """

    hidden: tuple[int, int] = (64, 64)
    magnitude: str = "log"
    epochs: int = 20
    batch_size: int = 4096
    lr: float = 3e-3
    val_fraction: float = 0.1

    def __post_init__(self) -> None:
        if self.magnitude not in ("log", "linear"):
            raise ValueError(f"magnitude must be 'log' or 'linear'; got {self.magnitude!r}")


def impedance_targets(Z: np.ndarray, magnitude: str = "log") -> np.ndarray:
    """``(n, F, 2, 2)`` complex -> ``(n, F, 8)`` targets (|Z| or log10|Z|, unwrapped phase)."""
    mags, phases = [], []
    for a, b in _ENTRIES:
        z = Z[:, :, a, b]
        m = np.abs(z)
        mags.append(np.log10(np.maximum(m, 1e-300)) if magnitude == "log" else m)
        phases.append(np.unwrap(np.angle(z), axis=1))
    return np.stack(mags + phases, axis=-1)


def targets_to_impedance(y: np.ndarray, magnitude: str = "log") -> np.ndarray:
    """Inverse of :func:`impedance_targets`: ``(..., 8)`` -> ``(..., 2, 2)`` complex."""
    mag = 10.0 ** y[..., :4] if magnitude == "log" else y[..., :4]
    z = mag * np.exp(1j * y[..., 4:])
    return z.reshape(*y.shape[:-1], 2, 2)


def _features(ops: np.ndarray, freqs: np.ndarray) -> np.ndarray:
    n, F = ops.shape[0], freqs.size
    return np.concatenate(
        [np.repeat(ops, F, axis=0), np.tile(freqs, n)[:, None]], axis=1
    )


@dataclass
class DNN1Fit:
    """A trained DNN1 and its held-out fit quality."""

    net: StandardizedMLP
    config: DNN1Config
    metrics: dict[str, float]


def train_dnn1(
    ops: np.ndarray,
    freqs: np.ndarray,
    Z: np.ndarray,
    config: DNN1Config | None = None,
    *,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> DNN1Fit:
    """Train DNN1 on a scan; hold out whole operating points for validation.

    Reported metrics (held-out points): median and 95th-percentile relative
    error of ``|Z|`` per entry pooled, median and 95th-percentile phase error
    (degrees), and the MSE in standardized units.
    """
    cfg = config or DNN1Config()
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    n = ops.shape[0]
    perm = rng.permutation(n)
    n_val = max(1, int(round(cfg.val_fraction * n)))
    val, tr = perm[:n_val], perm[n_val:]
    y = impedance_targets(Z, cfg.magnitude)
    x_tr = _features(ops[tr], freqs)
    y_tr = y[tr].reshape(-1, 8)
    net = StandardizedMLP(4, 8, cfg.hidden, "sigmoid")
    net.set_standardization(x_tr, y_tr)
    xt = torch.as_tensor(x_tr, dtype=torch.float32)
    ytn = (torch.as_tensor(y_tr) - net.out_mean) / net.out_std
    ytn = ytn.to(torch.float32)
    net = net.float()
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs)
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    for epoch in range(cfg.epochs):
        order = torch.randperm(xt.shape[0], generator=gen)
        for start in range(0, xt.shape[0], cfg.batch_size):
            idx = order[start : start + cfg.batch_size]
            loss = torch.mean((net.normalized(xt[idx]) - ytn[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
        sched.step()
        if progress is not None:
            progress(epoch + 1, cfg.epochs)
    net = net.double().eval()
    y_hat = predict_targets(net, ops[val], freqs)
    Z_hat = targets_to_impedance(y_hat, cfg.magnitude)
    Zv = Z[val]
    rel = np.abs(np.abs(Z_hat) - np.abs(Zv)) / np.abs(Zv)
    ph = np.degrees(np.abs(np.angle(Z_hat / Zv)))
    ystd = (y[val] - net.out_mean.numpy()) / net.out_std.numpy()
    yhs = (y_hat - net.out_mean.numpy()) / net.out_std.numpy()
    metrics = {
        "mse_standardized": float(np.mean((yhs - ystd) ** 2)),
        "mag_rel_err_median": float(np.median(rel)),
        "mag_rel_err_p95": float(np.percentile(rel, 95)),
        "phase_err_deg_median": float(np.median(ph)),
        "phase_err_deg_p95": float(np.percentile(ph, 95)),
        "train_seconds": time.perf_counter() - t0,
        "n_train_points": int(tr.size),
        "n_val_points": int(val.size),
    }
    return DNN1Fit(net=net, config=cfg, metrics=metrics)


@torch.no_grad()
def predict_targets(
    net: StandardizedMLP, ops: np.ndarray, freqs: np.ndarray, chunk: int = 2_000_000
) -> np.ndarray:
    """DNN1 outputs ``(n, F, 8)`` for every operating point and frequency."""
    x = _features(np.asarray(ops, float), np.asarray(freqs, float))
    out = np.empty((x.shape[0], 8))
    net_f = copy.deepcopy(net).float()  # float32 for speed, without touching the caller's net
    for s in range(0, x.shape[0], chunk):
        out[s : s + chunk] = net_f(torch.as_tensor(x[s : s + chunk], dtype=torch.float32)).numpy()
    return out.reshape(len(ops), len(freqs), 8)


def predict_impedance(
    net: StandardizedMLP, ops: np.ndarray, freqs: np.ndarray, magnitude: str = "log"
) -> np.ndarray:
    """DNN1's ``Zdq`` as complex ``(n, F, 2, 2)``."""
    return targets_to_impedance(predict_targets(net, ops, freqs), magnitude)


def det_closure_stable(
    Z: np.ndarray, freqs: np.ndarray, params: VSCParams | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Band-limited determinant GNC with end closure (see the module doc).

    Returns ``(stable, encirclements)`` for impedances ``(n, F, 2, 2)`` on the
    increasing frequency grid ``freqs``.
    """
    Zg = grid_impedance(freqs, params)[None]
    S = Z + Zg
    det_s = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
    det_z = Z[..., 0, 0] * Z[..., 1, 1] - Z[..., 0, 1] * Z[..., 1, 0]
    ph = np.unwrap(np.angle(det_s), axis=1) - np.unwrap(np.angle(det_z), axis=1)
    lo = np.pi * np.round(ph[:, 0] / np.pi)
    hi = np.pi * np.round(ph[:, -1] / np.pi)
    N = np.rint((hi - lo) / np.pi).astype(int)
    return N == 0, N


def dnn1_gnc_labels(
    net: StandardizedMLP,
    ops: np.ndarray,
    *,
    band: tuple[float, float] = (1.0, 100.0),
    step: float = 0.05,
    magnitude: str = "log",
    params: VSCParams | None = None,
    chunk: int = 2000,
) -> np.ndarray:
    """The paper's labels: GNC on DNN1's impedance with ``Zg`` (stable = True)."""
    freqs = np.arange(band[0], band[1] + 0.5 * step, step)
    out = np.empty(len(ops), dtype=bool)
    for s in range(0, len(ops), chunk):
        Z = predict_impedance(net, ops[s : s + chunk], freqs, magnitude)
        out[s : s + chunk] = det_closure_stable(Z, freqs, params)[0]
    return out
