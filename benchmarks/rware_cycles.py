"""Where a policy's time goes on RWARE (python -m benchmarks.rware cycles): each robot's delivery cycle in three
legs, measured in steps over many episodes: to a requested shelf (from setting one down, or the episode's start,
to lifting a requested shelf), to a goal (from lifting it to delivering it) and back (from delivering to setting
it down on a free shelf cell); and how often it turns left and right.

Why: two MAPPO runs on tiny-2ag that end 3 deliveries apart (23 against 20 an episode) differ in one leg, the
way back (20-22 steps against 25-28; docs/rware.md), which is where a learner's search for a free cell shows.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.server import load_average
from warehouse.rware import RwareWorld, parse_task
from warehouse.rware.world import ACTIONS

LEGS = ("to the shelf", "to the goal", "back")
NAME_WIDTH = 44  # the model column of the table
SEEK, CARRY, RETURN = range(len(LEGS))


@dataclass
class Cycles:
    """Each leg's durations (steps) as they ended, and the share of every action among all robots' steps."""

    legs: dict[str, list[int]]
    action_share: dict[str, float]
    deliveries: float  # per episode, summed over robots: the paper's return
    other_lifts: int  # shelves lifted that were not requested: the leg to a shelf goes on
    undelivered: int  # requested shelves set down before a goal: the leg to a shelf goes on from its start
    carried_when_requested: int  # deliveries of a shelf requested while a robot had it already (no leg to the
    # goal: a fresh request may draw a shelf on its way back); the way back starts afresh from them

    def mean(self, leg: str) -> float | None:
        return float(np.mean(self.legs[leg])) if self.legs[leg] else None


def delivery_cycles(world: RwareWorld, policy, seeds) -> Cycles:
    """Play one episode in each of `world`'s envs (seeded by `seeds`) with `policy.act(obs)`; each robot's legs
    (one left unfinished at the episode's end is not counted). The world's reward must credit the delivering
    robot (rware's individual reward)."""
    if world.reward != "individual":
        raise ValueError(f"reward must be 'individual' (the delivering robot's) to tell robots apart; got {world.reward!r}")
    obs = world.reset(seeds)
    leg = np.full((world.envs, world.robots), SEEK)
    started = np.zeros((world.envs, world.robots), np.int64)
    legs = {name: [] for name in LEGS}
    counts, done = np.zeros(len(ACTIONS)), np.zeros(world.envs, bool)
    delivered, other_lifts, undelivered, carried_when_requested = 0.0, 0, 0, 0
    while not done.all():
        actions = policy.act(obs)
        carried, requested = world.carried.copy(), world.requested.copy()
        obs, rewards, done = world.step(actions)
        counts += np.bincount(actions.ravel(), minlength=len(ACTIONS))
        delivered += rewards.sum()
        lifted = (carried < 0) & (world.carried >= 0)
        was_requested = np.take_along_axis(requested, np.maximum(world.carried, 0), axis=1).astype(bool)
        set_down, step = (carried >= 0) & (world.carried < 0), world.steps[:, None]
        other_lifts += int(np.count_nonzero(lifted & ~was_requested))
        undelivered += int(np.count_nonzero(set_down & (leg == CARRY)))
        leg = np.where(set_down & (leg == CARRY), SEEK, leg)
        again = (rewards > 0) & (leg != CARRY)
        carried_when_requested += int(np.count_nonzero(again))
        leg, started = np.where(again, RETURN, leg), np.where(again, step, started)
        for ended, before, after in ((lifted & was_requested & (leg == SEEK), SEEK, CARRY),
                                     ((rewards > 0) & (leg == CARRY), CARRY, RETURN),
                                     (set_down & (leg == RETURN), RETURN, SEEK)):
            legs[LEGS[before]].extend((step - started)[ended].tolist())
            leg, started = np.where(ended, after, leg), np.where(ended, step, started)
    share = dict(zip(ACTIONS, (counts / counts.sum()).tolist()))
    return Cycles(legs, share, delivered / world.envs, other_lifts, undelivered, carried_when_requested)


def model_cycles(path: str, episodes: int, seed: int) -> Cycles:
    """A saved RWARE model's cycles, sampling its actions (how it plays best), on the episodes the learning
    benchmark evaluates it on (rware_learning.episode_seeds)."""
    from agents.learners.rware_model import RwarePolicy, load_rware_model
    from benchmarks.rware_learning import episode_seeds

    model, meta = load_rware_model(path)
    world = RwareWorld(parse_task(meta["task"]), envs=episodes)
    return delivery_cycles(world, RwarePolicy(model, False, seed), episode_seeds(seed, episodes))


def shown_name(name: str, width: int = NAME_WIDTH) -> str:
    """A model's file name in `width` characters: a longer one keeps its start (the run) and its end (the seed),
    the middle cut to '...'."""
    if len(name) <= width:
        return name
    head = (width - 3) // 2
    return f"{name[:head]}...{name[len(name) - (width - 3 - head):]}"


def print_cycles(paths, episodes: int, seed: int) -> None:
    """Each model's legs (mean steps), turns and deliveries, a row each."""
    print(f"RWARE delivery cycles: {episodes} episodes a model, sampling (episode seeds of run seed {seed}); mean steps "
          f"of each leg; {load_average()}")
    print(f"  {'model':{NAME_WIDTH}s} {'return':>7s} " + " ".join(f"{leg:>13s}" for leg in LEGS)
          + f" {'left':>6s} {'right':>6s} {'other lifts':>11s} {'undelivered':>11s}")
    for path in paths:
        got = model_cycles(path, episodes, seed)
        legs = " ".join("-".rjust(13) if got.mean(leg) is None else f"{got.mean(leg):>13.1f}" for leg in LEGS)
        print(f"  {shown_name(Path(path).name):{NAME_WIDTH}s} {got.deliveries:>7.2f} {legs} {got.action_share['left']:>6.3f} "
              f"{got.action_share['right']:>6.3f} {got.other_lifts:>11d} {got.undelivered:>11d}", flush=True)
