"""RWARE's learners (agents.learners.rware_ppo, rware_model): the config refuses bad values by name, the
networks' shapes and critics, the rollout's bookkeeping at episode ends, an update's direction, and checkpoints
that refuse the other world's models, naming both."""
import numpy as np
import pytest
import torch

from agents.learners.checkpoint import CheckpointError, load_checkpoint, save_checkpoint, world_of
from agents.learners.networks import log_prob_and_entropy, make_network
from agents.learners.rware_model import RwareActorCritic, RwarePolicy, load_rware_model
from agents.learners.rware_ppo import RwareTrainConfig, RwareTrainer
from warehouse.rware import RwareWorld, parse_task
from warehouse.rware.world import FORWARD


def small(**changes) -> RwareTrainConfig:
    return RwareTrainConfig(**{"envs": 3, "rollout_steps": 7, "max_steps": 5, "hidden": 16, "epochs": 1,
                               "minibatches": 1, "total_steps": 21, **changes})


@pytest.mark.parametrize("field, value", [
    ("task", "rware-tiny-99ag-v2"), ("task", 3), ("algo", "qmix"), ("reward", "team"), ("envs", 0), ("envs", 2.5),
    ("rollout_steps", True), ("epochs", -1), ("minibatches", 0), ("hidden", "64"), ("total_steps", 0),
    ("max_steps", 0), ("lr", 0), ("lr", float("nan")), ("clip", -0.1), ("gamma", 1.5), ("gae_lambda", -0.5),
    ("entropy_coef", -1), ("value_coef", float("inf")),
    ("lr_end", -1e-4), ("entropy_end", float("nan")), ("seconds", 0), ("seed", -1), ("seed", 2**31),
    ("scale_positions", "yes"), ("memory", 1), ("workers", 0), ("credit", "individual"), ("credit", None)])
def test_a_bad_setting_is_refused_by_its_name(field, value):
    with pytest.raises(ValueError, match=f"^{field}"):
        RwareTrainConfig(**{field: value}).check()


def test_more_minibatches_than_samples_is_refused():
    with pytest.raises(ValueError, match="minibatches"):
        small(minibatches=22).check()


def test_mappo_gives_every_robot_the_teams_value_and_ippo_each_its_own():
    torch.manual_seed(0)
    obs = torch.randn(5, 3, 71)
    logits, team = RwareActorCritic(3, 71, 16, "mappo")(obs)
    assert logits.shape == (5, 3, 5) and team.shape == (5, 3)
    assert torch.equal(team[:, 0], team[:, 1]) and torch.equal(team[:, 1], team[:, 2])
    changed = obs.clone()
    changed[:, 2] += 1  # the team's critic reads robot 2's vector too
    assert not torch.allclose(RwareActorCritic(3, 71, 16, "mappo")(changed)[1], team)
    _, own = RwareActorCritic(3, 71, 16, "ippo")(obs)
    assert not torch.equal(own[:, 0], own[:, 1])
    same = obs[:, :1].expand(-1, 3, -1)  # the same vector: robots still differ by their number (a shared actor)
    assert not torch.allclose(RwareActorCritic(3, 71, 16, "ippo")(same)[0][:, 0], RwareActorCritic(3, 71, 16)(same)[0][:, 1])


def test_a_rollout_records_the_robots_rewards_and_ends_episodes_at_max_steps():
    trainer = RwareTrainer(small())
    rollout = trainer.collect()
    assert rollout["obs"].shape == (7, 3, 2, 71) and rollout["actions"].shape == (7, 3, 2)
    assert rollout["ended"][:, 0].tolist() == [False] * 4 + [True, False, False]  # 5 steps an episode
    assert rollout["rewards"].shape == (7, 3, 2) and len(trainer.finished) == 3  # one episode of each env ended
    assert trainer.steps == 21 and int(trainer.world.steps[0]) == 2  # the new episodes are 2 steps in


