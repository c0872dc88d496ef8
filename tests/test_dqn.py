"""agents.learners.dqn: the TD targets (plain and double), priorities, sampling probabilities and importance
weights against hand-worked numbers, the epsilon schedule, the sum-tree against a literal slow
reference, the replay, a short training run, and settings refused naming the field.

Torch runs on one thread here (the trainer is given torch_threads=1)."""
import numpy as np
import pytest
import torch

from agents.evaluate import run_episodes
from agents.learners.dqn import (
    DQNConfig,
    DQNTrainer,
    ReplayBuffer,
    SumTree,
    importance_weights,
    linear_schedule,
    priorities,
    sampling_probabilities,
    td_targets,
)
from agents.policies import make_policy
from warehouse.settings import SettingError

torch.set_num_threads(1)

# two next states, three moves: the online network prefers move 2 in state 0 and move 0 in state 1;
# the target network's own best are move 0 (value 4) and move 2 (value 7)
NEXT_Q_ONLINE = torch.tensor([[1.0, 2.0, 3.0], [9.0, 0.0, 5.0]])
NEXT_Q_TARGET = torch.tensor([[4.0, 1.0, 2.0], [6.0, 3.0, 7.0]])
REWARDS = torch.tensor([1.0, -0.5])


# ----- TD targets -----
def test_plain_dqn_targets_take_the_target_networks_own_max():
    targets = td_targets(REWARDS, torch.tensor([False, False]), NEXT_Q_ONLINE, NEXT_Q_TARGET, 0.9, double=False)
    assert targets.tolist() == pytest.approx([1.0 + 0.9 * 4.0, -0.5 + 0.9 * 7.0])


def test_double_dqn_targets_value_the_online_networks_choice_with_the_target_network():
    targets = td_targets(REWARDS, torch.tensor([False, False]), NEXT_Q_ONLINE, NEXT_Q_TARGET, 0.9, double=True)
    assert targets.tolist() == pytest.approx([1.0 + 0.9 * 2.0, -0.5 + 0.9 * 6.0])  # moves 2 and 0, by the target


@pytest.mark.parametrize("double", [False, True])
def test_a_terminated_transition_has_no_future_value(double):
    targets = td_targets(REWARDS, torch.tensor([True, False]), NEXT_Q_ONLINE, NEXT_Q_TARGET, 0.9, double)
    assert targets[0].item() == pytest.approx(1.0)
    assert targets[1].item() == pytest.approx(-0.5 + 0.9 * (6.0 if double else 7.0))


# ----- priorities, probabilities, importance weights -----
def test_priorities_are_the_absolute_td_error_plus_eps():
    assert priorities(np.array([-2.0, 0.0, 0.5]), 0.01).tolist() == pytest.approx([2.01, 0.01, 0.51])


def test_sampling_probabilities_are_priorities_to_the_alpha_over_their_sum():
    prios = np.array([1.0, 4.0, 9.0])
    assert sampling_probabilities(prios, 0.5).tolist() == pytest.approx([1 / 6, 2 / 6, 3 / 6])
    assert sampling_probabilities(prios, 0.0).tolist() == pytest.approx([1 / 3] * 3)  # alpha 0: uniform
    assert sampling_probabilities(prios, 1.0).tolist() == pytest.approx([1 / 14, 4 / 14, 9 / 14])


def test_importance_weights_are_n_p_to_the_minus_beta_over_their_max():
    probs = np.array([1 / 6, 2 / 6, 3 / 6])
    # (3 * P)^-1 = 2, 1, 2/3; over the max (2): 1, 0.5, 1/3
    assert importance_weights(probs, 3, 1.0).tolist() == pytest.approx([1.0, 0.5, 1 / 3])
    # beta 0.5: (0.5, 1, 1.5)^-0.5 over 0.5^-0.5
    assert importance_weights(probs, 3, 0.5).tolist() == pytest.approx([1.0, 0.5 ** 0.5, (1 / 3) ** 0.5])
    assert importance_weights(probs, 3, 0.0).tolist() == pytest.approx([1.0, 1.0, 1.0])


# ----- schedules -----
def test_epsilon_decays_linearly_then_stays():
    assert [linear_schedule(1.0, 0.1, t, 100) for t in (0, 25, 50, 100, 1000)] == pytest.approx(
        [1.0, 0.775, 0.55, 0.1, 0.1])
    assert linear_schedule(1.0, 0.1, 0, 0) == pytest.approx(0.1)  # no decay span: the end value at once


