"""Task rules: what a robot is heading for, what it earns, and when an episode is over.

Every task is a `Task`: the same calls for the engine (`reset`, `advance`, `retarget`, `status`,
`descent`, `goal_distance`, `dirty_cells`) and the same three facts for everyone else (whether its
episodes end by themselves, which statistic scores it, which per-step event is one unit of its
work), so no code outside this module asks which task it is.
"""
from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar, Protocol

import numpy as np

from .maps import FAR, MapPool
from .paths import N_ACTIONS, goal_distances, move_table
from .pogema import check_arena, goal_generators, scenario_starts
from .settings import SettingError

_MOVES = np.arange(1, N_ACTIONS)  # up, down, left, right: the actions solver features judge


@dataclass(frozen=True)
class Rewards:
    """Reward table of the delivery task (per robot, per step)."""

    step: float = -0.01  # every robot, every step
    collision: float = -0.3  # a robot whose move another robot refused
    pickup: float = 0.5  # to the robot that picks its package up
    delivery: float = 2.0  # per delivery, to every robot if shared_delivery, else to the deliverer
    shared_delivery: bool = True


@dataclass(frozen=True)
class CleaningRewards:
    """Reward table of the cleaning task (per robot, per step)."""

    first_tile: float = 5.0  # the first tile of an episode; the k-th of T earns first_tile * growth ** (k / T)
    growth: float = 4.0  # so the last tile earns nearly first_tile * growth (20)
    idle: float = -0.5  # a robot-step that cleans nothing: a stay, a bump, a refused move, a clean cell
    collision: float = 0.0  # added for a robot whose move another robot refused
    completion: float = 0.0  # added to every robot's reward on the step that cleans the map's last tile

    def __post_init__(self):
        if not self.growth > 0:  # a fractional power of a negative number is NaN (and of nan too)
            raise ValueError(f"growth must be positive (the k-th of T tiles earns first_tile * growth ** (k / T)), "
                             f"got {self.growth}")


@dataclass
class TaskEvents:
    """What happened this step: (E, N) bool per robot; (E,) bool episode ends, or None."""

    picked: np.ndarray
    delivered: np.ndarray
    cleaned: np.ndarray
    terminated: np.ndarray | None = None  # the task is done (every tile clean)
    exhausted: np.ndarray | None = None  # out of lives: a truncation


class Task(Protocol):
    """What the engine asks of a task's rules, and what the rest of the code may know about them."""

    name: ClassVar[str]
    ends_itself: ClassVar[bool]  # True: an episode terminates when the work is done; False: only max_steps ends it
    # True: the task places its robots itself, by its scenario for the engine's seed (`starts(envs)`; it is made
    # with that seed); False: the engine spawns them at random on the map's start cells
    places_robots: ClassVar[bool]
    score: ClassVar[str]  # the episode statistic of the work done ("deliveries", "cleaned")
    done_event: ClassVar[str]  # the step event of one unit of work ("delivered", "cleaned"): a StepResult field

    def reset(self, rng: np.random.Generator, envs, cells: np.ndarray, map_base) -> tuple[np.ndarray, np.ndarray]:
        """(goals, carrying) of the robots of new episodes in `envs`."""

    def advance(self, rng, cells, goals, carrying, collided, map_base=0) -> tuple[np.ndarray, "TaskEvents"]:
        """One step's rewards (E, N) and events; goals and carrying updated in place. The events'
        `terminated` and `exhausted` are None exactly when `ends_itself` is False."""

    def retarget(self, cells: np.ndarray, goals: np.ndarray, map_base=0) -> np.ndarray:
        """Goals after the robots were placed on `cells` (a reset)."""

    def dirty_cells(self, env: int) -> np.ndarray:
        """Cells still to clean in `env` (none for tasks without tiles)."""

    def status(self, carrying: np.ndarray, envs=None) -> np.ndarray:
        """Observation slot 4 of each robot."""

    def descent(self, cells: np.ndarray, goals: np.ndarray, map_base=0, envs=None) -> np.ndarray:
        """The solver features: which of the four moves brings each robot closer to its goal."""

    def goal_distance(self, query: np.ndarray, goals: np.ndarray, map_base=0, envs=None) -> np.ndarray:
        """BFS steps from `query` cells to each robot's goal."""

    def lives_left(self) -> np.ndarray:
        """(E,) the team's lives still to spend in each env's episode (0 for tasks without lives)."""

    def dirty_tiles(self, envs=None) -> np.ndarray:
        """(E, T) flat cells of each env's tiles, -1 where already clean (T = 0 for tasks without tiles)."""


