"""Behaviour cloning start: the ``bc-ppo`` family (``--algo bc-ppo``, docs/learners.md,
"Behaviour cloning start").

Before PPO's first iteration (:meth:`BCPPOFamily.before_training`, so the run's step-0
evaluation shows the cloned policy) the actor is fitted to a teacher's demonstrations
(:mod:`agvmarl.demos`, recorded by ``agvmarl baseline --demos``; ``bc_demos`` may name
several files, comma-separated, cloned as one set: DAgger's rounds, ``agvmarl dagger``;
a run of ``total_env_steps=0`` only clones) by ``bc_steps`` Adam steps
(``bc_lr``) on batches of ``bc_batch`` demo steps, each with all N AGVs:

    L_bc = - mean over AGV-steps of log π(a_demo | o, M)

π restricted to the mask M the demo action was valid under (masked_log_probs, as PPO's).
With ``bc_critic`` the critic is fitted at the same time to the demos' discounted returns
(team and own, Monte-Carlo to the episode's end, normalised by the value statistics PPO
then goes on updating): PPO's first advantages come from a value function of the cloned
behaviour, not from a random one. Then PPO as ``mappo`` (the preset's keys), with
``bc_coef`` > 0 the demo cross-entropy on a fresh demo batch added to every minibatch's loss,
its weight falling linearly from ``bc_coef`` to 0 over ``bc_anneal_env_steps`` env steps.

The teacher never acts: the demos are data, and the learned actor acts alone through the
environment's sequential masking, as every PPO actor. Cloning runs once, at the start of a
fresh run; a stop during it takes effect after it (the step-0 evaluation and a checkpoint
follow), and a resumed run does not clone again (its weights are in ``last.pt``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from agvmarl.demos import Demos, check_same_warehouse, load_demos
from agvmarl.errors import ConfigError
from agvmarl.learn.config import TrainConfig
from agvmarl.learn.envs import BatchedEnv
from agvmarl.learn.family import Timers
from agvmarl.learn.ppo import LOCAL, TEAM, PPOFamily, PPOLearner, masked_log_probs


def discounted_returns(reward: np.ndarray, gamma: float) -> np.ndarray:
    """``reward (E, T, ...)`` -> returns ``G_t = r_t + γ G_{t+1}`` to the episode's end
    (``G_T = 0``: nothing bootstrapped), float32, same shape."""
    out = np.empty(reward.shape, dtype=np.float64)
    last = np.zeros(reward.shape[:1] + reward.shape[2:], dtype=np.float64)
    for t in range(reward.shape[1] - 1, -1, -1):
        last = reward[:, t] + gamma * last
        out[:, t] = last
    return out.astype(np.float32)


class DemoSet:
    """Demos (one file's, or several aggregated: DAgger's rounds) as flat steps for cloning:
    ``obs (S, N, *obs)`` float16, ``state (S, *state)`` float16 or None, ``mask (S, N, A)``,
    ``action (S, N)``, ``returns (S, N, 2)`` (team, own). The last tenth of each part's
    episodes (at least one, if it has two or more) is held out: ``held_out`` indexes those
    steps, ``train`` the others. ``meta``: the first part's metadata."""

    def __init__(self, demos: Demos | Sequence[Demos], gamma: float) -> None:
        parts = [demos] if isinstance(demos, Demos) else list(demos)
        if not parts:
            raise ConfigError("DemoSet needs at least one demos set")
        obs: list[np.ndarray] = []
        state: list[np.ndarray | None] = []
        mask: list[np.ndarray] = []
        action: list[np.ndarray] = []
        returns: list[np.ndarray] = []
        train: list[np.ndarray] = []
        held_out: list[np.ndarray] = []
        start = 0
        for d in parts:
            E, T = d.episodes, d.steps
            obs.append(d.obs.reshape(E * T, *d.obs.shape[2:]))
            state.append(None if d.state is None else d.state.reshape(E * T, *d.state.shape[2:]))
            mask.append(d.mask.reshape(E * T, *d.mask.shape[2:]))
            action.append(d.action.reshape(E * T, -1))
            team = np.broadcast_to(d.team[..., None], d.reward.shape)
            g = discounted_returns(np.stack([team, d.reward], axis=-1), gamma)
            returns.append(g.reshape(E * T, *g.shape[2:]))
            held = max(1, E // 10) if E >= 2 else 0
            train.append(start + np.arange((E - held) * T))
            held_out.append(start + np.arange((E - held) * T, E * T))
            start += E * T
        self.obs = np.concatenate(obs)
        # Without every part's state there is none (the family refuses that for a critic).
        states = [s for s in state if s is not None]
        self.state = np.concatenate(states) if len(states) == len(parts) else None
        self.mask = np.concatenate(mask)
        self.action = np.concatenate(action)
        self.returns = np.concatenate(returns)
        self.train, self.held_out = np.concatenate(train), np.concatenate(held_out)
        self.meta = parts[0].meta


def demo_paths(spec: str) -> list[str]:
    """The files of ``bc_demos``: one path, or several comma-separated (aggregated)."""
    return [p.strip() for p in spec.split(",") if p.strip()]


class BCPPOLearner(PPOLearner):
    """:class:`PPOLearner` whose loss may add the demo cross-entropy (``bc_weight`` times,
    set by :class:`BCPPOFamily` before each iteration)."""

    demos: DemoSet | None = None
    bc_weight: float = 0.0

    def batch(
        self, steps: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(obs, state, mask, action, returns)`` tensors of demo ``steps (M,)``."""
        d = self.demos
        assert d is not None
        dev = self._tensor
        state = None if d.state is None else dev(d.state[steps].astype(np.float32))
        return (
            dev(d.obs[steps].astype(np.float32)),
            state,
            dev(d.mask[steps]),
            dev(d.action[steps]),
            dev(d.returns[steps]),
        )

    def bc_loss(
        self, obs: torch.Tensor, mask: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(cross-entropy, accuracy)`` of the actor on demo ``obs (M, N, *obs)``,
        ``mask (M, N, A)``, ``action (M, N)``; accuracy: the greedy action is the demo's."""
        logits, _ = self.agent(obs, self.agent.init_hidden(len(obs), self.device))
        logp = masked_log_probs(logits, mask)
        ce = -logp.gather(-1, action.unsqueeze(-1)).mean()
        with torch.no_grad():
            acc = (logp.argmax(-1) == action).float().mean()
        return ce, acc

    def losses(self, mb: dict[str, torch.Tensor], h0: torch.Tensor) -> dict[str, torch.Tensor]:
        out = super().losses(mb, h0)
        if self.demos is not None and self.bc_weight > 0:
            steps = self.rng.choice(self.demos.train, self.cfg.bc_batch)
            obs, _, mask, action, _ = self.batch(steps)
            ce, _ = self.bc_loss(obs, mask, action)
            out["loss"] = out["loss"] + self.bc_weight * ce
            out["loss_bc"] = ce.detach()
        return out

    def clone(self, log: bool = True) -> dict[str, float]:
        """Behaviour cloning (the module docstring); returns its statistics."""
        cfg, d = self.cfg, self.demos
        assert d is not None
        t0 = time.perf_counter()
        heads = [h for h, w in ((TEAM, cfg.w_global), (LOCAL, cfg.w_local)) if w > 0]
        if cfg.value_norm and cfg.bc_critic:
            self.value_stats.update(d.returns[d.train].reshape(-1, 2))
        mean = torch.tensor(self.value_stats.mean if cfg.value_norm else np.zeros(2)).float()
        std = torch.tensor(self.value_stats.std if cfg.value_norm else np.ones(2)).float()
        mean, std = mean.to(self.device), std.to(self.device)
        params = list(self.agent.parameters())
        if cfg.bc_critic:
            params += list(self.critic.parameters())
        opt = torch.optim.Adam(params, lr=cfg.bc_lr, eps=cfg.adam_eps)
        rng = np.random.default_rng([cfg.seed, 5])
        stats: dict[str, float] = {}
        ce_sum = acc_sum = v_sum = 0.0
        for step in range(1, cfg.bc_steps + 1):
            obs, state, mask, action, returns = self.batch(rng.choice(d.train, cfg.bc_batch))
            ce, acc = self.bc_loss(obs, mask, action)
            loss = ce
            if cfg.bc_critic:
                v = self.critic(obs, state)  # (M, N, 2), normalised
                sq = (v - (returns - mean) / std) ** 2
                value = sum((sq[..., h].mean() for h in heads), v.new_zeros(()))
                loss = loss + cfg.value_coef * value
                v_sum += float(value.detach())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            opt.step()
            ce_sum, acc_sum = ce_sum + float(ce.detach()), acc_sum + float(acc)
            if step % 500 == 0 or step == cfg.bc_steps:
                n = 500 if step % 500 == 0 else step % 500
                stats = {"bc_loss": ce_sum / n, "bc_accuracy": acc_sum / n}
                if cfg.bc_critic:
                    stats["bc_value_loss"] = v_sum / n
                ce_sum = acc_sum = v_sum = 0.0
                if log:
                    text = ", ".join(f"{k} {v:.4f}" for k, v in stats.items())
                    print(f"agvmarl: bc step {step}/{cfg.bc_steps}: {text}", file=sys.stderr)
        stats.update(self.held_out_accuracy())
        stats["bc_seconds"] = round(time.perf_counter() - t0, 2)
        if log:
            print(
                f"agvmarl: bc done in {stats['bc_seconds']:.0f} s; held-out accuracy "
                f"{stats.get('bc_held_out_accuracy', float('nan')):.3f}",
                file=sys.stderr,
            )
        return stats

    @torch.no_grad()
    def held_out_accuracy(self, chunk: int = 2048) -> dict[str, float]:
        """Greedy accuracy and cross-entropy on the held-out demo steps (none: empty)."""
        d = self.demos
        assert d is not None
        if len(d.held_out) == 0:
            return {}
        ce_sum = acc_sum = 0.0
        for lo in range(0, len(d.held_out), chunk):
            steps = d.held_out[lo : lo + chunk]
            obs, _, mask, action, _ = self.batch(steps)
            ce, acc = self.bc_loss(obs, mask, action)
            ce_sum, acc_sum = ce_sum + float(ce) * len(steps), acc_sum + float(acc) * len(steps)
        n = len(d.held_out)
        return {"bc_held_out_loss": ce_sum / n, "bc_held_out_accuracy": acc_sum / n}


class BCPPOFamily(PPOFamily):
    """PPO started by behaviour cloning (the module docstring; the ``bc-ppo`` family)."""

    learner_class = BCPPOLearner

    def __init__(
        self, cfg: TrainConfig, env: BatchedEnv, device: torch.device, timers: Timers
    ) -> None:
        super().__init__(cfg, env, device, timers)
        parts = []
        for path in demo_paths(cfg.bc_demos):
            demos = load_demos(path)
            check_same_warehouse(demos, env, path)
            shapes = (tuple(demos.obs.shape[3:]), demos.action.shape[2], demos.n_actions)
            if shapes != (tuple(env.obs_shape), env.n_agents, env.n_actions):
                raise ConfigError(
                    f"demos {path}: observations, AGVs, actions {shapes} differ from the "
                    f"run's {(tuple(env.obs_shape), env.n_agents, env.n_actions)}"
                )
            if cfg.central_critic and demos.state is None:
                raise ConfigError(f"demos {path} have no global state; the critic needs it")
            parts.append(demos)
        assert isinstance(self.learner, BCPPOLearner)
        self.learner.demos = DemoSet(parts, cfg.gamma)
        self.bc_stats: dict[str, float] = {}

    def before_training(self) -> None:
        """Clone the demos (once, at the start of a fresh run)."""
        assert isinstance(self.learner, BCPPOLearner)
        if self.cfg.bc_steps > 0:
            self.bc_stats = self.learner.clone()

    def train_step(self) -> dict[str, float]:
        cfg = self.cfg
        assert isinstance(self.learner, BCPPOLearner)
        left = 1.0 - self.collector.env_steps / cfg.bc_anneal_env_steps
        self.learner.bc_weight = cfg.bc_coef * max(0.0, left)
        stats = super().train_step()
        stats["bc_weight"] = self.learner.bc_weight
        return stats

    def status(self) -> dict[str, Any]:
        return {**super().status(), **self.bc_stats}

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "bc_stats": self.bc_stats}

    def load_state_dict(self, d: dict[str, Any]) -> bool:
        self.bc_stats = dict(d.get("bc_stats") or {})
        return super().load_state_dict(d)
