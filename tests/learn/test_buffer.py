"""Episode buffer: exact round trip, chunks, FIFO, persistence, memory."""

from __future__ import annotations

import numpy as np
import torch

from agvmarl.learn.buffer import EpisodeBuffer, Episodes
from agvmarl.learn.envs import env_factory
from agvmarl.learn.networks import AgentNetwork
from agvmarl.learn.rollout import Collector


def collect(max_steps: int = 30, num_envs: int = 3, layout: str = "small") -> Episodes:
    env = env_factory(layout, {"max_steps": max_steps}).make(num_envs)
    agent = AgentNetwork(env.obs_shape, env.n_agents, env.n_actions)
    col = Collector(env, agent, torch.device("cpu"), 0, np.random.default_rng(0))
    (episodes,) = col.collect(max_steps, epsilon=0.5)
    return episodes


def make_buffer(ep: Episodes, capacity: int = 10, **kw: object) -> EpisodeBuffer:
    N, A = ep.mask.shape[2:]
    return EpisodeBuffer(capacity, N, A, ep.obs.shape[3:], ep.state.shape[2:], **kw)


def test_collected_episodes_keep_the_step_after_the_time_limit() -> None:
    ep = collect(max_steps=12)
    assert (ep.length == 12).all()
    assert ep.obs.shape[1] == 13  # T + 1 observations
    assert not ep.terminated.any()  # truncated, not terminated
    assert ep.obs[:, 12].any()  # the final observation is real, not padding
    np.testing.assert_allclose(ep.global_reward[:, :12], ep.reward[:, :12].sum(-1), atol=1e-6)


def test_round_trip_is_exact_for_obs_masks_actions_rewards() -> None:
    ep = collect()
    for compression in (0, 3):
        buf = make_buffer(ep, block=7, compression=compression)
        buf.add(ep)
        for b in range(3):
            d = buf.episode(b)
            T = int(ep.length[b])
            assert d["length"] == T
            np.testing.assert_array_equal(d["obs"], ep.obs[b, : T + 1])
            np.testing.assert_array_equal(d["mask"], ep.mask[b, : T + 1])
            np.testing.assert_array_equal(d["action"][:T], ep.action[b, :T])
            np.testing.assert_array_equal(d["reward"][:T], ep.reward[b, :T])
            np.testing.assert_array_equal(d["global_reward"][:T], ep.global_reward[b, :T])
            np.testing.assert_array_equal(d["terminated"][:T], ep.terminated[b, :T])
            # The visit-count state outgrows the palette: float16, 7 mantissa bits kept.
            np.testing.assert_allclose(d["state"], ep.state[b, : T + 1], rtol=2**-7, atol=1e-7)


def test_palette_overflow_falls_back_to_float16() -> None:
    ep = collect(max_steps=10, num_envs=1)
    ep.obs = ep.obs + np.random.default_rng(0).random(ep.obs.shape, dtype=np.float32)
    buf = make_buffer(ep, float_bits=10)
    buf.add(ep)
    assert buf.codecs["obs"].overflow
    np.testing.assert_allclose(buf.episode(0)["obs"], ep.obs[0], rtol=2**-10)


def test_rewards_stay_exact_and_huge_values_stay_finite_after_overflow() -> None:
    # A PettingZoo env with continuous rewards outgrows the palette at once; the TD
    # targets need the rewards exactly, and float16 would turn |x| > 65504 into inf.
    ep = collect(max_steps=40, num_envs=1)  # 40 x 8 rewards: more than 256 values
    rng = np.random.default_rng(1)
    ep.reward = rng.normal(0, 3, ep.reward.shape).astype(np.float32)
    ep.global_reward = ep.reward.sum(-1)
    ep.obs = ep.obs + 1e5 * rng.random(ep.obs.shape, dtype=np.float32)
    buf = make_buffer(ep, block=4)
    buf.add(ep)
    assert buf.codecs["reward"].overflow and buf.codecs["obs"].overflow
    back = buf.episode(0)
    np.testing.assert_array_equal(back["reward"][:40], ep.reward[0, :40])
    np.testing.assert_array_equal(back["global_reward"][:40], ep.global_reward[0, :40])
    assert np.isfinite(back["obs"]).all()
    np.testing.assert_array_equal(back["obs"], ep.obs[0])
    chunk = buf.sample(2, 5, 2, np.random.default_rng(0))
    assert np.isin(chunk.reward[chunk.valid], ep.reward[0]).all()


