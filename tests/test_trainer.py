"""Trainer: config validation, determinism, stop, divergence, rollout bootstrapping, learning."""
import math

import numpy as np
import pytest
import torch

from agents.evaluate import evaluate
from agents.learners.ippo_policy import IPPOPolicy
from agents.learners.trainer import TrainConfig, Trainer, TrainingDiverged, config_field_help
from agents.policies import make_policy

SMALL = dict(n_envs=8, rollout_steps=20, minibatches=4, epochs=2)


def first_records(seed, updates=2, **overrides):
    trainer = Trainer(TrainConfig(seed=seed, **{**SMALL, **overrides}))
    records = [trainer.train_step() for _ in range(updates)]
    weights = torch.cat([p.detach().flatten() for p in trainer.model.parameters()])
    return records, weights


@pytest.mark.parametrize("arch", ["independent", "shared"])
def test_same_seed_same_first_updates_other_seed_differs(arch):
    (rec_a, w_a), (rec_b, w_b) = first_records(3, arch=arch), first_records(3, arch=arch)
    keys = ("actor_loss", "critic_loss", "entropy", "approx_kl")
    assert [[r[k] for k in keys] for r in rec_a] == [[r[k] for k in keys] for r in rec_b]
    assert torch.equal(w_a, w_b)
    _, w_c = first_records(4, arch=arch)
    assert not torch.equal(w_a, w_c)


def test_training_leaves_the_global_torch_rng_alone():
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    first_records(0, updates=1)
    assert torch.equal(torch.rand(3), expected)


def test_records_carry_progress_episode_means_and_diagnostics():
    trainer = Trainer(TrainConfig(n_envs=4, rollout_steps=50, max_steps=25, minibatches=2, epochs=1))
    record = trainer.train_step()
    assert record["timesteps"] == 200 and record["update"] == 1
    assert record["episodes"] == 8  # two 25-step episodes in each of 4 envs
    for key in ("team_reward", "deliveries", "collisions", "agent_steps_per_s", "actor_loss", "critic_loss",
                "entropy", "approx_kl", "clip_fraction", "explained_variance", "wall_time"):
        assert record[key] is not None and math.isfinite(record[key]), key
    assert record["entropy"] == pytest.approx(math.log(5), abs=0.05)  # a fresh policy is near uniform


def test_no_finished_episode_gives_none_not_zero():
    record = Trainer(TrainConfig(n_envs=2, rollout_steps=10, minibatches=1, epochs=1)).train_step()
    assert record["episodes"] == 0 and record["deliveries"] is None


def test_step_budget_and_stop_flag_end_the_run():
    trainer = Trainer(TrainConfig(total_timesteps=8 * 20 * 3, **SMALL))
    assert len(list(trainer.run())) == 3
    trainer = Trainer(TrainConfig(total_timesteps=None, **SMALL))
    seen = 0
    for seen, _ in enumerate(trainer.run(), start=1):
        if seen == 2:
            trainer.stop()
    assert seen == 2


def test_truncated_steps_bootstrap_from_the_final_observation():
    trainer = Trainer(TrainConfig(n_envs=3, rollout_steps=10, max_steps=4, minibatches=1, epochs=1))
    trainer.collect_rollout()
    buf = trainer.rollout
    ended_steps = buf.ended[:, 0, 0].nonzero().flatten().tolist()
    assert ended_steps == [3, 7]
    with torch.no_grad():
        # a step that did not end bootstraps from the value of the next stored state
        assert torch.allclose(buf.next_values[4], buf.values[5])
        # an ended step bootstraps from its own final state, which is not the stored next (reset) state
        assert not torch.allclose(buf.next_values[3], buf.values[4])


def test_non_finite_loss_stops_with_a_clear_error():
    trainer = Trainer(TrainConfig(**SMALL))
    with torch.no_grad():
        next(trainer.model.parameters()).fill_(float("nan"))
    with pytest.raises(TrainingDiverged, match="non-finite"):
        trainer.train_step()
    with pytest.raises(TrainingDiverged):
        trainer.save("/tmp/never-written.pt")


