"""The on-policy PPO family: ``ippo``, ``mappo`` and ``mappo-local`` (docs/learners.md,
"PPO learners", has every formula).

One training step (one *iteration*): every one of the ``num_envs`` environments takes
``rollout_steps`` steps in lockstep, each AGV sampling from the shared actor through the
environment's sequential masking; then ``ppo_epochs`` passes over the rollout, each split
into ``minibatches`` slices of the environments, one clipped-PPO gradient step per slice.
Budgets and the evaluation cadence count environment steps (``total_env_steps``,
``eval_every_env_steps``, ``checkpoint_every_env_steps``).

Sampling (:meth:`PPOCollector.collect`): the actor's logits plus Gumbel noise go to
``env.choose``, which gives each AGV in commit order its best-scoring action under its
sequential mask: by the Gumbel-max trick an exact sample of ``softmax(logits)`` restricted
to that mask. ``choose`` returns the masks in effect; the log-probability stored, and the
one PPO's ratio is taken against, is that of the executed action under that mask.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from agvmarl.learn.config import TrainConfig
from agvmarl.learn.envs import BatchedEnv, EnvSpec
from agvmarl.learn.family import Budget, Timers
from agvmarl.learn.learner import build_agent
from agvmarl.learn.networks import AgentNetwork, CriticNetwork
from agvmarl.learn.rollout import collector_state, load_collector_state
from agvmarl.rundir import train_seeds

TEAM, LOCAL = 0, 1  # the critic's heads: the team return, the AGV's own return


# ---------------------------------------------------------------------- the maths
def gae(
    reward: np.ndarray,
    value: np.ndarray,
    next_value: np.ndarray,
    end: np.ndarray,
    terminated: np.ndarray,
    gamma: float,
    lam: float,
) -> np.ndarray:
    """Generalised advantage estimates over a rollout of T steps.

    ``reward``, ``value`` (V(s_t)), ``next_value`` (V(s_{t+1}) of the same episode: the
    value of the observation after step t, also where the episode was cut by a time limit)
    are ``(T, ...)``; ``end`` (the episode ended at step t) and ``terminated`` (it ended by
    termination: nothing to bootstrap) are ``(T, ...)`` bool, broadcast against them::

        δ_t = r_t + γ (1 - terminated_t) V(s_{t+1}) - V(s_t)
        A_t = δ_t + γ λ (1 - end_t) A_{t+1},   A_T = 0

    Returns ``A (T, ...)`` float32.
    """
    T = reward.shape[0]
    adv = np.zeros(np.broadcast_shapes(reward.shape, value.shape), dtype=np.float64)
    last = np.zeros(adv.shape[1:], dtype=np.float64)
    for t in range(T - 1, -1, -1):
        delta = reward[t] + gamma * (1.0 - terminated[t]) * next_value[t] - value[t]
        last = delta + gamma * lam * (1.0 - end[t]) * last
        adv[t] = last
    return adv.astype(np.float32)


def masked_log_probs(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``log softmax`` of ``logits (..., A)`` restricted to ``mask (..., A)`` (invalid
    actions: -inf). A row with no valid action counts every action valid."""
    mask = mask | ~mask.any(dim=-1, keepdim=True)
    return torch.log_softmax(logits.masked_fill(~mask, -torch.inf), dim=-1)


