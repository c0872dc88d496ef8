"""agents/evaluate.py: episodes -> statistics -> metrics, checked against an engine stepped by hand (other tests:
test_baselines.py and test_trainer.py evaluate real policies; the CLI: test_evaluate_cli.py)."""
import numpy as np
import pytest

from agents.evaluate import MAX_BATCH, evaluate, run_episodes, summarise
from warehouse.engine import Engine, WorldConfig


class Cycle:
    """Every robot moves up, down, left, right, in turn (robot i a step ahead of robot i-1): deterministic, no RNG,
    and busy enough to pick up, deliver, bump and collide."""

    name = "cycle"

    def __init__(self):
        self.t = 0

    def act(self, engine):
        self.t += 1
        return (self.t + np.arange(engine.n_robots))[None, :].repeat(engine.n_envs, axis=0) % 4 + 1


def by_hand(config: WorldConfig, n_envs: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Each env's first episode, stepped here: (team reward, length), from what Engine.step returns."""
    engine, policy = Engine(config, n_envs=n_envs, seed=seed), Cycle()
    reward, length = np.zeros(n_envs), np.zeros(n_envs)
    running = np.ones(n_envs, dtype=bool)
    while running.any():
        result = engine.step(policy.act(engine))
        reward[running] += result.rewards.astype(np.float64).sum(axis=1)[running]
        length[running] += 1
        running &= ~(result.terminated | result.truncated)
    return reward, length


def test_summarise_gives_means_and_population_spreads_under_the_contracts_keys():
    stats = {"deliveries": np.array([1.0, 3.0]), "collisions": np.array([0.0, 4.0]),
             "team_reward": np.array([-1.0, 2.0]), "bumps": np.array([2.0, 2.0]), "cleaned": np.array([0.0, 0.0]),
             "length": np.array([100.0, 100.0]), "completed": np.array([0.0, 1.0])}
    out = summarise(stats, "pibt")
    assert out["policy"] == "pibt" and out["episodes"] == 2 and type(out["episodes"]) is int
    assert (out["deliveries_mean"], out["deliveries_std"]) == (2.0, 1.0)  # ddof 0: the spread of these episodes
    assert (out["collisions_mean"], out["collisions_std"]) == (2.0, 2.0)
    assert (out["team_reward_mean"], out["team_reward_std"]) == (0.5, 1.5)
    assert out["bumps_mean"] == 2.0 and out["length_mean"] == 100.0 and out["completion_rate"] == 0.5
    assert all(type(v) is float for k, v in out.items() if k not in ("policy", "episodes"))


def test_every_episode_is_played_in_batches_of_at_most_max_batch():
    config = WorldConfig(n_robots=2, max_steps=5)
    stats = run_episodes(Cycle(), config, MAX_BATCH + 3)
    assert all(len(v) == MAX_BATCH + 3 for v in stats.values())
    assert (stats["length"] == 5).all() and not stats["completed"].any()


def test_the_statistics_are_those_of_the_engine_each_batch_seeded_apart():
    config = WorldConfig(n_robots=4, max_steps=40)
    stats = run_episodes(Cycle(), config, MAX_BATCH + 2, seed=5)
    first, _ = by_hand(config, MAX_BATCH, seed=5)
    second, _ = by_hand(config, 2, seed=5 + 1000)
    assert np.allclose(stats["team_reward"], np.concatenate([first, second]))
    assert not np.allclose(second, first[:2])  # (the second batch is not the first one again)


def test_cleaning_episodes_run_to_their_own_end_and_each_envs_first_one_counts():
    config = WorldConfig(n_robots=2, layout="clean-5x5-w5-d4-s1", task="cleaning", max_steps=None)
    stats = run_episodes(Cycle(), config, 6, seed=2)
    reward, length = by_hand(config, 6, seed=2)
    assert np.array_equal(stats["length"], length) and np.allclose(stats["team_reward"], reward)
    assert len(set(length)) > 1  # episodes of different lengths: the first episode of each env, not the first to end
    done = stats["completed"] == 1
    assert (stats["cleaned"][done] == 4).all() and (stats["cleaned"][~done] < 4).all()


def test_the_same_seed_gives_the_same_episodes():
    config = WorldConfig(n_robots=3, max_steps=30)
    a, b = run_episodes(Cycle(), config, 4, seed=1), run_episodes(Cycle(), config, 4, seed=1)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    c = run_episodes(Cycle(), config, 4, seed=2)
    assert not np.array_equal(a["team_reward"], c["team_reward"])


def test_after_step_sees_the_world_after_every_step():
    seen = []
    run_episodes(Cycle(), WorldConfig(n_robots=2, max_steps=7), 3, after_step=lambda engine, *rest: seen.append(
        int(engine.t[0])))
    assert seen == [1, 2, 3, 4, 5, 6, 0]  # the last step ended the episode: the env has started its next


@pytest.mark.parametrize("episodes", [0, -1])
def test_an_evaluation_needs_an_episode(episodes):
    with pytest.raises(ValueError, match="episodes must be at least 1"):
        run_episodes(Cycle(), WorldConfig(), episodes)


def test_evaluate_builds_the_world_the_policy_observes():
    class Solver(Cycle):
        name = "solver-reader"
        solver_features = True

        def act(self, engine):
            assert engine.config.solver_features and engine.observe().shape[-1] == 17
            return super().act(engine)

    out = evaluate(Solver(), WorldConfig(n_robots=2, max_steps=3), episodes=2)
    assert out["policy"] == "solver-reader" and out["episodes"] == 2


def test_evaluate_defaults_to_four_robots_on_classic_for_100_steps():
    class Check(Cycle):
        def act(self, engine):
            assert (engine.n_robots, engine.layout.name, engine.config.max_steps) == (4, "classic", 100)
            return super().act(engine)

    assert evaluate(Check(), episodes=1)["length_mean"] == 100