def test_an_ended_episode_bootstraps_from_its_last_state_not_the_next_episodes_first():
    trainer = RwareTrainer(small())
    last_states = []
    real_reset = trainer.world.reset

    def reset(seeds=None):
        last_states.append(trainer.world.observe())
        return real_reset(seeds)

    trainer.world.reset = reset
    rollout = trainer.collect()
    with torch.no_grad():
        _, last_values = trainer.model(torch.from_numpy(last_states[0]))
    assert torch.allclose(rollout["next_values"][4], last_values)
    assert not torch.allclose(rollout["next_values"][4], rollout["values"][5])  # not the next episode's first state


def test_team_returns_are_the_sum_of_the_robots_rewards_over_an_episode():
    trainer = RwareTrainer(small())
    real_step = trainer.world.step

    def step(actions):  # every robot "delivers" every step: a team of 2 collects 2 a step, 10 an episode
        obs, rewards, done = real_step(actions)
        return obs, np.ones_like(rewards), done

    trainer.world.step = step
    trainer.collect()
    assert trainer.finished == [10.0, 10.0, 10.0]


@pytest.mark.parametrize("credit", ["team", "own"])
def test_each_robots_returns_are_of_the_reward_its_credit_names(credit):
    trainer = RwareTrainer(small(credit=credit, gamma=0.5, gae_lambda=1.0))
    rollout = trainer.collect()
    for key in ("values", "next_values"):
        rollout[key] = torch.zeros_like(rollout[key])  # no bootstrapping: returns are discounted sums of rewards
    rollout["rewards"] = torch.zeros_like(rollout["rewards"])
    rollout["rewards"][2, :, 0] = 1.0  # robot 0 delivers at step 2 of the first episode (it ends at step 4)
    _, returns = trainer.advantages(rollout)
    robot0 = torch.tensor([0.25, 0.5, 1.0, 0.0, 0.0, 0.0, 0.0])  # 0.5 ** (2 - t) up to step 2, nothing after it
    assert torch.allclose(returns[:, :, 0], robot0[:, None].expand(-1, 3))
    robot1 = robot0 if credit == "team" else torch.zeros(7)  # the team's reward, or its own (none)
    assert torch.allclose(returns[:, :, 1], robot1[:, None].expand(-1, 3))


def test_own_credit_gives_mappo_a_value_for_each_robot_on_every_robots_vector(tmp_path):
    torch.manual_seed(0)
    obs = torch.randn(5, 3, 71)
    model = RwareActorCritic(3, 71, 16, "mappo", own_values=True)
    _, values = model(obs)
    assert values.shape == (5, 3) and not torch.allclose(values[:, 0], values[:, 1])
    changed = obs.clone()
    changed[:, 2] += 1  # robot 0's value reads robot 2's vector: a centralised critic still
    assert not torch.allclose(model(changed)[1][:, 0], values[:, 0])
    with pytest.raises(ValueError, match="own_values"):
        RwareActorCritic(3, 71, 16, "ippo", own_values=True)
    trainer = RwareTrainer(small(credit="own"))
    assert trainer.model.own_values
    trainer.save(tmp_path / "own.pt")
    loaded, meta = load_rware_model(tmp_path / "own.pt")
    assert loaded.own_values and meta["train_config"]["credit"] == "own"
    assert torch.equal(loaded(torch.from_numpy(trainer.obs))[1], trainer.model(torch.from_numpy(trainer.obs))[1])
    assert not RwareTrainer(small(credit="own", algo="ippo")).model.own_values  # IPPO's critic is per robot anyway
    RwareTrainer(small()).save(tmp_path / "team.pt")
    assert not load_rware_model(tmp_path / "team.pt")[0].own_values  # one head: the team's value


