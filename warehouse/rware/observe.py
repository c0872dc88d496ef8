"""rware's flattened observation (ObservationType.FLATTENED, no message bits, absolute coordinates), for every
robot of every env at once: see RwareWorld.observe for the layout of the vector."""
from __future__ import annotations

import numpy as np

SELF_NUMBERS = 8  # x, y, carrying, heading one-hot (4), on a highway
CELL_NUMBERS = 7  # a robot there, its heading one-hot (4), a shelf there, that shelf requested


def observation_size(sensor_range: int) -> int:
    return SELF_NUMBERS + CELL_NUMBERS * (2 * sensor_range + 1) ** 2


def rware_observation(world) -> np.ndarray:
    e, n, r = world.envs, world.robots, world.sensor_range
    rows_, cols = world.layout.rows, world.layout.columns
    robot_at, shelf_at = world.grids()
    requested = np.zeros((e, world.shelves + 1), bool)  # index 0: no shelf (ids are shifted by one below)
    np.put_along_axis(requested, world.queue + 1, True, axis=1)
    # the grids bordered by r empty cells, ids shifted by one so that 0 is "none" (as rware's grid)
    robot_grid = np.pad((robot_at + 1).reshape(e, rows_, cols), ((0, 0), (r, r), (r, r)))
    shelf_grid = np.pad((shelf_at + 1).reshape(e, rows_, cols), ((0, 0), (r, r), (r, r)))
    dy, dx = np.divmod(np.arange((2 * r + 1) ** 2), 2 * r + 1)  # the square in reading order
    env = np.arange(e)[:, None, None]
    ys, xs = world.y[:, :, None] + dy, world.x[:, :, None] + dx  # bordered: the square's corner is (x - r) + r
    robots_seen, shelves_seen = robot_grid[env, ys, xs], shelf_grid[env, ys, xs]  # envs x robots x cells
    headings = np.concatenate([np.zeros((e, 1), np.int64), world.heading], axis=1)  # "none" reads as heading 0
    cell = np.zeros((e, n, len(dy), CELL_NUMBERS), np.float32)
    cell[..., 0] = robots_seen > 0
    cell[..., 1:5] = np.eye(4, dtype=np.float32)[headings[env, robots_seen]]
    cell[..., 5] = shelves_seen > 0
    cell[..., 6] = requested[env, shelves_seen] & (shelves_seen > 0)
    own = np.zeros((e, n, SELF_NUMBERS), np.float32)
    own[..., 0], own[..., 1], own[..., 2] = world.x, world.y, world.carried >= 0
    own[..., 3:7] = np.eye(4, dtype=np.float32)[world.heading]
    own[..., 7] = world.highway_at[world.y * cols + world.x]
    return np.concatenate([own, cell.reshape(e, n, -1)], axis=2)
