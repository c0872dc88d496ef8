"""RWARE's rules as a batched world of ours: robots with a heading, shelves they drive under and carry to the
goals, a queue of requested shelves; numpy over environments x robots, the same draws as the `rware` package
(2.0.0) for a seed (tests/test_rware_oracle.py steps both side by side).

Actions are RWARE's own, relative to a robot's heading (never the absolute moves of our other worlds):
NOOP, FORWARD, LEFT, RIGHT (turn in place), TOGGLE_LOAD (lift the shelf above, or set the carried one down
off the highways). A step, as rware takes it:
1. A loaded robot asking to move into a cell with a shelf that no moving, loaded robot carries is refused.
2. Each robot is an edge from its cell to the cell it asks for (a robot that stays: an edge to itself). In each
   connected part of that graph: a cycle of 3 or more robots all move; a cycle of 2 (a swap) stays; a robot
   that stays holds everyone behind it; otherwise the longest chain into the free cell moves and every other
   branch waits. Where two branches are equally long, rware takes the one networkx's traversal meets first;
   here the branch whose robot entering the contested cell has the lowest number wins (TIE_RULE; the oracle
   test finds such steps, checks everything else of them, and carries on from rware's outcome).
3. Moves, turns and toggles happen; then each goal in turn delivers the requested shelf standing on it: the
   request is replaced, at its place in the queue, by a shelf drawn from those not requested (in shelf order).
Rewards: individual (1 to the robot on the goal), global (1 to every robot per delivery), two-stage (0.5 at
the goal, 0.5 when that robot next sets a shelf down). The episode ends after `max_steps` (done, as rware says).
"""
from __future__ import annotations

import numpy as np

from .layout import MAX_STEPS, RwareLayout, RwareTask
from .observe import rware_observation

NOOP, FORWARD, LEFT, RIGHT, TOGGLE_LOAD = range(5)  # rware.Action
ACTIONS = ("noop", "forward", "left", "right", "toggle_load")
UP, DOWN, WEST, EAST = range(4)  # rware.Direction: UP, DOWN, LEFT, RIGHT
STEP_X = np.array([0, 0, -1, 1])  # a heading's step (x: column, y: row; y grows downward)
STEP_Y = np.array([-1, 1, 0, 0])
TURN_RIGHT = np.array([EAST, WEST, UP, DOWN])  # clockwise: up -> right -> down -> left -> up
TURN_LEFT = np.array([WEST, EAST, DOWN, UP])
REWARDS = ("individual", "global", "two-stage")
TIE_RULE = "of equally long branches into a cell, the one whose robot entering that cell has the lowest number moves"


