"""The learners' typed configuration, presets and how a run's config is resolved.

A run's configuration is one flat :class:`TrainConfig` (plus ``env``, a mapping of warehouse
options); every field carries its one-line doc (``agvmarl train --help`` lists them all). It
is resolved, later sources winning, from::

    defaults (SPEC §8)  <-  algorithm preset (--algo)  <-  run preset (--preset)  <-  --set

Presets are YAML data in ``agvmarl/presets/``: an *algorithm* preset holds the keys that make
an algorithm (``mixer``, ``w_global``, ``w_local``); a *run* preset (``quick``, ``paper``)
holds budgets and hyperparameters. They are read once into the registries :data:`ALGOS` and
:data:`RUN_PRESETS`. The same keys work in ``--set key=value``, in the ``config`` mapping of
:func:`agvmarl.learn.api.train` and in a run's ``config.yaml``.
"""

from __future__ import annotations

import dataclasses
import os
import re
from dataclasses import dataclass
from importlib import resources
from typing import Any

import yaml

from agvmarl.config import from_mapping, merge, nest, opt
from agvmarl.errors import ConfigError
from agvmarl.limits import MAX_EPISODES, check_at_most
from agvmarl.rundir import MAX_RUN_SEED

# The keys that make an algorithm. A preset file setting ``family`` or ``mixer`` is an
# algorithm preset (it may also set its family's hyperparameters: a PPO preset sets
# num_envs, lr, ...); any other preset file is a run preset.
ALGO_KEYS = frozenset({"family", "mixer", "w_global", "w_local", "central_critic"})
ALGO_MARKERS = frozenset({"family", "mixer"})
# The on-policy families (agvmarl.learn.families.FAMILIES): PPO's keys apply to them.
PPO_FAMILIES = ("ppo", "bc-ppo")


