"""Windowed cooperative planning, resolved by PIBT: each robot's first move comes from a short space-time plan.

Each robot holds a plan of up to `window` steps: the quickest path toward its goal that keeps off the cells and
head-on swaps of the others' plans, found by A* over (cell, time) (it ends early where it reaches the goal). A
plan is kept from step to step while its robot follows it; a robot that strayed, reached its goal or whose
plan ran short plans afresh, nearest to its goal first. Then a large neighbourhood search improves the plans:
a robot picked by how late its plan makes it (its cost past the BFS steps it needs), with up to `neighbours`
others whose plans cross its cells, gives its plans up; they plan again in a random order; the new plans stay
if they cost no more in all (a plan's cost: its steps plus the BFS steps left from its end). The first move
of each plan becomes the robot's first preference, the others follow by BFS distance, and PIBT turns them into
one step that never collides, as it resolves a learned model's preferences behind the shield.

So a robot that would meet another head-on in a one-cell aisle waits at its mouth or takes the next aisle,
instead of walking in and being pushed back out: the myopia one-step PIBT pays when robots are few and paths
long. The ideas are those of windowed prioritised planning (Silver's WHCA*, RHCR's rolling horizon) and of
WPPL (windowed PIBT + LNS, the League of Robot Runners 2023 winner); here the plans only rank moves, and PIBT
keeps every step safe. Measured on POGEMA's warehouse: docs/pogema.md.
"""
from __future__ import annotations

import heapq

import numpy as np

from warehouse.engine import Engine
from warehouse.paths import goal_distances, move_table

from .planner import TIE_NOISE, PIBTPolicy

WINDOW = 16  # steps each robot plans ahead
EXPANSIONS = 400  # node expansions one search may make before it gives up
NEIGHBOURS = 8  # robots that replan together in one round of the neighbourhood search
KEEP_AT_LEAST = WINDOW // 2  # a kept plan shorter than this (and not at its goal) is made afresh


class WindowedPIBTPolicy(PIBTPolicy):
    """PIBT whose robots first try the first move of their windowed plans (see the module's docstring).
    `iterations` rounds of neighbourhood search a step in each env: by default one per robot."""

    name = "windowed"

    def __init__(self, seed: int | None = 0, window: int = WINDOW, expansions: int = EXPANSIONS,
                 iterations: int | None = None, neighbours: int = NEIGHBOURS):
        super().__init__(seed)
        for field, value, low in (("window", window, 1), ("expansions", expansions, 1),
                                  ("iterations", 0 if iterations is None else iterations, 0),
                                  ("neighbours", neighbours, 1)):
            if value < low:
                raise ValueError(f"{field} must be {low} or more, got {value}")
        self.window, self.expansions, self.iterations, self.neighbours = window, expansions, iterations, neighbours
        self.search_rng = np.random.default_rng(self.tie_rng.integers(2**63))
        self.plans: list[tuple[dict, list]] = []  # per env: (robot -> plan, the goals they were planned for)
        self._plans_key = None

    def ranking(self, engine: Engine) -> np.ndarray:
        """PIBT's order of each robot's moves, its planned first move put first."""
        if engine.maps.random:
            raise ValueError("the windowed policy plans on one map; a map pool draws a map per episode")
        return put_first(self.preferences(engine), self.first_moves(engine))

    def first_moves(self, engine: Engine) -> np.ndarray:
        """(E, N) int64: each robot's first action along its plan, -1 where it has none (its search gave up)."""
        key = (id(engine), engine.n_envs, engine.n_robots, id(engine.layout))
        if key != self._plans_key:
            self.plans, self._plans_key = [({}, []) for _ in range(engine.n_envs)], key
        layout, goals = engine.layout, engine.goal_cells
        moves, distances = move_table(layout).tolist(), goal_distances(layout)
        everywhere = np.broadcast_to(np.arange(layout.n_cells), (engine.n_robots, layout.n_cells))
        near = engine.goal_distance(engine.cells[..., None])[..., 0].astype(np.float64)
        order = np.argsort(near + self.tie_rng.random(near.shape) * TIE_NOISE, axis=1, kind="stable").tolist()
        first = np.full(goals.shape, -1, dtype=np.int64)
        cells, goal_rows, fresh = engine.cells.tolist(), goals.tolist(), (engine.t == 0).tolist()
        for e in range(engine.n_envs):
            kept = {} if fresh[e] else kept_plans(*self.plans[e], cells[e], goal_rows[e])
            floor = Floor(cells[e], goal_rows[e], distances(goals[e], everywhere).tolist(), moves, kept,
                          self.window, self.expansions)
            for robot in order[e]:
                if robot not in floor.plans:
                    floor.replan(robot)
            floor.improve(self.iterations if self.iterations is not None else engine.n_robots, self.neighbours,
                          self.search_rng)
            self.plans[e] = (floor.plans, goal_rows[e])
            for robot, path in floor.plans.items():
                first[e, robot] = moves[path[0]].index(path[1])
        return first