def test_chunks_match_the_episode() -> None:
    ep = collect(max_steps=23, num_envs=2)
    buf = make_buffer(ep, block=5)
    buf.add(ep)
    L, burn = 6, 4
    chunks = buf.sample(64, L, burn, np.random.default_rng(0))
    W = burn + L + 1
    assert chunks.obs.shape[:2] == (64, W)
    episodes = [buf.episode(i) for i in range(2)]
    seen_starts = set()
    for i in range(64):
        # Find the episode and start this chunk came from by matching the train part.
        match = None
        for e, d in enumerate(episodes):
            for s in range(0, 23, L):
                n = min(s + L + 1, 24) - s
                if np.array_equal(chunks.obs[i, burn : burn + n], d["obs"][s : s + n]):
                    match = (e, s)
        assert match is not None
        e, s = match
        seen_starts.add(s)
        d = episodes[e]
        m = min(L, 23 - s)
        assert chunks.valid[i, :m].all() and not chunks.valid[i, m:].any()
        np.testing.assert_array_equal(chunks.action[i, :m], d["action"][s : s + m])
        np.testing.assert_array_equal(chunks.reward[i, :m], d["reward"][s : s + m])
        np.testing.assert_array_equal(chunks.mask[i, : m + 1], d["mask"][s : s + m + 1])
        lo = max(0, s - burn)
        np.testing.assert_array_equal(chunks.obs[i, burn - (s - lo) : burn], d["obs"][lo:s])
        # The reset flag marks exactly the episode's first step, if it is in the window.
        expected_reset = np.zeros(W, dtype=bool)
        if s - burn <= 0:
            expected_reset[burn - s] = True
            assert not chunks.obs[i, : burn - s].any()  # padding before the episode
        np.testing.assert_array_equal(chunks.reset[i], expected_reset)
    assert seen_starts == {0, 6, 12, 18}  # aligned chunks, all of them sampled


def test_fifo_capacity_and_state_dict() -> None:
    ep = collect(max_steps=8, num_envs=3)
    buf = make_buffer(ep, capacity=4)
    buf.add(ep)
    buf.add(ep)
    assert len(buf) == 4 and buf.added == 6
    # Oldest first: episodes 2, 0, 1, 2 of the batch remain (the first two were dropped).
    np.testing.assert_array_equal(buf.episode(0)["obs"], ep.obs[2])
    np.testing.assert_array_equal(buf.episode(3)["obs"], ep.obs[2])
    one = sum(r["nbytes"] for r in buf.episodes)
    assert buf.nbytes == one
    other = make_buffer(ep, capacity=4)
    other.load_state_dict(buf.state_dict())
    for i in range(4):
        np.testing.assert_array_equal(other.episode(i)["obs"], buf.episode(i)["obs"])
    a = buf.sample(8, 4, 2, np.random.default_rng(5))
    b = other.sample(8, 4, 2, np.random.default_rng(5))
    np.testing.assert_array_equal(a.obs, b.obs)


def test_storage_is_compact() -> None:
    ep = collect(max_steps=100, num_envs=2)
    buf = make_buffer(ep)
    buf.add(ep)
    raw = ep.obs[0].nbytes + ep.state[0].nbytes
    # float32 obs+state would be ~1.3 MB per 100 steps; stored it is over 10x smaller.
    assert buf.nbytes / 2 < raw / 10


def test_collector_resets_the_gru_state_at_each_episode_start() -> None:
    env = env_factory("small", {"max_steps": 3}).make(2)
    agent = AgentNetwork(env.obs_shape, env.n_agents, env.n_actions)
    col = Collector(env, agent, torch.device("cpu"), 0, np.random.default_rng(0))
    col.collect(2, epsilon=0.0)
    assert col.hidden.abs().sum() > 0  # mid-episode: a real state
    (ep,) = col.collect(1, epsilon=0.0)  # the episode ends, the next one starts
    assert torch.count_nonzero(col.hidden) == 0
    assert col.episodes_started == 4 and (ep.length == 3).all()
