"""The batched world: E warehouses x N robots stepped together as numpy arrays."""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .layouts import Layout, get_layout
from .maps import MAX_MAP_POOL, MapPool
from .observers import Sight, image_shape, make_observer
from .paths import N_ACTIONS
from .pogema import soft_granted
from .settings import check_choice, check_flag, check_int, setting
from .tasks import TASKS, CleaningRewards, Rewards, check_episode_end, make_task
from .view import MAX_VIEW, check_image, check_view

_N_ACTIONS_U64 = np.uint64(N_ACTIONS)
_ACTIONS = np.arange(N_ACTIONS)
MAX_ENV_CELLS = 2**24  # envs x cells of one engine: ~440 MB of resolver scratch at most
MAX_FLEET = 1000  # the most robots a world's settings ask for (the layout may allow fewer)
MAX_EPISODE_STEPS = 10**9  # the longest time limit (None, for cleaning, is no limit at all)
COLLISION_RULES = ("ours", "soft")  # soft: POGEMA's rule (warehouse.pogema)
TALLIED = ("deliveries", "cleaned", "collisions", "bumps", "team_reward")  # summed over robots and steps
# per episode: the tallies, its length, whether it completed its task (cleaning: every tile clean; a delivery
# episode only ends by its time limit, so never) and the team's lives left at its end (cleaning; delivery: 0)
STAT_NAMES = TALLIED + ("length", "completed", "lives_left")


@dataclass
class WorldConfig:
    """Everything that defines a world: robots, map, episode length, task, observation, rewards."""

    n_robots: int = setting(4, "robots in each warehouse", flag="--robots", low=1, high=MAX_FLEET)
    layout: "str | Layout" = setting("classic", "map: classic, wide, random[-HxW][-sSEED], fulfilment[-HxW] (20 to 128 a "
                                     "side); cleaning: paper12, clean[-HxW][-sSEED]", flag="--layout")
    max_steps: int | None = setting(100, "steps per episode (a time limit, bootstrapped); None: none (cleaning "
                                    "only: its episodes end by themselves)", flag="--max-steps", low=1,
                                    high=MAX_EPISODE_STEPS)
    task: str = setting("delivery", "task rules of the world", flag="--task", choices=tuple(TASKS))
    solver_features: bool = setting(False, "append the 4 BFS 'this move gets closer' bits to observations",
                                    flag="--solver-features")
    rewards: "Rewards | CleaningRewards | None" = setting(None, "the reward table; None: the task's default")
    map_pool: int = setting(0, "cleaning: each episode on one of this many random maps shaped like the layout",
                            flag="--map-pool", low=0, high=MAX_MAP_POOL)
    view: int = setting(0, "0: the 13-number observation; K (odd, 3..15): each robot sees a K x K window of the map",
                        flag="--view", low=0, high=MAX_VIEW)
    view_channels: "tuple[str, ...] | None" = setting(None, "the view's planes (None: all of shelf robot carrying "
                                                      "field intent)", flag="--view-channels")
    collisions: str = setting("ours", "how conflicting moves resolve: ours (every move into a contested cell is "
                              "refused) or soft (POGEMA's: the lowest-indexed robot takes it)", flag="--collisions",
                              choices=COLLISION_RULES)
    image: bool = setting(False, "the paper's observation: the whole map as planes (walls, dirty tiles, this robot, "
                                 "the others) beside the robot's (row, col) and task status; not with view",
                          flag="--image")
    # (the engine checks them against the layout too: how many robots fit depends on the map)


class StepResult(NamedTuple):
    """What `Engine.step` returns: everything one step did, so nothing reads it off the engine afterwards. For
    envs whose episode just ended, `obs` is already the first observation of the next episode (what observe()
    gives now: a policy may act on it) and `final_obs` holds the last one of the ended episode; the events are
    the step's own, before any reset."""

    obs: np.ndarray  # (E, N, D) float32
    rewards: np.ndarray  # (E, N) float32
    terminated: np.ndarray  # (E,) bool
    truncated: np.ndarray  # (E,) bool
    final_obs: np.ndarray  # (E, N, D) float32: equals obs where the episode did not end
    collided: np.ndarray  # (E, N) bool: its move was refused because of another robot
    bumped: np.ndarray  # (E, N) bool: it moved into a shelf or off the grid (and stayed)
    delivered: np.ndarray  # (E, N) bool: it delivered its package (delivery; all False in cleaning)
    cleaned: np.ndarray  # (E, N) bool: it cleaned a tile (cleaning; all False in delivery)


