"""PIBT: Priority Inheritance with Backtracking (Okumura et al., IJCAI 2019), one step at a time.

Each step, robots are taken in order of priority. A robot reserves the best free cell among
its own and its neighbours (by BFS distance to its goal); if another robot stands there and
has no plan yet, that robot inherits the priority and must move out of the way first, without
swapping with the robot that pushed it. If it cannot, the pusher backtracks to its next cell.
The plan holds no shared cell and no head-on swap, so the engine grants every planned move.

Priority: steps since the robot last reached a goal, plus a random fraction drawn every step.
One addition to the paper: a pushed robot that could not make way keeps the inherited
priority into the next steps (see `PIBTPolicy._inherit`); the paper assumes no dead ends.
"""
from __future__ import annotations

import numpy as np

from warehouse.engine import Engine
from warehouse.flow import AGAINST, flow_goal_distances

BLOCKED_KEY = 1e9  # sorts moves into shelves (which would stay put) after every real candidate
TIE_NOISE = 0.5  # below the gap of 1 between BFS distances: it only reorders equals


class PIBTPolicy:
    """Cooperative one-step planner; its plans never collide. It runs on every map an engine
    offers (map pools too): candidate cells and their distances come from the engine."""

    name = "pibt"

    def __init__(self, seed: int | None = 0):
        # two streams: priorities, and ties between equally good moves; kept apart so that a
        # shield that plans with another source of preferences draws the same priorities
        priorities, ties = np.random.SeedSequence(seed).spawn(2)
        self.rng, self.tie_rng = np.random.default_rng(priorities), np.random.default_rng(ties)
        self._key = None  # (engine id, n_envs, n_robots, layout id) the memory belongs to
        self.counter = np.zeros((0, 0), dtype=np.int64)
        self.prev_goals = np.zeros((0, 0), dtype=np.int64)

    def act(self, engine: Engine) -> np.ndarray:
        """(E, N) int64 actions that carry out one PIBT step in every env."""
        return self.plan(engine, self.ranking(engine))

    def ranking(self, engine: Engine) -> np.ndarray:
        """(E, N, 5) the order in which `act` has each robot try its moves, best first (a teacher's moves for
        agents.experiments.train_guide)."""
        return self.preferences(engine)

    def plan(self, engine: Engine, preferences: np.ndarray) -> np.ndarray:
        """(E, N) int64 actions of one PIBT step in which each robot tries its actions in the order
        `preferences` (E, N, 5) gives, best first: no two robots share a cell or swap."""
        self._remember(engine)
        priority = self.update_priorities(engine)
        order = np.argsort(-priority, axis=1, kind="stable").tolist()
        options = engine.options()
        candidates = np.take_along_axis(options, np.asarray(preferences, dtype=np.int64), axis=-1).tolist()
        cells = engine.cells.tolist()
        planned = []
        for e in range(engine.n_envs):
            plan, yielded = plan_env(cells[e], candidates[e], order[e])
            planned.append(plan)
            self._inherit(e, yielded)
        return actions_for(options, np.array(planned, dtype=np.int64))

    def _inherit(self, env: int, yielded: list) -> None:
        # A pushed robot that could not get out of the way keeps the priority it inherited, so
        # that next step it goes first: without this a robot in a dead end (the corner pickup
        # and drop cells), pushed by a robot whose goal is that very cell, stays locked for the
        # episode, since its counter was just reset and the pusher's only grows.
        row = self.counter[env]
        for robot, root, depth in yielded:
            row[robot] = max(row[robot], row[root] + depth)

    def _remember(self, engine: Engine) -> None:
        # A policy may be handed a new engine (or one of another size): start its memory afresh.
        key = (id(engine), engine.n_envs, engine.n_robots, id(engine.layout))
        if key == self._key:
            return
        self._key = key
        self.counter = np.zeros((engine.n_envs, engine.n_robots), dtype=np.int64)
        self.prev_goals = engine.goal_cells.copy()

    def update_priorities(self, engine: Engine) -> np.ndarray:
        """(E, N) float: steps since each robot last reached a goal, plus a fresh random fraction."""
        goals = engine.goal_cells
        fresh = engine.t == 0  # a new episode (auto-reset or reset()): forget the old one
        self.prev_goals[fresh] = goals[fresh]
        # Robots never rest on a goal (the task hands out the next one at once), so "reached"
        # shows up as a changed goal.
        reached = goals != self.prev_goals
        self.counter = np.where(reached | fresh[:, None], 0, self.counter + 1)
        self.prev_goals = goals.copy()
        # Equal counters (every robot at an episode's start) are broken afresh each step, so no
        # robot is always the one to give way, e.g. two of them at a corner dead end.
        return self.counter + self.rng.random(self.counter.shape)

    def preferences(self, engine: Engine) -> np.ndarray:
        """(E, N, 5) actions best first: by the BFS distance to the goal of the cell each leads to,
        ties at random, moves into a shelf last."""
        targets = engine.options()  # (E, N, 5); column 0 is staying
        key = self.goal_cost(engine, targets).astype(np.float64)
        key += self.tie_rng.random(key.shape) * TIE_NOISE
        blocked = targets == engine.cells[..., None]
        blocked[..., 0] = False
        key[blocked] = BLOCKED_KEY
        return key.argsort(axis=-1)


    def goal_cost(self, engine: Engine, cells: np.ndarray) -> np.ndarray:
        """(E, N, M) how far each robot's goal is from its M `cells`: BFS steps."""
        return engine.goal_distance(cells)