class DeliveryTask:
    """Each robot fetches a package from a random pickup cell and takes it to a random drop cell."""

    name = "delivery"
    ends_itself = False  # packages never run out: the time limit ends an episode
    places_robots = False
    score, done_event = "deliveries", "delivered"

    def __init__(self, pool: MapPool, rewards: Rewards, n_envs: int, n_robots: int):
        self.layout = layout = pool.template
        if not isinstance(rewards, Rewards):
            raise ValueError(f"the delivery task takes delivery Rewards, got {type(rewards).__name__}")
        if not len(layout.pickup_cells) or not len(layout.drop_cells):
            raise ValueError(f"layout {layout.name!r} has no pickup and drop cells: a delivery map needs both "
                             "(for a cleaning map use task='cleaning')")
        if pool.random:  # pool maps have no pickup or drop cells, and shelves where the template has none
            raise ValueError("map_pool draws random cleaning maps: use it with task='cleaning', not 'delivery'")
        self.rewards, self._n_envs = rewards, n_envs
        self._next_cells = move_table(layout)[:, 1:]  # (cells, 4): where up, down, left, right lead
        # float32 scalars, so reward arithmetic stays float32 without casts
        self._step, self._collision = np.float32(rewards.step), np.float32(rewards.collision)
        self._pickup, self._delivery = np.float32(rewards.pickup), np.float32(rewards.delivery)
        # the step reward without and with a collision, by exactly the arithmetic it replaces
        # (collided * collision + step), so a gather gives the same float32 values
        self._base_reward = np.array([False, True]) * self._collision + self._step

    def reset(self, rng: np.random.Generator, envs, cells: np.ndarray, map_base) -> tuple[np.ndarray, np.ndarray]:
        """Fresh tasks for robots at `cells` (count, N): (goal cells at random pickups, carrying all False)."""
        shape = cells.shape
        goals = self.layout.pickup_cells[rng.integers(len(self.layout.pickup_cells), size=shape)]
        return goals, np.zeros(shape, dtype=bool)

    @staticmethod
    def retarget(cells: np.ndarray, goals: np.ndarray, map_base=0) -> np.ndarray:
        """Goals after robots were placed by hand: a package stays where it was."""
        return goals

    @staticmethod
    def dirty_cells(env: int) -> np.ndarray:
        """No dirty tiles in a warehouse."""
        return np.zeros(0, dtype=np.int64)

    def lives_left(self) -> np.ndarray:
        """No lives in a warehouse: only the time limit ends an episode."""
        return self._no_lives

    def dirty_tiles(self, envs=None) -> np.ndarray:
        """No tiles in a warehouse."""
        return np.zeros((len(self._no_lives) if envs is None else int(np.count_nonzero(envs)), 0), dtype=np.int64)

    @cached_property
    def _no_lives(self) -> np.ndarray:
        return np.zeros(self._n_envs)

    def status(self, carrying: np.ndarray, envs=None) -> np.ndarray:
        """Observation slot 4: whether each robot carries its package."""
        return carrying if envs is None else carrying[envs]

    def descent(self, cells: np.ndarray, goals: np.ndarray, map_base=0, envs=None) -> np.ndarray:
        """(E, N, 4) bool: whether up/down/left/right lowers the BFS distance to the goal."""
        return descent_of(self, self._next_cells[cells], cells, goals, map_base, envs)

    def goal_distance(self, query: np.ndarray, goals: np.ndarray, map_base=0, envs=None) -> np.ndarray:
        """(E, N, M) BFS steps from each robot's goal to its M `query` cells (int16 on maps up to
        181x181; shelves read its largest value)."""
        return self._distances(goals, query)

    @cached_property
    def _distances(self):
        """Distances from the pickup and drop cells only; made when a policy or an observation
        first asks for one (random actions on the 13 numbers never do)."""
        return goal_distances(self.layout)

    def advance(self, rng, cells, goals, carrying, collided, map_base=0) -> tuple[np.ndarray, TaskEvents]:
        """Pick up and deliver where robots stand on their goals (goals, carrying updated in place);
        return each robot's reward for the step."""
        reward = self._base_reward[collided.view(np.uint8)]
        at_goal = cells == goals
        if not np.count_nonzero(at_goal):  # most steps: nobody picks up or delivers
            return reward, TaskEvents(at_goal, at_goal, at_goal)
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
        return reward, TaskEvents(picked, delivered, np.zeros_like(picked))


