"""Python API: ``agvmarl.train(env_fn, algo=..., config=..., out=...)`` and trained runs.

Example::

    import agvmarl
    run = agvmarl.train("small", algo="qmix-local", config={"preset": "quick"}, out="runs/q")
    print(run.evaluate(episodes=5).mean["deliveries"])

``env_fn`` is a layout name (our warehouse, all SPEC §7 metrics) or a factory of PettingZoo
``ParallelEnv`` objects with ``state()`` (``{"observation", "action_mask"}`` observations;
flat vectors get an MLP encoder, image-shaped ones the CNN).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch

from agvmarl import rundir
from agvmarl.config import check_count, check_seed, from_mapping, to_mapping
from agvmarl.errors import ConfigError
from agvmarl.learn.checkpoint import resolve_device
from agvmarl.learn.config import TrainConfig, resolve_config
from agvmarl.learn.envs import EnvSpec, env_factory
from agvmarl.learn.policy import EVAL_MAX_STEPS, LearnedPolicy, load_model
from agvmarl.learn.trainer import Trainer
from agvmarl.sim.episodes import EvalResult, evaluate


class TrainedRun:
    """A trained (or training) learner run directory with the environment it was trained on.

    (The experiment layer's :class:`agvmarl.experiments.runs.Run` is any run directory, read
    as files: config, metrics, status.)
    """

    def __init__(self, path: str | Path, env: EnvSpec | None = None, device: str = "cpu") -> None:
        self.path = Path(path)
        self.device = device
        self.config, self.agent, model = load_model(self.path, device)
        self.obs_shape = tuple(int(v) for v in model["shapes"]["obs_shape"])
        if env is None:
            if not model.get("warehouse", True):
                raise ConfigError(
                    f"{self.path} was trained on a custom environment "
                    f"({model.get('env')}); pass its env_fn to load_run"
                )
            env = env_factory(self.config.layout, self.config.env)
        self.env = env

    @property
    def metrics(self) -> list[dict[str, float]]:
        """The rows of ``metrics.csv`` (one per evaluation during training)."""
        path = rundir.files(self.path).metrics
        if not path.exists():
            return []
        columns = rundir.read_metrics(path)
        n = len(columns.get("training_step", ()))
        return [{k: float(v[i]) for k, v in columns.items()} for i in range(n)]

    def on(self, layout: str, env_options: Mapping[str, Any] | None = None) -> TrainedRun:
        """The same trained agents in another warehouse (zero-shot transfer).

        ``layout``: a built-in name or layout file; the run's warehouse options apply there
        too, updated by ``env_options``. The agent network is shared by all AGVs, so it drives
        any number of them (not when trained with ``agent_id``). Returns a new
        :class:`TrainedRun`.
        """
        if not self.env.warehouse:
            raise ConfigError(f"{self.path} was trained on a custom environment, not a layout")
        moved = copy.copy(self)
        moved.env = env_factory(layout, {**self.config.env, **dict(env_options or {})})
        obs_shape = tuple(moved.env.make(1).obs_shape)
        if obs_shape != self.obs_shape:  # e.g. another env.view_size: the network cannot see it
            raise ConfigError(
                f"{self.path} was trained on observations of shape {self.obs_shape}; "
                f"{layout} with these options gives {obs_shape} (keep env.view_size)"
            )
        return moved

    def policy(self, unstick_after: int | None = None) -> LearnedPolicy:
        """The greedy policy; ``unstick_after`` overrides the run's ``eval_unstick_after``."""
        return LearnedPolicy(
            self.agent,
            name=self.config.algo,
            device=self.device,
            unstick_after=self.config.eval_unstick_after
            if unstick_after is None
            else unstick_after,
        )

    def evaluate(
        self, episodes: int = 5, seed: int | None = None, unstick_after: int | None = None
    ) -> EvalResult:
        """``episodes`` greedy episodes in one batch (seeds disjoint from training ones
        unless ``seed`` is given: then ``seed .. seed+episodes-1``); ``unstick_after``
        overrides the run's ``eval_unstick_after``."""
        episodes = check_count(episodes, "episodes")
        if seed is not None:
            seed = check_seed(seed)
        seeds = (
            list(range(seed, seed + episodes))
            if seed is not None
            else rundir.eval_seeds(self.config.seed, rundir.FINAL_EVAL_EPISODE, episodes)
        )
        torch.set_num_threads(self.config.torch_threads())
        policy = self.policy(unstick_after)
        return evaluate(policy, self.env.make, episodes, seeds, max_steps=EVAL_MAX_STEPS)

    def __repr__(self) -> str:
        return f"TrainedRun({str(self.path)!r}, algo={self.config.algo!r}, env={self.env.name!r})"


