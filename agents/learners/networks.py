"""Actor-critic stacks for the four learner architectures (the paper's names in brackets):

- independent: one network per robot on its own observation (fully decentralised; IPPO);
- shared: one network for every robot, each robot's own observation in, its move out
  ("learning centralised");
- team-obs: one network per robot whose input also holds every other robot's position and goal
  ("learning decentralised");
- central: one network sees every robot's observation and picks the joint action out of 5^N
  (fully centralised; N <= 3).

With an image observation (the paper's: planes of the whole map after the robot's own numbers), each
architecture reads it through the paper's CNN (`ImageEncoder`): two pairs of 3x3 convolutions, each
pair then 2x2 max-pooling, flattened beside the robot's own numbers, then the same dense layers.
Independent and team-obs robots have a CNN each (one grouped convolution runs them all); shared and
central read every robot's image with one CNN.

Every model maps observations (B, N, D) to logits (B, L, A) and values (B, L) for its L learners:
L = N robots (A = 5 moves) for the first three, L = 1 team learner (A = 5^N joint moves) for
central. `robot_actions` turns the learners' actions back into each robot's move and
`learner_rewards` turns the robots' rewards into each learner's.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from warehouse.paths import N_ACTIONS

HIDDEN = 128
ARCHS = ("independent", "shared", "team-obs", "central")
MAX_CENTRAL_ROBOTS = 4  # 5^4 = 625 joint actions (the paper's argument: it blows up; benchmarks.paper measures it)
# channels of the CNN's two pairs of convolutions (the paper does not give them): the narrower pair trains several
# times faster on one core than (16, 32) and learns as well on the paper's maps (measured: docs/learning.md)
CONV_WIDTHS = (8, 16)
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


def orthogonal_linear(n_in: int, n_out: int, gain: float) -> nn.Linear:
    layer = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def mlp(n_in: int, n_out: int, head_gain: float, hidden: int, activation=nn.Tanh) -> nn.Sequential:
    return nn.Sequential(orthogonal_linear(n_in, hidden, HIDDEN_GAIN), activation(),
                         orthogonal_linear(hidden, hidden, HIDDEN_GAIN), activation(),
                         orthogonal_linear(hidden, n_out, head_gain))


def pooled_side(side: int) -> int:
    """A side of the image after the CNN's two 2x2 poolings (ceil mode: a 3-cell side keeps one cell)."""
    return -(-(-(-side // 2)) // 2)


class ImageEncoder(nn.Module):
    """The paper's CNN over each robot's image, its flat output beside the robot's own numbers:
    (B, N, D) -> (B, N, out_size). With `groups` = N every robot has its own CNN, all run by one
    grouped convolution per layer; with groups = 1 one CNN reads every robot's image."""

    def __init__(self, image: tuple[int, int, int], obs_size: int, groups: int = 1, widths=CONV_WIDTHS):
        super().__init__()
        self.image, self.groups = tuple(int(x) for x in image), int(groups)
        planes, h, w = self.image
        self.n_scalars = obs_size - planes * h * w
        if self.n_scalars < 0:
            raise ValueError(f"an image of {planes}x{h}x{w} does not fit observations of {obs_size} numbers")
        layers, n_in = [], planes
        for width in widths:
            layers += [_conv(n_in, width, groups), nn.ReLU(), _conv(width, width, groups), nn.ReLU(),
                       nn.MaxPool2d(2, ceil_mode=True)]
            n_in = width
        self.trunk = nn.Sequential(*layers)
        self.out_size = self.n_scalars + widths[-1] * pooled_side(h) * pooled_side(w)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        b, n, _ = obs.shape
        planes, h, w = self.image
        own, image = obs[..., :self.n_scalars], obs[..., self.n_scalars:]
        if self.groups == 1:  # robots as the batch
            image = image.reshape(b * n, planes, h, w)
        else:  # robots as groups of channels
            image = image.reshape(b, n * planes, h, w)
        features = self.trunk(image).reshape(b, n, -1)
        return torch.cat([own, features], dim=-1)


def _conv(n_in: int, n_out: int, groups: int) -> nn.Conv2d:
    layer = nn.Conv2d(n_in * groups, n_out * groups, 3, padding=1, groups=groups)
    nn.init.kaiming_normal_(layer.weight, nonlinearity="relu")  # each group's fan-in is its own n_in x 9
    nn.init.zeros_(layer.bias)
    return layer


def conv_parameters(image, groups: int = 1, widths=CONV_WIDTHS) -> int:
    """How many numbers ImageEncoder(image, ..., groups) holds, by arithmetic."""
    total, n_in = 0, image[0]
    for width in widths:
        total += groups * ((n_in * 9 + 1) * width + (width * 9 + 1) * width)
        n_in = width
    return total


def conv_activations(image, widths=CONV_WIDTHS) -> int:
    """Numbers the CNN makes from one image on its way (each convolution's output and its ReLU's, each pooling's):
    what a training batch holds per sample, for its memory estimate."""
    total, (_, h, w) = 0, image
    for width in widths:
        total += 4 * width * h * w
        h, w = -(-h // 2), -(-w // 2)
        total += width * h * w
    return total


def encoded_size(obs_size: int, image) -> int:
    """Numbers a robot's dense layers read: its observation, or the CNN's output beside its own numbers."""
    if image is None:
        return obs_size
    planes, h, w = image
    return obs_size - planes * h * w + CONV_WIDTHS[-1] * pooled_side(h) * pooled_side(w)


class PerRobotMoves:
    """Mixin of the architectures whose learners are the robots themselves."""

    per_robot = True

    @staticmethod
    def robot_actions(actions: torch.Tensor) -> torch.Tensor:
        """Learners' actions (B, L) -> each robot's move (B, N): the same thing here."""
        return actions

    @staticmethod
    def learner_rewards(rewards: torch.Tensor) -> torch.Tensor:
        """Robots' rewards (B, N) -> each learner's: its own robot's reward."""
        return rewards


def _check_obs(model: nn.Module, obs: torch.Tensor) -> None:
    if obs.dim() != 3 or obs.shape[1] != model.n_robots or obs.shape[2] != model.obs_size:
        raise ValueError(f"this model takes observations of shape (batch, {model.n_robots}, {model.obs_size}), "
                         f"got {tuple(obs.shape)}")


class IndependentActorCritic(PerRobotMoves, nn.Module):
    """One actor (obs -> 128 -> 128 -> 5 logits) and one critic (obs -> 128 -> 128 -> 1) per robot;
    the robots' weights are stacked, so all robots run in one batched matmul per layer. With an
    image, each robot's CNN (one grouped convolution for all) feeds both its actor and its critic."""

    arch = "independent"
    independent_learners = True  # each robot's loss, advantages and gradient norm are its own

    def __init__(self, n_robots: int, obs_size: int, hidden: int = HIDDEN, image=None):
        super().__init__()
        self.n_robots, self.obs_size, self.hidden = n_robots, obs_size, hidden
        self.image = None if image is None else tuple(image)
        if image is not None:  # only then: a vector model keeps the state_dict keys it always had
            self.encoder = ImageEncoder(image, obs_size, groups=n_robots)
        n_in = self.input_size
        self.actor = _stacked_mlp(n_robots, n_in, N_ACTIONS, POLICY_GAIN, hidden)
        self.critic = _stacked_mlp(n_robots, n_in, 1, VALUE_GAIN, hidden)

    @property
    def input_size(self) -> int:
        """Numbers each robot's dense layers read."""
        return encoded_size(self.obs_size, self.image)

    def inputs(self, obs: torch.Tensor) -> torch.Tensor:
        """What each robot's dense layers read: its own observation (through its CNN, with an image)."""
        return _encoded(self, obs)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, N, D) -> action logits (B, N, 5) and values (B, N)."""
        _check_obs(self, obs)
        x = self.inputs(obs).transpose(0, 1)  # robots first: (N, B, D)
        return self.actor(x).transpose(0, 1), self.critic(x).squeeze(-1).transpose(0, 1)


def _encoded(model: nn.Module, obs: torch.Tensor) -> torch.Tensor:
    """A model's observations as its dense layers read them: through its CNN if it has one."""
    return model.encoder(obs) if model.image is not None else obs


def team_slots(image) -> int:
    """Numbers of each other robot a team-obs robot is told: its (row, col) and goal (row, col); with an image,
    which holds no goal, its (row, col)."""
    return 4 if image is None else 2


def team_observation(obs: torch.Tensor, slots: int = 4, own: torch.Tensor | None = None) -> torch.Tensor:
    """(B, N, D) -> (B, N, D' + slots (N-1)): each robot's own input (`own`, by default its observation), then the
    first `slots` observation numbers of every other robot, in robot order (slots 0-3: position and goal)."""
    n = obs.shape[1]
    others = torch.tensor([[j for j in range(n) if j != i] for i in range(n)], dtype=torch.long,
                          device=obs.device).reshape(n, max(n - 1, 0))
    where = obs[..., :slots][:, others]  # (B, N, N-1, slots)
    return torch.cat([obs if own is None else own, where.reshape(obs.shape[0], n, slots * (n - 1))], dim=-1)


class TeamObsActorCritic(IndependentActorCritic):
    """Independent networks, one per robot, each also told where every other robot is and is going."""

    arch = "team-obs"

    @property
    def input_size(self) -> int:
        """Own input plus team_slots numbers per other robot."""
        return encoded_size(self.obs_size, self.image) + team_slots(self.image) * (self.n_robots - 1)

    def inputs(self, obs: torch.Tensor) -> torch.Tensor:
        """Own input plus every other robot's position (and goal, without an image)."""
        return team_observation(obs, team_slots(self.image), _encoded(self, obs))


class CentralActorCritic(nn.Module):
    """One actor over the joint action (5^N logits) and one critic of the team's return, both
    reading every robot's observation at once. The joint action is sum_i a_i * 5^i. With an image,
    one CNN reads each robot's image and the dense layers read all of them side by side."""

    arch = "central"
    per_robot = False
    independent_learners = False

    def __init__(self, n_robots: int, obs_size: int, hidden: int = HIDDEN, image=None):
        super().__init__()
        check_arch("central", n_robots)
        self.n_robots, self.obs_size, self.hidden = n_robots, obs_size, hidden
        self.image = None if image is None else tuple(image)
        if image is not None:
            self.encoder = ImageEncoder(image, obs_size)
        self.n_joint = N_ACTIONS ** n_robots
        n_in = n_robots * encoded_size(obs_size, self.image)
        self.actor = mlp(n_in, self.n_joint, POLICY_GAIN, hidden)
        self.critic = mlp(n_in, 1, VALUE_GAIN, hidden)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, N, D) -> joint-action logits (B, 1, 5^N) and team values (B, 1)."""
        _check_obs(self, obs)
        x = _encoded(self, obs).reshape(obs.shape[0], 1, -1)
        return self.actor(x), self.critic(x).squeeze(-1)

    def robot_actions(self, joint: torch.Tensor) -> torch.Tensor:
        """Joint actions (B, 1) -> each robot's move (B, N)."""
        return decode_joint(joint[..., 0], self.n_robots)

    @staticmethod
    def learner_rewards(rewards: torch.Tensor) -> torch.Tensor:
        """Robots' rewards (B, N) -> the team learner's (B, 1): their sum."""
        return rewards.sum(dim=-1, keepdim=True)


def encode_joint(actions: torch.Tensor) -> torch.Tensor:
    """Per-robot moves (..., N) -> joint action index sum_i a_i * 5^i (...)."""
    place = N_ACTIONS ** torch.arange(actions.shape[-1], device=actions.device)
    return (actions * place).sum(-1)


def decode_joint(joint: torch.Tensor, n_robots: int) -> torch.Tensor:
    """Joint action indices (...) -> per-robot moves (..., N); the inverse of encode_joint."""
    place = N_ACTIONS ** torch.arange(n_robots, device=joint.device)
    return torch.div(joint.unsqueeze(-1), place, rounding_mode="floor") % N_ACTIONS


def check_arch(arch: str, n_robots: int | None) -> None:
    """Raise ValueError for an unknown architecture, or central above MAX_CENTRAL_ROBOTS robots."""
    if arch not in ARCHS:
        raise ValueError(f"unknown architecture {arch!r}; choose one of {', '.join(ARCHS)}")
    if arch == "central" and n_robots is not None and n_robots > MAX_CENTRAL_ROBOTS:
        raise ValueError(f"arch 'central' picks one joint action out of 5^N: allowed for at most "
                         f"{MAX_CENTRAL_ROBOTS} robots, got {n_robots} (5^{n_robots} = {N_ACTIONS ** n_robots:,} choices)")


class SharedActorCritic(PerRobotMoves, nn.Module):
    """One actor and one critic for every robot (parameter sharing): any robot count. With an image,
    one CNN reads every robot's image and feeds both."""

    arch = "shared"
    n_robots = None
    independent_learners = False

    def __init__(self, obs_size: int, hidden: int = HIDDEN, image=None):
        super().__init__()
        self.obs_size, self.hidden = obs_size, hidden
        self.image = None if image is None else tuple(image)
        if image is not None:
            self.encoder = ImageEncoder(image, obs_size)
        n_in = encoded_size(obs_size, self.image)
        self.actor = mlp(n_in, N_ACTIONS, POLICY_GAIN, hidden)
        self.critic = mlp(n_in, 1, VALUE_GAIN, hidden)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, N, D) -> action logits (B, N, 5) and values (B, N)."""
        x = _encoded(self, obs)
        return self.actor(x), self.critic(x).squeeze(-1)


_ARCHS_BY_ROBOT_COUNT = {"independent": IndependentActorCritic, "team-obs": TeamObsActorCritic,
                         "central": CentralActorCritic}


def _mlp_parameters(n_in: int, n_out: int, hidden: int) -> int:
    return (n_in + 1) * hidden + (hidden + 1) * hidden + (hidden + 1) * n_out


def parameter_count(arch: str, n_robots: int | None, obs_size: int, hidden: int = HIDDEN, image=None) -> int:
    """How many numbers `make_network(arch, n_robots, obs_size, hidden, image)` holds, by arithmetic: a model
    file's metadata can be checked against its size before anything is built (tests hold it to numel)."""
    check_arch(arch, n_robots)
    n_in = encoded_size(obs_size, image)
    conv = 0 if image is None else conv_parameters(image, n_robots if arch in ("independent", "team-obs") else 1)
    if arch == "shared":
        return conv + _mlp_parameters(n_in, N_ACTIONS, hidden) + _mlp_parameters(n_in, 1, hidden)
    if arch == "central":
        n_in *= n_robots
        return conv + _mlp_parameters(n_in, N_ACTIONS ** n_robots, hidden) + _mlp_parameters(n_in, 1, hidden)
    if arch == "team-obs":  # as TeamObsActorCritic.input_size
        n_in += team_slots(image) * (n_robots - 1)
    return conv + n_robots * (_mlp_parameters(n_in, N_ACTIONS, hidden) + _mlp_parameters(n_in, 1, hidden))


def make_network(arch: str, n_robots: int, obs_size: int, hidden: int = HIDDEN, image=None) -> nn.Module:
    """The actor-critic stack of architecture `arch` (one of ARCHS); `image` (planes, H, W) when the
    observations end in an image, which a CNN then reads."""
    check_arch(arch, n_robots)
    if arch == "shared":
        return SharedActorCritic(obs_size, hidden, image)
    return _ARCHS_BY_ROBOT_COUNT[arch](n_robots, obs_size, hidden, image)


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


def preference_order(logits: torch.Tensor, deterministic: bool = False,
                     generator: torch.Generator | None = None) -> torch.Tensor:
    """(..., 5) logits -> (..., 5) actions best first: sampled without replacement from
    softmax(logits) by Gumbel top-k (by descending logit if deterministic)."""
    if deterministic:
        return logits.argsort(dim=-1, descending=True)
    uniform = torch.rand(logits.shape, generator=generator, device=logits.device).clamp_(1e-20, 1.0)
    return (logits - torch.log(-torch.log(uniform))).argsort(dim=-1, descending=True)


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
    # every parameter is robot-major: stacked weights (N, ...), grouped convolutions (N x out, ...) with each
    # robot's rows together, so (N, -1) holds one robot's numbers per row
    n = model.n_robots
    squares = sum(p.grad.pow(2).reshape(n, -1).sum(1) for p in params)
    norms = squares.sqrt()
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for p in params:
        p.grad.view(n, -1).mul_(scale[:, None])
    return norms