class CleaningTask:
    """The paper's task: clean every dirty tile. A robot stepping onto a dirty tile cleans it and
    earns first_tile * growth ** (cleaned_before / T) (robots cleaning in the same step count in
    robot order); every robot-step that cleans nothing costs `idle` and one of the team's lives.
    The team starts with (1.5 + 0.5 * (N - 1)) * H * W lives; the episode terminates when every
    tile is clean (that step also pays `completion` to every robot) and is truncated when the lives
    run out. Each robot's goal is its nearest dirty
    tile by BFS (ties: the first tile in cell order), and observation slot 4 is the share of
    tiles still dirty."""

    name = "cleaning"
    ends_itself = True  # every tile clean: terminated; the lives run out: truncated
    places_robots = False
    score, done_event = "cleaned", "cleaned"
    LIVES_FIRST, LIVES_MORE = 1.5, 0.5  # per grid cell: the first robot, each further one

    def __init__(self, pool: MapPool, rewards: CleaningRewards, n_envs: int, n_robots: int):
        if not isinstance(rewards, CleaningRewards):
            raise ValueError(f"the cleaning task takes CleaningRewards, got {type(rewards).__name__}")
        if not pool.n_tiles:
            raise ValueError(f"layout {pool.template.name!r} has no dirty tiles ('*'): the cleaning task needs a "
                             "cleaning map, e.g. 'paper12' or 'clean-20x20'")
        pool.template.check_robot_count(n_robots)  # every map of a pool has the template's clean cells
        self.pool, self.rewards = pool, rewards
        self.n_tiles = pool.n_tiles
        area = pool.template.n_cells
        self.start_lives = int(round((self.LIVES_FIRST + self.LIVES_MORE * (n_robots - 1)) * area))
        self.dirty = np.ones((n_envs, self.n_tiles), dtype=bool)
        self.cleaned = np.zeros(n_envs, dtype=np.int64)
        self.lives = np.full(n_envs, self.start_lives, dtype=np.int64)
        self.tile_cells = np.zeros((n_envs, self.n_tiles), dtype=np.int64)  # each env's map's tiles
        # reward of the k-th tile cleaned, k = 0..T-1, computed once in float64
        self._tile_reward = (rewards.first_tile * rewards.growth ** (np.arange(self.n_tiles) / self.n_tiles)
                             ).astype(np.float32)
        self._idle, self._collision = np.float32(rewards.idle), np.float32(rewards.collision)
        self._completion = np.float32(rewards.completion)

    def reset(self, rng, envs, cells: np.ndarray, map_base) -> tuple[np.ndarray, np.ndarray]:
        """Every tile dirty again and the lives full in `envs`; goals: each robot's nearest tile."""
        self.dirty[envs] = True
        self.cleaned[envs] = 0
        self.lives[envs] = self.start_lives
        maps = np.asarray(map_base).reshape(-1) // self.pool.n_cells
        self.tile_cells[envs] = self.pool.tile_cells[maps]
        goals, _ = self._nearest(cells, map_base, self.dirty[envs], self.tile_cells[envs])
        return goals, np.zeros(cells.shape, dtype=bool)

    def advance(self, rng, cells, goals, carrying, collided, map_base=0) -> tuple[np.ndarray, TaskEvents]:
        """Clean the dirty tiles robots stand on, pay and charge lives; goals updated in place."""
        dist = self.pool.tile_distance[map_base + cells]  # (E, N, T): each robot's distance to each tile
        on_dirty = (dist == 0) & self.dirty[:, None, :]
        cleaned = on_dirty.any(axis=2)
        reward = np.full(cells.shape, self._idle, dtype=np.float32)
        if np.count_nonzero(cleaned):
            before = self.cleaned[:, None] + np.cumsum(cleaned, axis=1) - cleaned  # tiles cleaned before each
            reward[cleaned] = self._tile_reward[before[cleaned]]
            self.dirty &= ~on_dirty.any(axis=1)
            self.cleaned += cleaned.sum(axis=1)
        if self._collision:
            reward += self._collision * collided
        self.lives -= (~cleaned).sum(axis=1)
        goals[...] = self._nearest(cells, map_base, self.dirty, self.tile_cells, dist)[0]
        terminated = self.cleaned >= self.n_tiles
        if self._completion and np.count_nonzero(terminated):  # the team's bonus for finishing, to every robot
            reward += self._completion * terminated[:, None]
        none = np.zeros_like(cleaned)
        return reward, TaskEvents(none, none, cleaned, terminated, (self.lives <= 0) & ~terminated)

    def dirty_cells(self, env: int) -> np.ndarray:
        """Flat cells of env `env`'s tiles still dirty."""
        return self.tile_cells[env][self.dirty[env]]

    def dirty_tiles(self, envs=None) -> np.ndarray:
        """(E, T) flat cells of each env's tiles, -1 where already clean."""
        dirty, cells = (self.dirty, self.tile_cells) if envs is None else (self.dirty[envs], self.tile_cells[envs])
        return np.where(dirty, cells, -1)

    def lives_left(self) -> np.ndarray:
        """(E,) the team's lives still to spend in each env's episode (none below 0: several robots may
        spend the last ones in one step)."""
        return np.maximum(self.lives, 0)

    def retarget(self, cells: np.ndarray, goals: np.ndarray, map_base=0) -> np.ndarray:
        """Goals after robots were placed by hand: each robot's nearest dirty tile from its new cell."""
        return self._nearest(cells, map_base, self.dirty, self.tile_cells)[0]

    def _nearest(self, cells, map_base, dirty, tile_cells, dist=None) -> tuple[np.ndarray, np.ndarray]:
        """Goal cell (a robot's own cell once all is clean) and BFS distance of each robot's nearest dirty tile."""
        if dist is None:
            dist = self.pool.tile_distance[map_base + cells]
        masked = np.where(dirty[:, None, :], dist, FAR)
        tile = masked.argmin(axis=2)
        nearest = np.take_along_axis(masked, tile[..., None], axis=2)[..., 0]
        goals = np.take_along_axis(tile_cells, tile, axis=1)
        return np.where(nearest < FAR, goals, cells), nearest

    def status(self, carrying: np.ndarray, envs=None) -> np.ndarray:
        """Observation slot 4: the share of the env's tiles still dirty, for every robot."""
        share = 1.0 - self.cleaned / self.n_tiles
        share = share if envs is None else share[envs]
        return np.broadcast_to(share[:, None], (len(share), carrying.shape[1]))

    def descent(self, cells: np.ndarray, goals: np.ndarray, map_base=0, envs=None) -> np.ndarray:
        """(E, N, 4) bool: whether up/down/left/right lowers the BFS distance to the nearest dirty tile."""
        base = np.asarray(map_base)  # 0, or (E, 1) offsets of each env's map
        nxt = self.pool.move_target[(base + cells)[..., None] * N_ACTIONS + _MOVES]  # cells of each env's own map
        return descent_of(self, nxt, cells, goals, map_base, envs)

    def goal_distance(self, query: np.ndarray, goals: np.ndarray, map_base=0, envs=None) -> np.ndarray:
        """(E, N, M) BFS steps from each robot's M `query` cells to the nearest dirty tile (FAR for
        shelves, and once every tile is clean)."""
        base = np.asarray(map_base)
        dirty = self.dirty if envs is None else self.dirty[envs]
        dist = self.pool.tile_distance[(base[..., None] if base.ndim else base) + query]  # (E, N, M, T)
        return np.where(dirty[:, None, None, :], dist, FAR).min(axis=3)


