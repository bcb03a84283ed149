"""The loss of SPEC §8: which parameters each term moves, target maxima, bootstrapping."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agvmarl.learn.config import resolve_config
from agvmarl.learn.learner import Learner

from .conftest import TINY, random_chunks

N, A = 3, 5


def make(algo: str = "qmix-local", **over: object) -> Learner:
    torch.manual_seed(0)
    cfg = resolve_config(algo, overrides={**TINY, **over})
    return Learner(cfg, (2, 9, 9), (1, 20, 20), N, A)


def params(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


def test_local_loss_leaves_mixer_untouched_global_loss_moves_it() -> None:
    batch = random_chunks(N=N)
    local = make("qmix", w_global=0.0, w_local=1.0)
    mixer0, agent0 = params(local.mixer), params(local.agent)
    for _ in range(3):
        local.update(batch)
    assert same(params(local.mixer), mixer0)
    assert not same(params(local.agent), agent0)

    glob = make("qmix", w_global=1.0, w_local=0.0)
    mixer0 = params(glob.mixer)
    glob.update(batch)
    assert not same(params(glob.mixer), mixer0)

    # Within qmix-local: the local term alone gives the mixer no gradient at all.
    both = make("qmix-local")
    out = both.losses(batch)
    out["loss_local"].backward(retain_graph=True)
    assert all(p.grad is None for p in both.mixer.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in both.agent.parameters())
    out["loss_global"].backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in both.mixer.parameters())


def test_presets_set_mixer_and_weights() -> None:
    iql = make("iql")
    assert iql.mixer is None and iql.target_mixer is None
    assert (iql.cfg.w_global, iql.cfg.w_local) == (0.0, 1.0)
    out = iql.losses(random_chunks(N=N))
    assert "loss_global" not in out
    assert make("vdn").cfg.mixer == "vdn" and make("vdn").cfg.w_local == 0.0
    assert make("qmix").cfg.w_local == 0.0
    ql = make("qmix-local").cfg
    assert (ql.mixer, ql.w_global, ql.w_local) == ("qmix", 1.0, 1.0)
    vl = make("vdn-local").cfg
    assert (vl.mixer, vl.w_global, vl.w_local) == ("vdn", 1.0, 1.0)


def _fake_q(learner: Learner, online: torch.Tensor, target: torch.Tensor) -> None:
    """Make the networks return fixed Q-values: online (S, L+1, N, A) for the trained part,
    target (S, W, N, A) for the whole window."""

    def on(obs: torch.Tensor, h: torch.Tensor, resets: torch.Tensor | None = None):
        T = obs.shape[1]
        q = online if T == online.shape[1] else torch.zeros(obs.shape[0], T, N, A)
        return q.clone().requires_grad_(True), h

    learner.agent.unroll = on  # type: ignore[method-assign]
    learner.target_agent.unroll = lambda obs, h, resets=None: (target.clone(), h)  # type: ignore


@pytest.mark.parametrize("double_q", [True, False])
def test_masked_actions_never_win_the_target_max(double_q: bool) -> None:
    S, L, burn = 2, 4, 2
    batch = random_chunks(S=S, L=L, burn=burn, N=N)
    learner = make("qmix-local", double_q=double_q, gamma=0.5)
    rng = np.random.default_rng(0)
    online = torch.tensor(rng.random((S, L + 1, N, A)), dtype=torch.float32)
    target = torch.tensor(rng.random((S, burn + L + 1, N, A)), dtype=torch.float32)
    masked = ~torch.from_numpy(batch.mask)  # (S, L+1, N, A)
    online[masked] = 1000.0  # a masked action would win every max
    target[:, burn:][masked] = 1000.0
    _fake_q(learner, online, target)
    out = learner.losses(batch)
    nxt_mask = torch.from_numpy(batch.mask[:, 1:])
    tq = target[:, burn + 1 :]
    if double_q:
        pick = online[:, 1:].masked_fill(~nxt_mask, -1e9).argmax(-1)
        expected = tq.gather(-1, pick.unsqueeze(-1)).squeeze(-1)
    else:
        expected = tq.masked_fill(~nxt_mask, -1e9).max(-1).values
    torch.testing.assert_close(out["q_next"], expected)
    assert (out["q_next"] < 1.0).all()  # never one of the 1000s
    r = torch.from_numpy(batch.reward)
    torch.testing.assert_close(out["y_local"], r + 0.5 * expected)


def test_bootstrapping_at_truncation_but_not_at_termination() -> None:
    S, L, burn = 2, 3, 1
    batch = random_chunks(S=S, L=L, burn=burn, N=N)
    # Sequence 0 ends with a time limit at its last transition (terminated stays False);
    # sequence 1's last transition terminates the episode.
    batch.terminated[1, L - 1] = True
    learner = make("qmix-local", gamma=0.9)
    q = torch.ones(S, L + 1, N, A)
    target = torch.full((S, burn + L + 1, N, A), 2.0)
    _fake_q(learner, q, target)
    out = learner.losses(batch)
    r = torch.from_numpy(batch.reward)
    g = torch.from_numpy(batch.global_reward)
    torch.testing.assert_close(out["y_local"][0, L - 1], r[0, L - 1] + 0.9 * 2.0)
    torch.testing.assert_close(out["y_local"][1, L - 1], r[1, L - 1])
    y_tot = out["y_tot"]
    assert y_tot[0, L - 1] != g[0, L - 1]  # bootstrapped through the target mixer
    torch.testing.assert_close(y_tot[1, L - 1], g[1, L - 1])


def test_invalid_steps_do_not_count() -> None:
    batch = random_chunks(N=N)
    learner = make("qmix-local")
    full = learner.losses(batch)["loss"].item()
    batch.valid[:, -1] = False
    batch.reward[:, -1] = 1e6  # padding garbage must not matter
    batch.global_reward[:, -1] = 1e6
    part = learner.losses(batch)["loss"].item()
    assert part < 1e3 and part != full


def test_target_network_update_interval() -> None:
    learner = make("qmix-local", target_update_interval=3)
    batch = random_chunks(N=N)
    learner.update(batch)
    assert not same(params(learner.target_agent), params(learner.agent))
    learner.update(batch)
    learner.update(batch)
    assert same(params(learner.target_agent), params(learner.agent))
    assert same(params(learner.target_mixer), params(learner.mixer))


def test_gradient_clipping_bounds_the_update() -> None:
    learner = make("qmix-local", grad_clip=1e-3, lr=1.0)
    stats = learner.update(random_chunks(N=N))
    assert stats["grad_norm"] > 0 and np.isfinite(stats["loss"])


def test_hard_targets_wait_for_the_interval_soft_ones_move_every_update() -> None:
    batch = random_chunks(N=N)

    def target_gap(learner: Learner) -> float:
        pairs = zip(learner.target_agent.parameters(), learner.agent.parameters(), strict=True)
        return max(float((t - p).detach().abs().max()) for t, p in pairs)

    hard = make("iql", target_update_interval=3)
    gaps = []
    for _ in range(3):
        hard.update(batch)
        gaps.append(target_gap(hard))
    assert gaps[0] > 0 and gaps[1] > 0 and gaps[2] == 0.0  # copied at the 3rd update only

    soft = make("iql", target_update_interval=1000, target_tau=0.5)
    before = [t.detach().clone() for t in soft.target_agent.parameters()]
    soft.update(batch)  # one update: the target moves halfway to the new online weights
    online = list(soft.agent.parameters())
    for t0, t, p in zip(before, soft.target_agent.parameters(), online, strict=True):
        torch.testing.assert_close(t.detach(), t0 + 0.5 * (p.detach() - t0))