def kept_plans(plans: dict, planned_for: list, cells: list, goals: list) -> dict:
    """The plans of the last step that still hold, shifted by the step made: their robot moved as planned, has
    not reached the plan's end, still has the goal it was planned for (`planned_for`: each robot's goal then; a
    cleaning robot's goal moves when another cleans its tile), and the plan reaches that goal or has
    KEEP_AT_LEAST steps left."""
    kept = {}
    for robot, path in plans.items():
        if len(path) < 3 or path[1] != cells[robot] or planned_for[robot] != goals[robot]:
            continue
        rest = path[1:]
        if rest[-1] == goals[robot] or len(rest) - 1 >= KEEP_AT_LEAST:
            kept[robot] = rest
    return kept


class Floor:
    """One env's plans this step, the reservations they make, and the searches that change them."""

    def __init__(self, cells: list, goals: list, heuristic: list, moves: list, plans: dict, window: int,
                 expansions: int):
        self.cells, self.goals, self.heuristic, self.moves = cells, goals, heuristic, moves
        self.window, self.expansions = window, expansions
        self.n_cells = len(moves)
        self.plans, self.reserved = plans, set()
        for path in plans.values():
            reserve(path, self.reserved, self.n_cells)

    def replan(self, robot: int) -> None:
        """Plan `robot` anew, keeping off every plan there is (it goes without one if its search gives up)."""
        path = space_time_path(self.cells[robot], self.goals[robot], self.heuristic[robot], self.moves,
                               self.reserved, self.window, self.expansions)
        if path is not None and len(path) >= 2:
            reserve(path, self.reserved, self.n_cells)
            self.plans[robot] = path

    def drop(self, robot: int) -> list[int] | None:
        path = self.plans.pop(robot, None)
        if path is not None:
            unreserve(path, self.reserved, self.n_cells)
        return path

    def cost(self, robot: int) -> int:
        """A plan's steps plus the BFS steps left from its end; without a plan, more than any plan costs."""
        h, path = self.heuristic[robot], self.plans.get(robot)
        if path is None:
            return self.window + h[self.cells[robot]] + 2
        return len(path) - 1 + h[path[-1]]

    def improve(self, iterations: int, neighbours: int, rng) -> None:
        """Large neighbourhood search: `iterations` rounds, each kept only if the group's plans cost no more."""
        n = len(self.cells)
        for _ in range(iterations):
            late = np.array([self.cost(r) - self.heuristic[r][self.cells[r]] for r in range(n)], dtype=np.float64)
            late += 0.1  # every robot may be picked, the late ones most often
            group = self.neighbourhood(int(rng.choice(n, p=late / late.sum())), neighbours, rng)
            before = sum(self.cost(r) for r in group)
            old = {r: self.drop(r) for r in group}
            for robot in rng.permutation(group).tolist():
                self.replan(robot)
            if sum(self.cost(r) for r in group) > before:  # worse: the old plans come back
                for robot in group:
                    self.drop(robot)
                for robot, path in old.items():
                    if path is not None:
                        reserve(path, self.reserved, self.n_cells)
                        self.plans[robot] = path

    def neighbourhood(self, robot: int, size: int, rng) -> list[int]:
        """`robot` and up to `size` - 1 others whose plans cross its plan's cells (or stand on them)."""
        mine = set(self.plans.get(robot, [self.cells[robot]]))
        crossing = [r for r in range(len(self.cells)) if r != robot
                    and (self.cells[r] in mine or mine.intersection(self.plans.get(r, ())))]
        rng.shuffle(crossing)
        return [robot] + crossing[:size - 1]