def test_an_update_makes_an_advantaged_action_likelier():
    trainer = RwareTrainer(small(epochs=4, lr=1e-2))
    rollout = trainer.collect()
    rollout["rewards"] = (rollout["actions"] == FORWARD).float()  # each robot is paid for its forward moves
    with torch.no_grad():
        before = torch.softmax(trainer.model(rollout["obs"][0])[0], dim=-1)[..., FORWARD].mean()
    trainer.update(rollout)
    with torch.no_grad():
        after = torch.softmax(trainer.model(rollout["obs"][0])[0], dim=-1)[..., FORWARD].mean()
    assert after > before + 0.05


def test_training_runs_to_its_budget_and_reports_episode_returns():
    metrics = list(RwareTrainer(small(total_steps=42)).run())
    assert [m["env_steps"] for m in metrics] == [21, 42]
    assert all(m["episodes"] == 3 for m in metrics) and all(np.isfinite(m["loss"]) for m in metrics)


def test_lr_and_entropy_go_linearly_to_their_ends_over_the_budget():
    metrics = list(RwareTrainer(small(total_steps=63, lr=3e-3, lr_end=0.0, entropy_coef=0.03,
                                      entropy_end=0.0)).run())
    assert np.allclose([m["lr"] for m in metrics], [2e-3, 1e-3, 0.0])  # the fraction used as each update runs
    assert np.allclose([m["entropy_coef"] for m in metrics], [0.02, 0.01, 0.0])
    fixed = list(RwareTrainer(small(total_steps=42, lr=3e-3)).run())
    assert [m["lr"] for m in fixed] == [3e-3, 3e-3] and {m["entropy_coef"] for m in fixed} == {0.01}


def test_stop_ends_the_run_after_the_update_in_progress():
    trainer, seen = RwareTrainer(small(total_steps=210)), []
    for metrics in trainer.run():
        seen.append(metrics)
        if len(seen) == 2:
            trainer.stop()  # as the Training tab's Stop does, from another thread
    assert [m["env_steps"] for m in seen] == [21, 42] and trainer.steps == 42


def test_a_saved_rware_model_loads_and_acts_alike(tmp_path):
    trainer = RwareTrainer(small(algo="ippo"))
    meta = trainer.save(tmp_path / "rware.pt")
    model, loaded = load_rware_model(tmp_path / "rware.pt", task="rware-tiny-2ag-v2")
    assert loaded == meta and loaded["world"] == "rware" and loaded["algo"] == "ippo"
    obs = torch.from_numpy(trainer.obs)
    assert torch.equal(model(obs)[0], trainer.model(obs)[0])
    world = RwareWorld(parse_task("rware-tiny-2ag-v2"), envs=2)
    actions = RwarePolicy(model, deterministic=True).act(world.reset([0, 1]))
    assert actions.shape == (2, 2) and actions.dtype == np.int64 and ((actions >= 0) & (actions < 5)).all()


def test_a_rware_model_of_another_task_is_refused_naming_both(tmp_path):
    RwareTrainer(small()).save(tmp_path / "rware.pt")
    with pytest.raises(CheckpointError, match="a model of rware-tiny-2ag-v2, this world is rware-tiny-4ag-v2"):
        load_rware_model(tmp_path / "rware.pt", task="rware-tiny-4ag-v2")


def test_a_delivery_world_refuses_an_rware_model_naming_both_worlds(tmp_path):
    RwareTrainer(small()).save(tmp_path / "rware.pt")
    with pytest.raises(CheckpointError, match=r"a model of RWARE \(moves relative to a robot's heading.*\) "
                                              r"\(rware-tiny-2ag-v2\) cannot drive the robots of the delivery world"):
        load_checkpoint(tmp_path / "rware.pt")


def test_rware_refuses_a_delivery_worlds_model_naming_both_worlds(tmp_path):
    save_checkpoint(tmp_path / "delivery.pt", make_network("shared", 2, 13), layout="open", solver_features=False,
                    training_steps=0)
    with pytest.raises(CheckpointError, match=r"a model of the delivery world \(absolute moves.*\) \(open\) cannot "
                                              r"drive the robots of RWARE"):
        load_rware_model(tmp_path / "delivery.pt")
    assert world_of(tmp_path / "delivery.pt") == "delivery"  # how an upload picks its loader
    RwareTrainer(small()).save(tmp_path / "rware.pt")
    assert world_of(tmp_path / "rware.pt") == "rware"
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError):
        world_of(tmp_path / "junk.pt")


