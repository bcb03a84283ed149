"""TorchRL's PettingZooWrapper drives both PettingZoo envs (the recipe of docs/ecosystem.md,
"TorchRL"): its spec check passes and a rollout carries the numeric infos."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("torchrl")

import agvmarl  # noqa: E402
from agvmarl.pettingzoo_env import AGENT_INFO_KEYS, EPISODE_INFO_KEYS  # noqa: E402


def recipe() -> tuple[object, object]:
    """The code of docs/ecosystem.md, "TorchRL" (keep the two equal)."""
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(
        agvmarl.parallel_env(layout="small", max_steps=20, seed=0),
        use_mask=True,  # a "mask" of the acting agents (all of them in the parallel env)
        return_state=True,  # the global state (SPEC §5) as "state"
    )
    check_env_specs(env)
    rollout = env.rollout(25, break_when_any_done=False)  # random valid actions
    return env, rollout


@pytest.fixture(autouse=True)
def _quiet() -> None:
    # TorchRL warns that it was tested with another PettingZoo version.
    warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")


def test_torchrl_wrapper_checks_specs_and_rolls_out() -> None:
    env, rollout = recipe()
    assert env.group_map == {"agv": [f"agv_{i}" for i in range(8)]}
    assert rollout.batch_size == (25,)
    agv = rollout["next", "agv"]
    assert agv["observation", "observation"].shape == (25, 8, 2, 9, 9)
    assert agv["action_mask"].shape == (25, 8, 5)
    assert rollout["next", "state"].shape == (25, 1, 20, 20)
    info = agv["info"]
    assert set(info.keys()) == set(AGENT_INFO_KEYS + EPISODE_INFO_KEYS)
    assert info["position"].shape == info["target"].shape == (25, 8, 2)
    # The running episode values: 20 steps, truncation, a new episode after the reset.
    np.testing.assert_array_equal(
        info["episode_length"][:, 0].numpy(), [*range(1, 21), *range(1, 6)]
    )
    assert rollout["next", "truncated"][:, 0].nonzero().flatten().tolist() == [19]
    episode_return = agv["reward"][:20].sum().item()
    assert info["episode_reward"][19, 0].item() == pytest.approx(episode_return, abs=1e-4)
    # TorchRL samples from the masked action spec: actions valid in the state (an AGV that
    # an earlier one blocks in the commit order is still overridden, and counted).
    actions, masks = rollout["agv", "action"], rollout["agv", "action_mask"]
    assert actions.shape == (25, 8)
    assert masks.gather(-1, actions.unsqueeze(-1)).all()
    overridden = info["overridden"][:20].sum().item()
    assert info["overridden_actions"][19, 0].item() == overridden


def test_torchrl_wrapper_drives_the_aec_env() -> None:
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(agvmarl.env(layout="small", max_steps=3, seed=0), use_mask=True)
    check_env_specs(env)
    rollout = env.rollout(8 * 3, break_when_any_done=False)
    # One agent acts per step (its "mask"), in the simulator's commit order.
    masks = [rollout[f"agv_{i}", "mask"] for i in range(8)]
    assert sum(int(m.sum()) for m in masks) == 8 * 3
