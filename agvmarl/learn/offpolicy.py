"""The off-policy Q family (IQL, VDN, QMIX, the paper's QMIX + local loss): replay buffer,
ε-greedy collection and one TD update per training step.

One training step: collect ``rollout_steps`` batched ε-greedy steps in ``num_envs``
environments, store finished episodes, then (once ``learning_starts`` episodes are stored)
one gradient update on ``batch_size`` sampled chunks. Its budgets count training steps
(``total_steps``, ``eval_every``, ``checkpoint_every``). The run's lifecycle (run directory,
evaluations, checkpoints, signals) is :class:`agvmarl.learn.trainer.Trainer`'s.
"""

from __future__ import annotations

import dataclasses
import time
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np
import torch

from agvmarl.learn.buffer import Chunks, EpisodeBuffer, chunk_bytes, episode_step_bytes
from agvmarl.learn.config import TrainConfig
from agvmarl.learn.envs import BatchedEnv, EnvSpec
from agvmarl.learn.family import Budget, Timers
from agvmarl.learn.learner import Learner, build_agent, build_mixer
from agvmarl.learn.rollout import Collector


def epsilon_at(cfg: TrainConfig, env_steps: int) -> float:
    """Linear decay from ``epsilon_start`` to ``epsilon_end`` over ``epsilon_anneal_steps``."""
    if cfg.epsilon_anneal_steps <= 0:
        return cfg.epsilon_end
    frac = min(1.0, env_steps / cfg.epsilon_anneal_steps)
    return cfg.epsilon_start + frac * (cfg.epsilon_end - cfg.epsilon_start)


def episode_steps(env: Any) -> int:
    """Steps of an episode of ``env``: our warehouse's ``max_steps``; 500 where unknown."""
    return int(getattr(getattr(env, "config", None), "max_steps", 0) or 500)


def memory_estimate(cfg: TrainConfig, spec: EnvSpec, env: BatchedEnv) -> dict[str, int]:
    """About the bytes of a Q run's parts, by name, from its config and its environment's
    sizes, before the networks, replay buffer and evaluation batches are built (the
    training environments ``env`` are counted though already built). Rough where noted:
    it is for refusing what cannot fit, not a bound."""
    N, A = env.n_agents, env.n_actions
    obs_shape, state_shape = tuple(env.obs_shape), tuple(env.state_shape)
    T = episode_steps(env)
    L = cfg.chunk_len or T
    # Parameter counts from networks built on the meta device (which allocates nothing and
    # leaves the random generators alone; forked all the same).
    with torch.random.fork_rng(devices=[]), torch.device("meta"):
        agent = build_agent(cfg, obs_shape, N, A)
        mixer = build_mixer(cfg, N, state_shape)
    p_agent = sum(p.numel() for p in agent.parameters())
    p_mixer = sum(p.numel() for p in mixer.parameters()) if mixer is not None else 0
    W = cfg.burn_in + L + 1
    # Rough: per (sequence step, agent) the encoder's input and feature maps, its output,
    # the GRU's gates and state and the head; kept for the backward pass, with gradients.
    per_item = 2 * int(np.prod(obs_shape)) + cfg.obs_hidden + 4 * cfg.rnn_hidden
    per_item += cfg.head_hidden + A
    E = cfg.eval_batch * cfg.eval_episodes
    batch = chunk_bytes(cfg.batch_size, L, cfg.burn_in, N, A, obs_shape, state_shape)
    parts = {
        "replay buffer": EpisodeBuffer.estimate_bytes(
            cfg.buffer_size, N, A, obs_shape, state_shape, T + 1, cfg.replay_compression
        ),
        # Weights, target copies, gradients and Adam's two moments; the agent network's
        # snapshots awaiting evaluation.
        "networks": 4 * (5 * (p_agent + p_mixer) + cfg.eval_batch * p_agent),
        # The batch, a prefetched one and the batch as tensors; the activations.
        "training batch": 3 * batch + 3 * 4 * cfg.batch_size * W * N * per_item,
        # The steps of the episodes being collected, and once more when they are stacked.
        "collected episodes": 2
        * cfg.num_envs
        * (T + 1)
        * episode_step_bytes(N, A, obs_shape, state_shape),
    }
    if spec.memory is not None:
        parts["environments"] = spec.memory(cfg.num_envs)
        parts["evaluation environments"] = spec.memory(E)
    return parts