def test_positions_are_scaled_to_the_warehouse_and_the_scale_travels_with_the_model(tmp_path):
    trainer = RwareTrainer(small(scale_positions=True))
    layout = parse_task("rware-tiny-2ag-v2").layout()
    assert (layout.columns, layout.rows) == (10, 11)  # x by the columns, y by the rows
    assert trainer.model.input_scale[:2].tolist() == pytest.approx([1 / 10, 1 / 11])
    assert torch.equal(trainer.model.input_scale[2:], torch.ones(69))
    obs = torch.zeros(1, 2, 71)
    moved = obs.clone()
    moved[..., 0] = 10.0  # an x of the warehouse's width reads as 1.0, on the scale of the view's 0/1 numbers
    net = trainer.model.actor[0]
    assert torch.allclose(net(torch.cat([trainer.model.input_scale * moved, torch.zeros(1, 2, 2)], -1)) - net(
        torch.cat([obs, torch.zeros(1, 2, 2)], -1)), net.weight[:, 0].detach(), atol=1e-6)
    trainer.save(tmp_path / "rware.pt")
    model, _ = load_rware_model(tmp_path / "rware.pt")
    assert torch.equal(model.input_scale, trainer.model.input_scale)
    assert torch.equal(model(moved)[0], trainer.model(moved)[0])
    raw = RwareTrainer(small()).model.input_scale  # the default: positions as rware gives them
    assert torch.equal(raw, torch.ones(71))


def test_a_model_saved_before_positions_were_scaled_reads_them_raw(tmp_path):
    trainer = RwareTrainer(small(scale_positions=False))
    trainer.save(tmp_path / "rware.pt")
    saved = torch.load(tmp_path / "rware.pt", weights_only=True)
    del saved["state_dict"]["input_scale"]  # as the models shipped before it were saved
    torch.save(saved, tmp_path / "old.pt")
    model, _ = load_rware_model(tmp_path / "old.pt")
    assert torch.equal(model.input_scale, torch.ones(71))
    obs = torch.rand(3, 2, 71) * 5
    assert torch.equal(model(obs)[0], trainer.model(obs)[0])


@pytest.mark.parametrize("scale", [float("nan"), 0.0, -1.0])
def test_a_model_whose_input_scale_is_not_finite_and_positive_is_refused(tmp_path, scale):
    trainer = RwareTrainer(small())
    trainer.save(tmp_path / "rware.pt")
    saved = torch.load(tmp_path / "rware.pt", weights_only=True)
    saved["state_dict"]["input_scale"][0] = scale
    torch.save(saved, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="input_scale must be finite and positive"):
        load_rware_model(tmp_path / "bad.pt")


def test_with_memory_the_update_replays_the_rollout_exactly_as_it_was_played():
    trainer = RwareTrainer(small(memory=True, envs=3, rollout_steps=12, max_steps=5))
    trainer.collect()  # the second rollout starts mid-episode, with a memory that is not zeros
    rollout = trainer.collect()
    assert rollout["starts"].shape == (12, 3) and rollout["starts"][:, 0].tolist() == [
        False, False, False, True, False, False, False, False, True, False, False, False]  # steps 15 and 20
    assert rollout["first_state"].abs().sum() > 0
    with torch.no_grad():
        logits, values = trainer.model.sequence(rollout["obs"], rollout["first_state"], rollout["starts"])
    replayed, _ = log_prob_and_entropy(logits, rollout["actions"])
    assert torch.allclose(replayed, rollout["logp"], atol=1e-5) and torch.allclose(values, rollout["values"], atol=1e-5)


