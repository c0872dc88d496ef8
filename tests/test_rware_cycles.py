"""benchmarks.rware_cycles: each robot's legs (to a requested shelf, to a goal, back to a free cell) counted over
envs and robots at once, checked against a literal robot-by-robot reading of the same episodes."""
import numpy as np
import pytest

from agents.planning.rware_solver import RwareSolver
from benchmarks.rware_cycles import LEGS, NAME_WIDTH, delivery_cycles, shown_name
from warehouse.rware import RwareWorld, parse_task


class RandomPolicy:
    def __init__(self, world, seed):
        self.world, self.rng = world, np.random.default_rng(seed)

    def act(self, obs):
        return self.rng.integers(0, 5, (self.world.envs, self.world.robots))


class Recorder:
    """Plays `policy` and reads each robot's legs one robot at a time, as a person would from the trace."""

    def __init__(self, world, policy):
        self.world, self.policy = world, policy
        self.legs = {name: [] for name in LEGS}
        self.leg = [[0] * world.robots for _ in range(world.envs)]
        self.started = [[0] * world.robots for _ in range(world.envs)]

    def act(self, obs):
        self.before = (self.world.carried.copy(), self.world.requested.copy(), self.world.steps.copy())
        return self.policy.act(obs)

    def read(self, rewards):
        w, (carried, requested, steps) = self.world, self.before
        for k in range(w.envs):
            for i in range(w.robots):
                old, new, now, leg = int(carried[k, i]), int(w.carried[k, i]), int(steps[k]) + 1, self.leg[k][i]
                if old >= 0 and new < 0 and leg == 1:  # a requested shelf set down undelivered
                    self.leg[k][i] = 0
                elif old < 0 <= new and requested[k, new] and leg == 0:
                    self._end(k, i, now, 1)
                elif rewards[k, i] > 0 and leg == 1:
                    self._end(k, i, now, 2)
                elif rewards[k, i] > 0:  # its shelf was requested afresh while it had it: back again from here
                    self.leg[k][i], self.started[k][i] = 2, now
                elif old >= 0 and new < 0 and leg == 2:
                    self._end(k, i, now, 0)

    def _end(self, k, i, now, after):
        self.legs[LEGS[self.leg[k][i]]].append(now - self.started[k][i])
        self.leg[k][i], self.started[k][i] = after, now


def reference_legs(world, policy, seeds):
    recorder = Recorder(world, policy)
    obs, done = world.reset(seeds), np.zeros(world.envs, bool)
    while not done.all():
        obs, rewards, done = world.step(recorder.act(obs))
        recorder.read(rewards)
    return recorder.legs


@pytest.mark.parametrize("task, make", [("rware-tiny-2ag-v2", RwareSolver), ("rware-small-4ag-v2", RwareSolver),
                                        ("rware-tiny-4ag-v2", lambda w: RandomPolicy(w, 3))])
def test_every_leg_is_counted_as_a_robot_by_robot_reading_counts_it(task, make):
    seeds = [5, 6, 7]
    world = RwareWorld(parse_task(task), envs=len(seeds), max_steps=200)
    world.reset(seeds)
    got = delivery_cycles(world, make(world), seeds)
    world.reset(seeds)
    want = reference_legs(world, make(world), seeds)
    assert {leg: sorted(v) for leg, v in got.legs.items()} == {leg: sorted(v) for leg, v in want.items()}
    if make is RwareSolver:  # the solver delivers: every leg is walked, each at least a step long
        assert all(got.legs[leg] and min(got.legs[leg]) >= 1 for leg in LEGS)
        delivered = len(got.legs["to the goal"]) + got.carried_when_requested  # a delivery ends a leg, or not
        assert delivered == round(got.deliveries * len(seeds))
    assert sum(got.action_share.values()) == pytest.approx(1.0)


def test_a_world_whose_reward_does_not_name_the_deliverer_is_refused():
    world = RwareWorld(parse_task("rware-tiny-2ag-v2"), envs=1, reward="global")
    with pytest.raises(ValueError, match="reward must be 'individual'"):
        delivery_cycles(world, RandomPolicy(world, 0), [0])


def test_cycles_prints_a_row_for_each_model_and_refuses_what_is_not_one(tmp_path, capsys):
    from agents.learners.rware_ppo import RwareTrainConfig, RwareTrainer
    from benchmarks.rware import main

    path = tmp_path / "untrained.pt"
    RwareTrainer(RwareTrainConfig(envs=2, rollout_steps=4)).save(path)
    main(["cycles", "--models", str(path), "--episodes", "2"])
    out = capsys.readouterr().out
    assert "untrained.pt" in out and "to the shelf" in out and "2 episodes a model" in out
    (tmp_path / "notes.txt").write_text("not a model")
    for argv in (["cycles"], ["cycles", "--models", str(tmp_path / "missing.pt")],
                 ["cycles", "--models", str(path), "--episodes", "0"], ["cycles", "--models", str(tmp_path / "notes.txt")]):
        with pytest.raises(SystemExit):
            main(argv)
        err = capsys.readouterr().err
        assert "--models" in err or "--episodes" in err


def test_a_long_model_name_keeps_its_run_and_its_seed():
    name = "tiny2_lambda_seed3_rware-tiny-2ag-v2_seed3.pt_and_more_words"
    shown = shown_name(name)
    assert len(shown) == NAME_WIDTH and shown.startswith("tiny2_lambda") and shown.endswith(name[-15:])
    assert "..." in shown and shown_name("short.pt") == "short.pt"