def masked_entropy(logp: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Entropy ``-Σ_a p_a log p_a`` over the valid actions of :func:`masked_log_probs`."""
    mask = mask | ~mask.any(dim=-1, keepdim=True)
    return -(logp.exp() * logp.masked_fill(~mask, 0.0)).sum(dim=-1)


def np_masked_log_prob(logits: np.ndarray, mask: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """``log π(a | o, M)``: :func:`masked_log_probs` of ``logits (..., A)``, ``mask (..., A)``
    at ``actions (...)``, in NumPy (float32)."""
    mask = mask | ~mask.any(axis=-1, keepdims=True)
    z = np.where(mask, logits.astype(np.float64), -np.inf)
    top = z.max(axis=-1, keepdims=True)
    lse = top[..., 0] + np.log(np.exp(z - top).sum(axis=-1))
    taken = np.take_along_axis(z, actions[..., None], axis=-1)[..., 0]
    return (taken - lse).astype(np.float32)


def gumbel(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Standard Gumbel noise ``-log(-log U)``, float32."""
    u = rng.random(shape, dtype=np.float32)
    np.clip(u, np.float32(1e-7), np.float32(1.0 - 1e-7), out=u)
    return -np.log(-np.log(u))


class RunningMeanStd:
    """Running mean and variance of a stream of ``(..., heads)`` values, per head: every
    value seen counts once (parallel Welford merge), as the critic's normalisation."""

    def __init__(self, heads: int) -> None:
        self.mean = np.zeros(heads, dtype=np.float64)
        self.var = np.ones(heads, dtype=np.float64)
        self.count = 0.0

    def update(self, x: np.ndarray) -> None:
        """``x (M, heads)``: a batch of returns."""
        if len(x) == 0:
            return
        m, v, n = x.mean(axis=0), x.var(axis=0), float(len(x))
        total = self.count + n
        delta = m - self.mean
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + v * n + delta**2 * self.count * n / total) / total
        self.count = total

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.maximum(self.var, 1e-8))

    def state_dict(self) -> dict[str, Any]:
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.mean = np.asarray(d["mean"], dtype=np.float64)
        self.var = np.asarray(d["var"], dtype=np.float64)
        self.count = float(d["count"])


# ---------------------------------------------------------------------- the rollout
@dataclass
class Rollout:
    """T steps of B environments with N agents (A actions). Arrays, time first:

    ``obs (T, B, N, *obs)``, ``state (T, B, *state)`` (None without a central critic),
    ``action (T, B, N)``, ``logp (T, B, N)`` (of the executed action under ``mask``, the
    sequential mask in effect, ``(T, B, N, A)``), ``reward (T, B, N)``, ``team (T, B)``,
    ``end`` and ``terminated (T, B)`` (the episode ended at step t; by termination),
    ``first (T, B)`` (step t starts an episode: the GRU starts from zeros), ``valid (T, B)``
    (the environment was in an episode), ``h0 (B, N, H)`` (the actor's state before step
    0), ``next_obs (B, N, *obs)`` / ``next_state`` after the last step, and ``boots``:
    ``(t, envs, obs, state)`` of each step where episodes ended (their last observation,
    for bootstrapping a time limit).
    """

    obs: np.ndarray
    state: np.ndarray | None
    action: np.ndarray
    logp: np.ndarray
    mask: np.ndarray
    reward: np.ndarray
    team: np.ndarray
    end: np.ndarray
    terminated: np.ndarray
    first: np.ndarray
    valid: np.ndarray
    h0: torch.Tensor
    next_obs: np.ndarray
    next_state: np.ndarray | None
    boots: list[tuple[int, np.ndarray, np.ndarray, np.ndarray | None]]


