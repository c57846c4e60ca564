"""Flow matching head (rectified flow, as DF1's Ti0 head): a velocity field over chunks.

Training draws noise ε ~ N(0, I) and t ~ U(0, 1), forms x_t = (1 - t)·ε + t·a for the
normalized chunk a, and regresses the network's velocity v(x_t, t, obs) onto a - ε (MSE,
padded steps masked). Sampling integrates dx/dt = v from t = 0 (noise) to 1 with
`flow_steps` Euler steps, for `flow_samples` noise draws per observation: the executed chunk
is their mean and the uncertainty their spread (mean per-dimension standard deviation, in
normalized units).

Batches and return values as in `modeling_chunk`.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from workers.train.configuration import PolicyConfig
from workers.train.modeling_chunk import Batch, ResidualMLP, masked_mean, weighted_mean


def time_embedding(t: Tensor, dim: int) -> Tensor:
    """(B, dim) sinusoidal embedding of times t (B,) in [0, 1]."""
    half = dim // 2
    freqs = torch.exp(
        torch.arange(half, device=t.device, dtype=t.dtype) * (-math.log(1000.0) / max(half - 1, 1))
    )
    angles = 1000.0 * t[:, None] * freqs[None, :]
    return torch.cat([angles.sin(), angles.cos()], dim=1)


class FlowPolicy(nn.Module):
    """Velocity field v(x_t (B, H, A), t (B,), obs (B, D)) -> (B, H, A)."""

    def __init__(self, config: PolicyConfig, obs_dim: int, action_dim: int) -> None:
        super().__init__()
        self.horizon = config.horizon
        self.action_dim = action_dim
        self.time_dim = config.time_embed_dim
        self.flow_steps = config.flow_steps
        self.flow_samples = config.flow_samples
        chunk = config.horizon * action_dim
        self.net = ResidualMLP(
            obs_dim + chunk + self.time_dim,
            config.hidden_dim,
            config.n_layers,
            chunk,
            config.dropout,
        )

    def velocity(self, x_t: Tensor, t: Tensor, obs: Tensor) -> Tensor:
        inputs = torch.cat([obs, x_t.flatten(1), time_embedding(t, self.time_dim)], dim=1)
        out: Tensor = self.net(inputs)
        return out.view(-1, self.horizon, self.action_dim)

    def loss(self, batch: Batch, weights: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Weighted velocity MSE over unpadded steps: (scalar, per-sample (B,))."""
        action = batch["action"]
        noise = torch.randn_like(action)
        t = torch.rand(action.shape[0], device=action.device, dtype=action.dtype)
        x_t = (1.0 - t)[:, None, None] * noise + t[:, None, None] * action
        error = (self.velocity(x_t, t, batch["obs"]) - (action - noise)) ** 2
        per_sample = masked_mean(error, batch["action_is_pad"])
        return weighted_mean(per_sample, weights), per_sample

    @torch.no_grad()
    def sample(self, obs: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """(B, K, H, A) chunks, K = flow_samples, by Euler integration from noise."""
        b, k = obs.shape[0], self.flow_samples
        x = torch.randn(
            (b * k, self.horizon, self.action_dim),
            generator=generator,
            device=obs.device,
            dtype=obs.dtype,
        )
        cond = obs.repeat_interleave(k, dim=0)
        dt = 1.0 / self.flow_steps
        for i in range(self.flow_steps):
            t = torch.full((b * k,), i * dt, device=obs.device, dtype=obs.dtype)
            x = x + dt * self.velocity(x, t, cond)
        return x.view(b, k, self.horizon, self.action_dim)

    @torch.no_grad()
    def predict(
        self, obs: Tensor, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor]:
        """Mean chunk (B, H, A) and spread (B,) over the samples."""
        samples = self.sample(obs, generator)
        if samples.shape[1] == 1:
            return samples[:, 0], torch.zeros(obs.shape[0], device=obs.device)
        spread = samples.std(dim=1, unbiased=False).mean(dim=(1, 2))
        return samples.mean(dim=1), spread