def _default_out(cfg: TrainConfig, env_name: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in env_name)[-40:]
    return Path("runs") / f"{cfg.algo}-{safe}-s{cfg.seed}-{stamp}"


def train(
    env_fn: str | Callable[[], Any] | None = None,
    algo: str | None = None,
    config: Mapping[str, Any] | TrainConfig | None = None,
    out: str | Path | None = None,
    preset: str | None = None,
    resume: bool = False,
    progress: bool = False,
) -> TrainedRun:
    """Train a learner and return its :class:`TrainedRun`.

    Args:
        env_fn: a layout name or file (our warehouse) or a PettingZoo ParallelEnv factory
            (default: the config's ``layout``, else ``small``).
        algo: an algorithm preset (``iql``, ``vdn``, ``vdn-local``, ``qmix``,
            ``qmix-local``, ``ippo``, ``mappo``, ``mappo-local``: ``learn.config.ALGOS``;
            default: the config's ``algo``, else ``qmix-local``).
        config: the keys of ``--set`` (nested or dotted), optionally ``preset``; or a
            :class:`TrainConfig` (checked like any other). A key ``algo`` or ``layout`` that
            disagrees with the argument of that name is refused.
        out: the run directory (default ``runs/<algo>-<env>-s<seed>-<time>``).
        preset: a run preset (``quick``, ``paper``) applied before ``config``.
        resume: continue the run in ``out`` from its last checkpoint (a run that stopped
            before its first one starts over).
        progress: show a progress bar.

    Raises :class:`agvmarl.learn.trainer.TrainingFailed` (one line; the run is marked failed
    and keeps its last good checkpoint) if the run diverges or cannot write its files, and
    :class:`agvmarl.rundir.RunInUse` if another process is writing ``out``.
    """
    layout = env_fn if isinstance(env_fn, str) else None
    if isinstance(config, TrainConfig):
        if preset is not None:
            raise ConfigError("preset applies to config keys, not to a resolved TrainConfig")
        given = {"algo": config.algo}  # its layout is always set: env_fn (if a name) wins
        cfg = from_mapping(TrainConfig, to_mapping(config))  # built by hand: check it too
    elif isinstance(config, Mapping) or config is None:
        overrides = dict(config or {})
        given = {k: overrides[k] for k in ("algo", "layout") if k in overrides}
        overrides.setdefault("layout", layout or "small")
        cfg = resolve_config(algo=overrides.pop("algo", algo), preset=preset, overrides=overrides)
    else:
        raise ConfigError(
            f"config must be a mapping of config keys or a TrainConfig, got "
            f"{type(config).__name__} (a run preset goes in preset=...)"
        )
    for key, argument in (("algo", algo), ("layout", layout)):
        if argument is not None and key in given and argument != given[key]:
            raise ConfigError(f"{key} {argument!r} as an argument but {given[key]!r} in config")
    if layout is not None and layout != cfg.layout:
        cfg = resolve_config(overrides={**to_mapping(cfg), "layout": layout})
    resolve_device(cfg.device)
    if env_fn is None or isinstance(env_fn, str):
        spec = env_factory(cfg.layout, cfg.env)
    else:
        spec = env_factory(env_fn, cfg.env)
        cfg = resolve_config(overrides={**to_mapping(cfg), "layout": spec.name})
    out_path = Path(out) if out is not None else _default_out(cfg, spec.name)
    if out_path.exists() and not out_path.is_dir():
        raise ConfigError(f"out: {out_path} is a file, not a run directory")
    trainer = Trainer(cfg, spec, out_path, resume=resume, progress=progress)
    trainer.run()
    return TrainedRun(out_path, env=spec, device=cfg.device)


def load_run(
    path: str | Path, env_fn: Callable[[], Any] | None = None, device: str = "cpu"
) -> TrainedRun:
    """A finished run directory; ``env_fn`` is needed only for custom environments."""
    path = Path(path)
    if env_fn is None:
        return TrainedRun(path, device=device)
    _, _, model = load_model(path, device)
    cfg = TrainConfig(
        **{k: v for k, v in model["config"].items() if k in TrainConfig.__dataclass_fields__}
    )
    return TrainedRun(path, env=env_factory(env_fn, cfg.env), device=device)


__all__ = ["TrainedRun", "load_run", "train"]
