"""Mixers: combine the chosen agents' Q-values into Q_tot (SPEC §8).

* :class:`VDNMixer`: ``Q_tot = sum_a Q^a``.
* :class:`QMixer`: a two-layer mixing network whose weights and biases come from
  hypernetworks of the (CNN-encoded) state; the mixing weights pass through ``abs`` so that
  ``dQ_tot / dQ^a >= 0`` for every agent (monotonicity).
* IQL has no mixer (``make_mixer("none") is None``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F

from agvmarl.learn.networks import Encoder


class VDNMixer(nn.Module):
    """``q (..., N)``, ``state (..., *state_shape)`` (ignored) -> ``Q_tot (...)``."""

    def forward(self, q: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        return q.sum(dim=-1)


def _hyper(in_dim: int, hidden: int, out_dim: int) -> nn.Module:
    if hidden <= 0:
        return nn.Linear(in_dim, out_dim)
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, out_dim))


class QMixer(nn.Module):
    """Monotonic QMIX mixer.

    Args:
        n_agents: N.
        state_shape: shape of one global state, e.g. ``(1, 20, 20)``; images are encoded by
            3x3 stride-2 convolutions, vectors by a linear layer.
        state_channels: conv channels of the state encoder.
        state_embed: width of the state encoding that feeds every hypernetwork.
        mixing_embed: E, the width of the mixing layer.
        hypernet_hidden: hidden width of the weight hypernetworks (0: linear).
    """

    def __init__(
        self,
        n_agents: int,
        state_shape: Sequence[int],
        state_channels: Sequence[int] = (8, 16),
        state_embed: int = 64,
        mixing_embed: int = 32,
        hypernet_hidden: int = 64,
    ) -> None:
        super().__init__()
        self.n_agents, self.embed = n_agents, mixing_embed
        self.state_shape = tuple(int(s) for s in state_shape)
        self.state_encoder = Encoder(self.state_shape, state_channels, state_embed, stride=2)
        self.hyper_w1 = _hyper(state_embed, hypernet_hidden, n_agents * mixing_embed)
        self.hyper_b1 = nn.Linear(state_embed, mixing_embed)
        self.hyper_w2 = _hyper(state_embed, hypernet_hidden, mixing_embed)
        self.hyper_v = nn.Sequential(
            nn.Linear(state_embed, mixing_embed), nn.ReLU(), nn.Linear(mixing_embed, 1)
        )

    def weights(self, state: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Mixing parameters for states ``(M, *state_shape)``: ``w1 (M, N, E)`` and
        ``w2 (M, E)``, both non-negative, ``b1 (M, E)`` and ``v (M,)``."""
        e = self.state_encoder(state)
        w1 = self.hyper_w1(e).abs().reshape(-1, self.n_agents, self.embed)
        w2 = self.hyper_w2(e).abs()
        return w1, self.hyper_b1(e), w2, self.hyper_v(e).squeeze(-1)

    def forward(self, q: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """``q (..., N)``, ``state (..., *state_shape)`` -> ``Q_tot (...)``."""
        lead = q.shape[:-1]
        w1, b1, w2, v = self.weights(state.reshape(-1, *self.state_shape))
        # (M, N, 1) * (M, N, E) summed over agents: cheaper than a batch of 1-row matmuls.
        hidden = F.elu((q.reshape(-1, self.n_agents, 1) * w1).sum(dim=1) + b1)
        return ((hidden * w2).sum(dim=-1) + v).reshape(lead)


def make_mixer(
    name: str, n_agents: int, state_shape: Sequence[int], **kwargs: object
) -> nn.Module | None:
    """``"qmix"`` -> :class:`QMixer`, ``"vdn"`` -> :class:`VDNMixer`, ``"none"`` -> None."""
    if name == "none":
        return None
    if name == "vdn":
        return VDNMixer()
    if name == "qmix":
        return QMixer(n_agents, state_shape, **kwargs)  # type: ignore[arg-type]
    raise ValueError(f"unknown mixer {name!r}")
