"""``agvmarl export``: the exported agent network gives the run's Q-values and GRU states;
:class:`DictPolicy` plays PettingZoo episodes with valid actions only."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import agvmarl
from agvmarl.cli import main
from agvmarl.errors import ConfigError
from agvmarl.learn.config import resolve_config
from agvmarl.learn.envs import env_factory
from agvmarl.learn.export import FORMATS
from agvmarl.learn.policy import DictPolicy, LearnedPolicy, load_learned_policy
from agvmarl.learn.trainer import Trainer
from agvmarl.sim.core import WarehouseBatch

from .conftest import TINY


@pytest.fixture(scope="module", params=[False, True], ids=["shared", "agent_id"])
def run(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny trained run (its networks: a few training steps from their initial weights)."""
    out = tmp_path_factory.mktemp("export") / "run"
    cfg = resolve_config("qmix", overrides={**TINY, "total_steps": 4, "agent_id": request.param})
    Trainer(cfg, env_factory(cfg.layout, cfg.env), out, progress=False).run()
    return out


def episode_inputs(steps: int = 6) -> list[np.ndarray]:
    """Observations ``(B, N, *obs_shape)`` of a few steps of two random-action episodes."""
    env = WarehouseBatch("small", num_envs=2, max_steps=20)
    env.reset(seed=[3, 4])
    rng = np.random.default_rng(0)
    out = []
    for _ in range(steps):
        out.append(env.observations())
        actions, _ = env.choose(rng.random((2, env.n_agents, 5)))
        env.step(actions)
    return out


def reference(run: Path, frames: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The run's policy (LearnedPolicy's greedy step) on ``frames``: ``(q, hidden)`` each."""
    from agvmarl.learn.rollout import greedy_q

    policy = load_learned_policy(run)
    hidden = policy.agent.init_hidden(frames[0].shape[0])
    out = []
    for obs in frames:
        q, hidden = greedy_q(policy.agent, obs, hidden, torch.device("cpu"))
        out.append((q, hidden.numpy().copy()))
    return out


def flat(x: np.ndarray) -> np.ndarray:
    """``(B, N, ...)`` -> ``(B·N, ...)``: the exported network's batch of agents."""
    return np.ascontiguousarray(x.reshape(-1, *x.shape[2:]), dtype=np.float32)


