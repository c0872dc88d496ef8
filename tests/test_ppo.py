"""PPO maths against hand-computed numbers."""
import math

import pytest
import torch

from agents.learners import ppo

T = torch.tensor


def test_gae_cuts_at_a_terminal_and_does_not_bootstrap_it():
    rewards, values, next_values = T([1.0, 2.0, 3.0]), T([0.5, 1.0, 1.5]), T([1.0, 1.5, 2.0])
    terminated = T([False, True, False])
    adv, ret = ppo.gae(rewards, values, next_values, terminated, ended=terminated, gamma=0.9, lam=0.8)
    # delta = [1 + .9*1 - .5, 2 + 0 - 1, 3 + .9*2 - 1.5] = [1.4, 1.0, 3.3]
    assert adv.tolist() == pytest.approx([1.4 + 0.72 * 1.0, 1.0, 3.3])
    assert ret.tolist() == pytest.approx([2.12 + 0.5, 2.0, 4.8])


def test_gae_bootstraps_through_a_truncation_but_stops_the_recursion():
    rewards, values, next_values = T([1.0, 2.0, 3.0]), T([0.5, 1.0, 1.5]), T([1.0, 1.5, 2.0])
    truncated = T([False, True, False])
    adv, _ = ppo.gae(rewards, values, next_values, torch.zeros(3, dtype=torch.bool), ended=truncated,
                     gamma=0.9, lam=0.8)
    # step 1 bootstraps from V(final state) = 1.5: delta_1 = 2 + .9*1.5 - 1 = 2.35; A_2 is not carried back
    assert adv.tolist() == pytest.approx([1.4 + 0.72 * 2.35, 2.35, 3.3])


def test_gae_without_episode_ends_is_the_discounted_sum_of_deltas():
    rewards, values, next_values = T([[1.0], [0.0]]), T([[0.0], [0.0]]), T([[0.0], [2.0]])
    no = torch.zeros(2, 1, dtype=torch.bool)
    adv, _ = ppo.gae(rewards, values, next_values, no, no, gamma=0.5, lam=1.0)
    # deltas [1, 0 + .5*2] = [1, 1]; A_0 = 1 + .5 * 1
    assert adv[:, 0].tolist() == pytest.approx([1.5, 1.0])


def test_clipped_surrogate_is_pessimistic_both_ways():
    loss = ppo.clipped_surrogate(T([0.5, 1.0, 1.5]), T([1.0, -1.0, 2.0]), clip=0.2)
    assert loss.item() == pytest.approx(-(0.5 - 1.0 + 2.4) / 3)
    loss = ppo.clipped_surrogate(T([0.5, 1.5]), T([-1.0, -1.0]), clip=0.2)
    assert loss.item() == pytest.approx((0.8 + 1.5) / 2)


def test_ratio_and_its_gradient_stop_outside_the_clip():
    new_logp = T([math.log(1.5), math.log(1.1)], requires_grad=True)
    r = ppo.ratio(new_logp, T([0.0, 0.0]))
    assert r.tolist() == pytest.approx([1.5, 1.1])
    ppo.clipped_surrogate(r, T([1.0, 1.0]), clip=0.2).backward()
    assert new_logp.grad.tolist() == pytest.approx([0.0, -1.1 / 2])  # clipped sample gives no gradient


def test_total_loss_combines_the_terms_with_their_coefficients():
    assert ppo.total_loss(T(1.0), T(2.0), T(3.0)).item() == pytest.approx(1 + 0.5 * 2 - 0.01 * 3)
    assert ppo.total_loss(T(1.0), T(2.0), T(3.0), value_coef=1.0, entropy_coef=0.1).item() == pytest.approx(2.7)
    assert ppo.value_loss(T([1.0, 3.0]), T([2.0, 1.0])).item() == pytest.approx((1 + 4) / 2)


def test_approx_kl_clip_fraction_and_explained_variance():
    assert ppo.approx_kl(T([0.5, 2.0])).item() == pytest.approx(((-0.5 + math.log(2)) + (1 - math.log(2))) / 2)
    assert ppo.approx_kl(T([1.0, 1.0])).item() == 0.0
    assert ppo.clip_fraction(T([0.5, 1.1, 1.3, 0.85]), clip=0.2).item() == 0.5
    returns = T([1.0, 2.0, 3.0, 4.0])
    assert ppo.explained_variance(returns, returns) == pytest.approx(1.0)
    assert ppo.explained_variance(torch.full((4,), 2.5), returns) == pytest.approx(0.0)
    assert ppo.explained_variance(T([1.0, 2.0, 3.0, 5.0]), returns) == pytest.approx(1 - 0.25 / (5 / 3))


def test_ppo_loss_bundles_the_terms():
    terms = ppo.ppo_loss(new_logp=T([0.0, 0.0]), old_logp=T([0.0, 0.0]), advantages=T([1.0, -1.0]),
                         values=T([1.0, 1.0]), returns=T([2.0, 0.0]), entropy=T([1.0, 2.0]),
                         clip=0.2, value_coef=0.5, entropy_coef=0.01)
    assert terms.actor.item() == pytest.approx(0.0)
    assert terms.critic.item() == pytest.approx(1.0)
    assert terms.total.item() == pytest.approx(0.5 - 0.015)
    assert terms.approx_kl.item() == 0.0 and terms.clip_fraction.item() == 0.0
