"""Agent network, mixers: shapes, monotonicity, VDN, GRU resets."""

from __future__ import annotations

import pytest
import torch

from agvmarl.errors import ConfigError
from agvmarl.learn.config import TrainConfig
from agvmarl.learn.mixers import QMixer, VDNMixer, make_mixer
from agvmarl.learn.networks import AgentNetwork


def test_agent_network_shapes_cnn_and_mlp() -> None:
    for obs_shape in [(2, 9, 9), (7,)]:
        net = AgentNetwork(obs_shape, n_agents=3, n_actions=5, agent_id=True)
        obs = torch.rand(4, 3, *obs_shape)
        q, h = net(obs, net.init_hidden(4))
        assert q.shape == (4, 3, 5) and h.shape == (4, 3, 64)
        q_seq, h_seq = net.unroll(torch.rand(4, 6, 3, *obs_shape), net.init_hidden(4))
        assert q_seq.shape == (4, 6, 3, 5) and h_seq.shape == (4, 3, 64)
    assert net.encoder.image is None  # flat vectors get the MLP encoder


def test_unroll_equals_step_by_step() -> None:
    torch.manual_seed(0)
    net = AgentNetwork((2, 9, 9), n_agents=2, n_actions=5)
    obs = torch.rand(3, 7, 2, 2, 9, 9)
    q_seq, h_seq = net.unroll(obs, net.init_hidden(3))
    h = net.init_hidden(3)
    for t in range(7):
        q, h = net(obs[:, t], h)
        torch.testing.assert_close(q, q_seq[:, t], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(h, h_seq, rtol=1e-5, atol=1e-6)


def test_hidden_state_reset_exactly_at_episode_start() -> None:
    """With a reset before step t the outputs from t on equal a fresh unroll from t, and
    the outputs before t are unaffected; without it they differ."""
    torch.manual_seed(1)
    net = AgentNetwork((2, 9, 9), n_agents=2, n_actions=5)
    obs = torch.rand(2, 8, 2, 2, 9, 9)
    h0 = torch.rand(2, 2, 64)
    resets = torch.zeros(2, 8, dtype=torch.bool)
    resets[0, 5] = True  # sequence 0: a new episode starts at step 5
    q, _ = net.unroll(obs, h0, resets)
    fresh, _ = net.unroll(obs[:1, 5:], net.init_hidden(1))
    torch.testing.assert_close(q[:1, 5:], fresh, rtol=1e-5, atol=1e-6)
    plain, _ = net.unroll(obs, h0)
    torch.testing.assert_close(q[:, :5], plain[:, :5], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(q[1], plain[1], rtol=1e-5, atol=1e-6)  # no reset there
    assert not torch.allclose(q[0, 5:], plain[0, 5:])
    # A reset at step 0 ignores the incoming hidden state.
    resets0 = torch.zeros(2, 8, dtype=torch.bool)
    resets0[:, 0] = True
    q0, _ = net.unroll(obs, h0, resets0)
    torch.testing.assert_close(q0, net.unroll(obs, net.init_hidden(2))[0])


def test_qmix_is_monotone_in_every_agent_q() -> None:
    torch.manual_seed(2)
    mixer = QMixer(n_agents=4, state_shape=(1, 20, 20))
    for p in mixer.parameters():  # large random weights: monotonicity must not depend on luck
        torch.nn.init.normal_(p, std=1.0)
    q = torch.randn(64, 4, requires_grad=True)
    state = torch.rand(64, 1, 20, 20)
    mixer(q, state).sum().backward()
    assert (q.grad >= 0).all()
    # Raising any one agent's Q never lowers Q_tot.
    with torch.no_grad():
        base = mixer(q, state)
        for a in range(4):
            bumped = q.clone()
            bumped[:, a] += torch.rand(64) * 3
            assert (mixer(bumped, state) >= base - 1e-5).all()
    w1, _, w2, _ = mixer.weights(state)
    assert (w1 >= 0).all() and (w2 >= 0).all()


def test_qmix_depends_on_state_and_handles_leading_dims() -> None:
    torch.manual_seed(3)
    mixer = QMixer(n_agents=3, state_shape=(1, 20, 20))
    q = torch.randn(2, 5, 3)
    s1, s2 = torch.rand(2, 5, 1, 20, 20), torch.rand(2, 5, 1, 20, 20)
    out = mixer(q, s1)
    assert out.shape == (2, 5)
    assert not torch.allclose(out, mixer(q, s2))
    torch.testing.assert_close(out[1, 2], mixer(q[1:2, 2], s1[1:2, 2])[0])


def test_vdn_is_the_sum_and_iql_has_no_mixer() -> None:
    q = torch.randn(3, 6, 4)
    torch.testing.assert_close(VDNMixer()(q, None), q.sum(-1))
    assert make_mixer("none", 4, (1, 20, 20), TrainConfig()) is None
    assert list(VDNMixer().parameters()) == []


def test_shared_network_drives_another_number_of_agents() -> None:
    net = AgentNetwork((2, 9, 9), n_agents=3, n_actions=5)
    obs = torch.rand(2, 7, 2, 9, 9)
    q, h = net(obs, net.init_hidden(2, n_agents=7))
    assert q.shape == (2, 7, 5) and h.shape == (2, 7, 64)
    # Each agent's Q depends only on its own observation: the first 3 of 7 equal a 3-agent call.
    q3, _ = net(obs[:, :3], net.init_hidden(2))
    torch.testing.assert_close(q[:, :3], q3)
    with_id = AgentNetwork((2, 9, 9), n_agents=3, n_actions=5, agent_id=True)
    with_id.init_hidden(2, n_agents=3)  # its own N is fine
    with pytest.raises(ConfigError, match="agent_id on 3 agents: it cannot control 7"):
        with_id.init_hidden(2, n_agents=7)
