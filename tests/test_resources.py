"""agents/learners/resources.py: a run's peak memory and checkpoint size, by arithmetic, checked against the
trainer's own worlds and networks (other tests, through the train CLI: test_cli_hardening.py)."""
import re

import pytest
import torch

from agents.learners import resources
from agents.learners.networks import make_network
from agents.learners.resources import MAX_TRAIN_MEMORY_BYTES, check_resources, training_memory
from agents.learners.trainer import TrainConfig, Trainer
from warehouse.engine import Engine

torch.set_num_threads(1)
GIB = 1024**3


def stored_per_robot_step(config: TrainConfig) -> int:
    """What the rollout keeps per robot-step, as resources' docstring says: the observation (float32) and 24 bytes of
    action, log-prob, value, next value and reward, a pooled copy of both, and GAE's 8."""
    obs = Engine(config.world_config(), n_envs=1).obs_size
    return 2 * (4 * obs + 24) + 8


def rollout_growth(config: TrainConfig, steps: int = 10) -> int:
    """Bytes training_memory adds for `steps` more rollout steps, the largest batch kept at one collection step."""
    def at(rollout_steps):
        return training_memory(TrainConfig(**{**config.__dict__, "rollout_steps": rollout_steps,
                                              "minibatches": config.n_envs * rollout_steps}))
    return at(config.rollout_steps + steps) - at(config.rollout_steps)


@pytest.mark.parametrize("config", [TrainConfig(n_envs=8, n_robots=4), TrainConfig(n_envs=3, n_robots=6,
                                                                                   solver_features=True),
                                    TrainConfig(n_envs=2, n_robots=2, arch="shared", view=5)])
def test_the_rollout_costs_its_stored_numbers_per_robot_step(config):
    per_step = config.n_envs * config.n_robots
    assert rollout_growth(config) == 10 * per_step * stored_per_robot_step(config)


SPLIT = TrainConfig(n_envs=5, arch="shared", robot_counts=(2, 4), hidden=8, rollout_steps=4, minibatches=1)


def test_envs_split_between_worlds_the_first_taking_what_does_not_divide():
    assert rollout_growth(SPLIT) == 10 * (3 * 2 + 2 * 4) * stored_per_robot_step(SPLIT)  # 3 envs of 2, 2 of 4


@pytest.mark.slow  # torch's first Adam imports torch._dynamo: ~6 s in a process that has built no Trainer yet
def test_envs_split_between_worlds_as_the_trainer_splits_them():
    config = SPLIT
    trainer = Trainer(config)
    robots_stepped = sum(r.engine.n_envs * r.engine.n_robots for r in trainer.rollouts)
    assert robots_stepped == 3 * 2 + 2 * 4  # the first world takes the env that does not divide
    assert rollout_growth(config) == 10 * robots_stepped * stored_per_robot_step(config)


def test_the_memory_limit_is_a_limit_not_a_ceiling_below_it():
    config = TrainConfig(n_envs=16, n_robots=4)
    need = training_memory(config)
    check_resources(config, memory_limit=need)  # exactly enough: accepted
    with pytest.raises(ValueError) as err:
        check_resources(config, memory_limit=need - 1)
    assert str(err.value).startswith("n_envs/n_robots: 16 envs of 4 robots, 100 steps a rollout, need about")


def test_a_refusal_names_the_clis_flags_and_the_robot_counts_trained_on():
    flags = {"n_envs": "--envs", "n_robots": "--robots", "robot_counts": "--robot-counts"}
    config = TrainConfig(n_envs=4, arch="shared", robot_counts=(2, 8))
    with pytest.raises(ValueError, match=r"^arguments --envs/--robot-counts: 4 envs of 2/8 robots"):
        check_resources(config, flags, memory_limit=1)


def test_the_default_run_and_the_shipped_view_run_fit_the_cli_limit():
    check_resources(TrainConfig())
    check_resources(TrainConfig.preset("view"))
    assert training_memory(TrainConfig()) < MAX_TRAIN_MEMORY_BYTES / 10


def test_more_envs_steps_or_robots_never_need_less():
    base = TrainConfig(n_envs=8, n_robots=4, rollout_steps=50)
    need = training_memory(base)
    for bigger in (dict(n_envs=16), dict(rollout_steps=100), dict(n_robots=8), dict(hidden=256)):
        assert training_memory(TrainConfig(**{**base.__dict__, **bigger})) > need, bigger


@pytest.mark.parametrize("arch, robots, extra", [("independent", 3, {}), ("shared", 5, {}), ("team-obs", 3, {}),
                                                 ("central", 2, {}), ("shared", 2, {"image": True}),
                                                 ("independent", 2, {"view": 5})])
def test_the_checkpoint_estimate_counts_the_networks_real_weights(monkeypatch, arch, robots, extra):
    config = TrainConfig(arch=arch, n_robots=robots, hidden=16, **extra)
    engine = Engine(config.world_config(), n_envs=1)
    model = make_network(arch, robots, engine.obs_size, 16, engine.image_shape)
    weights = sum(p.numel() for p in model.parameters())
    monkeypatch.setattr(resources, "MAX_CHECKPOINT_BYTES", 1)  # so every run is refused, saying its weights
    with pytest.raises(ValueError) as err:
        check_resources(config, memory_limit=2**62)
    message = str(err.value)
    assert message.startswith(f"n_robots/arch/hidden: {robots} robots with arch {arch}, 16 wide")
    assert int(re.search(r"make ([\d,]+) weights", message).group(1).replace(",", "")) == weights


def test_a_model_too_big_to_save_is_refused_and_the_shared_arch_suggested_fits():
    big = TrainConfig(n_envs=1, rollout_steps=1, minibatches=1, n_robots=400, hidden=512, layout="random-48x48")
    with pytest.raises(ValueError, match=r"MiB checkpoint; at most 64 MiB can be saved .*shared arch"):
        check_resources(big, memory_limit=2**62)
    check_resources(TrainConfig(**{**big.__dict__, "arch": "shared"}), memory_limit=2**62)