def test_the_trainers_epsilon_and_beta_follow_the_budget():
    trainer = DQNTrainer(DQNConfig(layout="clean-6x6-w0-d9", total_timesteps=1000, epsilon_start=1.0,
                                   epsilon_end=0.2, epsilon_fraction=0.5, beta_start=0.4, torch_threads=1))
    assert (trainer.epsilon, trainer.beta) == pytest.approx((1.0, 0.4))
    trainer.timesteps = 250
    assert (trainer.epsilon, trainer.beta) == pytest.approx((0.6, 0.55))
    trainer.timesteps = 600
    assert (trainer.epsilon, trainer.beta) == pytest.approx((0.2, 0.76))


# ----- the sum-tree -----
def slow_find(values: np.ndarray, prefix: float) -> int:
    """The literal definition: the first leaf whose running sum passes `prefix`."""
    running = 0.0
    for i, v in enumerate(values):
        running += v
        if prefix < running:
            return i
    return len(values) - 1


@pytest.mark.parametrize("capacity", [1, 2, 3, 7, 8, 50])
def test_sum_tree_matches_a_list_and_its_running_sums(capacity):
    rng = np.random.default_rng(capacity)
    tree, values = SumTree(capacity), np.zeros(capacity)
    for _ in range(30):
        slots = rng.integers(capacity, size=rng.integers(1, 5))
        new = rng.random(len(slots)) + 0.01
        tree.update(slots, new)
        for slot, value in zip(slots, new):  # a repeated slot keeps its last value
            values[slot] = value
        assert tree.total == pytest.approx(values.sum())
        assert tree.get(np.arange(capacity)).tolist() == pytest.approx(values.tolist())
        prefix = rng.random(20) * values.sum()
        assert tree.find(prefix).tolist() == [slow_find(values, p) for p in prefix]


def test_sum_tree_finds_the_leaf_at_each_boundary():
    tree = SumTree(4)
    tree.update(np.arange(4), np.array([1.0, 0.0, 2.0, 3.0]))
    assert tree.find(np.array([0.0, 0.999, 1.0, 2.999, 3.0, 5.999])).tolist() == [0, 0, 2, 2, 3, 3]


# ----- replay -----
def replay(alpha):
    buffer = ReplayBuffer(4, 1, np.random.default_rng(0), alpha=alpha, eps=0.5)
    buffer.add(np.zeros((3, 1)), np.arange(3), np.ones(3), np.ones((3, 1)), np.zeros(3, dtype=bool))
    return buffer


def test_prioritised_replay_samples_in_proportion_to_priority_with_its_weights():
    buffer = replay(alpha=1.0)
    buffer.update_priorities(np.array([0, 1, 2]), np.array([0.5, -1.5, 3.5]))  # priorities 1, 2, 4
    assert buffer.max_priority == pytest.approx(4.0)
    slots, weights = buffer.sample(70_000, beta=1.0)
    assert np.bincount(slots, minlength=4) / len(slots) == pytest.approx([1 / 7, 2 / 7, 4 / 7, 0.0], abs=0.01)
    by_slot = {s: w for s, w in zip(slots.tolist(), weights.tolist())}
    # (3 * P)^-1 = 7/3, 7/6, 7/12: over the max, 1, 1/2, 1/4
    assert [by_slot[s] for s in (0, 1, 2)] == pytest.approx([1.0, 0.5, 0.25])


def test_new_transitions_get_the_largest_priority_yet_and_the_oldest_are_overwritten():
    buffer = replay(alpha=1.0)
    buffer.update_priorities(np.array([0, 1, 2]), np.array([0.5, 5.5, 0.5]))  # the largest: 6
    buffer.add(np.full((2, 1), 7.0), np.array([3, 4]), np.zeros(2), np.zeros((2, 1)), np.zeros(2, dtype=bool))
    assert buffer.size == 4 and buffer.next == 1
    assert buffer.actions.tolist() == [4, 1, 2, 3]  # slot 0 (the oldest) overwritten
    assert buffer.tree.get(np.arange(4)).tolist() == pytest.approx([6.0, 6.0, 1.0, 6.0])


def test_uniform_replay_has_weights_of_one_and_ignores_priorities():
    buffer = replay(alpha=None)
    buffer.update_priorities(np.array([0]), np.array([100.0]))
    slots, weights = buffer.sample(30_000, beta=1.0)
    assert weights.tolist() == [1.0] * 30_000
    assert np.bincount(slots, minlength=3) / len(slots) == pytest.approx([1 / 3] * 3, abs=0.01)


