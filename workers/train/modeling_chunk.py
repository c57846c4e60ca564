"""Chunk regression head (ACT-like, without the CVAE): an MLP from the observation to H x A.

Trained with an L1 loss on normalized actions, padded steps masked out (LeRobot's
``action_is_pad``). At execution chunks are blended by temporal ensembling (`runtime`).

A batch is a dict: ``obs`` (B, D) float, ``action`` (B, H, A) float, ``action_is_pad``
(B, H) bool. `loss` returns the weighted mean and the per-sample losses (B,); `predict`
returns the chunk (B, H, A) and an uncertainty (B,) (0: a regression has no spread).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from workers.train.configuration import PolicyConfig

Batch = dict[str, Tensor]


class ResidualMLP(nn.Module):
    """in -> hidden, `depth` pre-norm residual blocks, -> out."""

    def __init__(self, in_dim: int, hidden: int, depth: int, out_dim: int, dropout: float):
        super().__init__()
        self.inp = nn.Linear(in_dim, hidden)
        self.blocks = nn.ModuleList(
            nn.Sequential(
                nn.LayerNorm(hidden),
                nn.Linear(hidden, 2 * hidden),
                nn.GELU(),
                nn.Dropout(dropout),
                nn.Linear(2 * hidden, hidden),
            )
            for _ in range(depth)
        )
        self.out = nn.Sequential(nn.LayerNorm(hidden), nn.Linear(hidden, out_dim))

    def forward(self, x: Tensor) -> Tensor:
        h = self.inp(x)
        for block in self.blocks:
            h = h + block(h)
        out: Tensor = self.out(h)
        return out


def masked_mean(per_element: Tensor, is_pad: Tensor) -> Tensor:
    """(B,) mean over the unpadded steps of (B, H, A) errors; (B, H) pad mask."""
    valid = (~is_pad).to(per_element.dtype)
    per_step = per_element.mean(dim=-1)
    return (per_step * valid).sum(dim=1) / valid.sum(dim=1).clamp(min=1.0)


def weighted_mean(per_sample: Tensor, weights: Tensor | None) -> Tensor:
    """Σ w·l / Σ w (plain mean without weights)."""
    if weights is None:
        return per_sample.mean()
    w = weights.to(per_sample.dtype)
    return (per_sample * w).sum() / w.sum().clamp(min=1e-12)


class ChunkPolicy(nn.Module):
    """Observation (B, D) -> chunk (B, H, A)."""

    def __init__(self, config: PolicyConfig, obs_dim: int, action_dim: int) -> None:
        super().__init__()
        self.horizon = config.horizon
        self.action_dim = action_dim
        self.net = ResidualMLP(
            obs_dim, config.hidden_dim, config.n_layers, config.horizon * action_dim, config.dropout
        )

    def forward(self, obs: Tensor) -> Tensor:
        out: Tensor = self.net(obs)
        return out.view(-1, self.horizon, self.action_dim)

    def loss(self, batch: Batch, weights: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Weighted L1 over unpadded steps: (scalar, per-sample (B,))."""
        error = (self(batch["obs"]) - batch["action"]).abs()
        per_sample = masked_mean(error, batch["action_is_pad"])
        return weighted_mean(per_sample, weights), per_sample

    @torch.no_grad()
    def predict(
        self, obs: Tensor, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor]:
        """Chunk (B, H, A) and a zero uncertainty (B,)."""
        chunk = self(obs)
        return chunk, torch.zeros(obs.shape[0], device=obs.device)