def test_torchscript_export_gives_the_runs_q_values(run: Path, tmp_path: Path) -> None:
    out = tmp_path / "agent.pt"
    assert main(["export", str(run), "--format", "torchscript", "--out", str(out)]) == 0
    extra = {"agvmarl.json": ""}
    net = torch.jit.load(str(out), _extra_files=extra)
    sig = json.loads(extra["agvmarl.json"])
    frames = episode_inputs()
    expected = reference(run, frames)
    for envs in (1, 2):  # M is free: one environment's agents, then both environments'.
        hidden = torch.zeros(envs * frames[0].shape[1], sig["rnn_hidden"])
        for obs, (q_ref, h_ref) in zip(frames, expected, strict=True):
            with torch.no_grad():
                q, hidden = net(torch.from_numpy(flat(obs[:envs])), hidden)
            assert q.shape == (envs * obs.shape[1], sig["n_actions"])
            np.testing.assert_allclose(q.numpy(), flat(q_ref[:envs]), rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(hidden.numpy(), flat(h_ref[:envs]), rtol=1e-5, atol=1e-6)
    assert sig["inputs"]["obs"] == ["M", *frames[0].shape[2:]]


def test_onnx_export_gives_the_runs_q_values(run: Path, tmp_path: Path) -> None:
    pytest.importorskip("onnx", reason="onnx export needs the onnx package (agvmarl[export])")
    ort = pytest.importorskip("onnxruntime", reason="running the ONNX file needs onnxruntime")
    out = tmp_path / "agent.onnx"
    assert main(["export", str(run), "--format", "onnx", "--out", str(out)]) == 0
    session = ort.InferenceSession(str(out))
    meta = json.loads(session.get_modelmeta().custom_metadata_map["agvmarl"])
    assert [i.name for i in session.get_inputs()] == ["obs", "hidden"]
    frames = episode_inputs()
    expected = reference(run, frames)
    for envs in (1, 2):  # M is free: one environment's agents, then both environments'.
        hidden = np.zeros((envs * frames[0].shape[1], meta["rnn_hidden"]), dtype=np.float32)
        for obs, (q_ref, h_ref) in zip(frames, expected, strict=True):
            q, hidden = session.run(None, {"obs": flat(obs[:envs]), "hidden": hidden})
            np.testing.assert_allclose(q, flat(q_ref[:envs]), rtol=1e-4, atol=1e-5)
            np.testing.assert_allclose(hidden, flat(h_ref[:envs]), rtol=1e-4, atol=1e-5)


def test_export_refuses_what_it_cannot_write(run: Path, tmp_path: Path, capsys) -> None:
    assert set(FORMATS) == {"torchscript", "onnx"}
    assert main(["export", str(run), "--format", "torchscript", "--out", str(tmp_path)]) == 2
    assert "a folder; name the file" in capsys.readouterr().err
    planner = tmp_path / "planner"
    planner.mkdir()
    (planner / "config.yaml").write_text("planner: greedy\nlayout: small\nseed: 0\n")
    out = tmp_path / "x.pt"
    assert main(["export", str(planner), "--format", "torchscript", "--out", str(out)]) == 2
    assert "a planner run" in capsys.readouterr().err and not out.exists()


def test_dict_policy_plays_a_pettingzoo_episode_with_valid_actions(run: Path) -> None:
    env = agvmarl.parallel_env(layout="small", max_steps=30)
    policy = DictPolicy(run)
    observations, _ = env.reset(seed=5)
    policy.reset()
    steps = 0
    while env.agents:
        actions = policy.act(observations)
        assert set(actions) == set(observations)
        for agent, action in actions.items():
            assert observations[agent]["action_mask"][action] == 1, (steps, agent, action)
        observations, _, _, _, infos = env.step(actions)
        steps += 1
    assert steps == 30 and next(iter(infos.values()))["episode_length"] == 30


def test_dict_policy_scores_like_the_runs_policy_and_keeps_a_state_per_agent(run: Path) -> None:
    learned = load_learned_policy(run)
    frames = episode_inputs(3)
    expected = reference(run, frames)
    names = [f"agv_{i}" for i in range(frames[0].shape[1])]
    policy = DictPolicy(learned)
    for obs, (q_ref, _) in zip(frames, expected, strict=True):
        q = policy.q_values({a: obs[0, i] for i, a in enumerate(names)})
        np.testing.assert_allclose(np.stack([q[a] for a in names]), q_ref[0], rtol=1e-6)
    # The masks given win over none: a mask allowing only BACK (4) gets BACK.
    only_back = np.array([0, 0, 0, 0, 1])
    acts = policy.act(
        {a: frames[0][0, i] for i, a in enumerate(names)}, dict.fromkeys(names, only_back)
    )
    assert set(acts.values()) == {4}
    policy.reset()
    q = policy.q_values({a: frames[0][0, i] for i, a in enumerate(names)})
    np.testing.assert_allclose(np.stack([q[a] for a in names]), expected[0][0][0], rtol=1e-6)
    if learned.agent.agent_id:  # positions are the agent ids: all of them at first
        policy.reset()
        with pytest.raises(ConfigError, match="agent_id"):
            policy.act({names[0]: frames[0][0, 0]})
    else:  # an agent acting alone keeps the others' states
        before = policy.hidden.clone()
        policy.act({names[1]: frames[1][0, 1]})
        changed = (policy.hidden != before).any(dim=-1)[0].tolist()
        assert changed == [i == 1 for i in range(len(names))]
    assert isinstance(learned, LearnedPolicy)