def test_memory_is_forgotten_where_an_episode_starts_and_kept_elsewhere():
    torch.manual_seed(0)
    model = RwareActorCritic(2, 71, 16, "mappo", memory=True)
    obs, starts = torch.rand(6, 3, 2, 71), torch.zeros(6, 3, dtype=torch.bool)
    starts[3, 1] = True  # env 1 begins an episode at step 3
    changed = obs.clone()
    changed[:3] += 1.0  # what every env saw before step 3
    before, _ = model.sequence(obs, torch.zeros(3, 2, 16), starts)
    after, _ = model.sequence(changed, torch.zeros(3, 2, 16), starts)
    assert torch.allclose(before[3:, 1], after[3:, 1])  # env 1 forgot it
    assert not torch.allclose(before[3:, 0], after[3:, 0])  # env 0 remembers it


def test_a_model_with_memory_trains_saves_loads_and_plays_remembering(tmp_path):
    trainer = RwareTrainer(small(memory=True))
    assert [m["env_steps"] for m in trainer.run()] == [21]
    trainer.save(tmp_path / "rware.pt")
    model, _ = load_rware_model(tmp_path / "rware.pt")
    assert model.memory and torch.equal(model.gru.weight_hh_l0, trainer.model.gru.weight_hh_l0)
    with pytest.raises(TypeError, match="step"):
        model(torch.zeros(1, 2, 71))
    policy = RwarePolicy(model, deterministic=True)
    world = RwareWorld(parse_task("rware-tiny-2ag-v2"), envs=2)
    obs = world.reset([0, 1])
    policy.act(obs)
    assert policy.state is not None and policy.state.abs().sum() > 0
    remembered = policy.state.clone()
    policy.act(obs)
    assert not torch.equal(policy.state, remembered)
    policy.reset()
    assert policy.state is None


def test_with_memory_minibatches_are_of_envs():
    with pytest.raises(ValueError, match=r"minibatches \(4\) must be at most 3"):
        small(memory=True, minibatches=4).check()
    small(memory=False, minibatches=4).check()


def test_a_task_trains_with_its_own_settings_over_the_defaults_and_changes_over_those():
    from agents.learners.rware_ppo import TASK_SETTINGS

    assert TASK_SETTINGS["rware-small-4ag-v2"] == {"credit": "own", "home": True}
    small_run = RwareTrainConfig.for_task("rware-small-4ag-v2", seed=3)
    assert small_run.credit == "own" and small_run.home and small_run.seed == 3 and small_run.task == "rware-small-4ag-v2"
    assert RwareTrainConfig.for_task("rware-small-4ag-v2", credit="team").credit == "team"  # a change wins
    assert not RwareTrainConfig.for_task("rware-small-4ag-v2", home=False).home
    assert RwareTrainConfig.for_task("rware-tiny-4ag-v2") == RwareTrainConfig(task="rware-tiny-4ag-v2")
    tiny_run = RwareTrainConfig.for_task("rware-tiny-2ag-v2")
    assert (tiny_run.entropy_coef, tiny_run.entropy_end, tiny_run.credit, tiny_run.home) == (0.03, 0.003, "team", True)


def test_a_change_of_a_scheduled_value_keeps_it_fixed_unless_it_names_an_end(monkeypatch):
    from agents.learners import rware_ppo

    monkeypatch.setitem(rware_ppo.TASK_SETTINGS, "rware-tiny-4ag-v2", {"entropy_coef": 0.03, "entropy_end": 0.003,
                                                                        "lr": 1e-3, "lr_end": 1e-4})
    task = "rware-tiny-4ag-v2"
    scheduled = RwareTrainConfig.for_task(task)
    assert (scheduled.entropy_coef, scheduled.entropy_end, scheduled.lr, scheduled.lr_end) == (0.03, 0.003, 1e-3, 1e-4)
    fixed = RwareTrainConfig.for_task(task, entropy_coef=0.01)  # the page's bonus: the run keeps it
    assert (fixed.entropy_coef, fixed.entropy_end, fixed.lr, fixed.lr_end) == (0.01, None, 1e-3, 1e-4)
    same = RwareTrainConfig.for_task(task, entropy_coef=0.03)  # the task's own start, as the app's page shows it
    assert (same.entropy_coef, same.entropy_end) == (0.03, 0.003)  # no change: the schedule stays
    ended = RwareTrainConfig.for_task(task, entropy_coef=0.02, entropy_end=0.002, lr=5e-4)
    assert (ended.entropy_coef, ended.entropy_end, ended.lr, ended.lr_end) == (0.02, 0.002, 5e-4, None)