class MoveResolver:
    """Grants the greatest consistent set of wished moves, for E envs at once.

    Rules: refuse both moves of a head-on swap and every move into a cell that two or more
    robots target; then, repeatedly, refuse a move into a cell whose occupant does not leave,
    until nothing changes. Cycles of three or more robots keep their moves and rotate.
    Scratch arrays over all E x cells are kept between calls and cleaned where written, so a
    call costs O(E x N), not O(E x cells), and only a few small numpy calls when robots are few.
    """

    def __init__(self, n_envs: int, n_cells: int):
        size = n_envs * n_cells
        self.offset = (np.arange(n_envs, dtype=np.int64) * n_cells)[:, None]
        self.robot_index = np.arange(size)  # long enough for any robot count that fits
        # cell -> robot standing there, -1 for nobody; per-robot arrays below have one slot more
        # than robots, at the end, so that index -1 ("nobody ahead") reads a neutral value there
        self.occupant = np.full(size, -1, dtype=np.int64)
        self.claimant = np.empty(size, dtype=np.int64)  # read only where just written: never cleaned
        self.contested = np.zeros(size, dtype=bool)
        self.target = np.full(size + 1, -1, dtype=np.int64)  # last slot -1: no cell
        self.granted = np.ones(size + 1, dtype=bool)  # last slot True: nobody ahead never blocks

    def __call__(self, current: np.ndarray, target: np.ndarray) -> np.ndarray:
        """(E, N) bool: which moves of flat cells current -> target are granted."""
        e, n = current.shape
        m = e * n
        if e == 1:
            here, there = current.ravel(), target.ravel()
        else:
            here, there = (current + self.offset[:e]).ravel(), (target + self.offset[:e]).ravel()
        robot = self.robot_index[:m]
        self.occupant[here] = robot
        ahead = self.occupant[there]  # the robot standing where each robot wants to go, or -1
        self.occupant[here] = -1
        self.target[:m] = there
        granted = self.granted[:m]
        # Refused: a head-on swap (the robot ahead targets my cell) and, as a robot that stays
        # is its own robot ahead, every non-move; a move into an empty cell reads the -1 slot.
        np.not_equal(self.target[ahead], here, out=granted)
        self._refuse_contested(granted, robot, there)
        while True:
            blocked = granted > self.granted[ahead]  # granted, but the robot ahead stays
            if not np.count_nonzero(blocked):
                return granted.reshape(e, n).copy()
            granted ^= blocked

    def _refuse_contested(self, granted: np.ndarray, robot: np.ndarray, there: np.ndarray) -> None:
        # Each target keeps one claimant (whichever write lands); any loser marks it contested.
        # Robots that stay claim their own cell too: a move into it is refused here rather than
        # in the blocking loop, which is the same outcome.
        self.claimant[there] = robot
        losers = self.claimant[there] != robot
        if not np.count_nonzero(losers):
            return
        contested_cells = there[losers]
        self.contested[contested_cells] = True
        granted &= ~self.contested[there]
        self.contested[contested_cells] = False


def resolve_moves(current: np.ndarray, target: np.ndarray, n_cells: int) -> np.ndarray:
    """(E, N) bool: granted moves for flat cells current -> target (a one-off MoveResolver)."""
    return MoveResolver(current.shape[0], n_cells)(current, target)


