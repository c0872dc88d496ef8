"""Task rules: what a robot is heading for, and what it earns when it gets there."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .layouts import Layout


@dataclass(frozen=True)
class Rewards:
    """Reward table of the delivery task (per robot, per step)."""

    step: float = -0.01  # every robot, every step
    collision: float = -0.3  # a robot whose move another robot refused
    pickup: float = 0.5  # to the robot that picks its package up
    delivery: float = 2.0  # per delivery, to every robot if shared_delivery, else to the deliverer
    shared_delivery: bool = True


@dataclass
class TaskEvents:
    """What happened to each robot's task this step, (E, N) bool arrays."""

    picked: np.ndarray
    delivered: np.ndarray


class DeliveryTask:
    """Each robot fetches a package from a random pickup cell and takes it to a random drop cell."""

    name = "delivery"

    def __init__(self, layout: Layout, rewards: Rewards):
        self.layout = layout
        self.rewards = rewards
        # float32 scalars, so reward arithmetic stays float32 without casts
        self._step, self._collision = np.float32(rewards.step), np.float32(rewards.collision)
        self._pickup, self._delivery = np.float32(rewards.pickup), np.float32(rewards.delivery)
        # the step reward without and with a collision, by exactly the arithmetic it replaces
        # (collided * collision + step), so a gather gives the same float32 values
        self._base_reward = np.array([False, True]) * self._collision + self._step

    def assign(self, rng: np.random.Generator, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        """Fresh tasks: (goal cells at random pickups, carrying all False)."""
        goals = self.layout.pickup_cells[rng.integers(len(self.layout.pickup_cells), size=shape)]
        return goals, np.zeros(shape, dtype=bool)

    def advance(self, rng, cells, goals, carrying, collided) -> tuple[np.ndarray, TaskEvents]:
        """Pick up and deliver where robots stand on their goals (goals, carrying updated in place);
        return each robot's reward for the step."""
        reward = self._base_reward[collided.view(np.uint8)]
        at_goal = cells == goals
        if not np.count_nonzero(at_goal):  # most steps: nobody picks up or delivers
            return reward, TaskEvents(at_goal, at_goal)
        picked = at_goal & ~carrying
        delivered = at_goal & carrying
        n_picked, n_delivered = np.count_nonzero(picked), np.count_nonzero(delivered)
        if n_picked:
            drops = self.layout.drop_cells
            goals[picked] = drops[rng.integers(len(drops), size=n_picked)]
            carrying[picked] = True
        if n_delivered:
            pickups = self.layout.pickup_cells
            goals[delivered] = pickups[rng.integers(len(pickups), size=n_delivered)]
            carrying[delivered] = False
        if n_picked:
            reward += self._pickup * picked
        if n_delivered:
            shared = delivered.sum(axis=1, keepdims=True) if self.rewards.shared_delivery else delivered
            reward += self._delivery * shared
        return reward, TaskEvents(picked, delivered)


def make_task(name: str, layout: Layout, rewards: Rewards) -> DeliveryTask:
    """The task object for a task name."""
    if name == "delivery":
        return DeliveryTask(layout, rewards)
    raise ValueError(f"unknown task {name!r}; choose 'delivery'")