def put_first(preferences: np.ndarray, first: np.ndarray) -> np.ndarray:
    """(E, N, 5) `preferences` with each robot's `first` action moved to the front (unchanged where it is -1)."""
    keyed = np.where(preferences == first[..., None], -1, np.arange(preferences.shape[-1]))
    return np.take_along_axis(preferences, keyed.argsort(axis=-1, kind="stable"), axis=-1)


def vertex(t: int, cell: int, n_cells: int) -> int:
    """The reservation of `cell` at time `t`."""
    return t * n_cells + cell


def edge(t: int, origin: int, cell: int, n_cells: int) -> int:
    """The reservation of the move from `origin` into `cell` that ends at time `t` (negative: apart from cells)."""
    return -(vertex(t, origin, n_cells) * n_cells + cell) - 1


def reserve(path: list[int], reserved: set, n_cells: int) -> None:
    """Take the path's cell at each time, and the reverse of each of its moves (a head-on swap)."""
    for t in range(1, len(path)):
        reserved.add(vertex(t, path[t], n_cells))
        reserved.add(edge(t, path[t], path[t - 1], n_cells))


def unreserve(path: list[int], reserved: set, n_cells: int) -> None:
    """Give back what `reserve` took for `path`."""
    for t in range(1, len(path)):
        reserved.discard(vertex(t, path[t], n_cells))
        reserved.discard(edge(t, path[t], path[t - 1], n_cells))


def space_time_path(start: int, goal: int, heuristic: list, moves: list, reserved: set, window: int,
                    expansions: int) -> list[int] | None:
    """The cells, from `start` at time 0, of a quickest path to `goal` that keeps off `reserved`: one that gets
    there within `window` steps, else one whose `window`-th cell is nearest it (`heuristic`: BFS steps to the
    goal); None if the search made `expansions` expansions first. A* over (cell, time), deeper nodes first
    among equals; a node's time is its cost, so the first path to a node is a quickest one."""
    n_cells = len(moves)
    frontier = [(heuristic[start], 0, start)]  # (time + steps left, -time, cell)
    parent = {start: None}  # node (vertex) -> the node before it
    for _ in range(expansions):
        if not frontier:
            return None
        _, minus_t, cell = heapq.heappop(frontier)
        t = -minus_t
        if cell == goal or t == window:
            return unwind(vertex(t, cell, n_cells), parent, n_cells)
        for action, nxt in enumerate(moves[cell]):
            if action and nxt == cell:
                continue  # a shelf or the edge: staying is action 0's
            child = vertex(t + 1, nxt, n_cells)
            if child in parent or child in reserved or edge(t + 1, cell, nxt, n_cells) in reserved:
                continue
            parent[child] = vertex(t, cell, n_cells)
            heapq.heappush(frontier, (t + 1 + heuristic[nxt], -(t + 1), nxt))
    return None


def unwind(node: int, parent: dict, n_cells: int) -> list[int]:
    """The cells from the search's start to `node`."""
    path = []
    while node is not None:
        path.append(node % n_cells)
        node = parent[node]
    return path[::-1]