@pytest.mark.parametrize("field, value, message", [
    ("n_robots", 0, "n_robots"), ("lr", float("nan"), "lr"), ("lr", -1.0, "lr"), ("gamma", 1.5, "gamma"),
    ("arch", "hive-mind", "arch"), ("n_envs", 10**6, "n_envs"), ("layout", "moon", "unknown layout"),
    ("minibatches", 10**9, "minibatches"), ("time_budget_s", -5.0, "time_budget_s"), ("n_robots", 81, "do not fit"),
    ("entropy_coef", "0.1", "entropy_coef"), ("epochs", True, "epochs")])
def test_bad_config_values_are_named(field, value, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(**{field: value}).validate()


def test_every_config_field_has_a_help_line():
    help_lines = config_field_help()
    assert set(help_lines) == set(TrainConfig.__dataclass_fields__)
    assert all(len(text) > 5 for text in help_lines.values())


@pytest.mark.slow  # a learning check: seconds of training
def test_a_short_run_beats_the_random_policy(tmp_path):
    """A learning check, not a benchmark: a few seconds of training must improve team reward."""
    config = TrainConfig(total_timesteps=64 * 100 * 12, seed=0)
    trainer = Trainer(config)
    records = list(trainer.run())
    trainer.save(tmp_path / "short.pt")
    trained = evaluate(make_policy("ippo", checkpoint=str(tmp_path / "short.pt")), episodes=64, seed=11)
    random_ = evaluate(make_policy("random"), episodes=64, seed=11)
    assert trained["team_reward_mean"] > random_["team_reward_mean"] + 1.5
    assert trained["collisions_mean"] < random_["collisions_mean"]
    assert records[-1]["entropy"] < records[0]["entropy"]


def test_trained_policy_acts_through_the_policy_interface():
    trainer = Trainer(TrainConfig(**SMALL))
    policy = IPPOPolicy(trainer.model, {"solver_features": False, "arch": "independent", "n_robots": 4,
                                        "obs_size": 13}, seed=0)
    actions = policy.act(trainer.engine)
    assert actions.shape == (8, 4) and actions.dtype == np.int64


def test_train_cli_writes_a_checkpoint_and_a_csv_of_records(tmp_path, capsys):
    import csv
    import json

    from agents.experiments.train import main
    from agents.learners.checkpoint import load_checkpoint

    out = tmp_path / "run" / "model.pt"
    assert main(["--robots", "2", "--timesteps", "1200", "--envs", "4", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["timesteps"] == 1200
    rows = list(csv.DictReader(open(out.with_suffix(".csv"))))
    assert [int(r["timesteps"]) for r in rows] == [400, 800, 1200]
    model, meta = load_checkpoint(out)
    assert meta["n_robots"] == 2 and meta["training_steps"] == 1200


def test_train_cli_rejects_bad_flags(tmp_path, capsys):
    from agents.experiments.train import main

    with pytest.raises(SystemExit, match="2"):  # argparse checks the declared ranges as it parses
        main(["--robots", "0", "--out", str(tmp_path / "x.pt")])
    assert "argument --robots: must be from 1 to 1,000, got 0" in capsys.readouterr().err
    assert main(["--robots", "81", "--out", str(tmp_path / "x.pt")]) == 2  # in range, but not on the map
    assert "argument --robots: layout 'classic': 81 robots do not fit" in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists()


def test_a_shared_model_trains_on_several_robot_counts_at_once():
    trainer = Trainer(TrainConfig(arch="shared", robot_counts=(2, 5), n_envs=5, rollout_steps=20, max_steps=20,
                                  minibatches=2, epochs=1))
    assert [r.engine.n_robots for r in trainer.rollouts] == [2, 5]
    assert [r.engine.n_envs for r in trainer.rollouts] == [3, 2]
    record = trainer.train_step()
    assert record["timesteps"] == 5 * 20 and record["episodes"] == 5
    data, _, _ = trainer.training_samples()
    assert data[0].shape == ((3 * 2 + 2 * 5) * 20, 1, 13)  # every robot-step is one sample


def test_robot_counts_need_the_shared_architecture():
    with pytest.raises(ValueError, match="shared"):
        TrainConfig(robot_counts=(2, 4)).validate()
    with pytest.raises(ValueError, match="robot_counts"):
        TrainConfig(arch="shared", robot_counts=(2, 0)).validate()


def test_training_can_start_from_a_checkpoint(tmp_path):
    first = Trainer(TrainConfig(**SMALL))
    first.train_step()
    first.save(tmp_path / "a.pt")
    resumed = Trainer(TrainConfig(init_checkpoint=str(tmp_path / "a.pt"), seed=9, **SMALL))
    for mine, theirs in zip(resumed.model.parameters(), first.model.parameters()):
        assert torch.equal(mine, theirs)
    with pytest.raises(ValueError, match="shared"):
        Trainer(TrainConfig(init_checkpoint=str(tmp_path / "a.pt"), arch="shared", **SMALL))
    with pytest.raises(ValueError, match="robots"):
        Trainer(TrainConfig(init_checkpoint=str(tmp_path / "a.pt"), n_robots=3, **SMALL))
    with pytest.raises(ValueError, match="128-wide network, the run trains 64-wide"):
        Trainer(TrainConfig(init_checkpoint=str(tmp_path / "a.pt"), **{**SMALL, "hidden": 64}))
    with pytest.raises(ValueError, match="view=0"):  # a model of the 13 numbers cannot start a view run
        Trainer(TrainConfig(init_checkpoint=str(tmp_path / "a.pt"), **{**SMALL, "view": 5}))


# ----- the convergence stop -----
def test_converged_compares_the_last_n_rewards_with_the_n_before():
    from agents.learners.trainer import converged

    assert not converged([1.0, 1.0, 1.0], 2)  # fewer than 2n: never
    assert converged([10.0, 10.0, 10.0, 10.05], 2)  # 10.025 is less than 1% above 10
    assert not converged([10.0, 10.0, 10.0, 10.5], 2)  # 10.25: 2.5% above
    assert converged([-10.0, -10.0, -10.0, -9.95], 2)  # a rise measured against |mean|
    assert not converged([-10.0, -10.0, -9.0, -9.0], 2)
    assert converged([5.0, 9.0, 8.0, 4.0], 2)  # a fall is no rise
    assert not converged([0.0, 0.0, 0.0, 1.0], 2, rise=0.01)  # from 0, any rise counts


def test_a_run_with_converge_updates_stops_when_its_reward_stays_flat(monkeypatch):
    config = TrainConfig(n_envs=2, rollout_steps=8, minibatches=1, epochs=1, total_timesteps=10_000, hidden=8,
                         torch_threads=1, converge_updates=3)
    trainer = Trainer(config)
    rewards = iter([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 6.0, 6.0, 6.0, 6.0, 6.0] + [6.0] * 100)
    real = trainer.episode_metrics
    monkeypatch.setattr(trainer, "episode_metrics", lambda: {**real(), "team_reward": next(rewards)})
    records = list(trainer.run())
    # the last 3 against the 3 before: 6, 6, 6 against 4, 5, 6 (update 9) and 5, 6, 6 (update 10) still rise;
    # against 6, 6, 6 (update 11) they do not
    assert len(records) == 11 and trainer.timesteps == 11 * 16 < 10_000
    state = trainer.state()
    assert state["rewards"] == [1.0, 2.0, 3.0, 4.0, 5.0] + [6.0] * 6
    fresh = Trainer(config)
    fresh.restore(state)
    assert not fresh.budget_left()  # a resumed run remembers it had converged


def test_a_map_pool_on_a_delivery_map_is_refused_by_the_config_naming_the_field():
    from warehouse.settings import SettingError

    with pytest.raises(SettingError, match="map_pool draws random cleaning maps") as caught:
        TrainConfig(layout="classic", map_pool=8).validate()
    assert caught.value.field == "map_pool"
    assert TrainConfig(task="cleaning", layout="paper12", max_steps=None, map_pool=8).validate().map_pool == 8


@pytest.mark.parametrize("world, field, message", [
    (dict(layout="classic", map_pool=8), "map_pool", "map_pool draws random cleaning maps: it needs a cleaning "
                                                     "layout (with dirty tiles, e.g. 'paper12' or 'clean-20x20'), got "
                                                     "layout 'classic'"),
    (dict(task="delivery", max_steps=None), "max_steps", "max_steps must be set for the delivery task (its episodes "
                                                         "have no other end), got None"),
])
def test_a_world_rule_refuses_alike_in_the_trainer_and_the_engine(world, field, message):
    from warehouse.engine import Engine, WorldConfig
    from warehouse.settings import SettingError

    for refuse in (lambda: TrainConfig(**world).validate(), lambda: Engine(WorldConfig(**world), n_envs=1)):
        with pytest.raises(SettingError) as caught:
            refuse()
        assert (caught.value.field, str(caught.value)) == (field, message)