class QFamily:
    """Learner, replay buffer and ε-greedy collector of one Q run.

    Args:
        cfg: the run's config; env: its training environments (built); device: the
            networks'; timers: the run's :class:`~agvmarl.learn.trainer.Timers` (this adds
            sampling, update and storage seconds to them).
    """

    # What the trainer's memory check advises lowering.
    memory_advice = (
        "lower buffer_size, batch_size, chunk_len, num_envs, eval_episodes x eval_batch, "
        "the network widths or env.max_steps"
    )
    memory_estimate = staticmethod(memory_estimate)

    def __init__(
        self, cfg: TrainConfig, env: BatchedEnv, device: torch.device, timers: Timers
    ) -> None:
        self.cfg, self.env, self.device, self.timers = cfg, env, device, timers
        self.learner = Learner(
            cfg, tuple(env.obs_shape), tuple(env.state_shape), env.n_agents, env.n_actions, device
        )
        self.buffer = EpisodeBuffer(
            cfg.buffer_size,
            env.n_agents,
            env.n_actions,
            env.obs_shape,
            env.state_shape,
            block=cfg.replay_block,
            compression=cfg.replay_compression,
            float_bits=cfg.replay_float_bits,
        )
        self.sample_rng = np.random.default_rng([cfg.seed, 1])
        self.collector = Collector(
            env, self.learner.agent, device, cfg.seed, np.random.default_rng([cfg.seed, 2])
        )
        self._pool: ThreadPoolExecutor | None = None
        self._future: Future[Chunks] | None = None
        self._ready: Chunks | None = None  # a prefetched batch not yet trained on
        self.epsilon = epsilon_at(cfg, 0)

    @property
    def agent(self) -> torch.nn.Module:
        """The network evaluations play and ``model.pt`` keeps."""
        return self.learner.agent

    @property
    def optimizer(self) -> torch.optim.Optimizer:
        return self.learner.optimizer

    @property
    def chunk_len(self) -> int:
        return self.cfg.chunk_len or episode_steps(self.env)

    def budget(self) -> Budget:
        c = self.cfg
        return Budget(c.total_steps, c.eval_every, c.checkpoint_every, "training steps")

    def clock(self, step: int) -> int:
        """Progress in the budget's unit: training steps."""
        return step

    # ------------------------------------------------------------------ a training step
    def train_step(self) -> dict[str, float] | None:
        """Collect, store, and (once the buffer holds enough) one update: its scalars;
        None while the buffer fills (no training step was made)."""
        cfg = self.cfg
        self.epsilon = epsilon_at(cfg, self.collector.env_steps)
        done = self.collector.collect(cfg.rollout_steps, self.epsilon)
        if done:
            t0 = time.perf_counter()
            self._join_prefetch()  # the sampler must not read while we add
            for episodes in done:
                self.buffer.add(episodes)
            self.timers.store += time.perf_counter() - t0
        if len(self.buffer) < max(cfg.learning_starts, 1):
            return None
        t0 = time.perf_counter()
        batch = self._next_batch()
        t1, c1 = time.perf_counter(), time.thread_time()
        stats = self.learner.update(batch)
        t2 = time.perf_counter()
        self.timers.update_cpu += time.thread_time() - c1
        self.timers.sample += t1 - t0
        self.timers.update += t2 - t1
        return stats

    def waiting_text(self) -> str:
        return f"filling the replay buffer ({len(self.buffer)}/{self.cfg.learning_starts} episodes)"

    def bar_text(self) -> str:
        return f"ε {self.epsilon:.2f}"

    # ------------------------------------------------------------------ sampling
    def _sample(self) -> Chunks:
        cfg = self.cfg
        return self.buffer.sample(cfg.batch_size, self.chunk_len, cfg.burn_in, self.sample_rng)

    def _join_prefetch(self) -> None:
        if self._future is not None:
            self._ready = self._future.result()
            self._future = None

    def _next_batch(self) -> Chunks:
        """The batch of this training step. With ``prefetch``, the next one is sampled in a
        worker thread while this one trains (zlib and NumPy release the GIL); it is drawn
        from the buffer as it is now, so results stay deterministic."""
        self._join_prefetch()
        batch, self._ready = self._ready, None
        if batch is None:
            batch = self._sample()
        if self.cfg.prefetch:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sample")
            self._future = self._pool.submit(self._sample)
        return batch

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    # ------------------------------------------------------------------ logging
    def status(self) -> dict[str, Any]:
        """The family's entries of ``status.json``."""
        return {
            "episodes_stored": len(self.buffer),
            "replay_bytes": self.buffer.nbytes,
            "replay_bytes_per_episode": round(self.buffer.nbytes / max(len(self.buffer), 1)),
        }

    def log(self, writer: Any, step: int) -> None:
        """The family's TensorBoard scalars at training step ``step``."""
        writer.add_scalar("train/epsilon", self.epsilon, step)
        writer.add_scalar("replay/episodes", len(self.buffer), step)
        writer.add_scalar(
            "replay/bytes_per_episode", self.buffer.nbytes / max(len(self.buffer), 1), step
        )

    # ------------------------------------------------------------------ checkpoints
    def modules(self) -> dict[str, torch.nn.Module | None]:
        """Every network, by the name a divergence message gives it."""
        learner = self.learner
        return {
            "agent": learner.agent,
            "mixer": learner.mixer,
            "target agent": learner.target_agent,
            "target mixer": learner.target_mixer,
        }

    def model_state(self) -> dict[str, Any]:
        """``model.pt``'s entries beside the agent network."""
        mixer = self.learner.mixer
        return {"mixer": mixer.state_dict() if mixer is not None else None}

    def before_checkpoint(self) -> None:
        self._join_prefetch()  # a checkpoint may hold the batch of the next training step

    def state_dict(self) -> dict[str, Any]:
        """``last.pt``'s entries of this family."""
        return {
            "learner": self.learner.state_dict(),
            "buffer": self.buffer.state_dict(),
            "collector": self.collector.state_dict(),
            "sample_rng": self.sample_rng.bit_generator.state,
            "prefetched": dataclasses.asdict(self._ready) if self._ready else None,
        }

    def load_state_dict(self, d: dict[str, Any]) -> bool:
        """Restore from ``last.pt``; False if the environments restart from fresh resets."""
        self.learner.load_state_dict(d["learner"])
        self.buffer.load_state_dict(d["buffer"])
        exact = self.collector.load_state_dict(d["collector"])
        self.sample_rng.bit_generator.state = d["sample_rng"]
        if d.get("prefetched") is not None:
            self._ready = Chunks(**d["prefetched"])
        return exact