def descent_of(task, next_cells: np.ndarray, cells: np.ndarray, goals: np.ndarray, map_base=0, envs=None) -> np.ndarray:
    """(E, N, 4) bool: which of the cells up/down/left/right lead to, `next_cells` (E, N, 4), are closer
    to each robot's goal than its own cell, by the task's `goal_distance` (the solver features)."""
    here = task.goal_distance(cells[..., None], goals, map_base, envs)
    return task.goal_distance(next_cells, goals, map_base, envs) < here


@dataclass(frozen=True)
class LifelongRewards:
    """POGEMA's reward: 1 to a robot on its goal after a step; ours add nothing (no step cost, no collision
    penalty), so the team reward of an episode is its goals reached."""

    goal: float = 1.0
    step: float = 0.0
    collision: float = 0.0


class LifelongTask:
    """POGEMA's lifelong task (`on_target='restart'`) on an arena map (warehouse.pogema): each robot starts and
    heads for the goals POGEMA draws for its env's seed; on its goal after a step's moves it scores one goal and
    gets the next at once. Only the time limit ends an episode. Env e's k-th episode plays POGEMA's scenario of
    seed `seed + e + k * n_envs`, so the engine's seed s and E envs play POGEMA's seeds s .. s + E - 1 first."""

    name = "lifelong"
    ends_itself = False
    places_robots = True  # POGEMA's starts for each env's seed
    score, done_event = "deliveries", "delivered"  # a goal reached is this task's unit of work

    def __init__(self, pool: MapPool, rewards: LifelongRewards, n_envs: int, n_robots: int, seed: int | None = 0):
        self.layout = layout = pool.template
        if not isinstance(rewards, LifelongRewards):
            raise ValueError(f"the lifelong task takes LifelongRewards, got {type(rewards).__name__}")
        if pool.random:
            raise ValueError("map_pool draws random cleaning maps: use it with task='cleaning', not 'lifelong'")
        check_arena(layout, n_robots)
        self.rewards, self._n_envs, self._n_robots = rewards, n_envs, n_robots
        self._seed = 0 if seed is None else int(seed)
        self._episodes = np.zeros(n_envs, dtype=np.int64)  # episodes begun in each env
        self._first_goals = np.zeros((n_envs, n_robots), dtype=np.int64)
        self._draws: list = [None] * n_envs  # each env's draw of a robot's next goal (its scenario's)
        self._goal_rngs: list[list[np.random.Generator]] = [[] for _ in range(n_envs)]
        self._next_cells = move_table(layout)[:, 1:]
        self._base_reward = np.array([False, True]) * np.float32(rewards.collision) + np.float32(rewards.step)

    def starts(self, envs: np.ndarray) -> np.ndarray:
        """(count, N) start cells of the new episodes of `envs` (a mask), POGEMA's for each env's next seed."""
        cells = []
        for env in np.flatnonzero(envs):
            seed = self._seed + int(env) + self._n_envs * int(self._episodes[env])
            self._episodes[env] += 1
            start, self._first_goals[env], self._draws[env] = scenario_starts(self.layout, self._n_robots, seed)
            self._goal_rngs[env] = goal_generators(self._n_robots, seed)
            cells.append(start)
        return np.array(cells, dtype=np.int64).reshape(-1, self._n_robots)

    def reset(self, rng, envs, cells: np.ndarray, map_base) -> tuple[np.ndarray, np.ndarray]:
        """The first goals `starts` drew for `envs`; nobody carries anything."""
        return self._first_goals[envs].copy(), np.zeros(cells.shape, dtype=bool)

    @staticmethod
    def retarget(cells: np.ndarray, goals: np.ndarray, map_base=0) -> np.ndarray:
        """Robots placed by hand keep their goals."""
        return goals

    def advance(self, rng, cells, goals, carrying, collided, map_base=0) -> tuple[np.ndarray, TaskEvents]:
        """Robots on their goals score and get their next goal (goals updated in place)."""
        reward = self._base_reward[collided.view(np.uint8)]
        reached = cells == goals
        if np.count_nonzero(reached):  # a few robots a step: their own generators, one draw each
            for env, robot in zip(*np.nonzero(reached)):
                goals[env, robot] = self._draws[env](self._goal_rngs[env][robot], cells[env, robot])
            reward = reward + np.float32(self.rewards.goal) * reached
        return reward, TaskEvents(np.zeros_like(reached), reached, np.zeros_like(reached))

    def status(self, carrying: np.ndarray, envs=None) -> np.ndarray:
        """Observation slot 4: nothing is carried (all zero)."""
        return carrying if envs is None else carrying[envs]

    def descent(self, cells: np.ndarray, goals: np.ndarray, map_base=0, envs=None) -> np.ndarray:
        """(E, N, 4) bool: whether up/down/left/right lowers the BFS distance to the goal."""
        return descent_of(self, self._next_cells[cells], cells, goals, map_base, envs)

    def goal_distance(self, query: np.ndarray, goals: np.ndarray, map_base=0, envs=None) -> np.ndarray:
        """(E, N, M) BFS steps from each robot's goal to its M `query` cells."""
        return goal_distances(self.layout)(goals, query)

    @staticmethod
    def dirty_cells(env: int) -> np.ndarray:
        return np.zeros(0, dtype=np.int64)

    def lives_left(self) -> np.ndarray:
        return np.zeros(self._n_envs)

    def dirty_tiles(self, envs=None) -> np.ndarray:
        return np.zeros((self._n_envs if envs is None else int(np.count_nonzero(envs)), 0), dtype=np.int64)


