"""Mixers: combine the chosen agents' Q-values into Q_tot (SPEC §8).

* :class:`VDNMixer`: ``Q_tot = sum_a Q^a``.
* :class:`QMixer`: a two-layer mixing network whose weights and biases come from
  hypernetworks of the (CNN-encoded) state; the mixing weights pass through ``abs`` so that
  ``dQ_tot / dQ^a >= 0`` for every agent (monotonicity).
* IQL has no mixer (``"none"``: :func:`no_mixer` builds None).

:data:`MIXERS` is the one registry of mixer names: the ``mixer`` config key, its validation,
``agvmarl train --help`` and the tests read it. A mixer is added as a module class with a
``from_config`` factory plus one line in MIXERS (and an algorithm preset that names it).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import torch
from torch import nn
from torch.nn import functional as F

from agvmarl.errors import ConfigError
from agvmarl.learn.networks import Encoder


class MixerSizes(Protocol):
    """What a mixer factory reads of a run's config (a TrainConfig has these fields; the
    mixers do not import the config module, which reads :data:`MIXERS` to validate)."""

    @property
    def state_channels(self) -> list[int]: ...
    @property
    def state_embed(self) -> int: ...
    @property
    def state_pool(self) -> int: ...
    @property
    def mixing_embed(self) -> int: ...
    @property
    def hypernet_hidden(self) -> int: ...


class VDNMixer(nn.Module):
    """``q (..., N)``, ``state (..., *state_shape)`` (ignored) -> ``Q_tot (...)``."""

    @classmethod
    def from_config(cls, cfg: MixerSizes, n_agents: int, state_shape: tuple[int, ...]) -> VDNMixer:
        return cls()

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
        state_shape: shape of one global state, e.g. ``(1, 20, 20)``, any height and width;
            images are encoded by 3x3 stride-2 convolutions, vectors by a linear layer
            (:class:`~agvmarl.learn.networks.Encoder`).
        state_channels: conv channels of the state encoder.
        state_embed: width of the state encoding that feeds every hypernetwork.
        state_pool: average the encoder's last feature map to at most this side (0: no
            pooling; its linear layer then has ``16 * 24 * 24 = 9216`` inputs for a
            100x100 state with the default channels).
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
        state_pool: int = 0,
    ) -> None:
        super().__init__()
        self.n_agents, self.embed = n_agents, mixing_embed
        self.state_shape = tuple(int(s) for s in state_shape)
        self.state_encoder = Encoder(
            self.state_shape, state_channels, state_embed, stride=2, pool=state_pool
        )
        self.hyper_w1 = _hyper(state_embed, hypernet_hidden, n_agents * mixing_embed)
        self.hyper_b1 = nn.Linear(state_embed, mixing_embed)
        self.hyper_w2 = _hyper(state_embed, hypernet_hidden, mixing_embed)
        self.hyper_v = nn.Sequential(
            nn.Linear(state_embed, mixing_embed), nn.ReLU(), nn.Linear(mixing_embed, 1)
        )

    @classmethod
    def from_config(cls, cfg: MixerSizes, n_agents: int, state_shape: tuple[int, ...]) -> QMixer:
        """The QMIX mixer of a run: sizes from ``state_*``, ``mixing_embed``, ``hypernet_*``."""
        return cls(
            n_agents,
            state_shape,
            state_channels=cfg.state_channels,
            state_embed=cfg.state_embed,
            mixing_embed=cfg.mixing_embed,
            hypernet_hidden=cfg.hypernet_hidden,
            state_pool=cfg.state_pool,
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


def no_mixer(cfg: MixerSizes, n_agents: int, state_shape: tuple[int, ...]) -> None:
    """IQL: no Q_tot, so no global loss (a config with this mixer needs ``w_global=0``)."""
    return None


# A mixer's factory: ``(run config, N, state shape) -> the mixer module, or None``. Its
# module maps ``q (..., N)`` and ``state (..., *state_shape)`` to ``Q_tot (...)``.
MixerFactory = Callable[[MixerSizes, int, tuple[int, ...]], nn.Module | None]

MIXERS: dict[str, MixerFactory] = {
    "none": no_mixer,
    "vdn": VDNMixer.from_config,
    "qmix": QMixer.from_config,
}


def make_mixer(
    name: str, n_agents: int, state_shape: Sequence[int], cfg: MixerSizes
) -> nn.Module | None:
    """The mixer registered as ``name`` (None for ``"none"``), sized by ``cfg`` (a run's
    config); ConfigError naming the known mixers if unknown."""
    if name not in MIXERS:
        raise ConfigError(f"unknown mixer {name!r}; known mixers: {', '.join(MIXERS)}")
    return MIXERS[name](cfg, n_agents, tuple(int(s) for s in state_shape))
