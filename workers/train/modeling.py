"""The heads behind one interface: `build_model(config, obs_dim, action_dim)`.

Every head is an ``nn.Module`` with ``loss(batch, weights) -> (scalar, per_sample)`` and
``predict(obs, generator) -> (chunk (B, H, A), uncertainty (B,))`` (see `modeling_chunk`).
"""

from __future__ import annotations

from typing import Protocol

import torch
from torch import Tensor, nn

from workers.train.configuration import PolicyConfig
from workers.train.modeling_chunk import Batch, ChunkPolicy
from workers.train.modeling_flow import FlowPolicy


class PolicyModel(Protocol):
    """What the trainer and the runtime call on a head."""

    def loss(self, batch: Batch, weights: Tensor | None = None) -> tuple[Tensor, Tensor]: ...

    def predict(
        self, obs: Tensor, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor]: ...


def build_model(config: PolicyConfig, obs_dim: int, action_dim: int) -> nn.Module:
    """The head named by ``config.head``, freshly initialized (seed torch first)."""
    if config.head == "flow":
        return FlowPolicy(config, obs_dim, action_dim)
    return ChunkPolicy(config, obs_dim, action_dim)
