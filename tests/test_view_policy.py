"""The coordinator that sees: training on several maps and fleet sizes at once, through the shield,
and the saved model acting on maps and robot counts it never saw (policies `view`, `shielded`)."""
import json

import numpy as np
import pytest
import torch

from agents.evaluate import evaluate
from agents.experiments import evaluate as evaluate_cli
from agents.experiments import train as train_cli
from agents.learners.checkpoint import CheckpointError, load_checkpoint
from agents.learners.networks import log_prob_and_entropy
from agents.learners.trainer import TrainConfig, Trainer
from agents.planning.shield import ShieldedPolicy
from agents.policies import make_policy
from warehouse.engine import Engine, WorldConfig

SMALL = dict(arch="shared", view=5, hidden=16, rollout_steps=8, epochs=1, minibatches=2, total_timesteps=None,
             torch_threads=1)


def test_one_network_trains_on_maps_of_different_sizes_and_fleets():
    trainer = Trainer(TrainConfig(**SMALL, layouts=("classic", "random-9x11-s2"), robot_counts=(2, 5), n_envs=8))
    shapes = sorted((r.engine.layout.grid.shape, r.engine.n_robots, r.engine.n_envs) for r in trainer.rollouts)
    assert shapes == [((9, 11), 2, 2), ((9, 11), 5, 2), ((12, 12), 2, 2), ((12, 12), 5, 2)]
    record = trainer.train_step()
    assert record["timesteps"] == 8 * 8 and np.isfinite(record["actor_loss"])
    # one forward pass for every world gives what each world's own pass would
    buf = trainer.rollouts[1]
    with torch.inference_mode():
        alone = trainer.model(buf.current_obs)[0]
        from agents.learners.trainer import _forward_worlds
        together = _forward_worlds(trainer.model, [b.current_obs for b in trainer.rollouts])[1][0]
    torch.testing.assert_close(alone, together)


def test_training_through_the_shield_never_collides_and_credits_the_sampled_move():
    trainer = Trainer(TrainConfig(**SMALL, n_robots=12, n_envs=4, shield=True))
    trainer.collect_rollout()
    buf = trainer.rollout
    assert buf.engine.pop_finished()["collisions"].sum() == 0 and buf.engine.episode["collisions"].sum() == 0
    with torch.no_grad():
        logits, _ = trainer.model(buf.obs.reshape(-1, 12, buf.obs.shape[-1]))
        logp, _ = log_prob_and_entropy(logits, buf.actions.reshape(-1, 12))
    torch.testing.assert_close(logp, buf.logp.reshape(-1, 12))  # the sampled move's, not the shield's


def test_a_view_model_acts_on_a_map_size_and_fleet_it_never_saw(tmp_path):
    trainer = Trainer(TrainConfig(**SMALL, layouts=("classic",), n_robots=3, n_envs=2))
    trainer.train_step()
    path = tmp_path / "view.pt"
    meta = trainer.save(path)
    assert meta["view"] == 5 and meta["view_channels"] is None and meta["n_robots"] is None
    model, loaded = load_checkpoint(path)
    assert loaded["view"] == 5
    for name in ("view", "shielded"):
        policy = make_policy(name, checkpoint=str(path), seed=1)
        result = evaluate(policy, WorldConfig(n_robots=9, layout="random-17x15-s8", max_steps=20), episodes=3)
        assert result["episodes"] == 3 and result["policy"] == name
    assert isinstance(make_policy("shielded", checkpoint=str(path)), ShieldedPolicy)
    shielded = evaluate(make_policy("shielded", checkpoint=str(path)), WorldConfig(n_robots=14, max_steps=30), 2)
    assert shielded["collisions_mean"] == 0


def test_view_policy_refuses_a_model_that_cannot_see(tmp_path):
    trainer = Trainer(TrainConfig(arch="shared", hidden=8, rollout_steps=4, n_envs=2, total_timesteps=8))
    trainer.save(tmp_path / "blind.pt")
    with pytest.raises(CheckpointError, match="needs a model trained with a view"):
        make_policy("view", checkpoint=str(tmp_path / "blind.pt"))


