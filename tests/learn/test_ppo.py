"""The PPO family: every PPO preset trains and resumes, GAE, masked sampling and its
log-probabilities, a generic PettingZoo env, the model round trip."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from agvmarl.learn import load_learned_policy
from agvmarl.learn.api import train
from agvmarl.learn.config import ALGOS, resolve_config
from agvmarl.learn.envs import env_factory
from agvmarl.learn.ppo import (
    PPOCollector,
    RunningMeanStd,
    gae,
    gumbel,
    masked_entropy,
    masked_log_probs,
    np_masked_log_prob,
)
from agvmarl.learn.trainer import Trainer
from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.episodes import evaluate

from .conftest import TINY
from .toyenv import CueEnv

PPO_ALGOS = [name for name, keys in ALGOS.items() if keys.get("family") == "ppo"]

# A few iterations of 4 environments x 8 steps on 20-step episodes, tiny networks.
TINY_PPO = {
    **{k: TINY[k] for k in ("env", "obs_hidden", "rnn_hidden", "head_hidden", "state_embed")},
    "num_envs": 4,
    "rollout_steps": 8,
    "minibatches": 2,
    "ppo_epochs": 2,
    "critic_hidden": 16,
    "total_env_steps": 192,
    "eval_every_env_steps": 64,
    "checkpoint_every_env_steps": 96,
    "eval_episodes": 2,
    "eval_batch": 2,
    "threads": 1,
}


def ppo_trainer(algo: str, out: Path, resume: bool = False, **over: object) -> Trainer:
    cfg = resolve_config(algo, overrides={**TINY_PPO, **over})
    return Trainer(cfg, env_factory(cfg.layout, cfg.env), out, resume=resume, progress=False)


def metric_rows(path: Path) -> list[dict[str, str]]:
    with (path / "metrics.csv").open(newline="") as f:
        out = list(csv.DictReader(f))
    for r in out:
        r.pop("wall_time_s")
    return out


def test_the_ppo_presets_are_registered() -> None:
    from agvmarl.learn.families import FAMILIES

    assert set(PPO_ALGOS) == {"ippo", "mappo", "mappo-local", "mappo-local-relative"}
    assert resolve_config("mappo-local-relative").env == {"observation": "relative"}
    for keys in ALGOS.values():
        assert keys.get("family", "q") in FAMILIES
    assert not resolve_config("ippo").central_critic
    assert resolve_config("mappo").central_critic
    assert resolve_config("mappo-local").w_local > 0


@pytest.mark.parametrize("algo", PPO_ALGOS)
def test_each_ppo_algo_trains_and_resumes_exactly(algo: str, tmp_path: Path) -> None:
    full = ppo_trainer(algo, tmp_path / "full")
    status = full.run()
    assert status["state"] == "finished" and status["env_steps"] >= 192
    assert status["budget"] == {"total": 192, "unit": "env steps"}
    assert status["wall_time_s"] > 0
    steps = [int(r["env_steps"]) for r in metric_rows(tmp_path / "full")]
    assert steps[0] == 0 and len(steps) == 4  # step 0, then every 64 env steps
    part = ppo_trainer(algo, tmp_path / "part")
    assert part.run(stop_at=3)["state"] == "interrupted"  # after 3 iterations (96 steps)
    resumed = ppo_trainer(algo, tmp_path / "part", resume=True)
    assert resumed.step == 3
    assert resumed.run()["state"] == "finished"
    assert metric_rows(tmp_path / "part") == metric_rows(tmp_path / "full")
    for a, b in zip(
        full.learner.agent.parameters(), resumed.learner.agent.parameters(), strict=True
    ):
        assert torch.equal(a, b)
    for a, b in zip(
        full.learner.critic.parameters(), resumed.learner.critic.parameters(), strict=True
    ):
        assert torch.equal(a, b)
    # The model round trip: the loaded actor is the trained one, argmax through choose().
    policy = load_learned_policy(tmp_path / "full")
    obs = torch.rand(2, 8, 2, 9, 9)
    h = policy.agent.init_hidden(2)
    assert torch.equal(policy.agent(obs, h)[0], full.learner.agent(obs, h)[0])
    result = evaluate(policy, lambda n: WarehouseBatch("small", num_envs=n), 2, [5, 6])
    assert all(ep["overridden_actions"] == 0 for ep in result.episodes)


def test_a_recurrent_actor_trains_and_resumes(tmp_path: Path) -> None:
    full = ppo_trainer("mappo", tmp_path / "full", rnn=True)
    full.run()
    part = ppo_trainer("mappo", tmp_path / "part", rnn=True)
    part.run(stop_at=2)
    resumed = ppo_trainer("mappo", tmp_path / "part", resume=True, rnn=True)
    resumed.run()
    assert metric_rows(tmp_path / "part") == metric_rows(tmp_path / "full")
    assert full.learner.agent.recurrent


def gae_reference(
    r: list[float],
    v: list[float],
    v_next: list[float],
    end: list[bool],
    term: list[bool],
    gamma: float,
    lam: float,
) -> list[float]:
    """GAE written out literally: A_t = sum_k (γλ)^k δ_{t+k} within the episode."""
    T = len(r)
    delta = [r[t] + gamma * (0.0 if term[t] else v_next[t]) - v[t] for t in range(T)]
    out = []
    for t in range(T):
        total, factor = 0.0, 1.0
        for k in range(t, T):
            total += factor * delta[k]
            if end[k]:
                break
            factor *= gamma * lam
        out.append(total)
    return out


def test_gae_matches_a_literal_reference() -> None:
    rng = np.random.default_rng(0)
    T = 9
    r = rng.normal(size=T)
    v = rng.normal(size=T)
    v_next = np.append(v[1:], rng.normal())
    end = np.array([0, 0, 1, 0, 0, 0, 1, 0, 0], dtype=bool)
    term = np.array([0, 0, 1, 0, 0, 0, 0, 0, 0], dtype=bool)  # step 6: a time limit
    v_next[6] = 3.0  # the last observation's value, bootstrapped at the time limit
    got = gae(r, v, v_next, end, term, 0.9, 0.8)
    want = gae_reference(list(r), list(v), list(v_next), list(end), list(term), 0.9, 0.8)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    # λ = 1 without ends: the discounted return minus V(s_t), bootstrapped at the end.
    v_next = np.append(v[1:], v_next[-1])
    plain = gae(r, v, v_next, np.zeros(T, bool), np.zeros(T, bool), 0.9, 1.0)
    ret = [
        sum(0.9**k * r[t + k] for k in range(T - t)) + 0.9 ** (T - t) * v_next[-1] for t in range(T)
    ]
    np.testing.assert_allclose(plain, np.array(ret) - v, rtol=1e-5, atol=1e-5)


def test_masked_logits_never_choose_invalid_actions_and_sum_to_one() -> None:
    rng = np.random.default_rng(1)
    logits = torch.from_numpy(rng.normal(size=(200, 5)) * 5).float()
    mask = torch.from_numpy(rng.random((200, 5)) < 0.5)
    mask[:, 0] |= ~mask.any(-1)
    logp = masked_log_probs(logits, mask)
    assert torch.all(logp[~mask] == -torch.inf)
    torch.testing.assert_close(logp.exp().sum(-1), torch.ones(200))
    assert torch.all(mask.gather(1, logp.argmax(-1, keepdim=True)))
    ent = masked_entropy(logp, mask)
    assert torch.all(ent >= 0) and torch.all(ent <= torch.log(mask.sum(-1).float()) + 1e-5)


def test_gumbel_max_samples_the_masked_softmax() -> None:
    logits = np.array([1.0, 0.0, 2.0, -1.0, 0.5], dtype=np.float32)
    mask = np.array([True, True, False, True, True])
    rng = np.random.default_rng(2)
    M = 40_000
    scores = logits + gumbel(rng, (M, 5))
    picks = np.argmax(np.where(mask, scores, -np.inf), axis=1)
    freq = np.bincount(picks, minlength=5) / M
    want = np.exp(np_masked_log_prob(np.tile(logits, (5, 1)), np.tile(mask, (5, 1)), np.arange(5)))
    want[~mask] = 0.0
    np.testing.assert_allclose(freq, want, atol=0.01)  # ~4 standard errors
    assert freq[2] == 0.0


class RecordingBatch(WarehouseBatch):
    """Keeps the state mask (the mask before any AGV commits) of every ``choose``."""

    def choose(self, scores, epsilon=0.0, rng=None, return_masks=True):  # type: ignore[no-untyped-def]
        self.state_masks.append(self.state_mask())
        return super().choose(scores, epsilon, rng, return_masks)


def test_the_stored_log_prob_is_of_the_executed_action_under_the_sequential_mask() -> None:
    env = RecordingBatch("small", num_envs=8)
    env.state_masks = []
    cfg = resolve_config("mappo", overrides={**TINY_PPO, "num_envs": 8})
    from agvmarl.learn.ppo import PPOLearner

    learner = PPOLearner(cfg, env.obs_shape, env.state_shape, env.n_agents, env.n_actions)
    with torch.no_grad():  # sharp logits: the sampled actions are often blocked ones
        for p in learner.agent.head.parameters():
            p.mul_(30.0)
    collector = PPOCollector(
        env, learner.agent, torch.device("cpu"), 0, np.random.default_rng(0), True
    )
    r = collector.collect(30)
    # The executed action is valid under the mask in effect, and never overridden.
    assert np.take_along_axis(r.mask, r.action[..., None], -1).all()
    # The masks in effect are the sequential ones: earlier AGVs' moves changed later AGVs'
    # masks (from the state mask, the mask before anyone commits) at some steps.
    assert (np.stack(env.state_masks) != r.mask).any()
    # The stored log-probability is the masked softmax's at the executed action.
    with torch.no_grad():
        logits, _ = learner.agent.unroll(
            torch.from_numpy(r.obs.swapaxes(0, 1)), learner.agent.init_hidden(8)
        )
        logp = masked_log_probs(logits, torch.from_numpy(r.mask.swapaxes(0, 1)))
        taken = logp.gather(-1, torch.from_numpy(r.action.swapaxes(0, 1))[..., None])[..., 0]
    np.testing.assert_allclose(taken.numpy().swapaxes(0, 1), r.logp, rtol=1e-4, atol=1e-4)
    assert np.isfinite(r.logp).all()


def test_ppo_trains_on_a_generic_pettingzoo_env(tmp_path: Path) -> None:
    cfg = {
        "num_envs": 8,
        "rollout_steps": 10,
        "minibatches": 2,
        "ppo_epochs": 4,
        "lr": 3e-3,
        "total_env_steps": 2400,
        "eval_every_env_steps": 800,
        "checkpoint_every_env_steps": 1200,
        "obs_hidden": 32,
        "head_hidden": 32,
        "rnn_hidden": 32,
        "critic_hidden": 32,
        "threads": 1,
    }
    run = train(lambda: CueEnv(n_agents=2, length=10), algo="mappo", config=cfg, out=tmp_path / "c")
    result = run.evaluate(episodes=4)
    # Random valid actions earn 2 agents x 10 steps / 4 = 5 per episode.
    assert result.mean["episode_reward"] > 12


def test_running_mean_std_equals_the_batch_statistics() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(2.0, 3.0, size=(1000, 2))
    stats = RunningMeanStd(2)
    for part in np.array_split(x, 7):
        stats.update(part)
    np.testing.assert_allclose(stats.mean, x.mean(0))
    np.testing.assert_allclose(stats.var, x.var(0))


def test_ppo_config_errors_are_one_line() -> None:
    from agvmarl.errors import ConfigError

    with pytest.raises(ConfigError, match="central_critic"):
        resolve_config("ippo", overrides={"w_global": 1.0})
    with pytest.raises(ConfigError, match="family"):
        resolve_config("qmix", overrides={"family": "ppo"})
    with pytest.raises(ConfigError, match="minibatches"):
        resolve_config("mappo", overrides={"num_envs": 2, "minibatches": 4})
