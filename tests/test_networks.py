"""Actor-critic stacks: the batched independent network is N plain networks; sampling and log-probs."""
import math

import pytest
import torch
from torch import nn

from agents.learners.networks import (
    IndependentActorCritic,
    SharedActorCritic,
    StackedLinear,
    clip_grad_norm_per_robot,
    log_prob_and_entropy,
    make_network,
    parameter_count,
    sample_actions,
)

N_ROBOTS, OBS, HIDDEN = 3, 13, 16


def plain_copies(stacked: nn.Sequential) -> list[nn.Sequential]:
    """One nn.Sequential(Linear, Tanh, Linear, Tanh, Linear) per robot, holding that robot's stacked weights."""
    layers = [m for m in stacked if isinstance(m, StackedLinear)]
    nets = []
    for g in range(layers[0].weight.shape[0]):
        linears = []
        for layer in layers:
            n_in, n_out = layer.weight.shape[1:]
            lin = nn.Linear(n_in, n_out)
            with torch.no_grad():
                lin.weight.copy_(layer.weight[g].T)
                lin.bias.copy_(layer.bias[g, 0])
            linears.append(lin)
        nets.append(nn.Sequential(linears[0], nn.Tanh(), linears[1], nn.Tanh(), linears[2]))
    return nets


def independent(seed=0, n_robots=N_ROBOTS, hidden=HIDDEN):
    torch.manual_seed(seed)
    return IndependentActorCritic(n_robots, OBS, hidden)


def randomise_biases(model):
    # biases start at zero; non-zero ones make the equality tests check that biases are used per robot
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("bias"):
                p.normal_()


def test_batched_outputs_equal_separate_plain_networks():
    """Logits and values of the batched model equal those of N separate nn.Sequential networks."""
    model = independent()
    randomise_biases(model)
    actors, critics = plain_copies(model.actor), plain_copies(model.critic)
    obs = torch.randn(7, N_ROBOTS, OBS)
    logits, values = model(obs)
    assert logits.shape == (7, N_ROBOTS, 5) and values.shape == (7, N_ROBOTS)
    for r in range(N_ROBOTS):
        torch.testing.assert_close(logits[:, r], actors[r](obs[:, r]))
        torch.testing.assert_close(values[:, r], critics[r](obs[:, r]).squeeze(-1))


def test_batched_gradients_equal_separate_plain_networks():
    """The same loss through both gives each robot's plain network the gradients of its stacked slice."""
    model = independent()
    randomise_biases(model)
    actors, critics = plain_copies(model.actor), plain_copies(model.critic)
    obs, weights = torch.randn(5, N_ROBOTS, OBS), torch.randn(5, N_ROBOTS, 5)

    logits, values = model(obs)
    ((logits * weights).sum() + (values ** 2).sum()).backward()
    plain_loss = sum((actors[r](obs[:, r]) * weights[:, r]).sum() + (critics[r](obs[:, r]) ** 2).sum()
                     for r in range(N_ROBOTS))
    plain_loss.backward()

    for stacked, plains in ((model.actor, actors), (model.critic, critics)):
        layers = [m for m in stacked if isinstance(m, StackedLinear)]
        for r, plain in enumerate(plains):
            linears = [m for m in plain if isinstance(m, nn.Linear)]
            for layer, lin in zip(layers, linears):
                torch.testing.assert_close(layer.weight.grad[r], lin.weight.grad.T)
                torch.testing.assert_close(layer.bias.grad[r, 0], lin.bias.grad)


def robot_grads(model, robot):
    return [p.grad[robot] for p in model.parameters()]


def test_loss_of_robot_0_leaves_robot_1_gradients_at_zero():
    """Independent learners: robot 0's loss gives robot 1's weights exactly zero gradient."""
    model = independent()
    logits, values = model(torch.randn(4, N_ROBOTS, OBS))
    (logits[:, 0].pow(2).sum() + values[:, 0].pow(2).sum()).backward()
    assert all(g.abs().sum() > 0 for g in robot_grads(model, 0)[::2])  # weights of robot 0 do learn
    for g in robot_grads(model, 1):
        assert torch.count_nonzero(g) == 0


