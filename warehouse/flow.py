"""Traffic-flow guidance: one-way lanes laid over a map, and the cost of reaching a goal along them.

Each row of the grid is a lane flowing east on even rows and west on odd ones; each column flows south on even
columns and north on odd ones. On a map of one-cell corridors (POGEMA's warehouse, our fulfilment floor) this
makes neighbouring corridors run opposite ways, like one-way streets, so robots heading opposite ways take
different corridors instead of meeting head-on in one. A move with its lane costs 1, against it `against`:
a planner that ranks moves by this cost (agents.planning.planner.FlowPIBTPolicy) keeps to the lanes unless a
detour costs more than going against them (the idea of guidance graphs and traffic-flow-guided PIBT: Chen et
al., AAAI 2024; the lanes here are fixed, not optimised).
"""
from __future__ import annotations

from functools import lru_cache, partial

import numpy as np

from .layouts import SHELF, Layout
from .paths import UNREACHABLE, GoalDistances

AGAINST = 10  # a move against its lane costs this many moves with it (measured: docs/pogema.md)


def lane_costs(layout: Layout, against: int = AGAINST) -> np.ndarray:
    """(4, H, W) int32: the cost of leaving each cell up, down, left and right (1 with its lane, else `against`)."""
    h, w = layout.grid.shape
    rows, cols = np.indices((h, w))
    south, east = cols % 2 == 0, rows % 2 == 0
    one, other = np.int32(1), np.int32(against)
    return np.stack([np.where(south, other, one), np.where(south, one, other),
                     np.where(east, other, one), np.where(east, one, other)]).astype(np.int32)


def flow_distances_from(layout: Layout, goals, against: int = AGAINST) -> np.ndarray:
    """(len(goals), cells) int32: the cheapest cost from every cell to each goal along the lanes; UNREACHABLE
    for shelves and cells that cannot reach it. All goals relax together on (goals, H, W) planes (Bellman-Ford:
    a cell's cost is its cheapest move's cost plus the cost from where that move leads), until nothing changes."""
    goals = np.asarray(goals, dtype=np.int64)
    h, w = layout.grid.shape
    free = layout.grid != SHELF
    cost = lane_costs(layout, against)
    dist = np.full((len(goals), h, w), UNREACHABLE, dtype=np.int32)
    dist.reshape(len(goals), -1)[np.arange(len(goals)), goals] = 0
    # (this cell's slice, its neighbour's slice, the move's cost plane, where both cells are free)
    moves = [((slice(1, None), slice(None)), (slice(None, -1), slice(None)), cost[0]),  # up
             ((slice(None, -1), slice(None)), (slice(1, None), slice(None)), cost[1]),  # down
             ((slice(None), slice(1, None)), (slice(None), slice(None, -1)), cost[2]),  # left
             ((slice(None), slice(None, -1)), (slice(None), slice(1, None)), cost[3])]  # right
    moves = [(here, there, move_cost[here], free[here] & free[there]) for here, there, move_cost in moves]
    while True:
        changed = False
        for here, there, move_cost, both_free in moves:
            via = np.where(both_free, dist[(slice(None), *there)] + move_cost, UNREACHABLE)
            better = via < dist[(slice(None), *here)]
            if better.any():
                np.copyto(dist[(slice(None), *here)], via, where=better)
                changed = True
        if not changed:
            dist[:, ~free] = UNREACHABLE
            return dist.reshape(len(goals), h * w)


@lru_cache(maxsize=8)
def flow_goal_distances(layout: Layout, against: int = AGAINST) -> GoalDistances:
    """The lane costs to `layout`'s goal cells (its pickups and drops, or an arena's targets), made once per
    layout; other goals get their row the first time they are asked for."""
    arena = [] if layout.targets is None else [layout.targets]
    goals = np.concatenate([layout.pickup_cells, layout.drop_cells, *arena])
    return GoalDistances(layout, goals, measure=partial(flow_distances_from, against=against), dtype=np.int32)
