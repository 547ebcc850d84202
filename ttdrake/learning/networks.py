"""The networks of APRG (``ttdrake.learning.aprg``): the actor's MLP and the critic's ensemble."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


def mlp(n_in: int, n_out: int, hidden: int, layers: int, out_act: nn.Module | None) -> nn.Module:
    mods: list[nn.Module] = []
    width = n_in
    for _ in range(layers):
        mods += [nn.Linear(width, hidden), nn.SiLU()]
        width = hidden
    mods.append(nn.Linear(width, n_out))
    if out_act is not None:
        mods.append(out_act)
    return nn.Sequential(*mods)


Layers = list[tuple[torch.Tensor, torch.Tensor]]


class EnsembleMLP(nn.Module):
    """K independent MLPs evaluated together with batched matrix products; outputs their mean.

    ``members(x)`` gives every member's output (K, N, n_out); ``forward`` their mean (N, n_out).
    Each member starts from its own random weights; all are trained on the same batches, so the
    mean averages out their independent fitting errors.
    """

    def __init__(self, n_in: int, n_out: int, hidden: int, layers: int, k: int) -> None:
        super().__init__()
        sizes = [n_in] + [hidden] * layers + [n_out]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / np.sqrt(a)  # nn.Linear's default initialisation
            self.weights.append(nn.Parameter(torch.empty(k, a, b).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(k, 1, b).uniform_(-bound, bound)))

    def detached(self) -> Layers:
        """Every layer's (weight, bias) as tensors outside autograd, for a gradient w.r.t. the
        input alone without touching the parameters' requires_grad. They share the parameters'
        memory, so they follow every optimiser step and load_state_dict."""
        return [(w.detach(), b.detach()) for w, b in zip(self.weights, self.biases, strict=True)]

    def members(self, x: torch.Tensor, layers: Layers | None = None) -> torch.Tensor:
        """Every member's output (K, N, n_out), with the parameters or the given ``layers``."""
        if layers is None:
            layers = list(zip(self.weights, self.biases, strict=True))
        k = layers[0][0].shape[0]
        h = x.unsqueeze(0) if k == 1 else x.expand(k, *x.shape)
        last = len(layers) - 1
        for i, (w, b) in enumerate(layers):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = nn.functional.silu(h)
        return h

    def forward(self, x: torch.Tensor, layers: Layers | None = None) -> torch.Tensor:
        h = self.members(x, layers)
        return h.squeeze(0) if h.shape[0] == 1 else h.mean(0)  # a mean of one is that one
