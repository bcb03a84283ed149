"""Demos with a student playing (DAgger): the student's trajectory, the planner's labels."""

from __future__ import annotations

import numpy as np
import pytest

from agvmarl.errors import ConfigError
from agvmarl.planners import make_planner
from agvmarl.planners.demos import masks_under, record_demos
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.episodes import RandomPolicy, evaluate
from agvmarl.sim.grid import STOP

WAREHOUSE = WarehouseConfig(max_steps=25)


@pytest.mark.parametrize("planner", ["whca", "pibt"])
def test_the_student_plays_and_the_planner_labels_the_visited_states(planner: str) -> None:
    demos, episodes = record_demos(
        make_planner(planner), "small", 2, 3, WAREHOUSE, student=RandomPolicy(4)
    )
    # The trajectory (and so the metrics) are the student's alone.
    alone = evaluate(RandomPolicy(4), "small", 2, 3, config=WAREHOUSE)
    for key in ("episode_reward", "deliveries", "avg_path_length"):
        assert [e[key] for e in episodes] == [e[key] for e in alone.episodes], key
    # Replayed in lockstep, the recorded executed actions are the student's, and each label
    # is the planner's action at that state (STOP where its own commit order forbids it).
    env = WarehouseBatch("small", num_envs=2, config=WAREHOUSE)
    env.reset(seed=[3, 4])
    student, teacher = RandomPolicy(4), make_planner(planner)
    student.reset(env)
    teacher.reset(env)
    for t in range(WAREHOUSE.max_steps):
        assert np.array_equal(demos.obs[:, t], env.observations().astype(np.float16))
        actions, order = teacher.act(env)
        ok = np.take_along_axis(masks_under(env, actions, order), actions[..., None], -1)[..., 0]
        assert np.array_equal(demos.action[:, t], np.where(ok, actions, STOP))
        played, _ = student.act(env)
        assert np.array_equal(demos.executed[:, t], played)
        env.step(played)
    taken = np.take_along_axis(demos.mask, demos.action[..., None], axis=-1)
    assert taken.all()
    agreement = demos.meta["agreement"]
    assert agreement == pytest.approx(float((demos.executed == demos.action).mean()))
    assert 0.0 < agreement < 1.0 and demos.meta["student"] == "random"


def test_a_planner_as_its_own_student_agrees_everywhere() -> None:
    own, _ = record_demos(make_planner("whca"), "small", 1, 0, WAREHOUSE)
    assert own.meta["agreement"] == 1.0 and own.meta["student"] is None


def test_a_student_and_noise_are_refused_together() -> None:
    with pytest.raises(ConfigError, match="not both"):
        record_demos(make_planner("pibt"), "small", 1, 0, noise=0.1, student=RandomPolicy())