@dataclass(frozen=True)
class TrainConfig:
    """Everything a learner run depends on. Defaults follow SPEC §8 where it fixes them.

    Budgets of the Q-learners (``family: q``) are counted in *training steps* (one gradient
    update each, SPEC §8): ``total_steps``, ``eval_every``, ``checkpoint_every``. Those of
    the PPO learners (``family: ppo``) in *environment steps* (one step of one warehouse):
    ``total_env_steps``, ``eval_every_env_steps``, ``checkpoint_every_env_steps``.
    """

    # --- what is trained where
    algo: str = opt("qmix-local", "algorithm preset (--algo); labels the run")
    layout: str = opt("small", "built-in layout name or layout file (--layout)")
    seed: int = opt(0, "run seed (networks, exploration, episodes): 0 … 2**31-1")
    device: str = opt("cpu", "torch device of networks and batches: cpu, cuda, cuda:N, mps")
    # One is the default: these networks are small, and on a busy machine two spin-waiting
    # threads were up to 10x slower than one.
    threads: int = opt(1, "torch intra-op threads; 0: min(2, CPUs)")
    env: dict[str, Any] = opt({}, "warehouse options (WarehouseConfig), --set env.KEY=VALUE")

    # --- algorithm (SPEC §8 table)
    family: str = opt(
        "q", "learner family: q (replay, TD losses), ppo (on-policy actor-critic), bc-ppo"
    )
    mixer: str = opt("qmix", "forms Q_tot from the agents' Q (agvmarl.learn.mixers.MIXERS)")
    w_global: float = opt(
        1.0, "q: weight of the global TD loss of Q_tot; ppo: of the team advantage"
    )
    w_local: float = opt(
        1.0, "q: weight of the agents' local TD losses; ppo: of each AGV's own advantage"
    )
    central_critic: bool = opt(False, "ppo: the critic also sees the global state (MAPPO)")
    gamma: float = opt(0.99, "discount factor")
    double_q: bool = opt(True, "the online network picks the next action, the target values it")

    # --- networks
    obs_channels: list[int] = opt([16], "conv layers of the observation encoder, 3x3")
    obs_stride: int = opt(2, "stride of the observation convolutions")
    obs_hidden: int = opt(64, "width of the MLP after the observation encoder")
    rnn: bool = opt(True, "recurrent agent network (a GRU); false: a feed-forward layer")
    rnn_hidden: int = opt(64, "width of the GRU (or of the feed-forward layer replacing it)")
    head_hidden: int = opt(64, "width of the MLP after the GRU")
    agent_id: bool = opt(False, "append a one-hot agent id to the encoded observation")
    state_channels: list[int] = opt([8, 16], "conv layers of the state encoder, 3x3, stride 2")
    state_embed: int = opt(64, "state encoding fed to the hypernetworks")
    state_pool: int = opt(0, "state encoder: average its last map to at most this side; 0: off")
    mixing_embed: int = opt(32, "width of the QMIX mixing layer")
    hypernet_hidden: int = opt(64, "hidden layer of the hypernetworks (0: linear hypernets)")

    # --- optimisation
    lr: float = opt(5e-4, "Adam learning rate")
    adam_eps: float = opt(1e-5, "Adam epsilon")
    grad_clip: float = opt(10.0, "max global gradient norm; 0 disables clipping")
    batch_size: int = opt(32, "sequences per training step")
    chunk_len: int = opt(50, "trained transitions per sequence; 0: whole episodes")
    burn_in: int = opt(20, "steps run before each chunk to rebuild the GRU state (no gradient)")
    target_update_interval: int = opt(200, "training steps between target copies (target_tau 1)")
    target_tau: float = opt(1.0, "1: copy; < 1: Polyak step of this size at every training step")

    # --- acting and replay
    num_envs: int = opt(16, "environments collected in one batch")
    rollout_steps: int = opt(4, "batched env steps collected before each training step")
    epsilon_start: float = opt(1.0, "ε of ε-greedy exploration at the start")
    epsilon_end: float = opt(0.05, "ε after the linear decay")
    epsilon_anneal_steps: int = opt(50_000, "env steps of the linear decay")
    buffer_size: int = opt(5000, "episodes kept in the replay buffer")
    learning_starts: int = opt(16, "complete episodes in the buffer before training starts")
    replay_compression: int = opt(6, "zlib level of stored blocks; 0: store uncompressed")
    replay_block: int = opt(50, "steps per stored block")
    prefetch: bool = opt(True, "sample the next batch in a thread while this one trains")
    replay_float_bits: int = opt(7, "float16 mantissa bits kept for non-palette floats (<= 10)")

    # --- schedule
    total_steps: int = opt(2000, "training steps")
    eval_every: int = opt(10, "training steps between evaluations (SPEC §8)")
    eval_episodes: int = opt(5, "greedy episodes per evaluation (SPEC §8)")
    eval_unstick_after: int = opt(
        0,
        "at test time an agent that has come no closer to its target for this many steps "
        "samples from "
        "softmax(scores) instead of the argmax (breaks the gridlocks of a deterministic "
        "policy; needs env.stalled_steps()); 0: always the argmax (SPEC §8)",
    )
    # Snapshots of the agent network taken at eval_batch successive evaluation points run in
    # one batched simulation: same results, ~4x less simulator time than one small batch per
    # evaluation.
    eval_batch: int = opt(8, "evaluations simulated together")
    log_every: int = opt(10, "training steps between TensorBoard loss scalars")
    checkpoint_every: int = opt(500, "training steps between checkpoints (and at the end)")

    # --- PPO (family ppo): budgets in env steps, one iteration = rollout_steps x num_envs
    total_env_steps: int = opt(2_000_000, "ppo: environment steps of the run")
    eval_every_env_steps: int = opt(100_000, "ppo: env steps between evaluations")
    checkpoint_every_env_steps: int = opt(500_000, "ppo: env steps between checkpoints")
    ppo_epochs: int = opt(4, "ppo: passes over each rollout")
    minibatches: int = opt(4, "ppo: minibatches per epoch (the environments split)")
    clip: float = opt(0.2, "ppo: clip range of the probability ratio")
    gae_lambda: float = opt(0.95, "ppo: λ of generalised advantage estimation")
    entropy_coef: float = opt(0.01, "ppo: weight of the entropy bonus")
    value_coef: float = opt(0.5, "ppo: weight of the value loss")
    value_norm: bool = opt(True, "ppo: the critic predicts returns normalised by running stats")
    critic_hidden: int = opt(64, "ppo: width of the critic's MLP")

    # --- behaviour cloning start (family bc-ppo, agvmarl/learn/bc.py): clone, then PPO
    bc_demos: str = opt(
        "", "bc-ppo: demos file(s) (agvmarl baseline --demos), comma-separated, cloned before PPO"
    )
    bc_steps: int = opt(3000, "bc-ppo: gradient steps of cloning before PPO (0: none)")
    bc_batch: int = opt(256, "bc-ppo: demo steps (each with all AGVs) per cloning step")
    bc_lr: float = opt(1e-3, "bc-ppo: Adam learning rate of cloning")
    bc_critic: bool = opt(True, "bc-ppo: cloning also fits the critic to the demos' returns")
    bc_coef: float = opt(0.0, "bc-ppo: weight of the demo cross-entropy in PPO's loss at first")
    bc_anneal_env_steps: int = opt(200_000, "bc-ppo: env steps for bc_coef to decay to 0")

    def validate(self) -> None:
        positive = (
            "obs_hidden",
            "rnn_hidden",
            "head_hidden",
            "state_embed",
            "mixing_embed",
            "batch_size",
            "target_update_interval",
            "obs_stride",
            "num_envs",
            "rollout_steps",
            "buffer_size",
            "replay_block",
            "total_steps",
            "eval_every",
            "eval_episodes",
            "eval_batch",
            "log_every",
            "checkpoint_every",
            "eval_every_env_steps",
            "checkpoint_every_env_steps",
            "ppo_epochs",
            "minibatches",
            "critic_hidden",
        )
        for name in positive:
            value = getattr(self, name)
            if value < 1:
                raise ConfigError(f"{name} must be >= 1, got {value}")
        # 0 env steps: a bc-ppo run that only clones (DAgger's rounds: agvmarl dagger).
        if self.total_env_steps < (0 if self.family == "bc-ppo" else 1):
            raise ConfigError(
                f"total_env_steps must be >= 1 (bc-ppo: >= 0, cloning only), got "
                f"{self.total_env_steps}"
            )
        for name in (
            "chunk_len",
            "burn_in",
            "hypernet_hidden",
            "state_pool",
            "epsilon_anneal_steps",
            "threads",
            "learning_starts",
            "eval_unstick_after",
        ):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        # Imported here, not at the top: the registry holds torch modules, and this module is
        # imported where torch is not wanted (``agvmarl --help`` builds every parser).
        from agvmarl.learn.mixers import MIXERS, no_mixer

        # The family is the algorithm preset's (agvmarl.learn.families.FAMILIES, which imports
        # this module, checks the presets' names).
        self._check_algo_names_the_family()
        if self.mixer not in MIXERS:
            raise ConfigError(f"mixer must be one of {', '.join(MIXERS)}; got {self.mixer!r}")
        if self.w_global < 0 or self.w_local < 0 or self.w_global + self.w_local <= 0:
            raise ConfigError(
                f"w_global and w_local must be >= 0 and not both 0; got "
                f"{self.w_global}, {self.w_local}"
            )
        if self.family in PPO_FAMILIES:
            self._validate_ppo()
        elif MIXERS[self.mixer] is no_mixer and self.w_global > 0:
            raise ConfigError(f"mixer={self.mixer} has no Q_tot: set w_global=0 (that is IQL)")
        if self.family == "bc-ppo":
            self._validate_bc()
        elif self.bc_demos:
            raise ConfigError(f"bc_demos is for --algo bc-ppo; algo {self.algo} clones nothing")
        self._check_algo_names_the_mixer()
        if not 0.0 <= self.gamma <= 1.0:
            raise ConfigError(f"gamma must be in [0, 1], got {self.gamma}")
        if self.lr <= 0:
            raise ConfigError(f"lr must be > 0, got {self.lr}")
        if self.adam_eps <= 0:
            raise ConfigError(f"adam_eps must be > 0, got {self.adam_eps}")
        if self.grad_clip < 0:
            raise ConfigError(f"grad_clip must be >= 0, got {self.grad_clip}")
        if not 0.0 < self.target_tau <= 1.0:
            raise ConfigError(f"target_tau must be in (0, 1], got {self.target_tau}")
        for name in ("epsilon_start", "epsilon_end"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if not 0 <= self.replay_compression <= 9:
            raise ConfigError(
                f"replay_compression must be a zlib level 0..9, got {self.replay_compression}"
            )
        if not 1 <= self.replay_float_bits <= 10:
            raise ConfigError(f"replay_float_bits must be in 1..10, got {self.replay_float_bits}")
        for name in ("obs_channels", "state_channels"):
            if any(c < 1 for c in getattr(self, name)):
                raise ConfigError(
                    f"{name} must be positive channel counts, got {getattr(self, name)}"
                )
        check_device(self.device)
        if not 0 <= self.seed <= MAX_RUN_SEED:
            raise ConfigError(f"seed must be in 0 … 2**31-1, got {self.seed}")
        if self.learning_starts > self.buffer_size:  # else the buffer never holds enough
            raise ConfigError(
                f"learning_starts ({self.learning_starts}) must be <= buffer_size "
                f"({self.buffer_size}): training waits for more episodes than the buffer keeps"
            )
        if not isinstance(self.env, dict):
            raise ConfigError(f"env must be a mapping of warehouse options, got {self.env!r}")
        # eval_batch evaluations of eval_episodes each run as one batch of environments.
        check_at_most(
            self.eval_episodes * self.eval_batch,
            MAX_EPISODES,
            "eval_episodes x eval_batch",
            "agvmarl.limits.MAX_EPISODES: the episodes simulated at once",
        )

    def _validate_ppo(self) -> None:
        if self.mixer != "none":
            raise ConfigError(f"family ppo has no mixer: set mixer=none, got {self.mixer!r}")
        if self.w_global > 0 and not self.central_critic:
            raise ConfigError(
                "w_global > 0 (the team advantage) needs central_critic=true: a critic of one "
                "AGV's observation cannot value the team's return"
            )
        if not 0.0 < self.clip < 1.0:
            raise ConfigError(f"clip must be in (0, 1), got {self.clip}")
        if not 0.0 <= self.gae_lambda <= 1.0:
            raise ConfigError(f"gae_lambda must be in [0, 1], got {self.gae_lambda}")
        for name in ("entropy_coef", "value_coef"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.minibatches > self.num_envs:
            raise ConfigError(
                f"minibatches ({self.minibatches}) must be <= num_envs ({self.num_envs}): "
                "each minibatch is a slice of the environments"
            )

    def _validate_bc(self) -> None:
        if not self.bc_demos:
            raise ConfigError(
                "bc-ppo clones demonstrations: --set bc_demos=FILE.npz "
                "(agvmarl baseline --planner whca --demos FILE.npz)"
            )
        if self.rnn:
            raise ConfigError("bc-ppo clones a feed-forward actor: set rnn=false")
        for name in ("bc_steps", "bc_coef"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("bc_batch", "bc_anneal_env_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.bc_lr <= 0:
            raise ConfigError(f"bc_lr must be > 0, got {self.bc_lr}")

    def _check_algo_names_the_family(self) -> None:
        """``algo`` labels the run: its family must be the preset's."""
        preset = algo_preset(self.algo)
        family = preset.get("family", "q")
        if self.family != family:
            fits = [a for a, keys in ALGOS.items() if keys.get("family", "q") == self.family]
            raise ConfigError(
                f"algo {self.algo} is of family {family}; family={self.family} is another "
                f"algorithm: use --algo {' or '.join(fits) or '(none)'}"
            )

    def _check_algo_names_the_mixer(self) -> None:
        """``algo`` must be an algorithm preset, and its mixer the one this config trains:
        runs are labelled by ``algo``, so ``--algo iql --set mixer=qmix`` would plot a QMIX
        run as IQL. The loss weights may differ from the preset's (ablations)."""
        preset = algo_preset(self.algo)
        if self.mixer != preset.get("mixer", self.mixer):
            fits = [a for a, keys in ALGOS.items() if keys.get("mixer") == self.mixer]
            raise ConfigError(
                f"algo {self.algo} trains mixer={preset['mixer']}; mixer={self.mixer} is "
                f"another algorithm: use --algo {' or '.join(fits)} (set w_global/w_local "
                "there)"
            )

    def torch_threads(self) -> int:
        return self.threads or max(1, min(2, os.cpu_count() or 1))


def check_device(device: str) -> str:
    """``device`` if torch could mean it (cpu, cuda, mps, each with an optional :N)."""
    if not isinstance(device, str) or not re.fullmatch(r"(cpu|mps|cuda)(:\d+)?", device):
        raise ConfigError(f"device must be cpu, cuda, cuda:N or mps (:N allowed); got {device!r}")
    return device


KNOWN_KEYS = tuple(f.name for f in dataclasses.fields(TrainConfig))


def _read_presets() -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Any]]]:
    """``(algorithm presets, run presets)`` of ``agvmarl/presets``: name -> its keys."""
    algos: dict[str, dict[str, Any]] = {}
    runs: dict[str, dict[str, Any]] = {}
    for entry in sorted((resources.files("agvmarl") / "presets").iterdir(), key=lambda p: p.name):
        if not entry.name.endswith(".yaml"):
            continue
        name = entry.name[: -len(".yaml")]
        data = yaml.safe_load(entry.read_text()) or {}
        if not isinstance(data, dict):
            raise ConfigError(f"preset {name!r} is not a mapping")
        (algos if set(data) & ALGO_MARKERS else runs)[name] = data
    return algos, runs


# The registries of presets, read once from the YAML files: algorithm name (``--algo``, the
# ``algo`` key) -> the keys it sets, and run preset name (``--preset``) -> its keys. Every
# list of algorithms (validation, ``agvmarl train --help``, sweeps) is read from ALGOS; an
# algorithm is added as a YAML file (or, in a session, an entry here).
ALGOS, RUN_PRESETS = _read_presets()


def preset_names() -> tuple[list[str], list[str]]:
    """``(algorithm presets, run presets)``: the names of :data:`ALGOS` and RUN_PRESETS."""
    return list(ALGOS), list(RUN_PRESETS)


def algo_preset(name: str) -> dict[str, Any]:
    """The keys of algorithm preset ``name`` (ConfigError naming the known ones if unknown)."""
    if name not in ALGOS:
        raise ConfigError(f"unknown algo {name!r}; known algos: {', '.join(ALGOS)}")
    return dict(ALGOS[name])  # a copy: callers merge into it


def run_preset(name: str) -> dict[str, Any]:
    """The keys of run preset ``name`` (``quick``, ``paper``, …)."""
    if name not in RUN_PRESETS:
        raise ConfigError(f"unknown preset {name!r}; known presets: {', '.join(RUN_PRESETS)}")
    return dict(RUN_PRESETS[name])


def resolve_config(
    algo: str | None = None,
    preset: str | None = None,
    overrides: dict[str, Any] | None = None,
    base: dict[str, Any] | None = None,
) -> TrainConfig:
    """Resolve defaults <- algo preset <- run preset <- ``overrides``, or, for a resumed
    run, its resolved ``base`` <- run preset <- ``overrides`` (the algo preset is already in
    ``base`` and must not undo a ``--set`` the run was started with).

    ``overrides`` may be nested (``{"env": {"pick_steps": 5}}``) or dotted
    (``{"env.pick_steps": 5}``); it may also name ``algo`` and ``preset`` itself.
    Unknown keys and bad values raise :class:`ConfigError` naming them.
    """
    overrides = dict(overrides or {})
    if any("." in k for k in overrides):
        overrides = merge(
            {k: v for k, v in overrides.items() if "." not in k},
            nest((k, v) for k, v in overrides.items() if "." in k),
        )
    preset = overrides.pop("preset", preset)
    algo = overrides.pop("algo", algo) or (base or {}).get("algo") or TrainConfig.algo
    if not isinstance(algo, str):
        raise ConfigError(f"algo must be a preset name, got {algo!r}")
    data: dict[str, Any] = dict(base) if base is not None else algo_preset(algo)
    if preset is not None:
        data = merge(data, run_preset(str(preset)))
    data = merge(data, overrides)
    data["algo"] = algo
    return from_mapping(TrainConfig, data)
