"""Neural networks of the stability region: standardized MLPs in torch.

Both networks carry their input (and, for DNN1, output) standardization as
buffers, so a saved state dict is the whole model.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

__all__ = ["StandardizedMLP", "ACTIVATIONS"]

#: Smooth activations by name (DNN1 uses sigmoid as the paper; DNN2 tanh by default).
ACTIVATIONS = {"sigmoid": nn.Sigmoid, "tanh": nn.Tanh, "softplus": nn.Softplus, "silu": nn.SiLU}


class StandardizedMLP(nn.Module):
    """``y = out_std * MLP((x - in_mean) / in_std) + out_mean``.

    Args:
        n_in: Input size.
        n_out: Output size.
        hidden: Hidden layer widths.
        activation: Name in :data:`ACTIVATIONS` (smooth, so gradients are useful).

    Example:
        >>> net = StandardizedMLP(3, 1, (8, 8), "tanh")
        >>> net(torch.zeros(2, 3)).shape
        torch.Size([2, 1])
    """

    def __init__(
        self, n_in: int, n_out: int, hidden: Sequence[int] = (64, 64), activation: str = "tanh"
    ) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}; got {activation!r}")
        layers: list[nn.Module] = []
        width = n_in
        for h in hidden:
            layers += [nn.Linear(width, h), ACTIVATIONS[activation]()]
            width = h
        layers.append(nn.Linear(width, n_out))
        self.body = nn.Sequential(*layers)
        self.activation = activation
        self.hidden = tuple(int(h) for h in hidden)
        self.register_buffer("in_mean", torch.zeros(n_in, dtype=torch.float64))
        self.register_buffer("in_std", torch.ones(n_in, dtype=torch.float64))
        self.register_buffer("out_mean", torch.zeros(n_out, dtype=torch.float64))
        self.register_buffer("out_std", torch.ones(n_out, dtype=torch.float64))

    def set_standardization(
        self, x: np.ndarray, y: np.ndarray | None = None
    ) -> None:
        """Set input (and output) mean/std from data."""
        self.in_mean.copy_(torch.as_tensor(x.mean(axis=0)))
        self.in_std.copy_(torch.as_tensor(np.maximum(x.std(axis=0), 1e-12)))
        if y is not None:
            self.out_mean.copy_(torch.as_tensor(y.mean(axis=0)))
            self.out_std.copy_(torch.as_tensor(np.maximum(y.std(axis=0), 1e-12)))

    def normalized(self, x: torch.Tensor) -> torch.Tensor:
        """Network output in standardized units (what the loss sees)."""
        xs = (x - self.in_mean.to(x.dtype)) / self.in_std.to(x.dtype)
        return self.body(xs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Output in physical units."""
        return self.normalized(x) * self.out_std.to(x.dtype) + self.out_mean.to(x.dtype)

    def linear_layers(self) -> list[nn.Linear]:
        """The affine layers, input to output."""
        return [m for m in self.body if isinstance(m, nn.Linear)]
