"""The learners on layouts of any size (issue 15): the state encoder takes any state
height and width, the default network of a 20x20 state is unchanged (checkpoints load),
``state_pool`` bounds the encoder of large states, and a tiny run trains on a 14x22 layout
with side stations and on a generated 30x31 one."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torch import nn

from agvmarl.errors import ConfigError
from agvmarl.learn.config import TrainConfig, resolve_config
from agvmarl.learn.envs import env_factory
from agvmarl.learn.learner import Learner
from agvmarl.learn.mixers import QMixer
from agvmarl.learn.networks import Encoder, conv_sizes
from agvmarl.learn.policy import load_learned_policy
from agvmarl.learn.trainer import Trainer
from agvmarl.sim.episodes import evaluate
from agvmarl.sim.layout import generate_layout

from .conftest import TINY, random_chunks

SIDE = str(Path(__file__).resolve().parents[1] / "fixtures" / "side_stations_14x22.txt")


def n_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def flat_width(encoder: Encoder) -> int:
    """The width of the encoder's last linear layer's input."""
    linear = [m for m in encoder.net if isinstance(m, nn.Linear)][-1]
    return int(linear.in_features)


@pytest.mark.parametrize(
    "hw",
    [(20, 20), (20, 22), (30, 31), (14, 22), (21, 7), (7, 21), (5, 5), (4, 4), (3, 3), (3, 50)]
    + [(2, 50), (1, 1), (1, 9), (100, 100), (33, 64)],
)
@pytest.mark.parametrize("pool", [0, 3])
def test_state_encoder_takes_any_size(hw: tuple[int, int], pool: int) -> None:
    torch.manual_seed(0)
    N, M = 3, 4
    mixer = QMixer(N, (2, *hw), state_pool=pool)
    state = torch.rand(M, 2, *hw, requires_grad=True)
    q = torch.rand(M, N)
    q_tot = mixer(q, state)
    assert q_tot.shape == (M,)
    q_tot.sum().backward()
    assert state.grad is not None and state.grad.abs().sum() > 0
    # The linear layer's width is what the convolutions (and pooling) really give.
    features = mixer.state_encoder.net[:-2](state.detach())
    assert features.shape == (M, flat_width(mixer.state_encoder))
    sizes = conv_sizes(*hw, 2, stride=2)
    h, w = sizes[-1] if sizes else hw
    if pool:
        assert features.shape[1] <= 16 * pool * pool
    else:
        assert features.shape[1] == (16 if len(sizes) == 2 else 8 if sizes else 2) * h * w


def test_conv_sizes() -> None:
    assert conv_sizes(20, 20, 2, 2) == [(9, 9), (4, 4)]
    assert conv_sizes(100, 100, 2, 2) == [(49, 49), (24, 24)]
    assert conv_sizes(3, 3, 2, 2) == [(1, 1)]  # shrinks to 1, then no room for a 3x3
    assert conv_sizes(2, 50, 2, 2) == []
    assert conv_sizes(21, 7, 2, 1) == [(19, 5), (17, 3)]


def test_default_mixer_of_a_20x20_state_is_unchanged() -> None:
    """The parameters of the paper's mixer (and so of every checkpoint trained on a layout of
    at most 20x20) keep their names and shapes, with or without state_pool."""
    expected = {
        "state_encoder.net.0.weight": (8, 1, 3, 3),
        "state_encoder.net.0.bias": (8,),
        "state_encoder.net.2.weight": (16, 8, 3, 3),
        "state_encoder.net.2.bias": (16,),
        "state_encoder.net.5.weight": (64, 256),
        "state_encoder.net.5.bias": (64,),
    }
    for pool in (0, 4, 8):
        mixer = QMixer(8, (1, 20, 20), state_pool=pool)
        shapes = {k: tuple(v.shape) for k, v in mixer.state_dict().items()}
        assert {k: v for k, v in shapes.items() if k.startswith("state_encoder")} == expected
        assert n_params(mixer) == 48_929


def test_parameter_counts_of_a_100x100_state() -> None:
    """The counts docs/learners.md gives: the default encoder grows with the state; state_pool
    keeps its linear layer at most 16 x pool x pool wide."""
    with torch.device("meta"):
        plain = QMixer(500, (1, 100, 100))
        pooled = QMixer(500, (1, 100, 100), state_pool=8)
    assert flat_width(plain.state_encoder) == 16 * 24 * 24
    assert n_params(plain.state_encoder) == 591_136
    assert n_params(plain) == 1_645_729  # the hypernetwork of 500 x 32 weights: 1.04 M
    assert flat_width(pooled.state_encoder) == 16 * 8 * 8
    assert n_params(pooled.state_encoder) == 66_848


def test_pooling_averages_blocks() -> None:
    enc = Encoder((1, 12, 12), [], 5, stride=2, pool=4)
    pool = enc.net[0]
    assert isinstance(pool, nn.AvgPool2d)
    x = torch.arange(144, dtype=torch.float32).reshape(1, 1, 12, 12)
    out = pool(x)
    assert out.shape == (1, 1, 4, 4)
    torch.testing.assert_close(out[0, 0, 1, 2], x[0, 0, 3:6, 6:9].mean())
    # A side the pool does not divide: blocks of ceil(13 / 4) = 4, the last one partial.
    enc13 = Encoder((1, 13, 13), [], 5, stride=2, pool=4)
    y = torch.rand(1, 1, 13, 13)
    out13 = enc13.net[0](y)
    assert out13.shape == (1, 1, 4, 4) and flat_width(enc13) == 16
    torch.testing.assert_close(out13[0, 0, 3, 3], y[0, 0, 12:, 12:].mean())


def test_state_pool_option() -> None:
    assert TrainConfig().state_pool == 0
    assert resolve_config("qmix", overrides={"state_pool": 6}).state_pool == 6
    with pytest.raises(ConfigError, match="state_pool"):
        resolve_config("qmix", overrides={"state_pool": -1})


@pytest.mark.parametrize("state_shape, N", [((1, 14, 22), 10), ((1, 30, 31), 20)])
def test_default_networks_update_on_large_states(state_shape: tuple[int, ...], N: int) -> None:
    torch.manual_seed(0)
    cfg = resolve_config("qmix-local")
    learner = Learner(cfg, (2, 9, 9), state_shape, N, 5)
    before = [p.detach().clone() for p in learner.mixer.parameters()]
    out = learner.update(random_chunks(N=N, state_shape=state_shape))
    assert all(torch.isfinite(torch.tensor(v)) for v in out.values())
    after = list(learner.mixer.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))


@pytest.mark.parametrize("layout", ["side", "generated"])
def test_tiny_qmix_run(layout: str, tmp_path: Path) -> None:
    if layout == "side":
        path = SIDE
    else:
        path = str(tmp_path / "g30.txt")
        lay = generate_layout(block_rows=9, block_cols=10, stations=5, chargers=20, seed=0)
        Path(path).write_text(lay.to_text())
    cfg = resolve_config(
        "qmix", overrides={**TINY, "layout": path, "total_steps": 2, "checkpoint_every": 2}
    )
    spec = env_factory(cfg.layout, cfg.env)
    trainer = Trainer(cfg, spec, tmp_path / "run", progress=False)
    status = trainer.run()
    assert status["state"] == "finished" and status["training_step"] == 2
    state_shape = (1, 14, 22) if layout == "side" else (1, 30, 31)
    assert trainer.learner.mixer.state_shape == state_shape
    policy = load_learned_policy(tmp_path / "run")
    result = evaluate(policy, path, episodes=2, config={"max_steps": 10})
    assert len(result.episodes) == 2 and all(e["collisions"] == 0 for e in result.episodes)