TASKS = {"delivery": (DeliveryTask, Rewards), "cleaning": (CleaningTask, CleaningRewards),
         "lifelong": (LifelongTask, LifelongRewards)}


def task_class(name: str) -> type[Task]:
    """The Task class of a task name (its facts are class attributes: no world needed to read them)."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose one of {', '.join(TASKS)}")
    return TASKS[name][0]


def check_episode_end(task: str, max_steps) -> None:
    """SettingError naming max_steps unless an episode of `task` has an end: a time limit, or a task that ends
    itself (cleaning). The one home of this rule: the engine and the trainer both refuse by it."""
    if max_steps is None and not task_class(task).ends_itself:
        raise SettingError("max_steps", f"max_steps must be set for the {task} task (its episodes have no other "
                                        f"end), got None")


def task_rewards(name: str, **changes):
    """The task's reward table with `changes` applied to the fields it has (a delivery-only setting such as
    shared_delivery means nothing to cleaning)."""
    reward_class = TASKS[task_class(name).name][1]
    known = {f.name for f in dataclasses.fields(reward_class)}
    return reward_class(**{k: v for k, v in changes.items() if k in known})


def reward_names(name: str) -> tuple[str, ...]:
    """The numbers of the task's reward table: the rewards a run may change (a switch such as shared_delivery
    is a setting of its own)."""
    kinds = typing.get_type_hints(TASKS[task_class(name).name][1])
    return tuple(field for field, kind in kinds.items() if kind is float)


def make_task(name: str, pool: MapPool, rewards, n_envs: int, n_robots: int, seed: int | None = 0):
    """The task object for a task name (`rewards` None: that task's default reward table; `seed`: the engine's,
    for a task that draws its scenarios by seed (lifelong))."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose one of {', '.join(TASKS)}")
    task_class, reward_class = TASKS[name]
    rewards = reward_class() if rewards is None else rewards
    if task_class.places_robots:
        return task_class(pool, rewards, n_envs, n_robots, seed)
    return task_class(pool, rewards, n_envs, n_robots)
