"""Windowed cooperative planning, resolved by PIBT: each robot's first move comes from a short space-time plan.

Every step, robots are taken nearest to their goal first. Each plans the quickest path of up to `window` steps
with A* over (cell, time), keeping off the cells and head-on swaps that robots before it reserved for those
times (the path ends early where it reaches the goal). The first move of that path becomes the robot's first
preference, the others follow by BFS distance, and PIBT turns the preferences into one step that never
collides, as it resolves a learned model's preferences behind the shield.

So a robot that would meet another head-on in a one-cell aisle waits at its mouth or takes the next aisle,
instead of walking in and being pushed back out: the myopia one-step PIBT pays when robots are few and their
paths long (the idea of windowed prioritised planning: Silver's WHCA*, RHCR's rolling horizon; here the window
only ranks moves, and PIBT keeps every step safe). A search that runs out of its expansions leaves its robot to
the BFS order. Measured on POGEMA's warehouse (docs/pogema.md): at 32 robots 1.196 goals a step against
plain PIBT's 1.095 and flow's 1.150; from 64 robots on the flow planner is better.
"""
from __future__ import annotations

import heapq

import numpy as np

from warehouse.engine import Engine
from warehouse.paths import goal_distances, move_table

from .planner import TIE_NOISE, PIBTPolicy

WINDOW = 16  # steps each robot plans ahead (32 reached 1.201 at 32 robots for 1.4x the time: docs/pogema.md)
EXPANSIONS = 400  # node expansions one search may make before it gives up


class WindowedPIBTPolicy(PIBTPolicy):
    """PIBT whose robots first try the first move of a windowed space-time plan (see the module's docstring)."""

    name = "windowed"

    def __init__(self, seed: int | None = 0, window: int = WINDOW, expansions: int = EXPANSIONS):
        super().__init__(seed)
        if window < 1 or expansions < 1:
            raise ValueError(f"window and expansions must be 1 or more, got {window} and {expansions}")
        self.window, self.expansions = int(window), int(expansions)

    def act(self, engine: Engine) -> np.ndarray:
        if engine.maps.random:
            raise ValueError("the windowed policy plans on one map; a map pool draws a map per episode")
        preferences = self.preferences(engine)
        return self.plan(engine, put_first(preferences, self.first_moves(engine)))

    def first_moves(self, engine: Engine) -> np.ndarray:
        """(E, N) int64: each robot's first action along its windowed plan, -1 where its search gave up."""
        layout, goals = engine.layout, engine.goal_cells
        moves, distances = move_table(layout).tolist(), goal_distances(layout)
        everywhere = np.broadcast_to(np.arange(layout.n_cells), (engine.n_robots, layout.n_cells))
        near = engine.goal_distance(engine.cells[..., None])[..., 0].astype(np.float64)
        order = np.argsort(near + self.tie_rng.random(near.shape) * TIE_NOISE, axis=1, kind="stable")
        first = np.full(goals.shape, -1, dtype=np.int64)
        cells, goal_rows = engine.cells.tolist(), goals.tolist()
        for e in range(engine.n_envs):
            heuristic = distances(goals[e], everywhere).tolist()  # (N, cells) BFS steps to each robot's goal
            reserved: set = set()
            for robot in order[e].tolist():
                path = space_time_path(cells[e][robot], goal_rows[e][robot], heuristic[robot], moves,
                                       reserved, self.window, self.expansions)
                if path is None or len(path) < 2:
                    continue
                reserve(path, reserved, layout.n_cells)
                first[e, robot] = moves[path[0]].index(path[1])
        return first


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
