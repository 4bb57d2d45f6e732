"""DNN2: the stability classifier o = (vd, id, iq) -> P(stable) (paper Sec. III-C-1-b).

Binary cross-entropy on the logit, Adam with cosine decay, standardized
inputs, smooth (tanh) hidden layers so that the gradient the NLP and QP
projectors use is continuous.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from cisopt.region.nets import StandardizedMLP
from cisopt.region.region import StabilityRegion

__all__ = ["DNN2Config", "train_dnn2", "region_from_net", "net_arrays"]


@dataclass(frozen=True)
class DNN2Config:
    """Training configuration of DNN2.

    Attributes:
        hidden: Hidden layer widths.
        epochs: Passes over the labelled points.
        batch_size: Mini-batch size.
        lr: Initial Adam learning rate (cosine-decayed to zero).
        weight_decay: L2 penalty of Adam.
    """

    hidden: tuple[int, ...] = (64, 64)
    epochs: int = 80
    batch_size: int = 2048
    lr: float = 3e-3
    weight_decay: float = 0.0


def train_dnn2(
    ops: np.ndarray,
    stable: np.ndarray,
    config: DNN2Config | None = None,
    *,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[StandardizedMLP, dict[str, float]]:
    """Fit DNN2 to labelled operating points; returns the net and its stats."""
    cfg = config or DNN2Config()
    torch.manual_seed(seed)
    net = StandardizedMLP(int(np.shape(ops)[1]), 1, cfg.hidden, "tanh")
    net.set_standardization(ops)
    net = net.float()
    x = torch.as_tensor(ops, dtype=torch.float32)
    y = torch.as_tensor(np.asarray(stable, dtype=np.float32))[:, None]
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps = cfg.epochs * int(np.ceil(len(x) / cfg.batch_size))
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=steps)
    loss_fn = torch.nn.BCEWithLogitsLoss()
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    for epoch in range(cfg.epochs):
        order = torch.randperm(len(x), generator=gen)
        total = 0.0
        for s in range(0, len(x), cfg.batch_size):
            idx = order[s : s + cfg.batch_size]
            loss = loss_fn(net.normalized(x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach()) * len(idx)
        if progress is not None:
            progress(epoch + 1, cfg.epochs)
    net = net.double().eval()
    return net, {"final_bce": total / len(x), "train_seconds": time.perf_counter() - t0}


def net_arrays(net: StandardizedMLP) -> dict[str, Any]:
    """A trained DNN2's ``weights``, ``in_mean``, ``in_std``, ``activation`` (float64 copies).

    The keyword arguments of :class:`StabilityRegion` and of
    :class:`~cisopt.region.GridAdaptiveRegion` for the network's part.
    """
    weights = [
        (lin.weight.detach().double().numpy().copy(), lin.bias.detach().double().numpy().copy())
        for lin in net.linear_layers()
    ]
    return {"weights": weights, "in_mean": net.in_mean.double().numpy().copy(),
            "in_std": net.in_std.double().numpy().copy(), "activation": net.activation}


def region_from_net(net: StandardizedMLP, **kwargs) -> StabilityRegion:
    """Wrap a trained DNN2 as a :class:`StabilityRegion` (float64 weights)."""
    return StabilityRegion(**net_arrays(net), **kwargs)
