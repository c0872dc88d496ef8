"""rware's flattened observation (ObservationType.FLATTENED, no message bits, absolute coordinates), for every
robot of every env at once: see RwareWorld.observe for the layout of the vector."""
from __future__ import annotations

from functools import lru_cache

import numpy as np

SELF_NUMBERS = 8  # x, y, carrying, heading one-hot (4), on a highway
CELL_NUMBERS = 7  # a robot there, its heading one-hot (4), a shelf there, that shelf requested
# what a cell reads as, by its code: 3 x (0 no robot, else its heading + 1) + (0 no shelf, 1 a shelf, 2 requested)
_ROBOT_READS = [[0, 1, 0, 0, 0], [1, 1, 0, 0, 0], [1, 0, 1, 0, 0], [1, 0, 0, 1, 0], [1, 0, 0, 0, 1]]
_SHELF_READS = [[0, 0], [1, 0], [1, 1]]
CELL_READS = np.array([robot + shelf for robot in _ROBOT_READS for shelf in _SHELF_READS], np.float32)
HEADINGS = np.eye(4, dtype=np.float32)


def observation_size(sensor_range: int) -> int:
    return SELF_NUMBERS + CELL_NUMBERS * (2 * sensor_range + 1) ** 2


@lru_cache(maxsize=None)
def _square(r: int) -> tuple[np.ndarray, np.ndarray]:
    """The offsets of the (2r + 1)^2 cells around a robot in reading order, from the square's corner."""
    return np.divmod(np.arange((2 * r + 1) ** 2), 2 * r + 1)


def rware_observation(world) -> np.ndarray:
    e, n, r = world.envs, world.robots, world.sensor_range
    rows = np.arange(e)[:, None]
    # the cells' codes, bordered by r empty cells (outside the map reads as empty)
    code = np.zeros((e, world.layout.rows + 2 * r, world.layout.columns + 2 * r), np.int8)
    requested = np.zeros((e, world.shelves), np.int8)
    requested[rows, world.queue] = 1
    code[rows, world.shelf_y + r, world.shelf_x + r] = 1 + requested
    code[rows, world.y + r, world.x + r] += 3 * (world.heading + 1).astype(np.int8)
    dy, dx = _square(r)
    seen = CELL_READS[code[rows[:, :, None], world.y[:, :, None] + dy, world.x[:, :, None] + dx]]
    own = np.empty((e, n, SELF_NUMBERS), np.float32)
    own[..., 0], own[..., 1], own[..., 2] = world.x, world.y, world.carried >= 0
    own[..., 3:7] = HEADINGS[world.heading]
    own[..., 7] = world.highway_at[world.y * world.layout.columns + world.x]
    return np.concatenate([own, seen.reshape(e, n, -1)], axis=2)