def test_truncations_are_stored_as_not_terminal_and_terminations_as_terminal():
    trainer = DQNTrainer(DQNConfig(layout="clean-3x3-w0-d1", n_envs=8, total_timesteps=10**6, learning_starts=10**6,
                                   torch_threads=1))
    seen = {"terminated": 0, "truncated": 0}
    while min(seen.values()) == 0:  # random moves on 3x3 with one tile: some find it, some run out of lives
        slots = (trainer.replay.next + np.arange(8)) % trainer.replay.capacity
        result = trainer.env_step()
        assert trainer.replay.terminated[slots].tolist() == result.terminated.tolist()
        assert not trainer.replay.terminated[slots][result.truncated].any()
        seen["terminated"] += int(result.terminated.sum())
        seen["truncated"] += int(result.truncated.sum())
        # the stored next state of an ended episode is its last state, not the next episode's first
        assert trainer.replay.next_obs[slots].tolist() == result.final_obs[:, 0].tolist()


# ----- training -----
def test_a_short_run_yields_the_trainers_records():
    cfg = DQNConfig(layout="clean-6x6-w0-d9", n_envs=4, total_timesteps=800, learning_starts=200, batch_size=32,
                    steps_per_record=50, hidden=32, torch_threads=1)
    records = list(DQNTrainer(cfg).run())
    assert [r["timesteps"] for r in records] == [200, 400, 600, 800]
    for key in ("timesteps", "team_reward", "episode_length", "episodes", "completed", "epsilon", "loss"):
        assert key in records[-1]
    # learning starts once 200 transitions are in (engine step 50 of 200), then one gradient step an engine step
    assert records[-1]["gradient_steps"] == 200 - 50 + 1 and np.isfinite(records[-1]["loss"])
    assert records[0]["epsilon"] > records[-1]["epsilon"]


def test_the_same_seed_gives_the_same_run_and_the_global_torch_rng_is_left_alone():
    cfg = DQNConfig(layout="clean-6x6-w0-d9", n_envs=4, total_timesteps=400, learning_starts=100, batch_size=16,
                    steps_per_record=50, hidden=16, torch_threads=1)
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    runs = [[r["loss"] for r in DQNTrainer(cfg).run()] for _ in range(2)]
    assert runs[0] == runs[1]
    assert torch.rand(1) == before


@pytest.mark.slow
@pytest.mark.parametrize("variant", [{}, {"double": False}, {"prioritised": False}])
def test_dqn_learns_to_clean_a_small_map_far_better_than_random(variant):
    cfg = DQNConfig(layout="clean-6x6-w0-d9", total_timesteps=30_000, torch_threads=1, seed=0, **variant)
    records = list(DQNTrainer(cfg).run())
    random = run_episodes(make_policy("random", seed=0), cfg.world_config(), 100, seed=1)["team_reward"].mean()
    late = np.mean([r["team_reward"] for r in records[-5:] if r["team_reward"] is not None])
    assert random < 10 and late > 40  # random cleans ~2 of 9 tiles; the solver earns ~84


# ----- settings -----
@pytest.mark.parametrize("change, field", [
    ({"lr": 0.0}, "lr"), ({"gamma": 1.5}, "gamma"), ({"batch_size": 0}, "batch_size"),
    ({"buffer_size": 64, "batch_size": 128}, "batch_size"), ({"epsilon_start": 0.1, "epsilon_end": 0.5}, "epsilon_end"),
    ({"alpha": -0.1}, "alpha"), ({"priority_eps": 0.0}, "priority_eps"), ({"double": "yes"}, "double"),
    ({"layout": "nowhere"}, "layout"), ({"n_robots": 0}, "n_robots"), ({"reward_changes": ("speed=1",)}, "reward_changes"),
    ({"total_timesteps": 0}, "total_timesteps"), ({"task": "delivery", "layout": "classic"}, "max_steps"),
])
def test_bad_settings_are_refused_naming_the_field(change, field):
    with pytest.raises(ValueError, match=field):
        DQNConfig(**change).validate()
    with pytest.raises(ValueError, match=field):
        DQNTrainer(DQNConfig(**change))


def test_bad_settings_are_setting_errors_that_carry_the_field():
    with pytest.raises(SettingError) as err:
        DQNConfig(target_every=0).validate()
    assert err.value.field == "target_every"