class FlowPIBTPolicy(PIBTPolicy):
    """PIBT whose robots rank their moves by the cost to the goal along one-way lanes (warehouse.flow), so that
    robots heading opposite ways take different corridors: on POGEMA's warehouse at 192 robots it reached about
    1.7x plain PIBT's throughput (docs/pogema.md). Lanes are laid over the engine's own map (no map pools)."""

    name = "flow"

    def __init__(self, seed: int | None = 0, against: int = AGAINST):
        super().__init__(seed)
        self.against = int(against)

    def goal_cost(self, engine: Engine, cells: np.ndarray) -> np.ndarray:
        if engine.maps.random:
            raise ValueError("the flow policy lays its lanes over one map; a map pool draws a map per episode")
        return flow_goal_distances(engine.layout, self.against)(engine.goal_cells, cells)


def plan_env(cells: list, candidates: list, order: list) -> tuple[list[int], list[tuple[int, int, int]]]:
    """Next cell of every robot of one env by PIBT over robots in `order` (highest priority
    first), and the (robot, root, depth) of every pushed robot that could not make way."""
    occupant = {cell: robot for robot, cell in enumerate(cells)}
    planned = [-1] * len(cells)
    reserved: set = set()
    yielded: list = []
    for robot in order:
        if planned[robot] < 0:
            _pibt(robot, -1, cells, candidates, occupant, planned, reserved, (robot, 0, yielded))
    return planned, yielded


def _pibt(robot, pusher_cell, cells, candidates, occupant, planned, reserved, chain) -> bool:
    """Plan `robot` (pushed by a robot at `pusher_cell`, -1 for none); False if it must stay.
    `chain` is (root robot, push depth, list collecting (robot, root, depth) of failed pushes)."""
    for cell in candidates[robot]:
        if cell in reserved or cell == pusher_cell:  # taken, or a head-on swap with the pusher
            continue
        reserved.add(cell)
        planned[robot] = cell
        other = occupant.get(cell, robot)
        if other == robot or planned[other] >= 0:
            return True
        # The robot standing there inherits our priority; if it cannot leave it stays (keeping
        # the cell reserved) and we backtrack to our next candidate.
        root, depth, yielded = chain
        if _pibt(other, cells[robot], cells, candidates, occupant, planned, reserved, (root, depth + 1, yielded)):
            return True
        yielded.append((other, root, depth + 1))
    # Nowhere to go: stay. Only a pushed robot gets here; its pusher then sees the cell taken.
    planned[robot] = cells[robot]
    reserved.add(cells[robot])
    return False


def actions_for(options: np.ndarray, planned: np.ndarray) -> np.ndarray:
    """(E, N) int64 action leading to each robot's planned next cell, out of the cells its actions
    lead to, `options` (E, N, 5) (0 when staying)."""
    hits = options == planned[..., None]  # staying matches column 0 first
    return hits.argmax(axis=-1).astype(np.int64)
