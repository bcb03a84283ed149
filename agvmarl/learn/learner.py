"""The one learner of SPEC §8: ``L = w_global * L_global + w_local * sum_a L_local^a``.

* ``L_global``: mean squared TD error of ``Q_tot = mixer(Q^1..Q^N, s)`` against
  ``y_tot = r + γ (1 - terminated) Q_tot_target(s', u')`` on the team reward;
* ``L_local^a``: mean squared TD error of ``Q^a`` against
  ``y^a = r^a + γ (1 - terminated) Q^a_target(τ'^a, u'^a)`` on AGV a's own reward. It only
  involves the agent network, so its gradient never reaches the mixer;
* ``u'`` maximises over the next step's state mask; with ``double_q`` the online network
  picks ``u'`` and the target network values it. A truncated episode is not terminated, so
  its last transition bootstraps from the stored step after it.

IQL is ``mixer=none, w_global=0``; VDN and QMIX are ``w_local=0``; the paper's algorithm is
QMIX with both weights 1.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch
from torch import nn

from agvmarl.learn.buffer import Chunks
from agvmarl.learn.config import TrainConfig
from agvmarl.learn.mixers import make_mixer
from agvmarl.learn.networks import AgentNetwork


def build_agent(
    cfg: TrainConfig, obs_shape: tuple[int, ...], n_agents: int, n_actions: int
) -> AgentNetwork:
    return AgentNetwork(
        obs_shape,
        n_agents,
        n_actions,
        channels=cfg.obs_channels,
        obs_hidden=cfg.obs_hidden,
        rnn_hidden=cfg.rnn_hidden,
        head_hidden=cfg.head_hidden,
        agent_id=cfg.agent_id,
        stride=cfg.obs_stride,
        recurrent=cfg.rnn,
    )


def build_mixer(cfg: TrainConfig, n_agents: int, state_shape: tuple[int, ...]) -> nn.Module | None:
    """The mixer ``cfg.mixer`` names in :data:`agvmarl.learn.mixers.MIXERS`; None for IQL."""
    return make_mixer(cfg.mixer, n_agents, state_shape, cfg)


class Learner:
    """Agent network, mixer, their target copies and the optimiser.

    Args:
        cfg: the run's config (mixer, weights, γ, optimiser, target updates).
        obs_shape, state_shape, n_agents, n_actions: sizes of the environment.
        device: where the networks live.
    """

    def __init__(
        self,
        cfg: TrainConfig,
        obs_shape: tuple[int, ...],
        state_shape: tuple[int, ...],
        n_agents: int,
        n_actions: int,
        device: torch.device | str = "cpu",
    ) -> None:
        self.cfg = cfg
        self.device = torch.device(device)
        self.agent = build_agent(cfg, obs_shape, n_agents, n_actions).to(self.device)
        mixer = build_mixer(cfg, n_agents, state_shape)
        self.mixer = mixer.to(self.device) if mixer is not None else None
        self.target_agent = copy.deepcopy(self.agent).requires_grad_(False)
        self.target_mixer = (
            copy.deepcopy(self.mixer).requires_grad_(False) if self.mixer is not None else None
        )
        self.params = list(self.agent.parameters())
        if self.mixer is not None:
            self.params += list(self.mixer.parameters())
        self.optimizer = torch.optim.Adam(self.params, lr=cfg.lr, eps=cfg.adam_eps)
        self.updates = 0

    # ------------------------------------------------------------------ the loss
    def _tensors(self, batch: Chunks) -> dict[str, torch.Tensor]:
        dev = self.device
        return {
            k: torch.from_numpy(np.ascontiguousarray(getattr(batch, k))).to(dev)
            for k in (
                "obs",
                "reset",
                "state",
                "mask",
                "action",
                "reward",
                "global_reward",
                "terminated",
                "valid",
            )
        }

    def losses(self, batch: Chunks) -> dict[str, torch.Tensor]:
        """The loss terms of one batch (tensors; ``loss`` carries the gradient).

        Scalars: ``loss``, ``loss_local``, ``loss_global``, ``q_taken``, ``q_tot``,
        ``target_tot``; TD targets (no gradient): ``y_local (S, L, N)``, ``y_tot (S, L)``
        and the bootstrapped next values ``q_next (S, L, N)``. S sequences, L trained
        transitions, N agents, A actions.
        """
        cfg, b = self.cfg, self._tensors(batch)
        burn = batch.burn_in
        obs, reset = b["obs"], b["reset"]  # (S, W, N, *obs), (S, W)
        S = obs.shape[0]
        h0 = self.agent.init_hidden(S, self.device)
        if burn:
            with torch.no_grad():  # burn-in: rebuild the GRU state, no gradient
                _, h = self.agent.unroll(obs[:, :burn], h0, reset[:, :burn])
        else:
            h = h0
        q, _ = self.agent.unroll(obs[:, burn:], h, reset[:, burn:])  # (S, L+1, N, A)
        with torch.no_grad():
            tq, _ = self.target_agent.unroll(obs, h0, reset)
            tq = tq[:, burn + 1 :]  # (S, L, N, A): values of the next steps

        L = b["action"].shape[1]
        q_taken = q[:, :L].gather(-1, b["action"].unsqueeze(-1)).squeeze(-1)  # (S, L, N)
        next_mask = b["mask"][:, 1:]  # (S, L, N, A)
        # An agent with no valid action (absent from a PettingZoo env) maxes over all.
        next_mask = next_mask | ~next_mask.any(dim=-1, keepdim=True)
        with torch.no_grad():
            if cfg.double_q:
                pick = q[:, 1:].detach().masked_fill(~next_mask, -torch.inf).argmax(-1)
                q_next = tq.gather(-1, pick.unsqueeze(-1)).squeeze(-1)
            else:
                q_next = tq.masked_fill(~next_mask, -torch.inf).max(-1).values  # (S, L, N)
        valid = b["valid"].float()  # (S, L)
        n_valid = valid.sum().clamp(min=1.0)
        not_done = 1.0 - b["terminated"].float()
        out: dict[str, torch.Tensor] = {
            "q_taken": (q_taken * valid[..., None]).sum() / (n_valid * q_taken.shape[-1])
        }
        loss = torch.zeros((), device=self.device)
        if cfg.w_local > 0:
            y = b["reward"] + cfg.gamma * not_done[..., None] * q_next
            td = (q_taken - y) * valid[..., None]
            # Sum over agents of each agent's mean squared TD error (eq. 3, 4).
            out["loss_local"] = (td**2).sum() / n_valid
            out["y_local"] = y.detach()
            loss = loss + cfg.w_local * out["loss_local"]
        if cfg.w_global > 0:
            assert self.mixer is not None and self.target_mixer is not None
            q_tot = self.mixer(q_taken, b["state"][:, :L])  # (S, L)
            with torch.no_grad():
                q_tot_next = self.target_mixer(q_next, b["state"][:, 1:])
                y_tot = b["global_reward"] + cfg.gamma * not_done * q_tot_next
            td = (q_tot - y_tot) * valid
            out["loss_global"] = (td**2).sum() / n_valid
            out["y_tot"] = y_tot
            out["q_tot"] = (q_tot * valid).sum() / n_valid
            out["target_tot"] = (y_tot * valid).sum() / n_valid
            loss = loss + cfg.w_global * out["loss_global"]
        out["loss"] = loss
        out["q_next"] = q_next
        return out

    def update(self, batch: Chunks) -> dict[str, float]:
        """One training step (one gradient update); returns scalars for logging."""
        out = self.losses(batch)
        self.optimizer.zero_grad(set_to_none=True)
        out["loss"].backward()
        if self.cfg.grad_clip > 0:
            norm = torch.nn.utils.clip_grad_norm_(self.params, self.cfg.grad_clip)
        else:
            zero = torch.zeros((), device=self.device)
            grads = [p.grad for p in self.params if p.grad is not None]
            norm = torch.sqrt(sum(((g**2).sum() for g in grads), zero))
        self.optimizer.step()
        self.updates += 1
        # Hard copies every interval; a soft (Polyak) target moves a little at every update.
        if self.cfg.target_tau < 1.0 or self.updates % self.cfg.target_update_interval == 0:
            self.update_targets()
        stats = {k: float(v.detach()) for k, v in out.items() if v.dim() == 0}
        stats["grad_norm"] = float(norm)
        return stats

    @torch.no_grad()
    def update_targets(self) -> None:
        """Copy (``target_tau = 1``) or move the targets toward the online networks."""
        tau = self.cfg.target_tau
        pairs: list[tuple[torch.nn.Module, torch.nn.Module]] = [(self.target_agent, self.agent)]
        if self.mixer is not None and self.target_mixer is not None:
            pairs.append((self.target_mixer, self.mixer))
        for target, online in pairs:
            for tp, p in zip(target.parameters(), online.parameters(), strict=True):
                tp.lerp_(p, tau) if tau < 1.0 else tp.copy_(p)

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict[str, Any]:
        return {
            "agent": self.agent.state_dict(),
            "target_agent": self.target_agent.state_dict(),
            "mixer": self.mixer.state_dict() if self.mixer is not None else None,
            "target_mixer": (
                self.target_mixer.state_dict() if self.target_mixer is not None else None
            ),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.agent.load_state_dict(d["agent"])
        self.target_agent.load_state_dict(d["target_agent"])
        if self.mixer is not None and self.target_mixer is not None:
            self.mixer.load_state_dict(d["mixer"])
            self.target_mixer.load_state_dict(d["target_mixer"])
        self.optimizer.load_state_dict(d["optimizer"])
        self.updates = int(d["updates"])