class PPOCollector:
    """Steps ``env`` with actions sampled from ``actor`` (Gumbel-max through
    ``env.choose``). All environments start their episodes together (seeds from
    :func:`train_seeds`); one whose episode ended waits for the others (its steps are not
    ``valid``). ``sim_time``/``sim_cpu``: seconds inside the environment; ``act_time``: in
    the actor."""

    def __init__(
        self,
        env: BatchedEnv,
        actor: AgentNetwork,
        device: torch.device,
        run_seed: int,
        rng: np.random.Generator,
        central: bool,
    ) -> None:
        self.env, self.actor, self.device = env, actor, device
        self.run_seed, self.rng, self.central = run_seed, rng, central
        self.episodes_started = 0
        self.env_steps = 0
        self.sim_time = self.sim_cpu = self.act_time = 0.0
        self.returns: list[float] = []  # team return of each finished training episode
        self._start()

    def _start(self) -> None:
        env = self.env
        t0, c0 = time.perf_counter(), time.thread_time()
        env.reset(seed=train_seeds(self.run_seed, self.episodes_started, env.num_envs))
        self.sim_time += time.perf_counter() - t0
        self.sim_cpu += time.thread_time() - c0
        self.episodes_started += env.num_envs
        self.hidden = self.actor.init_hidden(env.num_envs, self.device)
        self.active = np.ones(env.num_envs, dtype=bool)
        self.first = np.ones(env.num_envs, dtype=bool)
        self.episode_return = np.zeros(env.num_envs, dtype=np.float64)

    def _observe(self) -> tuple[np.ndarray, np.ndarray | None]:
        t0, c0 = time.perf_counter(), time.thread_time()
        obs = self.env.observations()
        state = self.env.state() if self.central else None
        self.sim_time += time.perf_counter() - t0
        self.sim_cpu += time.thread_time() - c0
        return obs, state

    @torch.inference_mode()
    def collect(self, T: int) -> Rollout:
        """``T`` batched steps (``env_steps`` grows by the environments in an episode)."""
        env = self.env
        B, N, A = env.num_envs, env.n_agents, env.n_actions
        obs, state = self._observe()
        out: dict[str, Any] = {
            "obs": np.empty((T, *obs.shape), dtype=np.float32),
            "state": None if state is None else np.empty((T, *state.shape), dtype=np.float32),
            "action": np.empty((T, B, N), dtype=np.int64),
            "logp": np.empty((T, B, N), dtype=np.float32),
            "mask": np.empty((T, B, N, A), dtype=bool),
            "reward": np.empty((T, B, N), dtype=np.float32),
            "team": np.empty((T, B), dtype=np.float32),
            "end": np.zeros((T, B), dtype=bool),
            "terminated": np.zeros((T, B), dtype=bool),
            "first": np.empty((T, B), dtype=bool),
            "valid": np.empty((T, B), dtype=bool),
        }
        h0 = self.hidden.clone()
        boots: list[tuple[int, np.ndarray, np.ndarray, np.ndarray | None]] = []
        for t in range(T):
            t0 = time.perf_counter()
            x = torch.from_numpy(obs).to(self.device)
            logits_t, self.hidden = self.actor(x, self.hidden)
            logits = logits_t.float().cpu().numpy()
            scores = logits + gumbel(self.rng, logits.shape)
            t1, c1 = time.perf_counter(), time.thread_time()
            actions, masks = env.choose(scores)
            assert masks is not None  # choose returns the masks it applied
            result = env.step(actions)
            t2 = time.perf_counter()
            self.sim_cpu += time.thread_time() - c1
            self.act_time += t1 - t0
            self.sim_time += t2 - t1
            out["obs"][t] = obs
            if state is not None:
                out["state"][t] = state
            out["action"][t] = actions
            out["mask"][t] = masks
            out["logp"][t] = np_masked_log_prob(logits, masks, actions)
            out["reward"][t] = result.rewards
            out["team"][t] = result.global_reward
            out["first"][t] = self.first
            out["valid"][t] = self.active
            terminated = np.asarray(result.terminated, dtype=bool)
            ended = self.active & (terminated | np.asarray(result.truncated, dtype=bool))
            out["end"][t] = ended
            out["terminated"][t] = terminated & ended
            self.env_steps += int(self.active.sum())
            self.episode_return += np.where(self.active, result.global_reward, 0.0)
            self.first = np.zeros(B, dtype=bool)
            obs, state = self._observe()
            if ended.any():
                where = np.flatnonzero(ended)
                boots.append((t, where, obs[where], None if state is None else state[where]))
                self.returns.extend(self.episode_return[where].tolist())
            self.active &= ~ended
            if not self.active.any():
                self._start()
                obs, state = self._observe()
        return Rollout(**out, h0=h0, next_obs=obs, next_state=state, boots=boots)

    def state_dict(self) -> dict[str, Any]:
        """Everything to continue exactly (between iterations: no rollout in progress); the
        environments too where they can say their state as arrays (our warehouse)."""
        return {**collector_state(self), "first": self.first, "episode_return": self.episode_return}

    def load_state_dict(self, d: dict[str, Any]) -> bool:
        """Restore; False when the environments restart from fresh resets."""
        if not load_collector_state(self, d):
            return False
        self.first = np.asarray(d["first"])
        self.episode_return = np.asarray(d["episode_return"])
        return True


