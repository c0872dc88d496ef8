"""What the learned guide sees of each robot's five moves: local traffic and the costs of the routes they open.

For every robot and each of its moves (stay, up, down, left, right) a row of GUIDE_FEATURES numbers, built for
all envs and robots at once (numpy, no loop per robot). The guide (agents.learners.guide) scores the five rows
of a robot together, so it can compare them; the collision shield resolves the order it gives.
"""
from __future__ import annotations

import numpy as np

from warehouse.engine import Engine
from warehouse.flow import AGAINST, flow_goal_distances
from warehouse.layouts import SHELF
from warehouse.paths import move_table

GUIDE_FEATURES = (
    "stay",  # the move is staying
    "blocked",  # it leads into a shelf or off the map (the robot stays)
    "bfs_change",  # change of the BFS steps to the goal it makes (-1, 0 or +1)
    "lane_change",  # change of the cost to the goal along the one-way lanes (warehouse.flow), / AGAINST
    "bfs_best",  # no move lowers the BFS steps more
    "lane_best",  # no move lowers the lane cost more
    "occupied",  # another robot stands in the cell it leads to
    "head_on",  # ... and that robot's own route leads into this robot's cell
    "crowd",  # robots beside the cell it leads to (this one not counted), / 4
    "reaches_goal",  # it ends on the robot's goal
    "near_robots",  # robots within two cells of this one (either way), / 24
    "fleet_density",  # robots per free cell of the map
    "fleet",  # robots on the map, / 100
    "ahead",  # robots in the LOOK cells straight on along the move (up to a shelf), / LOOK
    "coming",  # ... those of them beyond the next cell whose own route leads back along it, / (LOOK - 1)
    "open",  # free cells within two cells of the robot, / 24: open floor or a narrow aisle
    "back",  # the move returns the robot to the cell it left last step
)
N_GUIDE_FEATURES = len(GUIDE_FEATURES)
OPPOSITE = np.array([0, 2, 1, 4, 3])  # the move back: up <-> down, left <-> right
NEAR = 2  # how far "near" robots are counted, in cells along each axis
LOOK = 3  # how many cells straight ahead a move's "ahead" and "coming" look


def guide_features(engine: Engine, previous: np.ndarray | None = None) -> np.ndarray:
    """(E, N, 5, N_GUIDE_FEATURES) float32: GUIDE_FEATURES of each robot's five moves, on the engine's one map.
    `previous` (E, N): each robot's cell a step ago (None: no move counts as going back)."""
    if engine.maps.random:
        raise ValueError("the guide reads lanes laid over one map; a map pool draws a map per episode")
    layout, cells, goals = engine.layout, engine.cells, engine.goal_cells
    n_envs, n_robots = cells.shape
    envs = np.arange(n_envs)[:, None, None]
    options = engine.options()  # (E, N, 5)
    bfs = engine.goal_distance(options).astype(np.float32)  # unreachable cells are far (the changes are clipped)
    lane = flow_goal_distances(layout)(goals, options).astype(np.float32)
    bfs_change = np.clip(bfs - bfs[..., :1], -1, 1)
    lane_change = np.clip(lane - lane[..., :1], -AGAINST, AGAINST) / AGAINST
    occupant = np.full((n_envs, layout.n_cells), -1, dtype=np.int64)
    occupant[np.arange(n_envs)[:, None], cells] = np.arange(n_robots)
    there = occupant[envs, options]  # (E, N, 5) the robot in each move's cell, -1 for none
    me = np.arange(n_robots)[None, :, None]
    occupied = (there >= 0) & (there != me)
    other = np.where(occupied, there, 0)
    # the robot standing there would lower its own BFS steps by moving into ours: we would meet head-on
    head_on = occupied & (bfs[envs, other, OPPOSITE[None, None, :]] < bfs[envs, other, 0])
    features = np.zeros((n_envs, n_robots, 5, N_GUIDE_FEATURES), dtype=np.float32)
    features[..., 0] = np.arange(5) == 0
    features[..., 1] = (options == cells[..., None]) & (np.arange(5) > 0)
    features[..., 2], features[..., 3] = bfs_change, lane_change
    features[..., 4] = bfs_change == bfs_change.min(axis=-1, keepdims=True)
    features[..., 5] = lane_change == lane_change.min(axis=-1, keepdims=True)
    features[..., 6], features[..., 7] = occupied, head_on
    features[..., 8] = crowd(occupant >= 0, options, cells, layout) / 4
    features[..., 9] = options == goals[..., None]
    features[..., 10] = near_robots(occupant >= 0, cells, layout.grid.shape)[..., None] / ((2 * NEAR + 1) ** 2 - 1)
    features[..., 11] = n_robots / len(layout.free_cells)
    features[..., 12] = n_robots / 100
    ahead, coming = straight_on(occupant, bfs, options, cells, layout)
    features[..., 13], features[..., 14] = ahead / LOOK, coming / (LOOK - 1)
    free = np.broadcast_to(layout.grid.ravel() != SHELF, (n_envs, layout.n_cells))
    features[..., 15] = near_robots(free, cells, layout.grid.shape)[..., None] / ((2 * NEAR + 1) ** 2 - 1)
    if previous is not None:
        features[..., 16] = (options == previous[..., None]) & (previous != cells)[..., None]
    return features