def test_adam_step_on_robot_0_data_leaves_robot_1_weights_unchanged():
    """A full update (loss, per-robot clip, Adam) from robot 0's data alone moves only robot 0."""
    model = independent()
    before = [p.detach().clone() for p in model.parameters()]
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(3):
        opt.zero_grad()
        logits, values = model(torch.randn(4, N_ROBOTS, OBS))
        (logits[:, 0].logsumexp(-1).sum() + values[:, 0].pow(2).sum()).backward()
        clip_grad_norm_per_robot(model, 0.5)
        opt.step()
    for old, new in zip(before, model.parameters()):
        assert not torch.equal(old[0], new[0])
        assert torch.equal(old[1], new[1]) and torch.equal(old[2], new[2])


def set_grads(model, per_robot_scale):
    torch.manual_seed(1)
    for p in model.parameters():
        p.grad = torch.randn_like(p) * torch.tensor(per_robot_scale).reshape(-1, *[1] * (p.dim() - 1))


def robot_norm(model, robot):
    return math.sqrt(sum(float(p.grad[robot].pow(2).sum()) for p in model.parameters()))


def test_per_robot_clipping_clips_each_robot_on_its_own():
    """A robot with huge gradients is clipped to max_norm; one with small gradients is left exactly as it was."""
    model = independent()
    set_grads(model, [100.0, 1e-4, 10.0])
    small_before = [p.grad[1].clone() for p in model.parameters()]
    norms_before = [robot_norm(model, r) for r in range(N_ROBOTS)]
    norms = clip_grad_norm_per_robot(model, max_norm=1.0)
    torch.testing.assert_close(norms, torch.tensor(norms_before), rtol=1e-4, atol=0)
    assert robot_norm(model, 0) == pytest.approx(1.0, rel=1e-4)
    assert robot_norm(model, 2) == pytest.approx(1.0, rel=1e-4)
    for before, p in zip(small_before, model.parameters()):
        assert torch.equal(before, p.grad[1])


def test_shared_network_clipping_uses_the_global_norm():
    """The shared network has one learner: clipping scales all its gradients together."""
    torch.manual_seed(0)
    model = SharedActorCritic(OBS, HIDDEN)
    for p in model.parameters():
        p.grad = torch.ones_like(p)
    total = math.sqrt(sum(p.numel() for p in model.parameters()))
    norms = clip_grad_norm_per_robot(model, 1.0)
    assert norms.shape == (1,) and float(norms) == pytest.approx(total, rel=1e-5)
    assert math.sqrt(sum(float(p.grad.pow(2).sum()) for p in model.parameters())) == pytest.approx(1.0, rel=1e-4)


def assert_orthogonal(matrix, gain):
    """The (n_in, n_out) matrix's smaller side is orthonormal, scaled by `gain` (like nn.init.orthogonal_)."""
    m = matrix if matrix.shape[0] >= matrix.shape[1] else matrix.T
    torch.testing.assert_close(m.T @ m, gain ** 2 * torch.eye(m.shape[1]), atol=1e-4, rtol=1e-4)


def test_orthogonal_init_per_robot_hidden_layers_and_small_policy_head():
    """Hidden layers orthogonal with gain sqrt(2) for every robot; the policy head starts ~0.01, near-uniform."""
    model = independent(hidden=32)
    layers = [m for m in model.actor if isinstance(m, StackedLinear)]
    for g in range(N_ROBOTS):
        assert_orthogonal(layers[0].weight[g], math.sqrt(2))
        assert_orthogonal(layers[1].weight[g], math.sqrt(2))
        assert_orthogonal(layers[2].weight[g], 0.01)
    assert not torch.equal(layers[1].weight[0], layers[1].weight[1])  # each robot drawn on its own
    head = layers[2].weight
    assert head.std() < 0.01 / 2 and torch.count_nonzero(head) == head.numel()
    assert all(torch.count_nonzero(m.bias) == 0 for m in layers)
    logits, _ = model(torch.rand(64, N_ROBOTS, OBS) * 2 - 1)
    assert logits.abs().max() < 0.05  # nearly uniform first policy: exploration starts broad


