"""The four learner architectures: team-obs inputs, the central joint action, training each on
the cleaning task, the paper preset, and checkpoints of every architecture."""
import itertools

import numpy as np
import pytest
import torch

from agents.experiments.train import build_parser, config_from_args
from agents.learners.checkpoint import load_checkpoint
from agents.learners.ippo_policy import IPPOPolicy
from agents.learners.networks import (
    ARCHS,
    CentralActorCritic,
    TeamObsActorCritic,
    decode_joint,
    encode_joint,
    make_network,
    team_observation,
)
from agents.learners.trainer import PRESETS, TrainConfig, Trainer
from warehouse.engine import Engine, WorldConfig

CLEANING = dict(task="cleaning", layout="paper12", max_steps=None)


# ----- team-obs -----
def test_team_observation_appends_every_other_robots_position_and_goal_in_robot_order():
    obs = torch.arange(2 * 3 * 13, dtype=torch.float32).reshape(2, 3, 13)
    team = team_observation(obs)
    assert team.shape == (2, 3, 13 + 4 * 2)
    assert torch.equal(team[..., :13], obs)  # own observation first, untouched
    for b, i in itertools.product(range(2), range(3)):
        others = [j for j in range(3) if j != i]
        expected = torch.cat([obs[b, j, :4] for j in others])
        assert torch.equal(team[b, i, 13:], expected)


def test_team_obs_network_reads_the_other_robots():
    torch.manual_seed(0)
    model = TeamObsActorCritic(3, 13, hidden=16)
    assert model.input_size == 13 + 8 and model.actor[0].weight.shape == (3, 21, 16)
    obs = torch.zeros(1, 3, 13)
    moved = obs.clone()
    moved[0, 2, 0] = 0.5  # robot 2 moves: robot 0's output changes only because it sees robot 2
    logits, _ = model(obs)
    logits_moved, _ = model(moved)
    assert not torch.allclose(logits[0, 0], logits_moved[0, 0])
    plain = make_network("independent", 3, 13, hidden=16)  # the independent network does not see it
    assert torch.allclose(plain(obs)[0][0, 0], plain(moved)[0][0, 0])


def test_team_obs_observation_values_come_from_the_engine_positions_and_goals():
    engine = Engine(WorldConfig(n_robots=3, **CLEANING), n_envs=2, seed=4)
    obs = torch.from_numpy(engine.observe())
    team = team_observation(obs)
    h, w = engine.layout.height, engine.layout.width
    pos, goal = engine.positions, engine.goals  # (E, N, 2)
    scale = lambda rc: np.stack([2 * rc[..., 0] / (h - 1) - 1, 2 * rc[..., 1] / (w - 1) - 1], -1)  # noqa: E731
    # robot 0's extra numbers are robot 1's then robot 2's scaled (row, col) position and goal
    expected = np.concatenate([scale(pos[:, 1]), scale(goal[:, 1]), scale(pos[:, 2]), scale(goal[:, 2])], -1)
    np.testing.assert_allclose(team[:, 0, 13:].numpy(), expected, atol=1e-6)


# ----- central -----
@pytest.mark.parametrize("n_robots", [2, 3])
def test_joint_action_encoding_round_trips_every_joint_action(n_robots):
    every = torch.tensor(list(itertools.product(range(5), repeat=n_robots)))  # (5^N, N)
    joint = encode_joint(every)
    assert sorted(joint.tolist()) == list(range(5 ** n_robots))  # a bijection onto 0..5^N-1
    assert torch.equal(decode_joint(joint, n_robots), every)
    assert encode_joint(torch.tensor([3] + [0] * (n_robots - 1))).item() == 3  # robot 0 is the lowest digit
    assert encode_joint(torch.tensor([0, 1] + [0] * (n_robots - 2))).item() == 5


def test_central_serves_four_robots_and_refuses_five_with_a_clear_message():
    assert make_network("central", 4, 13, hidden=8)(torch.zeros(2, 4, 13))[0].shape == (2, 1, 625)
    with pytest.raises(ValueError, match=r"at most 4 robots, got 5 \(5\^5 = 3,125"):
        make_network("central", 5, 13)
    with pytest.raises(ValueError, match="at most 4 robots"):
        TrainConfig(arch="central", n_robots=5, **CLEANING).validate()
    args = build_parser().parse_args(["--arch", "central", "--robots", "5", "--out", "x.pt"])
    with pytest.raises(ValueError, match="at most 4 robots"):
        config_from_args(args)


def test_central_model_picks_one_joint_action_and_the_team_learner_gets_the_summed_reward():
    torch.manual_seed(0)
    model = CentralActorCritic(2, 13, hidden=16)
    logits, values = model(torch.zeros(7, 2, 13))
    assert logits.shape == (7, 1, 25) and values.shape == (7, 1)
    assert torch.equal(model.robot_actions(torch.tensor([[7]])), torch.tensor([[2, 1]]))  # 7 = 2 + 1 * 5
    rewards = torch.tensor([[1.0, -0.5], [5.0, 5.25]])
    assert torch.equal(model.learner_rewards(rewards), torch.tensor([[0.5], [10.25]]))