def straight_on(occupant: np.ndarray, bfs: np.ndarray, options: np.ndarray, cells: np.ndarray, layout):
    """((E, N, 5), (E, N, 5)): robots in the LOOK cells straight on along each move (up to a shelf), and those
    of them past the first cell whose BFS steps fall by coming back along it (staying looks nowhere)."""
    table = move_table(layout)
    n_envs, n_robots = cells.shape
    envs = np.arange(n_envs)[:, None, None]
    me = np.arange(n_robots)[None, :, None]
    back = OPPOSITE[None, None, :]
    ahead = np.zeros(options.shape, dtype=np.int32)
    coming = np.zeros(options.shape, dtype=np.int32)
    here, open_way = cells[..., None].repeat(5, axis=-1), np.arange(5) > 0
    for k in range(1, LOOK + 1):
        there = table[here, np.arange(5)]
        open_way = open_way & (there != here)
        here = there
        robot = occupant[envs, here]
        seen = open_way & (robot >= 0) & (robot != me)
        ahead += seen
        if k > 1:
            other = np.where(seen, robot, 0)
            coming += seen & (bfs[envs, other, back] < bfs[envs, other, 0])
    return ahead, coming


def crowd(standing: np.ndarray, options: np.ndarray, cells: np.ndarray, layout) -> np.ndarray:
    """(E, N, 5) robots on the free cells beside each move's cell, not counting the robot itself. `standing`
    (E, cells) bool: a robot stands there."""
    table = move_table(layout)
    beside = table[options][..., 1:]  # (E, N, 5, 4) the cells around each move's cell
    real = beside != options[..., None]  # a move that stays put is not a neighbour
    envs = np.arange(standing.shape[0])[:, None, None, None]
    counted = standing[envs, beside] & real & (beside != cells[..., None, None])
    return counted.sum(axis=-1)


def near_robots(standing: np.ndarray, cells: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(E, N) how many other robots stand within NEAR cells of each one along both axes (a box count)."""
    n_envs = standing.shape[0]
    h, w = shape
    grid = np.pad(standing.reshape(n_envs, h, w).astype(np.int32), ((0, 0), (NEAR + 1, NEAR), (NEAR + 1, NEAR)))
    total = grid.cumsum(axis=1).cumsum(axis=2)  # summed-area table, one row and column of zeros in front
    rows, cols = np.divmod(cells, w)
    top, left = rows, cols  # the box's corner in the padded table, one before its first row and column
    bottom, right = rows + 2 * NEAR + 1, cols + 2 * NEAR + 1
    envs = np.arange(n_envs)[:, None]
    box = total[envs, bottom, right] - total[envs, top, right] - total[envs, bottom, left] + total[envs, top, left]
    return box - 1  # the robot itself
