"""PPO maths as pure functions: GAE, the clipped surrogate, the loss, and health diagnostics."""
from __future__ import annotations

from typing import NamedTuple

import torch


def gae(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor, terminated: torch.Tensor,
        ended: torch.Tensor, gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimates and returns over a rollout of T steps (time first).

    delta_t = r_t + gamma * V(s_{t+1}) * (1 - terminated_t) - V(s_t)
    A_t     = delta_t + gamma * lam * (1 - ended_t) * A_{t+1}

    `next_values[t]` is V of the state after step t (for a truncated step, of the episode's true
    last state, not the reset one), so a time limit bootstraps instead of counting as terminal.
    `ended` marks every episode end (terminated or truncated): the next step in the rollout
    belongs to another episode, so the recursion stops there. Returns (advantages, returns).
    """
    not_terminal = 1.0 - terminated.to(values.dtype)
    not_ended = 1.0 - ended.to(values.dtype)
    deltas = rewards + gamma * next_values * not_terminal - values
    advantages = torch.zeros_like(values)
    running = torch.zeros_like(values[0])
    for t in range(values.shape[0] - 1, -1, -1):
        running = deltas[t] + gamma * lam * not_ended[t] * running
        advantages[t] = running
    return advantages, advantages + values


def ratio(new_logp: torch.Tensor, old_logp: torch.Tensor) -> torch.Tensor:
    """Probability ratio pi_new(a|s) / pi_old(a|s), from log-probabilities."""
    return torch.exp(new_logp - old_logp)


def clipped_surrogate(ratio_: torch.Tensor, advantages: torch.Tensor, clip: float) -> torch.Tensor:
    """Actor loss: mean of -min(ratio * A, clamp(ratio, 1 - clip, 1 + clip) * A)."""
    unclipped = ratio_ * advantages
    clipped = torch.clamp(ratio_, 1.0 - clip, 1.0 + clip) * advantages
    return -torch.min(unclipped, clipped).mean()


def value_loss(values: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    """Critic loss: mean squared error between predicted values and GAE returns."""
    return ((values - returns) ** 2).mean()


def total_loss(actor: torch.Tensor, critic: torch.Tensor, entropy: torch.Tensor,
               value_coef: float = 0.5, entropy_coef: float = 0.01) -> torch.Tensor:
    """actor + value_coef * critic - entropy_coef * entropy."""
    return actor + value_coef * critic - entropy_coef * entropy


def approx_kl(ratio_: torch.Tensor) -> torch.Tensor:
    """KL(old || new) estimate mean((ratio - 1) - log ratio): unbiased, never negative."""
    return ((ratio_ - 1.0) - torch.log(ratio_)).mean()


def clip_fraction(ratio_: torch.Tensor, clip: float) -> torch.Tensor:
    """Share of samples whose ratio left [1 - clip, 1 + clip]."""
    return ((ratio_ - 1.0).abs() > clip).float().mean()


def explained_variance(values: torch.Tensor, returns: torch.Tensor) -> float:
    """1 - Var(returns - values) / Var(returns): 1 is a perfect critic, 0 no better than a constant."""
    var = returns.var()
    if var.item() == 0:
        return float("nan")
    return float(1.0 - (returns - values).var() / var)


class LossTerms(NamedTuple):
    """The pieces of one minibatch's PPO loss, and its diagnostics."""

    total: torch.Tensor
    actor: torch.Tensor
    critic: torch.Tensor
    entropy: torch.Tensor
    approx_kl: torch.Tensor
    clip_fraction: torch.Tensor


def ppo_loss(new_logp, old_logp, advantages, values, returns, entropy, clip: float,
             value_coef: float, entropy_coef: float) -> LossTerms:
    """The full PPO loss of a minibatch, with its approx KL and clip fraction."""
    r = ratio(new_logp, old_logp)
    actor = clipped_surrogate(r, advantages, clip)
    critic = value_loss(values, returns)
    mean_entropy = entropy.mean()
    with torch.no_grad():
        kl, clipped = approx_kl(r), clip_fraction(r, clip)
    return LossTerms(total_loss(actor, critic, mean_entropy, value_coef, entropy_coef),
                     actor, critic, mean_entropy, kl, clipped)