def test_central_rollout_stores_one_learner_and_steps_the_decoded_moves():
    trainer = Trainer(TrainConfig(arch="central", n_robots=2, n_envs=4, rollout_steps=8, total_timesteps=32,
                                  **CLEANING))
    trainer.collect_rollout()
    buf = trainer.rollout
    assert buf.actions.shape == (8, 4, 1) and buf.rewards.shape == (8, 4, 1) and buf.obs.shape == (8, 4, 2, 13)
    assert int(buf.actions.max()) < 25
    # a replay of the stored joint actions, decoded, in a fresh engine of the same seed gives the stored rewards
    replay = Engine(WorldConfig(n_robots=2, **CLEANING), n_envs=4, seed=0)
    for t in range(8):
        moves = decode_joint(buf.actions[t, :, 0], 2).numpy()
        result = replay.step(moves)
        np.testing.assert_allclose(result.rewards.sum(axis=1), buf.rewards[t, :, 0].numpy(), rtol=1e-6)


# ----- training every architecture -----
@pytest.mark.parametrize("arch", ARCHS)
def test_every_architecture_trains_on_the_cleaning_task_and_saves_and_loads(arch, tmp_path):
    trainer = Trainer(TrainConfig(arch=arch, n_robots=2, n_envs=8, rollout_steps=32, minibatches=4, seed=1,
                                  total_timesteps=None, solver_features=True, **CLEANING))
    before = [p.detach().clone() for p in trainer.model.parameters()]
    record = trainer.train_step()
    assert all(np.isfinite(record[k]) for k in ("actor_loss", "critic_loss", "entropy", "approx_kl"))
    assert any(not torch.equal(a, b) for a, b in zip(before, trainer.model.parameters()))
    meta = trainer.save(tmp_path / "m.pt")
    model, loaded = load_checkpoint(tmp_path / "m.pt", n_robots=2, obs_size=17)
    assert loaded["arch"] == arch == model.arch and meta["n_robots"] == (None if arch == "shared" else 2)
    obs = torch.from_numpy(trainer.engine.observe())
    for a, b in zip(trainer.model(obs), model(obs)):
        torch.testing.assert_close(a, b)
    policy = IPPOPolicy(model, loaded, seed=0)
    actions = policy.act(trainer.engine)
    assert actions.shape == (8, 2) and actions.min() >= 0 and actions.max() <= 4


def test_cleaning_episodes_report_tiles_and_length():
    trainer = Trainer(TrainConfig(n_robots=2, n_envs=8, rollout_steps=400, total_timesteps=None, **CLEANING))
    record = trainer.train_step()  # lives end every episode well within 400 steps
    assert record["episodes"] >= 8 and record["deliveries"] == 0.0
    assert 0 < record["cleaned"] <= 72 and 36 <= record["episode_length"] <= 400


# ----- presets -----
def test_the_paper_preset_sets_the_papers_settings_and_flags_override_it():
    paper = TrainConfig.preset("paper")
    assert (paper.lr, paper.gamma, paper.target_kl, paper.entropy_coef) == (1.5e-4, 0.995, 0.0325, 1e-4)
    assert TrainConfig.preset("default") == TrainConfig()
    assert TrainConfig.preset("paper", lr=1e-3).lr == 1e-3
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        TrainConfig.preset("fast")
    from_cli = config_from_args(build_parser().parse_args(["--preset", "paper", "--out", "x.pt"]))
    assert (from_cli.lr, from_cli.gamma, from_cli.target_kl, from_cli.entropy_coef) == (1.5e-4, 0.995, 0.0325, 1e-4)
    tuned = config_from_args(build_parser().parse_args(["--preset", "paper", "--gamma", "0.9", "--out", "x.pt"]))
    assert tuned.gamma == 0.9 and tuned.lr == 1.5e-4
    ours = config_from_args(build_parser().parse_args(["--out", "x.pt"]))
    assert ours.lr == TrainConfig().lr and set(PRESETS) == {"default", "paper", "view"}
    view = config_from_args(build_parser().parse_args(["--preset", "view", "--arch", "shared", "--out", "x.pt"]))
    assert (view.arch, view.view, view.hidden, view.lr) == ("shared", 7, 64, TrainConfig().lr)


def test_train_cli_takes_the_cleaning_task_without_a_step_limit():
    args = build_parser().parse_args(["--task", "cleaning", "--layout", "clean-20x20", "--max-steps", "none",
                                      "--map-pool", "16", "--arch", "team-obs", "--robots", "3", "--out", "x.pt"])
    config = config_from_args(args)
    assert (config.task, config.max_steps, config.map_pool, config.arch) == ("cleaning", None, 16, "team-obs")
    unset = config_from_args(build_parser().parse_args(["--task", "cleaning", "--layout", "paper12", "--out", "x.pt"]))
    assert unset.max_steps is None  # the cleaning task's own end, unless asked otherwise
    assert config_from_args(build_parser().parse_args(["--out", "x.pt"])).max_steps == 100
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--max-steps", "forever", "--out", "x.pt"])
    with pytest.raises(SystemExit):  # the declared choices are argparse's: refused as it parses
        build_parser().parse_args(["--task", "mopping", "--out", "x.pt"])
    with pytest.raises(ValueError, match="task must be one of 'delivery', 'cleaning'"):
        TrainConfig(task="mopping").validate()
