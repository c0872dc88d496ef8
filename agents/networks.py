"""Actor-critic stacks: independent (one network per robot, run as one batched op) and shared."""
from __future__ import annotations

import math

import torch
from torch import nn

from warehouse.paths import N_ACTIONS

HIDDEN = 128
ARCHS = ("independent", "shared")
HIDDEN_GAIN, POLICY_GAIN, VALUE_GAIN = math.sqrt(2), 0.01, 1.0


class StackedLinear(nn.Module):
    """G independent linear layers applied at once: (G, B, n_in) -> (G, B, n_out) by one bmm."""

    def __init__(self, groups: int, n_in: int, n_out: int, gain: float):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(groups, n_in, n_out))
        self.bias = nn.Parameter(torch.zeros(groups, 1, n_out))
        with torch.no_grad():
            for g in range(groups):  # each robot's matrix orthogonal on its own, as nn.Linear would be
                w = torch.empty(n_out, n_in)
                nn.init.orthogonal_(w, gain)
                self.weight[g] = w.T

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


def _stacked_mlp(groups: int, n_in: int, n_out: int, head_gain: float, hidden: int) -> nn.Sequential:
    return nn.Sequential(
        StackedLinear(groups, n_in, hidden, HIDDEN_GAIN), nn.Tanh(),
        StackedLinear(groups, hidden, hidden, HIDDEN_GAIN), nn.Tanh(),
        StackedLinear(groups, hidden, n_out, head_gain),
    )


def _linear(n_in: int, n_out: int, gain: float) -> nn.Linear:
    layer = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def _mlp(n_in: int, n_out: int, head_gain: float, hidden: int) -> nn.Sequential:
    return nn.Sequential(_linear(n_in, hidden, HIDDEN_GAIN), nn.Tanh(),
                         _linear(hidden, hidden, HIDDEN_GAIN), nn.Tanh(),
                         _linear(hidden, n_out, head_gain))


class IndependentActorCritic(nn.Module):
    """One actor (obs -> 128 -> 128 -> 5 logits) and one critic (obs -> 128 -> 128 -> 1) per robot;
    the robots' weights are stacked, so all robots run in one batched matmul per layer."""

    arch = "independent"

    def __init__(self, n_robots: int, obs_size: int, hidden: int = HIDDEN):
        super().__init__()
        self.n_robots, self.obs_size, self.hidden = n_robots, obs_size, hidden
        self.actor = _stacked_mlp(n_robots, obs_size, N_ACTIONS, POLICY_GAIN, hidden)
        self.critic = _stacked_mlp(n_robots, obs_size, 1, VALUE_GAIN, hidden)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, N, D) -> action logits (B, N, 5) and values (B, N)."""
        if obs.dim() != 3 or obs.shape[1] != self.n_robots or obs.shape[2] != self.obs_size:
            raise ValueError(f"this model takes observations of shape (batch, {self.n_robots}, {self.obs_size}), "
                             f"got {tuple(obs.shape)}")
        x = obs.transpose(0, 1)  # robots first: (N, B, D)
        return self.actor(x).transpose(0, 1), self.critic(x).squeeze(-1).transpose(0, 1)


class SharedActorCritic(nn.Module):
    """One actor and one critic for every robot (parameter sharing): any robot count."""

    arch = "shared"
    n_robots = None

    def __init__(self, obs_size: int, hidden: int = HIDDEN):
        super().__init__()
        self.obs_size, self.hidden = obs_size, hidden
        self.actor = _mlp(obs_size, N_ACTIONS, POLICY_GAIN, hidden)
        self.critic = _mlp(obs_size, 1, VALUE_GAIN, hidden)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, N, D) -> action logits (B, N, 5) and values (B, N)."""
        return self.actor(obs), self.critic(obs).squeeze(-1)


def make_network(arch: str, n_robots: int, obs_size: int, hidden: int = HIDDEN) -> nn.Module:
    """The actor-critic stack of architecture `arch` ('independent' or 'shared')."""
    if arch == "independent":
        return IndependentActorCritic(n_robots, obs_size, hidden)
    if arch == "shared":
        return SharedActorCritic(obs_size, hidden)
    raise ValueError(f"unknown architecture {arch!r}; choose one of {', '.join(ARCHS)}")


def sample_actions(logits: torch.Tensor, deterministic: bool = False,
                   generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Actions drawn from softmax(logits) (argmax if deterministic) and their log-probabilities."""
    logp_all = torch.log_softmax(logits, dim=-1)
    if deterministic:
        actions = logits.argmax(dim=-1)
    else:
        flat = logp_all.reshape(-1, logits.shape[-1]).exp()
        actions = torch.multinomial(flat, 1, generator=generator).reshape(logits.shape[:-1])
    return actions, logp_all.gather(-1, actions.unsqueeze(-1)).squeeze(-1)


def log_prob_and_entropy(logits: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """log pi(a|s) of the given actions, and the policy's entropy, per robot."""
    logp_all = torch.log_softmax(logits, dim=-1)
    entropy = -(logp_all.exp() * logp_all).sum(-1)
    return logp_all.gather(-1, actions.unsqueeze(-1)).squeeze(-1), entropy


def clip_grad_norm_per_robot(model: nn.Module, max_norm: float) -> torch.Tensor:
    """Clip gradients to `max_norm`, each robot's network on its own (independent learners stay
    independent: one robot's large gradient does not shrink another's step). Returns the norms."""
    params = [p for p in model.parameters() if p.grad is not None]
    if not params:
        return torch.zeros(1)
    if not isinstance(model, IndependentActorCritic):
        return torch.nn.utils.clip_grad_norm_(params, max_norm).reshape(1)
    squares = sum(p.grad.pow(2).reshape(p.shape[0], -1).sum(1) for p in params)
    norms = squares.sqrt()
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for p in params:
        p.grad.mul_(scale.reshape(-1, *([1] * (p.grad.dim() - 1))))
    return norms