def test_shared_network_takes_any_robot_count_and_treats_robots_alike():
    """One network for all: any N works, equal observations give equal outputs, each robot its own."""
    torch.manual_seed(0)
    model = make_network("shared", None, OBS, HIDDEN)
    one = torch.randn(2, 1, OBS)
    for n in (1, 4, 9):
        logits, values = model(one.expand(2, n, OBS))
        assert logits.shape == (2, n, 5) and values.shape == (2, n)
        torch.testing.assert_close(logits, logits[:, :1].expand_as(logits))
        torch.testing.assert_close(values, values[:, :1].expand_as(values))
    mixed = torch.randn(2, 5, OBS)  # different observations: each robot answers its own
    logits, values = model(mixed)
    for r in range(5):
        alone_logits, alone_values = model(mixed[:, r:r + 1])
        torch.testing.assert_close(logits[:, r], alone_logits[:, 0])
        torch.testing.assert_close(values[:, r], alone_values[:, 0])


def test_independent_network_rejects_the_wrong_robot_count():
    """Observations of 4 robots (or of the wrong width) fed to a 3-robot model fail loudly, naming both shapes."""
    with pytest.raises(ValueError, match=rf"\(batch, 3, {OBS}\).*\(2, 4, {OBS}\)"):
        independent()(torch.zeros(2, 4, OBS))
    with pytest.raises(ValueError, match=rf"\(batch, 3, {OBS}\).*\(2, 3, {OBS + 1}\)"):
        independent()(torch.zeros(2, 3, OBS + 1))


def test_make_network_rejects_an_unknown_architecture():
    """An unknown arch name is a ValueError listing the known ones."""
    with pytest.raises(ValueError, match="independent, shared"):
        make_network("transformer", 4, OBS)


def test_deterministic_sampling_is_argmax_with_its_log_prob():
    """deterministic=True picks the argmax action and returns its log-softmax."""
    logits = torch.randn(6, 4, 5)
    actions, logp = sample_actions(logits, deterministic=True)
    assert torch.equal(actions, logits.argmax(-1))
    torch.testing.assert_close(logp, torch.log_softmax(logits, -1).gather(-1, actions[..., None])[..., 0])


def test_sampling_frequencies_follow_the_softmax():
    """20k draws from fixed logits land in each action about softmax(logits) of the time."""
    logits = torch.tensor([2.0, 0.0, -1.0, 1.0, 0.5])
    gen = torch.Generator().manual_seed(0)
    actions, _ = sample_actions(logits.expand(20_000, 5), generator=gen)
    freq = torch.bincount(actions, minlength=5).float() / 20_000
    # 4 standard errors of the largest p (~0.5): sqrt(.25 / 20000) ~ .0035
    torch.testing.assert_close(freq, torch.softmax(logits, 0), atol=0.015, rtol=0)


def test_sampling_is_reproducible_per_generator_seed():
    """Same seed, same actions; another seed, other actions."""
    logits = torch.zeros(100, 4, 5)
    first = sample_actions(logits, generator=torch.Generator().manual_seed(3))[0]
    again = sample_actions(logits, generator=torch.Generator().manual_seed(3))[0]
    other = sample_actions(logits, generator=torch.Generator().manual_seed(4))[0]
    assert torch.equal(first, again) and not torch.equal(first, other)
    assert first.dtype == torch.int64 and first.shape == (100, 4)


def test_log_prob_and_entropy_match_torch_categorical():
    """log pi(a) and entropy equal those of torch.distributions.Categorical."""
    logits, actions = torch.randn(8, 3, 5) * 3, torch.randint(0, 5, (8, 3))
    logp, entropy = log_prob_and_entropy(logits, actions)
    dist = torch.distributions.Categorical(logits=logits)
    torch.testing.assert_close(logp, dist.log_prob(actions))
    torch.testing.assert_close(entropy, dist.entropy())


@pytest.mark.parametrize("arch,n_robots,obs_size,hidden", [
    ("independent", 1, 13, 8), ("independent", 3, 17, 32), ("team-obs", 4, 13, 16), ("team-obs", 1, 9, 4),
    ("central", 2, 13, 8), ("central", 3, 5, 12), ("shared", None, 13, 64), ("shared", None, 250, 7)])
def test_parameter_count_by_arithmetic_equals_the_built_network(arch, n_robots, obs_size, hidden):
    # a model file's metadata is checked against this before anything is built: it must be exact
    model = make_network(arch, n_robots, obs_size, hidden)
    assert parameter_count(arch, n_robots, obs_size, hidden) == sum(p.numel() for p in model.parameters())