def gymnasium_rng(seed: int) -> np.random.Generator:
    """The generator gymnasium's Env.reset(seed=...) gives an env (gymnasium.utils.seeding.np_random)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))


class RwareWorld:
    """`envs` RWARE warehouses of one task, stepped together (arrays are envs x robots; positions x, y)."""

    def __init__(self, task: RwareTask, envs: int = 1, reward: str = "individual", sensor_range: int = 1,
                 max_steps: int = MAX_STEPS, layout: RwareLayout | None = None):
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {', '.join(REWARDS)}; got {reward!r}")
        if not isinstance(envs, int) or envs < 1:
            raise ValueError(f"envs must be a positive integer; got {envs!r}")
        if not isinstance(sensor_range, int) or sensor_range < 1:
            raise ValueError(f"sensor_range must be a positive integer; got {sensor_range!r}")
        self.task, self.envs, self.reward, self.sensor_range, self.max_steps = task, envs, reward, sensor_range, \
            max_steps
        self.layout = layout or task.layout()
        self.robots, self.requests = task.robots, task.requests
        self.shelves = len(self.layout.shelf_cells)
        self.highway_at = self.layout.highways.reshape(-1)
        self.rngs: list[np.random.Generator] = []

    # ------------------------------------------------------------------ reset

    def reset(self, seeds) -> np.ndarray:
        """Every env drawn as rware draws it for its seed; the observations (envs, robots, OBS)."""
        seeds = list(seeds)
        if len(seeds) != self.envs:
            raise ValueError(f"reset needs one seed per env ({self.envs}); got {len(seeds)}")
        e, n = self.envs, self.robots
        self.rngs = [gymnasium_rng(seed) for seed in seeds]
        self.x, self.y = np.zeros((e, n), np.int64), np.zeros((e, n), np.int64)
        self.heading = np.zeros((e, n), np.int64)
        self.queue = np.zeros((e, self.requests), np.int64)
        cells = self.layout.rows * self.layout.columns
        for k, rng in enumerate(self.rngs):  # rware's draws, in its order
            at = rng.choice(cells, size=n, replace=False)
            self.y[k], self.x[k] = np.divmod(at, self.layout.columns)
            self.heading[k] = rng.choice(4, size=n)
            self.queue[k] = rng.choice(self.shelves, size=self.requests, replace=False)
        self.shelf_x = np.tile(self.layout.shelf_cells[:, 0], (e, 1))
        self.shelf_y = np.tile(self.layout.shelf_cells[:, 1], (e, 1))
        self.carried = np.full((e, n), -1, np.int64)  # the shelf each robot carries, or -1
        self.delivered = np.zeros((e, n), bool)  # two-stage: delivered, not yet set down
        self.steps = np.zeros(e, np.int64)
        return self.observe()

    # ------------------------------------------------------------------ one step

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(observations, rewards (envs, robots), done (envs,)) after every robot's action (envs, robots)."""
        actions = np.asarray(actions)
        if actions.shape != (self.envs, self.robots) or not np.issubdtype(actions.dtype, np.integer) \
                or actions.min(initial=0) < 0 or actions.max(initial=0) >= len(ACTIONS):
            raise ValueError(f"actions must be integers 0-{len(ACTIONS) - 1} ({', '.join(ACTIONS)}) shaped "
                             f"(envs, robots) = ({self.envs}, {self.robots}); got {actions.dtype} {actions.shape}")
        rewards = np.zeros((self.envs, self.robots))
        moves = self.moves(actions)
        self._turn_and_toggle(actions, rewards)
        self._move(moves)
        self._deliver(rewards)
        self.steps += 1
        return self.observe(), rewards, self.steps >= self.max_steps

    def _cells(self, x, y) -> np.ndarray:
        return y * self.layout.columns + x

    def grids(self) -> tuple[np.ndarray, np.ndarray]:
        """(robot at each cell, shelf at each cell): envs x cells, -1 where none (a carried shelf is at its
        robot's cell, as in rware's grid)."""
        e, cells = self.envs, self.layout.rows * self.layout.columns
        rows = np.arange(e)[:, None]
        robot_at = np.full((e, cells), -1, np.int64)
        robot_at[rows, self._cells(self.x, self.y)] = np.arange(self.robots)
        shelf_at = np.full((e, cells), -1, np.int64)
        shelf_at[rows, self._cells(self.shelf_x, self.shelf_y)] = np.arange(self.shelves)
        return robot_at, shelf_at

    def moves(self, actions: np.ndarray) -> np.ndarray:
        """Which robots move forward this step (envs, robots), by rware's conflict rules (the module's 1 and 2)."""
        return resolve(*self.asks(actions))

    def asks(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(which robots ask to move, after rule 1; the robot in the cell each asks for, or -1; that cell)."""
        cols, rows_ = self.layout.columns, self.layout.rows
        to_x = np.clip(self.x + STEP_X[self.heading], 0, cols - 1)
        to_y = np.clip(self.y + STEP_Y[self.heading], 0, rows_ - 1)
        here, there = self._cells(self.x, self.y), self._cells(to_x, to_y)
        moving = (actions == FORWARD) & (there != here)
        robot_at, shelf_at = self.grids()
        rows = np.arange(self.envs)[:, None]
        ahead = robot_at[rows, there]  # the robot in the cell asked for, or -1
        ahead_loaded = (ahead >= 0) & (self.carried[rows, np.maximum(ahead, 0)] >= 0)
        blocked = (self.carried >= 0) & (shelf_at[rows, there] >= 0) & ~ahead_loaded
        moving &= ~blocked
        return moving, np.where(moving, ahead, -1), there

    def _turn_and_toggle(self, actions: np.ndarray, rewards: np.ndarray) -> None:
        turn = actions == RIGHT
        self.heading = np.where(turn, TURN_RIGHT[self.heading], self.heading)
        turn = actions == LEFT
        self.heading = np.where(turn, TURN_LEFT[self.heading], self.heading)
        toggle = actions == TOGGLE_LOAD
        _, shelf_at = self.grids()
        rows = np.arange(self.envs)[:, None]
        here = self._cells(self.x, self.y)
        lift = toggle & (self.carried < 0) & (shelf_at[rows, here] >= 0)
        drop = toggle & (self.carried >= 0) & ~self.highway_at[here]
        if self.reward == "two-stage":
            rewards += 0.5 * (drop & self.delivered)
        self.delivered &= ~drop
        self.carried = np.where(lift, shelf_at[rows, here], np.where(drop, -1, self.carried))

    def _move(self, moves: np.ndarray) -> None:
        self.x = np.where(moves, self.x + STEP_X[self.heading], self.x)
        self.y = np.where(moves, self.y + STEP_Y[self.heading], self.y)
        env, robot = np.nonzero(self.carried >= 0)
        shelf = self.carried[env, robot]
        self.shelf_x[env, shelf], self.shelf_y[env, shelf] = self.x[env, robot], self.y[env, robot]

    def _deliver(self, rewards: np.ndarray) -> None:
        """Each goal in turn: a requested shelf on it is delivered and its request replaced by a fresh draw."""
        robot_at, shelf_at = self.grids()
        goals = np.array([self._cells(x, y) for x, y in self.layout.goals])
        on_goal = shelf_at[:, goals]  # envs x goals
        requested = (on_goal[:, :, None] == self.queue[:, None, :]).any(axis=2) & (on_goal >= 0)
        for k in np.nonzero(requested.any(axis=1))[0]:  # a few deliveries a step at most: their draws, in order
            for g, goal in enumerate(goals):
                self._deliver_one(k, int(on_goal[k, g]), int(robot_at[k, goal]), rewards)

    def _deliver_one(self, k: int, shelf: int, robot: int, rewards: np.ndarray) -> None:
        place = np.nonzero(self.queue[k] == shelf)[0]
        if shelf < 0 or len(place) == 0:  # no shelf, or one that is not requested (a goal before changed it)
            return
        free = np.setdiff1d(np.arange(self.shelves), self.queue[k])  # shelf order, as rware's list
        self.queue[k, place[0]] = free[self.rngs[k].choice(len(free))]
        if self.reward == "global":
            rewards[k] += 1
        else:  # rware credits the robot on the goal (robot -1 would be its last robot: a goal is a highway, so a
            # shelf stands on one only while carried, and a robot is always there)
            rewards[k, robot] += 1 if self.reward == "individual" else 0.5
            if self.reward == "two-stage":
                self.delivered[k, robot] = True

    # ------------------------------------------------------------------ observations

    def observe(self) -> np.ndarray:
        """rware's flattened observation of each robot (envs, robots, 8 + 7 * (2 * range + 1)^2; 71 at range 1):
        its x, y, whether it carries, its heading one-hot, whether it is on a highway; then for each cell of the
        square around it in reading order: a robot there, that robot's heading one-hot (1, 0, 0, 0 where none),
        a shelf there, whether that shelf is requested. Cells outside the map read as empty."""
        return rware_observation(self)


def resolve(moving: np.ndarray, ahead: np.ndarray, there: np.ndarray) -> np.ndarray:
    """Which of the robots asking to move (envs x robots; `ahead`: the robot in the cell each asks for, or -1;
    `there`: that cell) move, by the module's rule 2 (numpy over envs; loops over the robot count only)."""
    e, n = moving.shape
    rows, me = np.arange(e)[:, None], np.broadcast_to(np.arange(n), (e, n))
    into_robot = moving & (ahead >= 0)
    succ = np.where(into_robot, ahead, me)  # where each robot's chain goes next; a chain's last robot: itself
    end, cycle = me.copy(), np.zeros((e, n), np.int64)  # the robot each chain ends at; cycle length, or 0
    for k in range(1, n + 1):
        end = succ[rows, end]
        cycle[(end == me) & (cycle == 0) & into_robot] = k
    into_free = moving & (ahead < 0)
    tree = moving & (cycle == 0) & into_free[rows, end]  # a chain that ends in a free cell
    height = _heights(succ, into_robot & tree)
    key = height * (n + 1) + (n - me)  # the longer chain, then the lower number
    best_into_cell = _scatter_max(key, there, into_free, e, there.max(initial=0) + 1)
    best_into_robot = _scatter_max(key, succ, into_robot & tree, e, n)
    chosen = into_free & (key == best_into_cell[rows, there])
    for _ in range(n):
        chosen = chosen | (into_robot & tree & chosen[rows, succ] & (key == best_into_robot[rows, succ]))
    return moving & (chosen | (cycle >= 3))


def _heights(succ: np.ndarray, feeds: np.ndarray) -> np.ndarray:
    """The longest chain of robots ending at each robot, itself included (robots that `feed` their succ)."""
    e, n = succ.shape
    height = np.ones((e, n), np.int64)
    flat = (np.arange(e)[:, None] * n + succ)[feeds]
    for _ in range(n):
        longer = np.ones(e * n, np.int64)
        np.maximum.at(longer, flat, height[feeds] + 1)
        longer = longer.reshape(e, n)
        if np.array_equal(longer, height):
            break
        height = longer
    return height


def _scatter_max(values: np.ndarray, at: np.ndarray, where: np.ndarray, e: int, size: int) -> np.ndarray:
    """envs x size: the largest of `values` sent to each index `at` (where `where`), -1 where none."""
    out = np.full(e * size, -1, np.int64)
    np.maximum.at(out, (np.arange(e)[:, None] * size + at)[where], values[where])
    return out.reshape(e, size)
