"""The shared agent network: observation -> encoder -> MLP -> GRU -> MLP -> Q per action
(or, for the PPO learners, logits per action; ``recurrent=False`` puts a feed-forward layer
where the GRU was), and the PPO learners' :class:`CriticNetwork`.

Image-shaped observations ``(C, H, W)`` (or ``(H, W)``) go through a small CNN, flat vectors
``(D,)`` through a linear layer, so the same network serves our warehouse and any PettingZoo
environment. All AGVs share the weights; ``agent_id=True`` appends a one-hot agent id.
:class:`FlatAgentNetwork` is one step of it over a flat batch of agents (what
``agvmarl export`` writes).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from agvmarl.errors import ConfigError


def image_shape(shape: Sequence[int]) -> tuple[int, int, int] | None:
    """``(C, H, W)`` for image-shaped inputs (2-D gets one channel), ``None`` for vectors."""
    shape = tuple(int(s) for s in shape)
    if len(shape) == 3:
        return shape  # type: ignore[return-value]
    if len(shape) == 2:
        return (1, *shape)
    return None


def conv_sizes(h: int, w: int, n_layers: int, stride: int) -> list[tuple[int, int]]:
    """``(h, w)`` of the feature maps after each 3x3 convolution (no padding, ``stride``)
    of an ``h x w`` input, stopping early where a map is too small for another 3x3 (side
    < 3): what :class:`Encoder` builds, and so the width of its linear layer."""
    sizes = []
    for _ in range(n_layers):
        if min(h, w) < 3:
            break
        h, w = (h - 3) // stride + 1, (w - 3) // stride + 1
        sizes.append((h, w))
    return sizes


class Encoder(nn.Module):
    """Maps an observation (or state) to a feature vector.

    Images ``(C, H, W)``, any H and W: 3x3 convolutions (``stride`` each, no padding; fewer
    than ``channels`` names where the map gets too small, :func:`conv_sizes`) with ReLU,
    then a linear layer with ReLU from the flattened last map. ``pool > 0`` first averages
    that map over blocks of ``ceil(side / pool)`` cells, to at most ``pool x pool``, so the
    linear layer stops growing with the input (no layer is added where the map is already
    that small). Vectors: one linear layer with ReLU. Input ``(M, *shape)`` float32 ->
    ``(M, out_dim)``.
    """

    def __init__(
        self,
        shape: Sequence[int],
        channels: Sequence[int],
        out_dim: int,
        stride: int = 1,
        pool: int = 0,
    ) -> None:
        super().__init__()
        self.shape = tuple(int(s) for s in shape)
        img = image_shape(self.shape)
        self.image: tuple[int, int, int] | None
        layers: list[nn.Module] = []
        if img is not None:
            c, h, w = img
            sizes = conv_sizes(h, w, len(channels), stride)
            for out in channels[: len(sizes)]:
                layers += [nn.Conv2d(c, out, 3, stride=stride), nn.ReLU(inplace=True)]
                c = out
            if sizes:
                h, w = sizes[-1]
            if pool > 0 and max(h, w) > pool:
                # Blocks, not nn.AdaptiveAvgPool2d: the same averages where the side divides,
                # and a deterministic backward pass on CUDA.
                kernel = (-(-h // pool), -(-w // pool))
                layers.append(nn.AvgPool2d(kernel, ceil_mode=True))
                h, w = -(-h // kernel[0]), -(-w // kernel[1])
            layers.append(nn.Flatten())
            flat = c * h * w
            self.image = img
        else:
            flat = 1
            for s in self.shape:
                flat *= s
            layers.append(nn.Flatten())
            self.image = None
        layers += [nn.Linear(flat, out_dim), nn.ReLU(inplace=True)]
        self.net = nn.Sequential(*layers)
        self.out_dim = out_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.image is not None:
            x = x.reshape(-1, *self.image)
        return self.net(x)


class AgentNetwork(nn.Module):
    """Shared recurrent Q-network of all agents.

    Args:
        obs_shape: one agent's observation shape.
        n_agents, n_actions: N and A.
        channels: conv channels of the observation CNN (ignored for vectors); ``stride``
            of its 3x3 convolutions.
        obs_hidden, rnn_hidden, head_hidden: widths of the MLP, GRU and head.
        agent_id: append a one-hot agent id after the encoder.
        recurrent: a GRU (True) or a feed-forward ``Linear + ReLU`` of the same width
            (False): the hidden state then passes through unchanged (zeros), so callers
            treat both alike.
    """

    def __init__(
        self,
        obs_shape: Sequence[int],
        n_agents: int,
        n_actions: int,
        channels: Sequence[int] = (16,),
        obs_hidden: int = 64,
        rnn_hidden: int = 64,
        head_hidden: int = 64,
        agent_id: bool = False,
        stride: int = 2,
        recurrent: bool = True,
    ) -> None:
        super().__init__()
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self.n_agents, self.n_actions = n_agents, n_actions
        self.rnn_hidden = rnn_hidden
        self.encoder = Encoder(self.obs_shape, channels, obs_hidden, stride=stride)
        self.agent_id = agent_id
        self.recurrent = recurrent
        gru_in = obs_hidden + (n_agents if agent_id else 0)
        # Named apart: a recurrent network's weights keep their names (gru.*) in checkpoints.
        if recurrent:
            self.gru = nn.GRU(gru_in, rnn_hidden, batch_first=True)
        else:
            self.ff = nn.Sequential(nn.Linear(gru_in, rnn_hidden), nn.ReLU())
        self.head = nn.Sequential(
            nn.Linear(rnn_hidden, head_hidden), nn.ReLU(), nn.Linear(head_hidden, n_actions)
        )

    def init_hidden(
        self, batch: int, device: torch.device | str | None = None, n_agents: int | None = None
    ) -> torch.Tensor:
        """Zero GRU state ``(batch, N, rnn_hidden)``: the state at an episode's start.

        ``n_agents`` (default: the N it was built for) lets the shared network drive another
        number of agents, e.g. on a new layout; not with ``agent_id``, whose one-hot is N wide.
        """
        n = self.n_agents if n_agents is None else int(n_agents)
        if n != self.n_agents and self.agent_id:
            raise ConfigError(
                f"this agent network was trained with agent_id on {self.n_agents} agents: "
                f"it cannot control {n} (train with agent_id=false to transfer across layouts)"
            )
        return torch.zeros(batch, n, self.rnn_hidden, device=device)

    def _features(self, obs: torch.Tensor) -> torch.Tensor:
        """``(..., N, *obs_shape)`` -> ``(..., N, gru_in)``."""
        lead = obs.shape[: obs.dim() - len(self.obs_shape)]
        x = self.encoder(obs.reshape(-1, *self.obs_shape)).reshape(*lead, -1)
        if self.agent_id:
            eye = torch.eye(self.n_agents, device=x.device, dtype=x.dtype)
            x = torch.cat([x, eye.expand(*lead[:-1], -1, -1)], dim=-1)
        return x

    def forward(self, obs: torch.Tensor, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step. ``obs (B, N, *obs_shape)``, ``hidden (B, N, H)`` -> ``q (B, N, A)``, h'."""
        B, N = obs.shape[:2]
        if not self.recurrent:
            return self.head(self.ff(self._features(obs))), hidden
        x = self._features(obs).reshape(B * N, 1, -1)
        out, _ = self.gru(x, hidden.reshape(1, B * N, -1))
        h = out[:, 0]
        return self.head(h).reshape(B, N, -1), h.reshape(B, N, -1)

    def unroll(
        self, obs: torch.Tensor, hidden: torch.Tensor, resets: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """A sequence. ``obs (B, T, N, *obs_shape)``, ``hidden (B, N, H)``.

        ``resets (B, T)`` bool: zero the GRU state *before* step t (an episode starts there),
        so the output at an episode's first step never depends on what came before.
        Returns ``q (B, T, N, A)`` and the final hidden state ``(B, N, H)``.
        """
        B, T, N = obs.shape[:3]
        if not self.recurrent:
            return self.head(self.ff(self._features(obs))), hidden
        # Encoder and head run on all steps at once; the GRU runs fused over each stretch
        # of steps without a reset (usually the whole sequence).
        x = self._features(obs).reshape(B, T, N, -1).transpose(1, 2).reshape(B * N, T, -1)
        cuts = [0, T]
        keep = None
        if resets is not None:
            cols = torch.nonzero(resets.any(dim=0)).flatten().tolist()
            cuts = sorted({0, T, *cols})
            keep = (~resets).to(x.dtype).repeat_interleave(N, dim=0)  # (B*N, T)
        h = hidden.reshape(1, B * N, -1)
        outs = []
        for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
            if keep is not None:
                h = h * keep[None, :, lo, None]
            out, h = self.gru(x[:, lo:hi], h)
            outs.append(out)
        hs = torch.cat(outs, dim=1) if len(outs) > 1 else outs[0]  # (B*N, T, H)
        hs = hs.reshape(B, N, T, -1).transpose(1, 2)
        return self.head(hs), h.reshape(B, N, -1)


class CriticNetwork(nn.Module):
    """The PPO learners' shared critic: values of each AGV from its own observation and,
    centralised (``state_shape`` given), the global state too.

    ``obs (..., N, *obs_shape)`` and ``state (..., *state_shape)`` -> ``(..., N, heads)``
    values (head 0: the team return, head 1: the AGV's own return). Feed-forward: an
    observation encoder (and a state encoder whose code every AGV of the step shares),
    then an MLP of width ``hidden``.
    """

    def __init__(
        self,
        obs_shape: Sequence[int],
        state_shape: Sequence[int] | None,
        channels: Sequence[int],
        obs_hidden: int,
        state_channels: Sequence[int],
        state_embed: int,
        hidden: int,
        stride: int = 2,
        state_pool: int = 0,
        heads: int = 2,
    ) -> None:
        super().__init__()
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self.obs_encoder = Encoder(self.obs_shape, channels, obs_hidden, stride=stride)
        width = obs_hidden
        self.state_shape: tuple[int, ...] | None = None
        if state_shape is not None:
            self.state_shape = tuple(int(s) for s in state_shape)
            self.state_encoder = Encoder(
                self.state_shape, state_channels, state_embed, stride=2, pool=state_pool
            )
            width += state_embed
        self.mlp = nn.Sequential(
            nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU()
        )
        self.out = nn.Linear(hidden, heads)

    def forward(self, obs: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        lead = obs.shape[: obs.dim() - len(self.obs_shape)]  # (..., N)
        x = self.obs_encoder(obs.reshape(-1, *self.obs_shape)).reshape(*lead, -1)
        if self.state_shape is not None:
            if state is None:
                raise ValueError("a centralised critic needs the global state")
            s = self.state_encoder(state.reshape(-1, *self.state_shape))
            s = s.reshape(*lead[:-1], 1, -1).expand(*lead, -1)
            x = torch.cat([x, s], dim=-1)
        return self.out(self.mlp(x))


class FlatAgentNetwork(nn.Module):
    """One greedy step of an :class:`AgentNetwork` over a flat batch of ``M`` agents.

    ``obs (M, *obs_shape)`` and ``hidden (M, rnn_hidden)`` float32 (zeros at an episode's
    start) -> ``q (M, n_actions)`` and the next ``hidden (M, rnn_hidden)``. With
    ``agent_id`` the batch is read as groups of ``n_agents``: row ``m`` is agent
    ``m % n_agents`` (``M`` a multiple of it); otherwise the rows are any agents at all.
    """

    def __init__(self, agent: AgentNetwork) -> None:
        super().__init__()
        self.agent = agent
        self.group = agent.n_agents if agent.agent_id else 1  # agents per environment

    def forward(self, obs: torch.Tensor, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a = self.agent
        q, h = a(
            obs.reshape(-1, self.group, *a.obs_shape),
            hidden.reshape(-1, self.group, a.rnn_hidden),
        )
        return q.reshape(-1, a.n_actions), h.reshape(-1, a.rnn_hidden)