def test_the_shipped_view_model_drives_any_map():
    policy = make_policy("view", seed=0)
    assert policy.view == 7
    engine = Engine(WorldConfig(n_robots=20, layout="wide", view=policy.view), n_envs=2)
    assert policy.act(engine).shape == (2, 20)


@pytest.mark.parametrize("bad, message", [
    (dict(view=6), "view must be 0"), (dict(shield="yes"), "shield must be True or False"),
    (dict(arch="central", n_robots=2, shield=True), "shield needs per-robot moves"),
    (dict(arch="independent", layouts=("classic",)), "layouts needs arch='shared'"),
    (dict(arch="shared", layouts=("classic", "wide")), "need a view"),
    (dict(arch="shared", view=5, layouts=()), "layouts must be a non-empty list"),
    (dict(arch="shared", view=5, layouts=("classic",), robot_counts=(2, 99)), "99 robots do not fit"),
    (dict(arch="shared", view=5, layouts=("classic", "wide"), robot_counts=(2, 3), n_envs=3), "number of worlds"),
    (dict(hidden=0), "hidden must be"), (dict(shared_delivery=1), "shared_delivery must be True or False"),
])
def test_bad_view_training_settings_name_the_field(bad, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(**bad).validate()


def test_train_cli_view_preset_and_flags(tmp_path, capsys):
    out = tmp_path / "v.pt"
    code = train_cli.main(["--preset", "view", "--hidden", "8", "--layouts", "classic", "random-10x10-s1",
                           "--robot-counts", "2", "4", "--envs", "4", "--timesteps", "400", "--shield",
                           "--out", str(out), "--json"])
    assert code == 0
    config = load_checkpoint(out)[1]["train_config"]
    assert (config["arch"], config["view"], config["hidden"], config["shield"]) == ("shared", 7, 8, True)
    assert config["layouts"] == ["classic", "random-10x10-s1"]
    capsys.readouterr()
    assert evaluate_cli.main(["--policy", "shielded", "--checkpoint", str(out), "--robots", "6", "--layout", "wide",
                              "--episodes", "2", "--steps", "10", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["collisions_mean"] == 0
    assert train_cli.main(["--view", "4", "--out", str(tmp_path / "x.pt")]) == 2
    assert "argument --view: view must be 0" in capsys.readouterr().err


def test_own_deliveries_pay_only_the_robot_that_delivers():
    trainer = Trainer(TrainConfig(n_robots=3, n_envs=2, shared_delivery=False, total_timesteps=None))
    assert trainer.engine.task.rewards.shared_delivery is False
    assert Trainer(TrainConfig(n_robots=3, n_envs=2)).engine.task.rewards.shared_delivery is True


class Blind:
    """A policy's act(engine) alone (no `observes`): it builds its own observation, as every caller made it before."""

    def __init__(self, policy):
        self.policy, self.name = policy, policy.name

    def act(self, engine):
        return self.policy.act(engine)


@pytest.mark.parametrize("name", ["view", "shielded"])
def test_learned_play_builds_each_steps_observation_once_and_acts_as_before(monkeypatch, name):
    """run_episodes hands the policy the step's own observation (the reset's first): the same actions, the same
    episodes, one observe() a step instead of two (cleaning: episodes that end at their own pace too)."""
    from agents.evaluate import run_episodes

    calls = []
    real = Engine.observe
    monkeypatch.setattr(Engine, "observe", lambda self, envs=None: (calls.append(envs is None), real(self, envs))[1])
    worlds = (WorldConfig(n_robots=6, layout="wide", max_steps=15, view=7),
              WorldConfig(n_robots=3, layout="paper12", task="cleaning", max_steps=None, view=7))
    for world in worlds:
        stats = {}
        for how in ("blind", "seeing"):
            policy = make_policy(name, seed=3)
            calls.clear()
            stats[how] = run_episodes(Blind(policy) if how == "blind" else policy, world, episodes=4, seed=5)
            stats[how + " calls"] = sum(calls)  # observations of every env (not the resets of the envs that ended)
        for key in stats["blind"]:
            np.testing.assert_array_equal(stats["seeing"][key], stats["blind"][key])
        steps = stats["seeing"]["length"].max() if world.max_steps is None else world.max_steps
        assert stats["blind calls"] == 2 * steps + 1 and stats["seeing calls"] == steps + 2  # + the Engine's reset, the first
