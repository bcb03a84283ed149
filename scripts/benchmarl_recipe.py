"""Train one of BenchMARL's algorithms on agvmarl's warehouse for a few iterations.

The recipe of docs/ecosystem.md, "BenchMARL". BenchMARL 1.5.2 pins an older TorchRL than
agvmarl's ``torchrl`` extra, so it gets an environment of its own:

    python3 -m venv bm && bm/bin/pip install benchmarl==1.5.2 /path/to/agvmarl
    bm/bin/python scripts/benchmarl_recipe.py --algorithm mappo --iterations 3

What BenchMARL needs from a new environment is a *task*: a :class:`TaskClass` saying how to
build the TorchRL env and where its specs are, and a :class:`Task` enum naming the tasks
(:class:`WarehouseTask`: ``SMALL``, ``LARGE``, the built-in layouts). Both PettingZoo envs of
agvmarl go through TorchRL's ``PettingZooWrapper`` as they are: the observation is the local
view ``(2, v, v)``, the action mask and the global state (SPEC §5) are used by the
algorithms that take them, and the numeric infos (agvmarl/pettingzoo_env.py) are logged —
BenchMARL logs the mean of each info over the collected steps
(``collection/agv/info/<key>``); :meth:`WarehouseTaskClass.log_info` adds each episode's
final SPEC §7 metrics (``collection/warehouse/<metric>``).

The budgets are tiny (a smoke run, not a training): episodes of ``--max-steps`` steps, two
environments collecting ``--frames`` steps per iteration, a CSV logger in a temporary folder
whose last values are printed at the end.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from benchmarl.algorithms import IppoConfig, IqlConfig, MappoConfig, QmixConfig, VdnConfig
from benchmarl.environments import Task, TaskClass
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models import MlpConfig
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs import EnvBase, PettingZooWrapper

import agvmarl
from agvmarl.pettingzoo_env import EPISODE_INFO_KEYS

GROUP = "agv"  # TorchRL groups "agv_0" … "agv_{N-1}" under their common prefix
# The BenchMARL algorithms this recipe offers (all take discrete actions and masks).
ALGORITHMS: dict[str, Any] = {
    "mappo": MappoConfig,
    "ippo": IppoConfig,
    "iql": IqlConfig,
    "qmix": QmixConfig,
    "vdn": VdnConfig,
}
# What the summary prints: the last value of each of these logged series.
SUMMARY_KEYS = (
    "collection/reward/episode_reward_mean",
    "collection/warehouse/deliveries",
    "collection/warehouse/path_optimality",
    "collection/warehouse/overridden_actions",
    "collection/warehouse/episode_reward",
    "eval/reward/episode_reward_mean",
    "counters/total_frames",
    "timers/iteration_time",
)


class WarehouseTaskClass(TaskClass):
    """How BenchMARL builds and reads the warehouse. ``self.name`` is the layout (the enum
    member's name), ``self.config`` the other keyword arguments of ``agvmarl.parallel_env``
    (``max_steps``, any warehouse option)."""

    def get_env_fun(
        self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any
    ) -> Callable[[], EnvBase]:
        options = {"layout": self.name.lower(), **self.config}
        # BenchMARL builds num_envs copies of an env that is not batched (a SerialEnv): each
        # gets its own seed, else they would all play the same task stream.
        seeds = itertools.count(0 if seed is None else seed)

        def make() -> EnvBase:
            env = agvmarl.parallel_env(**options, seed=next(seeds))
            return PettingZooWrapper(
                env, return_state=True, categorical_actions=True, device=device
            )

        return make

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def max_steps(self, env: EnvBase) -> int:
        """The evaluation rollouts' length: one episode."""
        env = agvmarl.parallel_env(self.name.lower(), **self.config)
        return int(env.unwrapped.core.config.max_steps)

    def has_render(self, env: EnvBase) -> bool:
        return False  # the rgb_array frames would need BenchMARL's video logging

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return env.group_map

    def _group_entry(self, env: EnvBase, key: str) -> Composite | None:
        """The ``(GROUP, key)`` entry of the env's observation spec alone, or None."""
        spec = env.observation_spec
        keys = spec[GROUP].keys()  # a Composite's keys, not a dict's
        if key not in keys:
            return None
        group = Composite({key: spec[GROUP, key].clone()}, shape=spec[GROUP].shape)
        return Composite({GROUP: group})

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = self._group_entry(env, "observation")
        assert spec is not None
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        return self._group_entry(env, "info")

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return self._group_entry(env, "action_mask")

    def state_spec(self, env: EnvBase) -> Composite | None:
        return Composite({"state": env.observation_spec["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec

    @staticmethod
    def env_name() -> str:
        return "agvmarl"

    @staticmethod
    def log_info(batch: TensorDictBase) -> dict[str, float]:
        """The SPEC §7 metrics of the episodes that ended in ``batch``, averaged: the infos
        at an episode's last step (every agent holds the same episode values)."""
        ended = batch.get(("next", "done")).squeeze(-1)
        if not ended.any():
            return {}
        info = batch.get(("next", GROUP, "info"))
        return {
            f"collection/warehouse/{key}": info.get(key)[ended][:, 0].float().mean().item()
            for key in EPISODE_INFO_KEYS
        }


class WarehouseTask(Task):
    """The warehouse's tasks for BenchMARL: one per built-in layout."""

    SMALL = None
    LARGE = None

    @staticmethod
    def associated_class() -> type[TaskClass]:
        return WarehouseTaskClass


def experiment_config(frames: int, iterations: int, folder: Path) -> ExperimentConfig:
    """BenchMARL's default experiment with tiny budgets, on the CPU, logging to CSV."""
    config = ExperimentConfig.get_from_yaml()
    config.sampling_device = config.train_device = config.buffer_device = "cpu"
    config.max_n_iters, config.max_n_frames = iterations, None
    config.on_policy_collected_frames_per_batch = frames
    config.on_policy_n_envs_per_worker = 2
    config.on_policy_n_minibatch_iters = 2
    config.on_policy_minibatch_size = frames // 2
    config.off_policy_collected_frames_per_batch = frames
    config.off_policy_n_envs_per_worker = 2
    config.off_policy_n_optimizer_steps = 4
    config.off_policy_train_batch_size = 64
    config.off_policy_memory_size = 10 * frames
    config.evaluation, config.evaluation_episodes = True, 2
    config.evaluation_interval = frames * iterations  # at the first and the last iteration
    config.render = False
    config.loggers, config.create_json = ["csv"], False
    config.save_folder = str(folder)
    config.checkpoint_interval, config.checkpoint_at_end = 0, False
    return config


def last_values(folder: Path) -> dict[str, float]:
    """The last value of every series the CSV logger wrote under ``folder``, by the series'
    name (the logger writes ``a/b/c`` to ``…/scalars/a_b_c.csv``, rows ``step,value``)."""
    files = {path.stem: path for path in folder.rglob("scalars/*.csv")}
    out = {}
    for key in SUMMARY_KEYS:
        path = files.get(key.replace("/", "_"))
        rows = list(csv.reader(path.open())) if path is not None else []
        if rows:
            out[key] = float(rows[-1][1])
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algorithm", choices=sorted(ALGORITHMS), default="mappo")
    layouts = [task.name.lower() for task in WarehouseTask]
    parser.add_argument("--layout", choices=layouts, default="small")
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--frames", type=int, default=200, help="env steps per iteration")
    parser.add_argument("--max-steps", type=int, default=50, help="episode length")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    task = WarehouseTask[args.layout.upper()].get_task(config={"max_steps": args.max_steps})
    model = MlpConfig.get_from_yaml()
    model.num_cells, model.num_feature_dims = [64, 64], 3  # views (2, v, v), state (1, S, S)
    with tempfile.TemporaryDirectory(prefix="agvmarl-benchmarl-") as tmp:
        experiment = Experiment(
            task=task,
            algorithm_config=ALGORITHMS[args.algorithm].get_from_yaml(),
            model_config=model,
            critic_model_config=model,
            seed=args.seed,
            config=experiment_config(args.frames, args.iterations, Path(tmp)),
        )
        start = time.perf_counter()
        experiment.run()
        seconds = time.perf_counter() - start
        values = last_values(Path(tmp))
    print(
        f"{args.algorithm} on {args.layout}: {experiment.n_iters_performed} iterations, "
        f"{experiment.total_frames} frames in {seconds:.1f} s"
    )
    for key, value in values.items():
        print(f"  {key} = {value:.4g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
