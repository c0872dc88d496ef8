"""RWARE's warehouses (Papoudakis et al., NeurIPS 2021 Datasets and Benchmarks; the `rware` package 2.0.0) and
its task names, as data: the layout generator, the sizes, the difficulties and `rware-<size>-<N>ag[-easy|-hard]-v2`.

The grid (rows x columns) is ((column_height + 1) * shelf_rows + 2) x (3 * shelf_columns + 1). A cell is a
highway when its column is a multiple of 3, its row a multiple of column_height + 1, it is the bottom row, or it
is one of the two middle columns' last column_height + 2 rows (the queue to the goals); every other cell holds a
shelf at the start. The two goals are the middle two cells of the bottom row. Shelves are numbered in reading
order (row by row), as rware numbers them: the draws of a seed depend on that order.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

SIZES = {"tiny": (1, 3), "small": (2, 3), "medium": (2, 5), "large": (3, 5)}  # (shelf rows, shelf columns)
DIFFICULTIES = {"easy": 2.0, "normal": 1.0, "hard": 0.5}  # requests per robot (rware: int(robots * this))
COLUMN_HEIGHT = 8  # every registered task's
MAX_STEPS = 500  # every registered task's episode length (rware ends it as `done`, not truncated)
ROBOTS = (1, 19)  # the robot counts rware registers
TASK = re.compile(r"rware-(?P<size>[a-z]+)-(?P<robots>\d+)ag(?:-(?P<difficulty>easy|hard))?-v2")


@dataclass(frozen=True)
class RwareLayout:
    """A warehouse: its highways (rows x columns, bool), the shelves' start cells (x, y) in rware's numbering,
    and the goal cells (x, y) in rware's order."""

    highways: np.ndarray
    shelf_cells: np.ndarray  # (shelves, 2) of (x, y)
    goals: tuple[tuple[int, int], ...]

    @property
    def rows(self) -> int:
        return self.highways.shape[0]

    @property
    def columns(self) -> int:
        return self.highways.shape[1]


@dataclass(frozen=True)
class RwareTask:
    """One of rware's registered tasks: its warehouse's size, robots and difficulty (request queue size)."""

    size: str
    robots: int
    difficulty: str = "normal"

    def __post_init__(self):
        if self.size not in SIZES:
            raise ValueError(f"RWARE size must be one of {', '.join(SIZES)}; got {self.size!r}")
        if not isinstance(self.robots, int) or not ROBOTS[0] <= self.robots <= ROBOTS[1]:
            raise ValueError(f"RWARE robots must be an integer in {ROBOTS[0]}-{ROBOTS[1]}; got {self.robots!r}")
        if self.difficulty not in DIFFICULTIES:
            raise ValueError(f"RWARE difficulty must be one of {', '.join(DIFFICULTIES)}; got {self.difficulty!r}")
        shelves = len(self.layout().shelf_cells)
        if self.requests >= shelves:  # a delivery draws its replacement from the shelves not requested
            raise ValueError(f"{self.name} requests {self.requests} shelves, and its warehouse holds {shelves}: a "
                             f"delivery needs one that is not requested (rware fails on it too)")

    @property
    def name(self) -> str:
        said = "" if self.difficulty == "normal" else f"-{self.difficulty}"
        return f"rware-{self.size}-{self.robots}ag{said}-v2"

    @property
    def requests(self) -> int:
        return int(self.robots * DIFFICULTIES[self.difficulty])

    def layout(self) -> RwareLayout:
        rows, columns = SIZES[self.size]
        return make_layout(shelf_columns=columns, column_height=COLUMN_HEIGHT, shelf_rows=rows)


def parse_task(name: str) -> RwareTask:
    """The task of a registered rware name, e.g. 'rware-tiny-2ag-v2' or 'rware-small-4ag-hard-v2'."""
    found = TASK.fullmatch(name) if isinstance(name, str) else None
    if found is None:
        raise ValueError(f"not an RWARE task name: {name!r} (expected rware-<{'|'.join(SIZES)}>-<1-19>ag"
                         f"[-easy|-hard]-v2, e.g. rware-tiny-2ag-v2)")
    return RwareTask(found["size"], int(found["robots"]), found["difficulty"] or "normal")


def make_layout(shelf_columns: int, column_height: int, shelf_rows: int) -> RwareLayout:
    """rware's generated warehouse (Warehouse._make_layout_from_params)."""
    if shelf_columns % 2 != 1 or shelf_columns < 1:
        raise ValueError(f"shelf_columns must be odd and positive (rware supports no other); got {shelf_columns}")
    if column_height < 1 or shelf_rows < 1:
        raise ValueError(f"column_height and shelf_rows must be positive; got {column_height}, {shelf_rows}")
    rows, columns = (column_height + 1) * shelf_rows + 2, 3 * shelf_columns + 1
    y, x = np.indices((rows, columns))
    queue = (y > rows - (column_height + 3)) & ((x == columns // 2 - 1) | (x == columns // 2))
    highways = (x % 3 == 0) | (y % (column_height + 1) == 0) | (y == rows - 1) | queue
    shelf_y, shelf_x = np.nonzero(~highways)  # reading order, as rware numbers its shelves
    goals = ((columns // 2 - 1, rows - 1), (columns // 2, rows - 1))
    return RwareLayout(highways, np.stack([shelf_x, shelf_y], axis=1).astype(np.int64), goals)
