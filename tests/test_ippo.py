"""GAE, the PPO loss, the KL adaptation, the action heads and the rollout storage, checked
against hand-computed values and torch.distributions."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.distributions import Categorical, Normal, kl_divergence

from training.ippo import (
    ActorCritic,
    CategoricalHead,
    GaussianHead,
    RolloutStorage,
    gae,
    ppo_loss,
    update_kl_coeff,
)

GAMMA, LAM = 0.9, 0.8
REWARDS = torch.tensor([1.0, 2.0, 3.0])
VALUES = torch.tensor([0.5, 1.0, 1.5])


def _gae(next_values, terminated=(0, 0, 0), truncated=(0, 0, 0)):
    return gae(
        REWARDS,
        VALUES,
        torch.tensor(next_values),
        torch.tensor(terminated, dtype=torch.bool),
        torch.tensor(truncated, dtype=torch.bool),
        GAMMA,
        LAM,
    )


def test_gae_without_episode_end():
    # deltas: 1 + .9*1 - .5 = 1.4, 2 + .9*1.5 - 1 = 2.35, 3 + .9*2 - 1.5 = 3.3; gl = .72
    adv, ret = _gae([1.0, 1.5, 2.0])
    expected = torch.tensor([1.4 + 0.72 * (2.35 + 0.72 * 3.3), 2.35 + 0.72 * 3.3, 3.3])
    torch.testing.assert_close(adv, expected)
    torch.testing.assert_close(ret, expected + VALUES)


def test_gae_terminated_bootstraps_nothing_and_cuts_the_trace():
    # next_values[1] is the next episode's first state: must be ignored entirely
    adv, _ = _gae([1.0, 99.0, 2.0], terminated=(0, 1, 0))
    torch.testing.assert_close(adv, torch.tensor([1.4 + 0.72 * 1.0, 2.0 - 1.0, 3.3]))


def test_gae_truncated_bootstraps_final_value_and_cuts_the_trace():
    # V(final obs) = 4: delta1 = 2 + .9*4 - 1 = 4.6; the trace still stops at the boundary
    adv, _ = _gae([1.0, 4.0, 2.0], truncated=(0, 1, 0))
    torch.testing.assert_close(adv, torch.tensor([1.4 + 0.72 * 4.6, 4.6, 3.3]))


def test_gae_broadcasts_world_flags_over_agents():
    rewards = torch.ones(2, 3, 4)
    values = torch.zeros(2, 3, 4)
    terminated = torch.tensor([[True, False, False], [False, False, False]]).unsqueeze(-1)
    adv, _ = gae(
        rewards, values, torch.ones(2, 3, 4), terminated, torch.zeros_like(terminated), 0.5, 1.0
    )
    # world 0 terminated at t=0: A = 1 (no bootstrap); others: 1 + .5 + .5 * (1 + .5)
    assert torch.allclose(adv[0, 0], torch.ones(4))
    assert torch.allclose(adv[0, 1], torch.full((4,), 1.5 + 0.5 * 1.5))
    assert torch.allclose(adv[1], torch.full((3, 4), 1.5))


def test_ppo_loss_matches_hand_computation():
    logp = torch.log(torch.tensor([1.5, 0.5]))
    old = torch.zeros(2)
    adv = torch.tensor([1.0, -1.0])
    values, returns = torch.tensor([1.0, 2.0]), torch.tensor([0.0, 4.0])
    kl, entropy = torch.tensor([0.1, 0.3]), torch.tensor([1.0, 3.0])
    loss, stats = ppo_loss(
        logp,
        old,
        adv,
        values,
        returns,
        kl,
        entropy,
        clip=0.2,
        kl_coeff=0.5,
        vf_coeff=1.0,
        ent_coeff=0.1,
    )
    # surrogate: min(1.5, 1.2) = 1.2 and min(-0.5, -0.8) = -0.8 -> policy loss -0.2
    assert stats["policy_loss"].item() == pytest.approx(-0.2)
    assert stats["value_loss"].item() == pytest.approx(2.5)  # (1 + 4) / 2, no 1/2 factor
    assert stats["kl"].item() == pytest.approx(0.2)
    assert stats["entropy"].item() == pytest.approx(2.0)
    assert stats["clip_frac"].item() == pytest.approx(1.0)
    assert loss.item() == pytest.approx(-0.2 + 0.5 * 0.2 + 2.5 - 0.1 * 2.0)


def test_ppo_loss_gradient_is_zero_where_clipped():
    logp = torch.log(torch.tensor([1.5, 1.1])).requires_grad_()
    loss, _ = ppo_loss(
        logp,
        torch.zeros(2),
        torch.ones(2),
        torch.zeros(2),
        torch.zeros(2),
        torch.zeros(2),
        torch.zeros(2),
        0.2,
        0.0,
        0.0,
        0.0,
    )
    loss.backward()
    # sample 0 is clipped (ratio 1.5 > 1.2 with A > 0): no gradient; sample 1: -r/2
    torch.testing.assert_close(logp.grad, torch.tensor([0.0, -1.1 / 2]))


@pytest.mark.parametrize(
    "kl, expected",
    [(0.03, 0.015), (0.0201, 0.015), (0.02, 0.01), (0.01, 0.01), (0.005, 0.01), (0.004, 0.005)],
)
def test_kl_coefficient_adapts_like_rllib(kl, expected):
    assert update_kl_coeff(0.01, kl, 0.01) == pytest.approx(expected)


def test_gaussian_head_matches_torch_distributions():
    head = GaussianHead(2)
    g = torch.Generator().manual_seed(0)
    old = torch.cat([torch.randn(5, 2, generator=g), 0.3 * torch.randn(5, 2, generator=g)], -1)
    new = torch.cat([torch.randn(5, 2, generator=g), 0.3 * torch.randn(5, 2, generator=g)], -1)
    actions = torch.randn(5, 2, generator=g)
    d_old = Normal(old[:, :2], old[:, 2:].exp())
    d_new = Normal(new[:, :2], new[:, 2:].exp())
    torch.testing.assert_close(head.log_prob(old, actions), d_old.log_prob(actions).sum(-1))
    torch.testing.assert_close(head.entropy(old), d_old.entropy().sum(-1))
    torch.testing.assert_close(head.kl(old, new), kl_divergence(d_old, d_new).sum(-1))
    torch.testing.assert_close(head.kl(old, old), torch.zeros(5))
    assert torch.equal(head.mode(old), old[:, :2])


def test_gaussian_head_samples_reproducibly_and_clips_for_the_env():
    head = GaussianHead(2, low=-1.0, high=1.0)
    params = torch.tensor([[3.0, 0.0, 0.0, 0.0]])
    a = head.sample(params, torch.Generator().manual_seed(7))
    b = head.sample(params, torch.Generator().manual_seed(7))
    assert torch.equal(a, b)
    env = head.to_env(torch.tensor([[3.0, -0.5]]))
    assert env.dtype == np.float32 and np.array_equal(env, [[1.0, -0.5]])
    rand = head.random((4, 3), np.random.default_rng(0))
    assert rand.shape == (4, 3, 2) and rand.min() >= -1 and rand.max() <= 1


def test_categorical_head_matches_torch_distributions():
    head = CategoricalHead(5)
    g = torch.Generator().manual_seed(1)
    old, new = torch.randn(6, 5, generator=g), torch.randn(6, 5, generator=g)
    actions = torch.tensor([0, 1, 2, 3, 4, 0])
    torch.testing.assert_close(
        head.log_prob(old, actions), Categorical(logits=old).log_prob(actions)
    )
    torch.testing.assert_close(head.entropy(old), Categorical(logits=old).entropy())
    torch.testing.assert_close(
        head.kl(old, new), kl_divergence(Categorical(logits=old), Categorical(logits=new))
    )
    samples = head.sample(old.reshape(2, 3, 5), torch.Generator().manual_seed(3))
    assert samples.shape == (2, 3) and samples.dtype == torch.int64
    assert torch.equal(head.mode(old), old.argmax(-1))


def test_actor_critic_init_is_seeded_and_small_at_the_output():
    a, b = ActorCritic(10, 2, False, width=16, seed=3), ActorCritic(10, 2, False, width=16, seed=3)
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb)
    assert a.actor[-1].weight.std() < 0.05 and a.critic[-1].weight.std() < 0.05
    x = torch.randn(7, 10)
    assert a.dist_params(x).shape == (7, 4) and a.value(x).shape == (7,)
    assert ActorCritic(10, 5, True, width=16).dist_params(x).shape == (7, 5)


def test_rollout_storage_shapes_and_flattening_order():
    T, B, N, D, IN = 3, 2, 4, 5, 9
    s = RolloutStorage(T, B, N, D, IN, param_dim=4, action_shape=(2,), store_sets=True)
    assert s.num_samples == T * B * N
    s.obs.copy_(torch.arange(T * B * N * D, dtype=torch.float32).reshape(T, B, N, D))
    s.values.copy_(torch.arange(T * B * N, dtype=torch.float32).reshape(T, B, N))
    flat = s.flat()
    assert flat["obs"].shape == (T * B * N, D) and flat["actions"].shape == (T * B * N, 2)
    assert flat["inputs"].shape == (T * B * N, IN)
    assert flat["set_x"].shape == (T * B * N, N, D) and flat["set_mask"].dtype == torch.bool
    t, b, i = 2, 1, 3
    assert torch.equal(flat["obs"][(t * B + b) * N + i], s.obs[t, b, i])
    assert flat["values"][(t * B + b) * N + i] == s.values[t, b, i]
    flat["values"][0] = -1.0  # views, not copies: no hidden memory traffic
    assert s.values[0, 0, 0] == -1.0
    discrete = RolloutStorage(T, B, N, D, IN, 5, (), torch.int64)
    assert discrete.actions.shape == (T, B, N) and discrete.set_x is None


def test_rollout_storage_returns_use_world_flags():
    s = RolloutStorage(2, 1, 2, 1, 1, 2)
    s.rewards.fill_(1.0)
    s.next_values.fill_(10.0)
    s.terminated[0, 0] = True
    s.compute_returns(gamma=0.5, lam=1.0)
    torch.testing.assert_close(s.advantages[0], torch.ones(1, 2))  # no bootstrap after end
    torch.testing.assert_close(s.returns[1], torch.full((1, 2), 6.0))


@pytest.mark.parametrize("n, size", [(100, 32), (96, 32), (10, 64)])
def test_minibatches_cover_every_sample_once(n, size):
    s = RolloutStorage(n, 1, 1, 1, 1, 2)
    batches = s.minibatches(size, np.random.default_rng(0))
    assert len(batches) == max(1, n // size)
    assert max(len(b) for b in batches) - min(len(b) for b in batches) <= 1
    assert torch.equal(torch.sort(torch.cat(batches)).values, torch.arange(n))
    again = s.minibatches(size, np.random.default_rng(0))
    assert all(torch.equal(a, b) for a, b in zip(batches, again, strict=True))


def test_log_2pi_constant():
    assert GaussianHead(1).entropy(torch.zeros(1, 2)).item() == pytest.approx(
        0.5 * math.log(2 * math.pi * math.e)
    )
