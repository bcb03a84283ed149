"""A trained agent network as a :class:`agvmarl.sim.episodes.Policy` (:class:`LearnedPolicy`)
or as a policy over PettingZoo dicts (:class:`DictPolicy`), and loading it from a learner's
run directory."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agvmarl import rundir
from agvmarl.config import from_mapping
from agvmarl.errors import CheckpointError, ConfigError
from agvmarl.learn import checkpoint as ckpt
from agvmarl.learn.config import TrainConfig
from agvmarl.learn.learner import build_agent
from agvmarl.learn.networks import AgentNetwork
from agvmarl.learn.rollout import greedy_q
from agvmarl.sim.episodes import policy_uniform

# A greedy evaluation episode that has not ended after this many steps is cut there (an
# environment that never ends its episodes must not hang a run).
EVAL_MAX_STEPS = 1_000_000


class LearnedPolicy:
    """Greedy Q-values of a shared agent network; the environment picks the actions with
    ``env.choose`` (the warehouse's sequential mask). One GRU state per (env, agent),
    zeroed in :meth:`reset`.

    ``agent`` may be a list of K networks (e.g. snapshots taken at several training steps):
    network k then controls the k-th of K equal slices of the environments, so K
    evaluations share one batched simulation. Each network sees only its own slice and the
    environments are independent, so the results equal K separate evaluations.
    ``net_time`` and ``net_cpu`` accumulate the wall and CPU seconds spent in the networks.

    ``unstick_after``: an agent that has come no closer to its target for this many steps
    (the env's ``stalled_steps()``: standing still or going back and forth) takes a sample
    of ``softmax(scores)`` instead of the argmax; a deterministic policy can otherwise stay
    in a gridlock or a livelock to the end of the episode. The
    Gumbel noise is counter-based (:func:`~agvmarl.sim.episodes.policy_uniform` of ``seed``
    and each environment's seed, episode and step), so environment b's episode does not
    depend on the batch it plays in. 0 (the default) keeps every decision greedy.

    ``threads``: torch's intra-op threads while it plays, set at each :meth:`reset` (None
    leaves torch's setting alone). A run's policy gets the run's ``threads`` (default 1):
    with torch's default of one thread per core, the transfer table's evaluations were 14x
    slower on a busy machine (BENCHMARKS.md, "Transfer table: torch threads").
    """

    def __init__(
        self,
        agent: AgentNetwork | Sequence[AgentNetwork],
        name: str = "learned",
        device: str | torch.device = "cpu",
        threads: int | None = None,
        unstick_after: int = 0,
        seed: int = 0,
    ) -> None:
        if (
            isinstance(unstick_after, bool)
            or not isinstance(unstick_after, int | np.integer)
            or unstick_after < 0
        ):
            raise ConfigError(f"unstick_after must be an integer >= 0, got {unstick_after!r}")
        self.unstick_after = int(unstick_after)
        self.seed = seed
        self.agents = [a.eval() for a in ([agent] if isinstance(agent, AgentNetwork) else agent)]
        self.agent = self.agents[0]
        self.name = name
        self.device = torch.device(device)
        self.threads = threads
        self.hidden: list[torch.Tensor] | None = None  # one GRU state per network
        self._batch: tuple[int, int] | None = None  # (environments, agents) of the state
        self.net_time = 0.0
        self.net_cpu = 0.0

    def reset(self, env: Any) -> None:
        if tuple(env.obs_shape) != self.agent.obs_shape:  # e.g. another env.view_size
            raise ConfigError(
                f"{self.name} was trained on observations of shape {self.agent.obs_shape}; "
                f"this environment gives {tuple(env.obs_shape)} (keep its view_size)"
            )
        if env.num_envs % len(self.agents):
            raise ValueError(
                f"{env.num_envs} environments do not split evenly over {len(self.agents)} networks"
            )
        if self.unstick_after and not (
            callable(getattr(env, "stalled_steps", None))
            and all(hasattr(env, name) for name in ("seeds", "episode", "t"))
        ):
            raise ConfigError(
                f"unstick_after={self.unstick_after} needs an environment that reports how "
                "long each agent has made no progress (stalled_steps()) and counts its seeds, "
                f"episodes and steps (seeds, episode, t); {type(env).__name__} does not "
                "(set eval_unstick_after=0)"
            )
        if self.threads is not None and torch.get_num_threads() != self.threads:
            torch.set_num_threads(self.threads)
        per = env.num_envs // len(self.agents)
        # The env's own agent count: a network trained on one layout may drive another.
        self.hidden = [a.init_hidden(per, self.device, env.n_agents) for a in self.agents]
        self._batch = (env.num_envs, env.n_agents)

    def q_values(self, env: Any) -> np.ndarray:
        """``(B, N, A)`` Q-values for the current observations (advances the GRU state)."""
        if self.hidden is None or self._batch != (env.num_envs, env.n_agents):
            self.reset(env)
        assert self.hidden is not None  # reset() sets it
        obs = env.observations()
        t0, c0 = time.perf_counter(), time.thread_time()
        if len(self.agents) == 1:
            q, self.hidden[0] = greedy_q(self.agent, obs, self.hidden[0], self.device)
        else:
            per = env.num_envs // len(self.agents)
            q = np.empty((env.num_envs, env.n_agents, env.n_actions), dtype=np.float32)
            for k, a in enumerate(self.agents):
                part = slice(k * per, (k + 1) * per)
                q[part], self.hidden[k] = greedy_q(a, obs[part], self.hidden[k], self.device)
        self.net_time += time.perf_counter() - t0
        self.net_cpu += time.thread_time() - c0
        return q

    def act(self, env: Any) -> tuple[np.ndarray, None]:
        scores = self.q_values(env)
        if self.unstick_after:
            stuck = np.asarray(env.stalled_steps()) >= self.unstick_after  # (B, N)
            if stuck.any():
                u = policy_uniform(env, self.seed, "unstick", scores.shape[1:])  # (B, N, A)
                noise = -np.log(-np.log(np.maximum(u, 1e-300)))  # Gumbel(0, 1)
                scores = np.where(stuck[..., None], scores + noise.astype(scores.dtype), scores)
        actions, _ = env.choose(scores)
        return actions, None


def load_model(
    run_dir: str | Path, device: str | torch.device = "cpu"
) -> tuple[TrainConfig, AgentNetwork, dict[str, Any]]:
    """``(config, agent network, checkpoint dict)`` of a run's ``checkpoints/model.pt``."""
    run_dir = Path(run_dir)
    path = rundir.files(run_dir).model
    if not path.is_file():
        _explain_missing_model(run_dir)
    d = ckpt.load(path, device)
    try:
        cfg = from_mapping(TrainConfig, d["config"])
        shapes = d["shapes"]
        agent = build_agent(
            cfg, tuple(shapes["obs_shape"]), int(shapes["n_agents"]), int(shapes["n_actions"])
        )
        weights = d["agent"]
    except KeyError as exc:
        raise CheckpointError(f"{path}: incomplete model checkpoint (no {exc} entry)") from None
    except (TypeError, ValueError) as exc:  # ConfigError is a ValueError
        raise CheckpointError(f"{path}: unusable model checkpoint ({exc})") from None
    ckpt.load_into(agent, weights, path, "agent network")
    return cfg, agent.to(device).eval(), d


def _explain_missing_model(run_dir: Path) -> None:
    """A CheckpointError saying why ``run_dir`` has no model to load, where that is known."""
    if not run_dir.is_dir():
        raise CheckpointError(f"{run_dir}: no such run directory")
    paths = rundir.files(run_dir)
    if paths.config.is_file() and "planner" in rundir.read_config(run_dir):
        raise CheckpointError(
            f"{run_dir}: a planner run; planners are not trained, nothing to load"
        )
    if not paths.checkpoints.is_dir():
        raise CheckpointError(
            f"{run_dir}: no checkpoints/ here (not a learner run, or a collected copy that "
            f"keeps only {', '.join(rundir.KEPT_FILES)})"
        )


def load_learned_policy(run_dir: str | Path, device: str = "cpu") -> LearnedPolicy:
    """The greedy policy of a learner's run directory (for heat maps, replays, evaluation),
    playing with the run's torch ``threads``. Any run directory, learner or planner:
    :func:`agvmarl.experiments.sources.load_policy`."""
    cfg, agent, _ = load_model(run_dir, device)
    return LearnedPolicy(
        agent,
        name=cfg.algo,
        device=device,
        threads=cfg.torch_threads(),
        unstick_after=cfg.eval_unstick_after,
    )


class DictPolicy:
    """A trained agent network for your own PettingZoo loop: observation dicts in, action
    dicts out, greedy, one GRU state per agent.

    ``policy``: a learner's run directory or a :class:`LearnedPolicy` (its first network).
    Each :meth:`act` advances the state of the agents it is given; :meth:`reset` (call it
    at every ``env.reset()``) zeroes them all. Example with our warehouse::

        env = agvmarl.parallel_env(layout="small")
        policy = DictPolicy("runs/qmix-local")
        observations, infos = env.reset(seed=0)
        policy.reset()
        while env.agents:
            actions = policy.act(observations)
            observations, rewards, terminations, truncations, infos = env.step(actions)

    An observation is an array of the network's ``obs_shape`` or a dict with it under
    ``"observation"`` (and, if ``action_masks`` is not given, the agent's ``"action_mask"``).
    Agents act independently: each takes its best action under its own mask (the warehouse's
    parallel env then executes the joint action in its commit order, turning an action that
    has become invalid into STOP). A network trained with ``agent_id`` tells agents apart by
    position: the agents of the first :meth:`act` after :meth:`reset`, in their order, must
    be all of its ``n_agents``.
    """

    def __init__(self, policy: LearnedPolicy | str | Path, device: str = "cpu") -> None:
        if not isinstance(policy, LearnedPolicy):
            policy = load_learned_policy(policy, device)
        self.agent = policy.agent
        self.device = policy.device
        self.name = policy.name
        self.agents: list[str] = []  # in the network's order (its one-hot ids, if any)
        self.hidden: torch.Tensor | None = None  # (1, len(agents), rnn_hidden)

    def reset(self) -> None:
        """Forget every agent's GRU state: the next :meth:`act` starts an episode."""
        self.agents, self.hidden = [], None

    def _track(self, names: Sequence[str]) -> None:
        """Give each agent not seen since :meth:`reset` a zero GRU state."""
        new = [a for a in names if a not in self.agents]
        if not new:
            return
        if self.agent.agent_id and (self.agents or len(new) != self.agent.n_agents):
            raise ConfigError(
                f"{self.name} was trained with agent_id on {self.agent.n_agents} agents: the "
                f"first act() after reset() must give all of them, got {len(new)} new ones"
            )
        zeros = self.agent.init_hidden(1, self.device, len(self.agents) + len(new))
        if self.hidden is not None:
            zeros[:, : len(self.agents)] = self.hidden
        self.agents += new
        self.hidden = zeros

    def q_values(self, observations: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """``{agent: (n_actions,) Q-values}`` for ``observations`` (advances the GRU state
        of those agents only)."""
        names = list(observations)
        self._track(names)
        assert self.hidden is not None  # _track set it
        obs = np.zeros((1, len(self.agents), *self.agent.obs_shape), dtype=np.float32)
        index = {a: i for i, a in enumerate(self.agents)}
        for name in names:
            o = observations[name]
            value = np.asarray(o["observation"] if isinstance(o, Mapping) else o)
            if value.shape != self.agent.obs_shape:
                raise ConfigError(
                    f"{name}: observation of shape {value.shape}; {self.name} was trained on "
                    f"{self.agent.obs_shape}"
                )
            obs[0, index[name]] = value
        q, hidden = greedy_q(self.agent, obs, self.hidden, self.device)
        # Agents not acting now keep their state (the others' inputs were placeholders).
        acting = torch.zeros(len(self.agents), dtype=torch.bool, device=hidden.device)
        acting[[index[a] for a in names]] = True
        self.hidden = torch.where(acting[None, :, None], hidden, self.hidden)
        return {name: q[0, index[name]] for name in names}

    def act(
        self,
        observations: Mapping[str, Any],
        action_masks: Mapping[str, Any] | None = None,
    ) -> dict[str, int]:
        """``{agent: action}``: each agent's best action under its mask (``action_masks``,
        else the ``"action_mask"`` of its observation dict, else every action)."""
        out = {}
        for name, q in self.q_values(observations).items():
            mask = _mask_of(name, observations[name], action_masks, q.size)
            if not mask.any():
                raise ValueError(f"{name}: its action mask allows no action")
            out[name] = int(np.argmax(np.where(mask, q, -np.inf)))
        return out


def _mask_of(
    name: str, observation: Any, action_masks: Mapping[str, Any] | None, n_actions: int
) -> np.ndarray:
    """An agent's ``(n_actions,)`` bool mask (see :meth:`DictPolicy.act`)."""
    if action_masks is not None:
        mask = action_masks[name]
    elif isinstance(observation, Mapping) and "action_mask" in observation:
        mask = observation["action_mask"]
    else:
        return np.ones(n_actions, dtype=bool)
    mask = np.asarray(mask).astype(bool)
    if mask.shape != (n_actions,):
        raise ValueError(f"{name}: action mask of shape {mask.shape}, expected ({n_actions},)")
    return mask
