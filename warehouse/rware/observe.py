"""rware's flattened observation (ObservationType.FLATTENED, no message bits, absolute coordinates), for every
robot of every env at once: see RwareWorld.observe for the layout of the vector."""
from __future__ import annotations

import numpy as np

SELF_NUMBERS = 8  # x, y, carrying, heading one-hot (4), on a highway
X, Y, CARRYING = 0, 1, 2  # where those first three are in the vector
CELL_NUMBERS = 7  # a robot there, its heading one-hot (4), a shelf there, that shelf requested
# what a cell reads as, by its code: 3 x (0 no robot, else its heading + 1) + (0 no shelf, 1 a shelf, 2 requested)
_ROBOT_READS = [[0, 1, 0, 0, 0], [1, 1, 0, 0, 0], [1, 0, 1, 0, 0], [1, 0, 0, 1, 0], [1, 0, 0, 0, 1]]
_SHELF_READS = [[0, 0], [1, 0], [1, 1]]
CELL_READS = np.array([robot + shelf for robot in _ROBOT_READS for shelf in _SHELF_READS], np.float32)
HEADINGS = np.eye(4, dtype=np.float32)


def observation_size(sensor_range: int) -> int:
    return SELF_NUMBERS + CELL_NUMBERS * (2 * sensor_range + 1) ** 2


def own_reads(grids, columns: int) -> np.ndarray:
    """The first SELF_NUMBERS of a robot's vector by (bordered cell, heading, carrying), row cell * 8 + heading *
    2 + carrying: one `take` a step instead of a write for each number."""
    y, x = np.divmod(grids.map_cell, columns)  # the border's rows are never read: no robot stands there
    table = np.zeros((grids.size, 4, 2, SELF_NUMBERS), np.float32)
    table[..., X], table[..., Y] = x[:, None, None], y[:, None, None]
    table[..., CARRYING] = np.arange(2)
    table[..., 3:7] = HEADINGS[:, None, :]
    table[..., 7] = grids.highway[:, None, None]
    return table.reshape(-1, SELF_NUMBERS)


def rware_observation(world) -> np.ndarray:
    """Every robot's vector (envs, robots, observation_size): its cell codes read off the world's bordered grid
    (world.grids), one `take` for all envs, then each code's seven numbers from CELL_READS."""
    e, n, grids = world.envs, world.robots, world.grids
    seen = CELL_READS.take(grids.code.take((grids.base + world.cell)[:, :, None] + grids.square), axis=0)
    obs = np.empty((e, n, SELF_NUMBERS + seen.shape[2] * CELL_NUMBERS), np.float32)
    obs[..., SELF_NUMBERS:] = seen.reshape(e, n, -1)
    obs[..., :SELF_NUMBERS] = world.own_reads.take(world.cell * 8 + world.heading * 2 + (world.carried >= 0), axis=0)
    return obs