class Engine:
    """E independent warehouses with N robots each, stepped in lockstep.

    With `auto_reset` (the default) an env whose episode ends is recorded (see `pop_finished`)
    and restarted at once; without it the env stays in its final state until `reset()`, and a
    `step()` before that raises RuntimeError (with several envs: once any one of them has ended,
    as they step in lockstep; batches whose episodes end at different times want auto_reset).
    """

    def __init__(self, config: WorldConfig | None = None, n_envs: int = 1, seed: int | None = 0,
                 auto_reset: bool = True):
        self.config = config = config if config is not None else WorldConfig()
        self.layout = get_layout(config.layout)
        _check_config(config, n_envs, self.layout)
        self.n_envs, self.n_robots = int(n_envs), int(config.n_robots)
        self.n_cells = self.layout.n_cells
        self.rng = np.random.default_rng(_checked_seed(seed))
        # every env's map, stacked: flat by (map * cells + cell) * N_ACTIONS + action, where the
        # move leads and whether it bumps (a move that stays put), so both come from one index
        self.maps = MapPool(self.layout, config.map_pool, seed=None if seed is None else [int(seed), 1])
        self._move_target, self._move_bumps = self.maps.move_target, self.maps.move_bumps
        self.map_index = np.zeros(self.n_envs, dtype=np.int64)
        self._map_base = np.zeros((self.n_envs, 1), dtype=np.int64) if self.maps.random else 0
        self.resolver = MoveResolver(self.n_envs, self.n_cells)
        self._soft = config.collisions == "soft"
        self.task = make_task(config.task, self.maps, config.rewards, self.n_envs, self.n_robots, seed)
        self.observer = make_observer(config, self.maps)  # the 13 numbers, the view or the image: its choice
        self.obs_size = self.observer.size
        self.image_shape = image_shape(config, self.layout)  # (planes, H, W): what a CNN reads, or None
        self.auto_reset = bool(auto_reset)
        # a numpy scalar compares faster than an int; no limit is a limit never reached
        self._max_steps = np.int64(config.max_steps if config.max_steps is not None else np.iinfo(np.int64).max)
        self._shape = shape = (self.n_envs, self.n_robots)
        self.cells = np.zeros(shape, dtype=np.int64)
        self.goal_cells = np.zeros(shape, dtype=np.int64)
        self.carrying = np.zeros(shape, dtype=bool)
        self.t = np.zeros(self.n_envs, dtype=np.int64)
        self._tally = {name: np.zeros(shape, dtype=np.float64) for name in TALLIED}
        self._completed = np.zeros(self.n_envs, dtype=bool)  # the episode ended by finishing its task
        self._finished: list[dict[str, np.ndarray]] = []
        self._ended: np.ndarray | None = None  # without auto_reset: the envs whose episode ended
        self.reset()

    @property
    def moves(self) -> np.ndarray:
        """(cells, 5) move table of env 0's map (the only map unless the world has a map pool)."""
        return self.maps.move_target.reshape(-1, self.n_cells, N_ACTIONS)[self.map_index[0]]

    def env_layout(self, env: int) -> Layout:
        """The map env `env` is playing on now."""
        return self.maps.layout(int(self.map_index[env]))

    def dirty_cells(self, env: int) -> np.ndarray:
        """Flat cells of the tiles still dirty in env `env` (none in the delivery task)."""
        return self.task.dirty_cells(env)

    def targets(self, actions: np.ndarray) -> np.ndarray:
        """(E, N) the cell each robot's action leads to on its env's map (its own cell if blocked)."""
        return self._move_target[(self.cells + self._map_base) * N_ACTIONS + actions]

    def descent(self) -> np.ndarray:
        """(E, N, 4) bool: which of up/down/left/right brings each robot closer to its goal (BFS)."""
        return self.task.descent(self.cells, self.goal_cells, self._map_base)

    def options(self) -> np.ndarray:
        """(E, N, 5) the cell each action (stay, up, down, left, right) leads to, on each env's map."""
        return self._move_target[((self.cells + self._map_base) * N_ACTIONS)[..., None] + _ACTIONS]

    def goal_distance(self, query: np.ndarray) -> np.ndarray:
        """(E, N, M) BFS steps from each robot's M `query` cells (on its env's map) to its goal."""
        return self.task.goal_distance(query, self.goal_cells, self._map_base)

    # ----- state as (row, col) -----
    @property
    def positions(self) -> np.ndarray:
        """(E, N, 2) int (row, col) of every robot."""
        return np.stack(np.divmod(self.cells, self.layout.width), axis=-1)

    @property
    def goals(self) -> np.ndarray:
        """(E, N, 2) int (row, col) of every robot's current goal (its package, or its drop cell)."""
        return np.stack(np.divmod(self.goal_cells, self.layout.width), axis=-1)

    def set_positions(self, positions) -> None:
        """Place robots at (E, N, 2) (row, col); rejects overlaps, shelves and cells off the grid.
        In the cleaning task goals follow (each robot's nearest dirty tile from where it now is)."""
        cells = self._cells_from_rowcol(positions, "positions")
        overlap = [e for e in range(self.n_envs) if len(np.unique(cells[e])) < self.n_robots]
        if overlap:  # checked before anything changes: a refused placement leaves the world as it was
            raise ValueError(f"positions: two robots share a cell in env {overlap[0]}")
        self.cells = cells
        self.goal_cells = self.task.retarget(cells, self.goal_cells, self._map_base)

    def set_goals(self, goals, carrying=None) -> None:
        """Give robots goal cells (E, N, 2) and, optionally, whether each carries its package."""
        goal_cells = self._cells_from_rowcol(goals, "goals")
        if carrying is not None:
            carrying = np.asarray(carrying, dtype=bool)
            if carrying.shape != self._shape:
                raise ValueError(f"carrying: expected shape {self._shape}, got {carrying.shape}")
            self.carrying = carrying.copy()
        self.goal_cells = goal_cells

    def _cells_from_rowcol(self, rowcol, what: str) -> np.ndarray:
        rc = np.asarray(rowcol)
        if rc.shape != (self.n_envs, self.n_robots, 2) or not np.issubdtype(rc.dtype, np.integer):
            raise ValueError(f"{what}: expected an int array of shape {(self.n_envs, self.n_robots, 2)}, got {rc.dtype} {rc.shape}")
        h, w = self.layout.grid.shape
        off = (rc[..., 0] < 0) | (rc[..., 0] >= h) | (rc[..., 1] < 0) | (rc[..., 1] >= w)
        if off.any():
            raise ValueError(f"{what}: {tuple(rc[off][0])} is off the {h}x{w} grid")
        cells = rc[..., 0].astype(np.int64) * w + rc[..., 1]
        on_shelf = self.maps.shelf[cells + self._map_base]
        if on_shelf.any():
            raise ValueError(f"{what}: {tuple(rc[on_shelf][0])} is a shelf")
        return cells

    # ----- episode control -----
    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start a new episode in every env (reseeding first if a seed is given); return obs."""
        if seed is not None:
            self.rng = np.random.default_rng(_checked_seed(seed))
        self._finished.clear()
        self._ended = None
        self._reset_envs(np.ones(self.n_envs, dtype=bool))
        return self.observe()

    def _reset_envs(self, envs: np.ndarray) -> None:
        count = int(envs.sum())
        base = 0
        if self.maps.random:
            self.map_index[envs] = self.maps.draw(self.rng, count)
            self._map_base[envs, 0] = self.map_index[envs] * self.n_cells
            base = self._map_base[envs]
        if self.task.places_robots:  # an arena's scenario places its robots itself (lifelong: POGEMA's)
            cells = self.cells[envs] = self.task.starts(envs)
        else:
            spawn = self.maps.spawn_cells[self.map_index[envs]]  # (count, S) cells robots may start on
            order = self.rng.random(spawn.shape).argsort(axis=1)[:, : self.n_robots]
            cells = self.cells[envs] = np.take_along_axis(spawn, order, axis=1)
        self.goal_cells[envs], self.carrying[envs] = self.task.reset(self.rng, envs, cells, base)
        self.t[envs] = 0
        self._completed[envs] = False
        for tally in self._tally.values():
            tally[envs] = 0

    def observe(self, envs: np.ndarray | None = None) -> np.ndarray:
        """(E, N, D) float32 observation of every robot (of the envs selected by mask `envs`, if given)."""
        cells, goals, carrying, base = self.cells, self.goal_cells, self.carrying, self._map_base
        if envs is not None:
            cells, goals, carrying = cells[envs], goals[envs], carrying[envs]
            base = base[envs] if self.maps.random else 0
        solver = self.task.descent(cells, goals, base, envs) if self.observer.solver_features else None
        status = self.task.status(self.carrying, envs)
        return self.observer(Sight(cells, goals, carrying, status, base, solver, self.task, envs))

    def step(self, actions) -> StepResult:
        """Advance every env one step with (E, N) int actions in 0..4.
        Without auto_reset, RuntimeError once an episode has ended (until `reset()`)."""
        if self._ended is not None:
            ended = np.flatnonzero(self._ended).tolist()
            which = f"env {ended[0]}" if len(ended) == 1 else f"{len(ended)} envs (first: env {ended[0]})"
            raise RuntimeError(f"step: the episode of {which} has ended and this engine runs without auto_reset: "
                               "call reset() before step()")
        actions = self._check_actions(actions)
        # (map, cell, action) as one index into the move tables
        move = (self.cells + self._map_base if self.maps.random else self.cells) * N_ACTIONS + actions
        target = self._move_target[move]
        bumped = self._move_bumps[move]
        if self._soft:
            granted = soft_granted(self.cells, target, self.n_cells, self.resolver)
        else:
            granted = self.resolver(self.cells, target)
        collided = (target != self.cells) ^ granted  # wished but refused (granted ⊆ wished)
        self.cells = np.where(granted, target, self.cells)
        rewards, events = self.task.advance(self.rng, self.cells, self.goal_cells, self.carrying, collided,
                                            self._map_base)
        self._count(events, rewards, collided, bumped)
        truncated = self.t >= self._max_steps
        if not self.task.ends_itself:  # only the time limit ends its episodes
            terminated = np.zeros(self.n_envs, dtype=bool)
            done = truncated
        else:  # a finished task is a termination, even on the last allowed step
            terminated = events.terminated
            truncated = (truncated | events.exhausted) & ~terminated
            done = truncated | terminated
            self._completed |= terminated
        obs = self.observe()
        final_obs = obs
        if np.count_nonzero(done):
            if self.auto_reset:
                final_obs = obs.copy()
                self._finish(done)
                obs[done] = self.observe(done)
            else:
                self._ended = done.copy()  # not the caller's array: it may be result.truncated
        return StepResult(obs, rewards, terminated, truncated, final_obs, collided, bumped, events.delivered,
                          events.cleaned)

    def _check_actions(self, actions) -> np.ndarray:
        a = actions if type(actions) is np.ndarray else np.asarray(actions)
        if a.shape != self._shape:
            raise ValueError(f"actions: expected shape {self._shape}, got {a.shape}")
        given = a
        if a.dtype != np.int64:
            if a.dtype.kind not in "iu":
                raise ValueError(f"actions: expected integers 0..{N_ACTIONS - 1}, got dtype {a.dtype}")
            if a.dtype != np.uint64:  # uint64 is range-checked as it is: as int64, a huge one turns negative
                a = a.astype(np.int64)
        # as unsigned, negative actions become huge: one comparison checks both ends
        bad = a.view(np.uint64) >= _N_ACTIONS_U64
        if np.count_nonzero(bad):
            env, robot = np.argwhere(bad)[0].tolist()
            raise ValueError(f"actions: values must be in 0..{N_ACTIONS - 1}, got {given[env, robot]} "
                             f"(env {env}, robot {robot}; all in {given.min()}..{given.max()})")
        return a if a.dtype == np.int64 else a.astype(np.int64)

    def _count(self, events, rewards: np.ndarray, collided: np.ndarray, bumped: np.ndarray) -> None:
        # per-robot running sums (in-place adds are cheaper than per-step row sums); an add of
        # all zeros is skipped, as a count_nonzero costs a third of a float64 += bool
        tally = self._tally
        tally["team_reward"] += rewards
        if events.terminated is not None:  # cleaning: tiles, not deliveries
            tally["cleaned"] += events.cleaned
        elif np.count_nonzero(events.delivered):
            tally["deliveries"] += events.delivered
        if np.count_nonzero(collided):
            tally["collisions"] += collided
        if np.count_nonzero(bumped):
            tally["bumps"] += bumped
        self.t = self.t + 1  # a new array is cheaper than an in-place add for one env

    @property
    def episode(self) -> dict[str, np.ndarray]:
        """Running statistics of the current episode of every env, (E,) arrays by name."""
        stats = {name: tally.sum(axis=1) for name, tally in self._tally.items()}
        stats["length"] = self.t.astype(np.float64)
        stats["completed"] = self._completed.astype(np.float64)
        stats["lives_left"] = self.task.lives_left().astype(np.float64)
        return stats

    def _finish(self, done: np.ndarray) -> None:
        self._finished.append({name: stat[done] for name, stat in self.episode.items()})
        self._reset_envs(done)

    def pop_finished(self) -> dict[str, np.ndarray]:
        """Statistics of every episode finished since the last call, one array per statistic."""
        out = {name: np.concatenate([f[name] for f in self._finished]) if self._finished else np.zeros(0)
               for name in STAT_NAMES}
        self._finished.clear()
        return out


def _checked_seed(seed):
    """`seed` if it is None or a non-negative integer; else a ValueError naming it."""
    if seed is not None:
        check_int("seed", seed, 0, expected="None or a non-negative integer")
    return seed


def _check_config(config: WorldConfig, n_envs, layout: Layout) -> None:
    """Every field of `config` (and n_envs), by the checks of warehouse.settings and the layout's limits: a
    SettingError (a ValueError) naming the first bad one."""
    check_choice("task", config.task, tuple(TASKS))
    check_choice("collisions", config.collisions, COLLISION_RULES)
    check_episode_end(config.task, config.max_steps)
    n_envs = check_int("n_envs", n_envs, 1, MAX_ENV_CELLS // layout.n_cells,  # ~26 resolver bytes per env x cell
                       why=f" on a {layout.height}x{layout.width} map (memory)")
    layout.check_robot_count(config.n_robots)
    if config.max_steps is not None:
        check_int("max_steps", config.max_steps, 1, MAX_EPISODE_STEPS)
    check_int("map_pool", config.map_pool, 0, MAX_MAP_POOL)
    check_flag("solver_features", config.solver_features)
    check_int("view", config.view, 0, MAX_VIEW, expected=f"0 (no view) or an odd window size in 3..{MAX_VIEW}")
    check_view(config.view, config.view_channels)
    check_flag("image", config.image)
    check_image(config.image, config.view, layout.height, layout.width)
