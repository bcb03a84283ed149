"""Every mixer of the registry: built from a run config, Q_tot of the right shape, and a
learner with it that takes a training step; and a mixer added to the registry trains."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from agvmarl.errors import ConfigError
from agvmarl.learn.config import ALGOS, TrainConfig, resolve_config
from agvmarl.learn.learner import Learner
from agvmarl.learn.mixers import MIXERS, make_mixer, no_mixer

from .conftest import TINY, random_chunks

N, A = 3, 5
OBS, STATE = (2, 9, 9), (1, 20, 20)


def algo_training(mixer: str) -> str:
    """An algorithm preset whose mixer is ``mixer`` (a config must name one)."""
    return next(
        algo
        for algo, keys in ALGOS.items()
        if keys.get("mixer") == mixer and keys.get("family", "q") == "q"
    )


def test_algorithms_and_mixers_name_each_other() -> None:
    for algo, keys in ALGOS.items():
        assert keys["mixer"] in MIXERS, f"preset {algo} names an unregistered mixer"
    for name in MIXERS:
        assert algo_training(name)  # StopIteration: no algorithm trains this mixer


@pytest.mark.parametrize("name", list(MIXERS))
def test_each_mixer_forms_q_tot_and_trains(name: str) -> None:
    cfg = resolve_config(algo_training(name), overrides=TINY)
    torch.manual_seed(0)
    mixer = make_mixer(name, N, STATE, cfg)
    if MIXERS[name] is no_mixer:
        assert mixer is None and cfg.w_global == 0.0
    else:
        assert mixer is not None
        q = torch.randn(4, 6, N, requires_grad=True)  # (S, L, N)
        q_tot = mixer(q, torch.rand(4, 6, *STATE))
        assert q_tot.shape == (4, 6) and torch.isfinite(q_tot).all()
        q_tot.sum().backward()
        assert q.grad is not None and q.grad.abs().sum() > 0  # Q_tot depends on every Q^a

    torch.manual_seed(0)
    learner = Learner(cfg, OBS, STATE, N, A)
    assert type(learner.mixer) is type(mixer)
    before = [p.detach().clone() for p in learner.params]
    stats = learner.update(random_chunks(N=N, A=A, obs_shape=OBS, state_shape=STATE))
    assert math.isfinite(stats["loss"]) and stats["loss"] > 0
    assert ("loss_global" in stats) == (mixer is not None)
    assert any(not torch.equal(p, b) for p, b in zip(learner.params, before, strict=True))


def test_a_mixer_added_to_the_registry_is_validated_built_and_trained(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    class MeanMixer(nn.Module):
        def forward(self, q: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
            return q.mean(dim=-1)

    with pytest.raises(ConfigError, match=f"mixer must be one of {', '.join(MIXERS)}; got 'mean'"):
        resolve_config("qmix", overrides={"mixer": "mean"})
    monkeypatch.setitem(MIXERS, "mean", lambda cfg, n_agents, state_shape: MeanMixer())
    monkeypatch.setitem(ALGOS, "mean", {"mixer": "mean", "w_global": 1.0, "w_local": 0.0})
    cfg = resolve_config("mean", overrides=TINY)
    learner = Learner(cfg, OBS, STATE, N, A)
    assert isinstance(learner.mixer, MeanMixer)
    stats = learner.update(random_chunks(N=N, A=A, obs_shape=OBS, state_shape=STATE))
    assert math.isfinite(stats["loss_global"])


def test_unknown_mixer_names_the_known_ones() -> None:
    with pytest.raises(ConfigError, match="unknown mixer 'attention'; known mixers: none, vdn"):
        make_mixer("attention", N, STATE, TrainConfig())
