"""The collision shield: PIBT over any orderings never lets two robots share a cell or swap; with
PIBT's own orderings it is PIBT; learned orderings are draws from the policy; PIBT on map pools."""
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.learners.ippo_policy import IPPOPolicy
from agents.learners.networks import make_network, preference_order
from agents.planning.planner import PIBTPolicy
from agents.planning.shield import ShieldedPolicy
from warehouse.engine import Engine, WorldConfig


class RandomOrderings:
    """Preferences as random permutations of the five moves: the worst a learned policy could send."""

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def preferences(self, engine):
        keys = self.rng.random((engine.n_envs, engine.n_robots, 5))
        return keys.argsort(axis=-1)


def assert_no_conflict(before, after):
    """No shared cell after the step and no head-on swap during it, in every env."""
    for e in range(before.shape[0]):
        assert len(set(after[e].tolist())) == after.shape[1], f"env {e}: two robots share a cell"
        moved = {(a, b) for a, b in zip(before[e].tolist(), after[e].tolist()) if a != b}
        assert not any((b, a) in moved for a, b in moved), f"env {e}: two robots swapped"


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), layout=st.sampled_from(["classic", "wide", "random-10x10-s4"]),
       n_robots=st.integers(2, 24))
def test_shield_never_lets_robots_share_a_cell_or_swap(seed, layout, n_robots):
    engine = Engine(WorldConfig(n_robots=n_robots, layout=layout, max_steps=40), n_envs=3, seed=seed)
    shield = ShieldedPolicy(RandomOrderings(seed), seed=seed)
    for _ in range(15):
        actions = shield.act(engine)
        target = engine.targets(actions)
        assert_no_conflict(engine.cells, target)
        result = engine.step(actions)
        assert not result.collided.any()  # the engine grants every move the shield plans
        np.testing.assert_array_equal(engine.cells, target)


@pytest.mark.parametrize("layout, n_robots", [("classic", 8), ("wide", 30), ("random-16x16-s5", 20)])
def test_shield_with_pibt_orderings_is_pibt(layout, n_robots):
    world = WorldConfig(n_robots=n_robots, layout=layout)
    plain, shielded = Engine(world, n_envs=4, seed=2), Engine(world, n_envs=4, seed=2)
    pibt, shield = PIBTPolicy(seed=9), ShieldedPolicy(PIBTPolicy(seed=9), seed=9)
    for _ in range(60):
        a, b = pibt.act(plain), shield.act(shielded)
        np.testing.assert_array_equal(a, b)
        plain.step(a)
        shielded.step(b)
    assert plain.episode["deliveries"].sum() > 0


def test_a_learned_policy_behind_the_shield_never_collides():
    engine = Engine(WorldConfig(n_robots=16, layout="classic", view=5), n_envs=4, seed=1)
    torch.manual_seed(0)
    model = make_network("shared", None, engine.obs_size, 32)
    policy = ShieldedPolicy(IPPOPolicy(model, {"solver_features": False, "view": 5, "view_channels": None}), seed=3)
    for _ in range(50):
        result = engine.step(policy.act(engine))
        assert not result.collided.any()


def test_preference_order_first_move_is_a_draw_from_the_softmax():
    logits = torch.tensor([[2.0, 1.0, 0.0, -1.0, 0.5]]).repeat(40_000, 1)
    order = preference_order(logits, generator=torch.Generator().manual_seed(0))
    assert sorted(order[0].tolist()) == [0, 1, 2, 3, 4]  # a permutation of the moves
    freq = torch.bincount(order[:, 0], minlength=5).float() / len(order)
    np.testing.assert_allclose(freq.numpy(), torch.softmax(logits[0], 0).numpy(), atol=0.01)
    # the second choice, given the first, follows the softmax of the rest (sampling without replacement)
    second = order[order[:, 0] == 0][:, 1]
    rest = torch.softmax(logits[0, 1:], 0).numpy()
    np.testing.assert_allclose((torch.bincount(second, minlength=5)[1:].float() / len(second)).numpy(), rest, atol=0.02)
    np.testing.assert_array_equal(preference_order(logits[:1], deterministic=True)[0].numpy(), [0, 1, 4, 2, 3])


def test_pibt_plans_on_map_pools():
    """Cleaning with a map per env: PIBT (and so the shield) reads each env's own map."""
    engine = Engine(WorldConfig(n_robots=3, layout="paper12", task="cleaning", max_steps=None, map_pool=8),
                    n_envs=4, seed=5)
    assert len(set(engine.map_index.tolist())) > 1
    policy = PIBTPolicy(seed=0)
    for _ in range(80):
        before = engine.cells.copy()
        actions = policy.act(engine)
        assert_no_conflict(before, engine.targets(actions))
        result = engine.step(actions)
        assert not result.collided.any() and not result.bumped.any()
    assert engine.episode["cleaned"].min() > 20  # every env makes headway on its own map


def test_shield_follows_the_learned_ordering_where_nothing_conflicts():
    """A lone robot does what its ordering puts first (a shield that planned by PIBT's own
    distances instead would pass every test above, and fail this one)."""

    class Handed:  # hands the shield the ordering the test drew
        def preferences(self, engine):
            return self.now

    engine = Engine(WorldConfig(n_robots=1, layout="wide", max_steps=50), n_envs=8, seed=4)
    handed, draws = Handed(), RandomOrderings(1)
    shield = ShieldedPolicy(handed, seed=0)
    followed = 0
    for _ in range(30):
        handed.now = draws.preferences(engine)
        first = handed.now[..., 0]
        actions = shield.act(engine)
        real = (engine.targets(first) != engine.cells) | (first == 0)  # a real move, or staying
        np.testing.assert_array_equal(actions[real], first[real])
        followed += int(real.sum())
        engine.step(actions)
    assert followed > 100
