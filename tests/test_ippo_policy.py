"""agents/learners/ippo_policy.py: a learned actor behind policy.act(engine): sampled from its softmax by its own
seeded generator, argmax if deterministic, refused on a world it does not fit (other tests, through checkpoints
and the factory: test_checkpoint.py, test_view_policy.py, test_shield.py)."""
import numpy as np
import pytest
import torch

from agents.learners.checkpoint import CheckpointError
from agents.learners.ippo_policy import IPPOPolicy
from agents.learners.networks import make_network
from warehouse.engine import Engine, WorldConfig

torch.set_num_threads(1)
META = {"solver_features": False, "image": None}


def network(arch="independent", robots=2, obs=13, seed=0):
    torch.manual_seed(seed)
    return make_network(arch, robots, obs, 8)


def engine(robots=2, envs=3, **world):
    return Engine(WorldConfig(n_robots=robots, **world), n_envs=envs, seed=1)


def test_actions_are_one_move_per_robot_per_env():
    actions = IPPOPolicy(network(), META).act(engine())
    assert actions.shape == (3, 2) and actions.dtype == np.int64 and ((0 <= actions) & (actions < 5)).all()


def test_deterministic_play_takes_each_robots_most_likely_move():
    model, world = network(), engine(envs=16)
    logits = model(torch.as_tensor(world.observe()))[0]
    assert np.array_equal(IPPOPolicy(model, META, deterministic=True).act(world), logits.argmax(-1).numpy())


def test_sampling_follows_the_softmax():
    model = network("shared", robots=None)
    with torch.no_grad():  # every observation gets the same logits, so the draws can be counted
        model.actor[-1].weight.zero_()
        model.actor[-1].bias.copy_(torch.log(torch.tensor([0.1, 0.2, 0.3, 0.4, 1e-6])))
    actions = IPPOPolicy(model, META, seed=3).act(engine(robots=1, envs=8000))
    shares = np.bincount(actions.ravel(), minlength=5) / actions.size
    assert np.allclose(shares, [0.1, 0.2, 0.3, 0.4, 0.0], atol=0.02)


def test_a_seed_gives_the_same_draws_and_the_global_rng_is_left_alone():
    model, world = network(), engine(envs=64)
    state = torch.random.get_rng_state()
    a = IPPOPolicy(model, META, seed=7).act(world)
    assert torch.equal(torch.random.get_rng_state(), state)
    assert np.array_equal(a, IPPOPolicy(model, META, seed=7).act(world))
    assert not np.array_equal(a, IPPOPolicy(model, META, seed=8).act(world))
    policy = IPPOPolicy(model, META, seed=7)
    policy.act(world)
    assert not np.array_equal(a, policy.act(world))  # the generator moves on between calls


def test_a_joint_model_plays_its_joint_move_as_each_robots_move():
    model = network("central", robots=2)
    world = engine(envs=5)
    joint = model(torch.as_tensor(world.observe()))[0].argmax(-1)
    actions = IPPOPolicy(model, META, deterministic=True).act(world)
    assert np.array_equal(actions, model.robot_actions(joint).numpy())


def test_preferences_rank_all_five_moves_best_first():
    model, world = network(), engine(envs=10)
    order = IPPOPolicy(model, META, seed=0).preferences(world)
    assert order.shape == (10, 2, 5) and (np.sort(order, axis=-1) == np.arange(5)).all()
    logits = model(torch.as_tensor(world.observe()))[0]
    best_first = IPPOPolicy(model, META, deterministic=True).preferences(world)
    assert np.array_equal(best_first, logits.argsort(-1, descending=True).numpy())


def test_the_shield_needs_a_per_robot_model():
    with pytest.raises(ValueError, match="needs a per-robot policy; a 'central' model"):
        IPPOPolicy(network("central"), META).preferences(engine())


def test_a_world_the_model_does_not_fit_is_refused_naming_both_sides():
    with pytest.raises(CheckpointError, match="trained for 2 robots, the world has 3"):
        IPPOPolicy(network(robots=2), META).act(engine(robots=3))
    with pytest.raises(CheckpointError, match="expects 13-number observations .* the world gives 17"):
        IPPOPolicy(network(), META).act(engine(solver_features=True))


def test_the_policy_reads_the_world_it_needs_from_the_metadata():
    policy = IPPOPolicy(network(obs=17), {"solver_features": True, "image": None, "view": 0}, seed=None)
    assert policy.solver_features and policy.view == 0 and policy.image is None
    assert policy.act(engine(solver_features=True)).shape == (3, 2)