def test_home_is_the_cell_each_robot_lifted_its_shelf_from_and_the_actor_reads_the_way_there():
    from agents.planning.rware_solver import RwareSolver

    world = RwareWorld(parse_task("rware-tiny-2ag-v2"), envs=2)
    obs, solver = world.reset([0, 1]), RwareSolver(world)
    model = RwareActorCritic(2, 71, 16, "mappo", home=True)
    state, lifted_at = model.initial_state(2), np.zeros((2, 2, 2))
    carried_before, away = np.full((2, 2), -1), 0
    for _ in range(150):  # the solver fetches, delivers and carries shelves back: every leg of a cycle
        cell = np.stack([world.x, world.y], axis=-1).astype(float)
        lifted = (world.carried >= 0) & (carried_before < 0)
        lifted_at = np.where(lifted[..., None], cell, lifted_at)  # the slow way: the cell a lift happened on
        _, _, state = model.step(torch.from_numpy(obs), state)
        way = model.inputs(torch.from_numpy(obs), state)[..., 71:].numpy()
        carrying = (world.carried >= 0)[..., None]
        np.testing.assert_array_equal(state.numpy(), np.where(carrying, lifted_at, cell))
        np.testing.assert_array_equal(way, np.where(carrying, lifted_at - cell, 0))
        away += int(np.count_nonzero(way.any(axis=-1)))
        carried_before = world.carried.copy()
        obs, _, _ = world.step(solver.act())
    assert away > 50  # robots carried shelves away from where they lifted them


def test_a_model_with_homes_trains_saves_loads_and_plays_as_it_trained(tmp_path):
    trainer = RwareTrainer(small(home=True, total_steps=42))
    rollout = trainer.collect()
    assert rollout["obs"].shape == (7, 3, 2, 73)  # rware's 71 numbers and the way home
    with torch.no_grad():  # the update reads the vectors the actor acted on
        logits, _ = trainer.model(rollout["obs"].reshape(21, 2, 73))
    replayed, _ = log_prob_and_entropy(logits, rollout["actions"].reshape(21, 2))
    assert torch.allclose(replayed, rollout["logp"].reshape(21, 2), atol=1e-5)
    trainer.update(rollout)
    trainer.save(tmp_path / "home.pt")
    model, _ = load_rware_model(tmp_path / "home.pt")
    assert model.home and not model.memory and model.inputs_size == 73
    obs = torch.from_numpy(RwareWorld(parse_task("rware-tiny-2ag-v2"), envs=2).reset([3, 4]))
    start = model.initial_state(2)
    torch.testing.assert_close(model.step(obs, start)[0], trainer.model.step(obs, start)[0])
    policy = RwarePolicy(model)
    policy.act(obs.numpy())
    assert policy.state.shape == (2, 2, 2)  # it remembers each robot's home from one call to the next


def test_a_model_has_one_memory_home_or_gru():
    with pytest.raises(ValueError, match="^home and memory"):
        small(home=True, memory=True).check()
    with pytest.raises(ValueError, match="memory and home"):
        RwareActorCritic(2, 71, 16, home=True, memory=True)
    with pytest.raises(ValueError, match="^home"):
        small(home="yes").check()