# ---------------------------------------------------------------------- the learner
class PPOLearner:
    """The shared actor (an :class:`AgentNetwork` whose outputs are logits), the shared
    critic (:class:`CriticNetwork`, heads: team and own return), one Adam over both, and
    the running return statistics of the value normalisation."""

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
        self.critic = build_critic(cfg, obs_shape, state_shape).to(self.device)
        self.params = list(self.agent.parameters()) + list(self.critic.parameters())
        self.optimizer = torch.optim.Adam(self.params, lr=cfg.lr, eps=cfg.adam_eps)
        self.value_stats = RunningMeanStd(2)
        self.rng = np.random.default_rng([cfg.seed, 3])  # minibatch order
        self.updates = 0
        # The heads trained: the team return (w_global > 0), each AGV's own (w_local > 0).
        self.heads = [h for h, w in ((TEAM, cfg.w_global), (LOCAL, cfg.w_local)) if w > 0]

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(x)).to(self.device)

    @torch.inference_mode()
    def values(self, obs: np.ndarray, state: np.ndarray | None, chunk: int = 4096) -> np.ndarray:
        """Denormalised values ``(M, N, 2)`` of ``obs (M, N, *obs)`` and ``state (M, ...)``."""
        out = []
        for lo in range(0, len(obs), chunk):
            s = None if state is None else self._tensor(state[lo : lo + chunk])
            out.append(self.critic(self._tensor(obs[lo : lo + chunk]), s).float().cpu().numpy())
        v = np.concatenate(out) if out else np.zeros((0, obs.shape[1], 2), dtype=np.float32)
        if self.cfg.value_norm:
            v = v * self.value_stats.std.astype(np.float32) + self.value_stats.mean.astype(
                np.float32
            )
        return v.astype(np.float32)

    def advantages(self, r: Rollout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(advantage (T, B, N), returns (T, B, N, 2), values (T, B, N, 2))`` of a rollout.

        Each head h gets its GAE ``A_h`` (team head: the team reward; own head: the AGV's
        reward); each is normalised over the rollout's valid steps, then
        ``A = w_global Â_team + w_local Â_own`` (docs/learners.md)."""
        cfg = self.cfg
        T, B = r.team.shape
        N = r.action.shape[2]
        flat_obs = r.obs.reshape(T * B, *r.obs.shape[2:])
        flat_state = None if r.state is None else r.state.reshape(T * B, *r.state.shape[2:])
        value = self.values(flat_obs, flat_state).reshape(T, B, N, 2)
        next_value = np.empty_like(value)
        next_value[:-1] = value[1:]
        next_value[-1] = self.values(r.next_obs, r.next_state)
        for t, envs, obs, state in r.boots:  # an ended episode bootstraps from its last obs
            next_value[t, envs] = self.values(obs, state)
        rewards = np.stack([np.broadcast_to(r.team[..., None], r.reward.shape), r.reward], -1)
        end = r.end[..., None, None].astype(np.float32)
        term = r.terminated[..., None, None].astype(np.float32)
        adv = gae(rewards, value, next_value, end, term, cfg.gamma, cfg.gae_lambda)
        valid = r.valid
        combined = np.zeros((T, B, N), dtype=np.float32)
        for h, w in ((TEAM, cfg.w_global), (LOCAL, cfg.w_local)):
            if w > 0:
                combined += w * _normalise(adv[..., h], valid)
        return _normalise(combined, valid), adv + value, value

    def update(self, r: Rollout) -> dict[str, float]:
        """The epochs of minibatch updates on one rollout; scalars for logging."""
        cfg = self.cfg
        adv, returns, _ = self.advantages(r)
        valid = r.valid
        if cfg.value_norm:
            self.value_stats.update(returns[valid].reshape(-1, 2))
            mean, std = self.value_stats.mean, self.value_stats.std
            targets = ((returns - mean) / std).astype(np.float32)
        else:
            targets = returns
        T, B = r.team.shape
        dev = self._tensor
        data = {
            "obs": dev(r.obs.swapaxes(0, 1)),  # (B, T, ...): minibatches slice environments
            "mask": dev(r.mask.swapaxes(0, 1)),
            "action": dev(r.action.swapaxes(0, 1)),
            "logp": dev(r.logp.swapaxes(0, 1)),
            "adv": dev(adv.swapaxes(0, 1)),
            "target": dev(targets.swapaxes(0, 1)),
            "valid": dev(valid.swapaxes(0, 1).astype(np.float32)),
            "first": dev(r.first.swapaxes(0, 1)),
        }
        if r.state is not None:
            data["state"] = dev(r.state.swapaxes(0, 1))
        h0 = r.h0.to(self.device)
        sums: dict[str, float] = {}
        n = 0
        for _ in range(cfg.ppo_epochs):
            for envs in np.array_split(self.rng.permutation(B), cfg.minibatches):
                idx = torch.from_numpy(envs).to(self.device)
                mb = {k: v.index_select(0, idx) for k, v in data.items()}
                stats = self._step(mb, h0.index_select(0, idx))
                for k, v in stats.items():
                    sums[k] = sums.get(k, 0.0) + v
                n += 1
        self.updates += 1
        out = {k: v / max(n, 1) for k, v in sums.items()}
        out["value_mean_team"] = float(self.value_stats.mean[TEAM])
        out["value_mean_local"] = float(self.value_stats.mean[LOCAL])
        return out

    def losses(self, mb: dict[str, torch.Tensor], h0: torch.Tensor) -> dict[str, torch.Tensor]:
        """The PPO loss terms of a minibatch of environments ``(b, T, ...)``."""
        cfg = self.cfg
        logits, _ = self.agent.unroll(mb["obs"], h0, mb["first"] if self.agent.recurrent else None)
        logp_all = masked_log_probs(logits, mb["mask"])
        logp = logp_all.gather(-1, mb["action"].unsqueeze(-1)).squeeze(-1)  # (b, T, N)
        w = mb["valid"][..., None].expand_as(logp)
        n = w.sum().clamp(min=1.0)
        ratio = torch.exp(logp - mb["logp"])
        a = mb["adv"]
        surrogate = torch.minimum(ratio * a, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * a)
        policy = -(surrogate * w).sum() / n
        entropy = (masked_entropy(logp_all, mb["mask"]) * w).sum() / n
        v = self.critic(mb["obs"], mb.get("state"))  # (b, T, N, 2), normalised
        sq = (v - mb["target"]) ** 2
        value = sum(((sq[..., h] * w).sum() / n for h in self.heads), w.new_zeros(()))
        loss = policy + cfg.value_coef * value - cfg.entropy_coef * entropy
        with torch.no_grad():
            log_ratio = logp - mb["logp"]
            kl = (((ratio - 1) - log_ratio) * w).sum() / n
            clipped = (((ratio - 1).abs() > cfg.clip).float() * w).sum() / n
        return {
            "loss": loss,
            "loss_policy": policy,
            "loss_value": value,
            "entropy": entropy,
            "approx_kl": kl,
            "clip_fraction": clipped,
        }

    def _step(self, mb: dict[str, torch.Tensor], h0: torch.Tensor) -> dict[str, float]:
        out = self.losses(mb, h0)
        self.optimizer.zero_grad(set_to_none=True)
        out["loss"].backward()
        if self.cfg.grad_clip > 0:
            norm = torch.nn.utils.clip_grad_norm_(self.params, self.cfg.grad_clip)
        else:
            grads = [p.grad.pow(2).sum() for p in self.params if p.grad is not None]
            norm = torch.sqrt(torch.stack(grads).sum())
        self.optimizer.step()
        stats = {k: float(v.detach()) for k, v in out.items()}
        stats["grad_norm"] = float(norm)
        return stats

    def state_dict(self) -> dict[str, Any]:
        return {
            "agent": self.agent.state_dict(),
            "critic": self.critic.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "value_stats": self.value_stats.state_dict(),
            "rng": self.rng.bit_generator.state,
            "updates": self.updates,
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.agent.load_state_dict(d["agent"])
        self.critic.load_state_dict(d["critic"])
        self.optimizer.load_state_dict(d["optimizer"])
        self.value_stats.load_state_dict(d["value_stats"])
        self.rng.bit_generator.state = d["rng"]
        self.updates = int(d["updates"])


def _normalise(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``x (T, B, ...)`` minus its mean, over its std, both over the valid steps."""
    sel = x[valid]
    if sel.size == 0:
        return np.zeros_like(x)
    return ((x - sel.mean()) / (sel.std() + 1e-8)).astype(np.float32)


def build_critic(
    cfg: TrainConfig, obs_shape: tuple[int, ...], state_shape: tuple[int, ...]
) -> CriticNetwork:
    return CriticNetwork(
        obs_shape,
        state_shape if cfg.central_critic else None,
        channels=cfg.obs_channels,
        obs_hidden=cfg.obs_hidden,
        state_channels=cfg.state_channels,
        state_embed=cfg.state_embed,
        hidden=cfg.critic_hidden,
        stride=cfg.obs_stride,
        state_pool=cfg.state_pool,
    )


# ---------------------------------------------------------------------- the family
class PPOFamily:
    """Learner and collector of one PPO run (see :class:`agvmarl.learn.trainer.Family`)."""

    memory_advice = (
        "lower num_envs, rollout_steps, eval_episodes x eval_batch, the network widths or "
        "raise minibatches"
    )
    learner_class: type[PPOLearner] = PPOLearner  # a subclass may add loss terms (learn/bc.py)

    def __init__(
        self, cfg: TrainConfig, env: BatchedEnv, device: torch.device, timers: Timers
    ) -> None:
        self.cfg, self.env, self.device, self.timers = cfg, env, device, timers
        self.learner = self.learner_class(
            cfg, tuple(env.obs_shape), tuple(env.state_shape), env.n_agents, env.n_actions, device
        )
        self.collector = PPOCollector(
            env,
            self.learner.agent,
            device,
            cfg.seed,
            np.random.default_rng([cfg.seed, 2]),
            cfg.central_critic,
        )

    @staticmethod
    def memory_estimate(cfg: TrainConfig, spec: EnvSpec, env: BatchedEnv) -> dict[str, int]:
        """About the bytes of a PPO run's parts (rough: for refusing what cannot fit)."""
        N, A = env.n_agents, env.n_actions
        obs = int(np.prod(env.obs_shape)) * 4
        state = int(np.prod(env.state_shape)) * 4 if cfg.central_critic else 0
        T, B = cfg.rollout_steps, cfg.num_envs
        per_step = B * (N * (obs + A + 8 * 4) + state)
        mb = -(-B // cfg.minibatches)
        width = cfg.obs_hidden + cfg.rnn_hidden + cfg.head_hidden + 2 * cfg.critic_hidden
        parts = {
            # The rollout, once as arrays and once as tensors.
            "rollout": 2 * T * per_step,
            # Activations of a minibatch, kept for the backward pass, with gradients.
            "minibatch": 3 * 4 * T * mb * N * (2 * obs // 4 + width + A),
        }
        if spec.memory is not None:
            parts["environments"] = spec.memory(B)
            parts["evaluation environments"] = spec.memory(cfg.eval_batch * cfg.eval_episodes)
        return parts

    @property
    def agent(self) -> torch.nn.Module:
        """The actor: what evaluations play and ``model.pt`` keeps."""
        return self.learner.agent

    @property
    def optimizer(self) -> torch.optim.Optimizer:
        return self.learner.optimizer

    def budget(self) -> Budget:
        c = self.cfg
        return Budget(
            c.total_env_steps, c.eval_every_env_steps, c.checkpoint_every_env_steps, "env steps"
        )

    def clock(self, step: int) -> int:
        """Progress in the budget's unit: environment steps."""
        return self.collector.env_steps

    def train_step(self) -> dict[str, float]:
        """One iteration: a rollout of every environment, then its epochs of updates."""
        rollout = self.collector.collect(self.cfg.rollout_steps)
        t0, c0 = time.perf_counter(), time.thread_time()
        stats = self.learner.update(rollout)
        self.timers.update += time.perf_counter() - t0
        self.timers.update_cpu += time.thread_time() - c0
        return stats

    def waiting_text(self) -> str:
        return ""

    def bar_text(self) -> str:
        return f"{self.collector.env_steps:,} env steps"

    def close(self) -> None:
        return None

    def status(self) -> dict[str, Any]:
        return {"iterations": self.learner.updates}

    def log(self, writer: Any, step: int) -> None:
        returns = self.collector.returns
        if returns:
            writer.add_scalar("train/episode_return", returns[-1], step)
        writer.add_scalar("train/env_steps", self.collector.env_steps, step)

    def modules(self) -> dict[str, torch.nn.Module | None]:
        return {"actor": self.learner.agent, "critic": self.learner.critic}

    def model_state(self) -> dict[str, Any]:
        return {"mixer": None, "critic": self.learner.critic.state_dict()}

    def before_checkpoint(self) -> None:
        return None

    def state_dict(self) -> dict[str, Any]:
        return {"learner": self.learner.state_dict(), "collector": self.collector.state_dict()}

    def load_state_dict(self, d: dict[str, Any]) -> bool:
        self.learner.load_state_dict(d["learner"])
        return self.collector.load_state_dict(d["collector"])
