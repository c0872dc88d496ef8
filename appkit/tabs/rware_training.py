"""RWARE's maps in the Training tab: a run of MAPPO (agents.learners.rware_ppo) on an RWARE task, dressed as the
tab's runs of the delivery trainer are (training.TrainingRun drives either): its settings, its update records in
the tab's columns, its frames, its checkpoint, and the levels its deliveries chart draws (the rotation-aware
PIBT's return here and the best the paper published for the task, Papoudakis et al. 2021).

On RWARE the tab trains MAPPO (one actor shared by the robots, a critic of the team's state) with RWARE's own
defaults (agents.learners.rware_ppo.RwareTrainConfig.for_task: 64 warehouses at once, 32-step rollouts, 64 wide,
and the task's own settings: on small-4ag each robot learns from its own deliveries, on tiny-2ag the entropy bonus
falls from 0.03 to 0.003 over the budget, and on both each robot remembers its shelf's home); the page sets its
learning rate, entropy bonus, episode length, seed and budget. The page's boxes show the task's own values
(page_value): one left there keeps the task's schedule (tiny-2ag's 0.03 falls to 0.003), another value is the
run's, kept fixed. The Architecture and the shield are the other tasks' (RWARE's rules never let robots collide).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

from agents.learners.rware_ppo import PUBLISHED, RwareTrainConfig, RwareTrainer
from agents.planning.rware_solver import solver_return
from appkit import inputs, settings
from warehouse.rware import parse_task
from warehouse.rware.layout import MAX_STEPS
from warehouse.rware.render import FRAME_WIDTH, RwareRenderer

SOLVER_EPISODES = 4  # the PIBT level: 4 episodes (a second on tiny, a few on large: measured once per world)
# the page's settings an RWARE run takes (named alike in RwareTrainConfig); the others are the delivery trainer's
PAGE_SETTINGS = ("lr", "entropy_coef", "max_steps")


@dataclass
class RwareRunConfig:
    """One RWARE run from the Training tab: the learner's settings and the tab's budget (TrainingRun reads
    `task`, `layout`, `total_timesteps` and `time_budget_s`, as of the delivery trainer's TrainConfig)."""

    train: RwareTrainConfig
    total_timesteps: int | None
    time_budget_s: float
    task: str = settings.RWARE

    @property
    def layout(self) -> str:
        return self.train.task

    @property
    def n_robots(self) -> int:
        return parse_task(self.train.task).robots

    @property
    def max_steps(self) -> int:
        return self.train.max_steps

    def describe(self) -> str:
        return f"MAPPO, {self.n_robots} robots on RWARE {self.layout}"


def page_value(layout: str, name: str):
    """What the page shows for one of PAGE_SETTINGS on an RWARE task: the value its run takes by default (the
    defaults, the task's own settings over them)."""
    return getattr(RwareTrainConfig.for_task(layout), name)


def check(layout: str, total_timesteps: int | None, time_budget_s: float, seed: int, learner: dict) -> RwareRunConfig:
    """The run's settings from the page's (checked by name already): the learning rate, entropy bonus and episode
    length taken, the task's RWARE defaults for the rest (RwareTrainConfig.for_task: a page value that is the
    task's own start keeps the task's schedule, tiny-2ag's falling entropy bonus)."""
    taken = {name: learner[name] for name in PAGE_SETTINGS if learner.get(name) is not None}
    budget = total_timesteps if total_timesteps is not None else 2**62
    train = RwareTrainConfig.for_task(layout, algo="mappo", seed=seed, seconds=time_budget_s, total_steps=budget,
                                      torch_threads=settings.TRAIN_THREADS, **taken)
    try:
        train.check()
    except ValueError as err:
        raise inputs.Refusal(f"training settings: {err}") from None
    return RwareRunConfig(train, total_timesteps, time_budget_s)


@functools.lru_cache(maxsize=32)  # a world's level is the same for every run on it: 6 maps x a few lengths
def solver_level(task: str, max_steps: int) -> float:
    """The rotation-aware PIBT's deliveries per episode of `max_steps` on `task`."""
    return solver_return(task, SOLVER_EPISODES, max_steps=max_steps)


def levels(config: RwareRunConfig) -> dict[str, float]:
    """The deliveries chart's levels: PIBT's here, and the paper's best where it published one for this task
    (its episodes are 500 steps: at another length there is nothing to compare with)."""
    shown = {"pibt": solver_level(config.layout, config.max_steps)}
    if config.layout in PUBLISHED and config.max_steps == MAX_STEPS:
        shown[settings.PUBLISHED_SERIES] = PUBLISHED[config.layout][0]
    return shown


class RwareTabTrainer:
    """An RwareTrainer as TrainingRun drives a trainer: run() yields records in the tab's columns, stop(),
    timesteps and updates, save(), and a picture of its first warehouse."""

    def __init__(self, config: RwareRunConfig):
        self.config = config
        self.learner = RwareTrainer(config.train)
        self.model = self.learner.model
        self.renderer = RwareRenderer(self.learner.world.layout, FRAME_WIDTH)

    @property
    def timesteps(self) -> int:
        return self.learner.steps

    @property
    def updates(self) -> int:
        return self.learner.updates

    def stop(self) -> None:
        self.learner.stop()

    def run(self):
        robots = self.learner.world.robots
        for m in self.learner.run():
            ended = m["episode_return"]
            yield {"update": m["update"], "timesteps": m["env_steps"], "wall_time": round(m["seconds"], 3),
                   "agent_steps_per_s": m["env_steps"] * robots / max(m["seconds"], 1e-9), "episodes": m["episodes"],
                   "deliveries": ended, "team_reward": ended, "collisions": None if ended is None else 0.0,
                   "loss": m["loss"], "entropy": m["entropy"], "approx_kl": m["approx_kl"], "lr": m["lr"]}

    def picture(self) -> np.ndarray:
        """Its first warehouse as the policy drives it now, with that episode's deliveries so far."""
        return self.renderer.draw(self.learner.world, 0, int(self.learner.episode_return[0]))

    def save(self, path) -> dict:
        """Write its model (the weights it has now) as an RWARE checkpoint; returns the metadata. TrainingDiverged
        if a weight is not finite (the tab keeps the last good model instead)."""
        from agents.learners.trainer import TrainingDiverged

        if not all(bool(torch.isfinite(p).all()) for p in self.model.parameters()):
            raise TrainingDiverged("non-finite weights after the last update")
        return self.learner.save(path)

    def model_name(self, number: int) -> str:
        """Its checkpoint's file name in the session's folder."""
        return f"{self.config.layout}-run{number}-mappo.pt"
