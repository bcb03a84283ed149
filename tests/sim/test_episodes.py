"""The one evaluation loop (agvmarl.sim.episodes.evaluate) and its result's mean."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from agvmarl.errors import ConfigError
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.episodes import EvalResult, RandomPolicy, evaluate

CONFIG = WarehouseConfig(max_steps=30)


def test_mean_ignores_nan_and_is_nan_only_when_no_episode_defines_it() -> None:
    nan = math.nan
    result = EvalResult(
        [
            {"deliveries": 2.0, "avg_path_length": nan, "path_optimality": nan},
            {"deliveries": 4.0, "avg_path_length": 12.0, "path_optimality": nan},
            {"deliveries": 6.0},  # a metric an episode does not report counts as undefined
        ]
    )
    mean = result.mean
    assert mean["deliveries"] == 4.0 and mean["avg_path_length"] == 12.0
    assert math.isnan(mean["path_optimality"])
    assert EvalResult([]).mean == {}


def test_mean_lists_the_spec_metrics_first_then_the_others_in_episode_order() -> None:
    # What the learners' PettingZoo adapter reports: reward, length, then sorted extras.
    episode = {"episode_reward": 1.0, "episode_length": 9.0, "collisions": 0.0, "zeta": 1.0}
    episode |= {"deliveries": 3.0}
    assert list(EvalResult([episode]).mean) == [
        "episode_reward",
        "deliveries",
        "collisions",
        "episode_length",
        "zeta",
    ]


def test_a_factory_a_layout_and_a_seed_list_play_the_same_episodes() -> None:
    by_layout = evaluate(RandomPolicy(1), "small", 3, seed=7, config=CONFIG)
    factory = evaluate(RandomPolicy(1), lambda n: WarehouseBatch("small", n, CONFIG), 3, 7)
    seeds = evaluate(RandomPolicy(1), "small", 3, seed=[7, 8, 9], config=CONFIG)
    np.testing.assert_equal(by_layout.episodes, factory.episodes)
    np.testing.assert_equal(by_layout.episodes, seeds.episodes)
    assert by_layout.visits is not None and seeds.visits is not None
    np.testing.assert_array_equal(by_layout.visits, seeds.visits)
    assert by_layout.visits.shape == WarehouseBatch("small").layout.codes.shape
    # Summed over the episodes: every AGV is somewhere at every step.
    assert by_layout.visits.sum() >= 3 * CONFIG.max_steps


def test_record_keeps_a_frame_before_the_first_and_after_every_step() -> None:
    result = evaluate(RandomPolicy(0), "small", 2, seed=3, config=CONFIG, record=True)
    assert [f["t"] for f in result.frames] == list(range(CONFIG.max_steps + 1))
    assert evaluate(RandomPolicy(0), "small", 2, seed=3, config=CONFIG).frames == []


def test_options_with_a_factory_and_a_policy_without_act_are_refused() -> None:
    with pytest.raises(ConfigError, match="config"):
        evaluate(RandomPolicy(0), lambda n: WarehouseBatch("small", n), 1, config=CONFIG)
    with pytest.raises(ConfigError, match="reset\\(env\\) and act\\(env\\)"):
        evaluate(object(), "small", 1)  # type: ignore[arg-type]


@dataclass
class _Result:
    terminated: np.ndarray
    truncated: np.ndarray


class _Staggered:
    """Environment b ends its episode (terminated) after b + 1 steps; counts the steps."""

    def __init__(self, num_envs: int) -> None:
        self.num_envs, self.n_agents = num_envs, 1
        self.t = np.zeros(num_envs, dtype=np.int64)
        self.steps = 0

    def reset(self, seed: object = None) -> None:
        self.t[:] = 0

    def step(self, actions: np.ndarray) -> _Result:
        self.steps += 1
        self.t += self.t < np.arange(1, self.num_envs + 1)
        return _Result(self.t == np.arange(1, self.num_envs + 1), np.zeros(self.num_envs, bool))

    def episode_metrics(self) -> dict[str, np.ndarray]:
        return {"episode_length": self.t.astype(float)}


class _Stop:
    name = "stop"

    def reset(self, env: object) -> None:
        return None

    def act(self, env: _Staggered) -> tuple[np.ndarray, None]:
        return np.zeros((env.num_envs, 1), dtype=np.int64), None


def test_play_until_every_episode_has_ended_or_max_steps() -> None:
    envs: list[_Staggered] = []

    def make(n: int) -> _Staggered:
        envs.append(_Staggered(n))
        return envs[-1]

    result = evaluate(_Stop(), make, 4)  # type: ignore[arg-type]
    assert envs[-1].steps == 4 and result.visits is None
    assert [e["episode_length"] for e in result.episodes] == [1.0, 2.0, 3.0, 4.0]
    evaluate(_Stop(), make, 4, max_steps=2)  # type: ignore[arg-type]
    assert envs[-1].steps == 2


class _Counting(_Stop):
    """A policy with metrics of its own: the steps it acted, per environment."""

    def reset(self, env: object) -> None:
        self.acted = 0

    def act(self, env: _Staggered) -> tuple[np.ndarray, None]:
        self.acted += 1
        return super().act(env)

    def episode_metrics(self, env: _Staggered) -> dict[str, np.ndarray]:
        return {"acted": np.full(env.num_envs, float(self.acted))}


def test_a_policys_own_metrics_stay_apart_until_joined() -> None:
    result = evaluate(_Counting(), _Staggered, 2)  # type: ignore[arg-type]
    assert result.episodes == [{"episode_length": 1.0}, {"episode_length": 2.0}]
    assert result.policy_metrics == [{"acted": 2.0}, {"acted": 2.0}]
    joined = result.with_policy_metrics()
    assert joined.episodes == [
        {"episode_length": 1.0, "acted": 2.0},
        {"episode_length": 2.0, "acted": 2.0},
    ]
    assert joined.mean == {"episode_length": 1.5, "acted": 2.0}
    plain = evaluate(_Stop(), _Staggered, 2)  # type: ignore[arg-type]
    assert plain.policy_metrics == [] and plain.with_policy_metrics() is plain


def test_random_policy_episodes_do_not_depend_on_the_batch() -> None:
    alone = evaluate(RandomPolicy(), "small", 1, seed=[8], config=CONFIG).episodes[0]
    for seeds in ([8, 1, 2], [1, 8, 2], [1, 2, 8]):
        batch = evaluate(RandomPolicy(), "small", 3, seed=seeds, config=CONFIG).episodes
        np.testing.assert_equal(batch[seeds.index(8)], alone)  # NaN path lengths too
