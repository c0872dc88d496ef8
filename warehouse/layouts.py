"""Warehouse maps: a grid of shelves, floor, pickup, drop and dirty cells, parsed from text."""
from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from .settings import SettingError, check_int, shown

FLOOR, SHELF, PICKUP, DROP, DIRTY = 0, 1, 2, 3, 4
_CHAR_TO_CELL = {".": FLOOR, "#": SHELF, "P": PICKUP, "D": DROP, "*": DIRTY}
_CELL_TO_CHAR = {v: k for k, v in _CHAR_TO_CELL.items()}

CLASSIC = """\
############
#PP......PP#
##........##
#..##..##..#
#..##..##..#
#..........#
#..........#
#..##..##..#
#..##..##..#
##........##
#DD......DD#
############"""


def _wide_map() -> str:
    """20x20: pickups along the top wall, drops along the bottom, blocks of shelves with 2-wide aisles."""
    wall, floor = "#" * 20, "#" + "." * 18 + "#"
    shelves = "#.." + "##.." * 4 + "#"
    rows = [wall, "#" + "P." * 9 + "#", floor]
    for _ in range(3):
        rows += [shelves] * 3 + [floor]
    rows += [floor] * 3 + ["#" + ".D" * 9 + "#", wall]
    return "\n".join(rows)


@dataclass(frozen=True, eq=False)
class Layout:
    """An H x W grid of cell kinds (FLOOR, SHELF, PICKUP, DROP, DIRTY) with a name.

    A delivery map has pickup and drop cells; a cleaning map has dirty tiles instead."""

    grid: np.ndarray
    name: str = "custom"
    # an arena's own cells (a POGEMA map's '@'/'$' markers, warehouse.pogema): where robots may start and where
    # lifelong goals are drawn from, as flat cells in the arena's order; None: a map of ours (free, pickup cells)
    starts: "np.ndarray | None" = field(default=None, repr=False)
    targets: "np.ndarray | None" = field(default=None, repr=False)
    marked: bool = field(default=False, repr=False)  # an arena map whose starts and goals are marked ('@' '$' '!')
    free_cells: np.ndarray = field(init=False, repr=False)
    pickup_cells: np.ndarray = field(init=False, repr=False)
    drop_cells: np.ndarray = field(init=False, repr=False)
    dirty_cells: np.ndarray = field(init=False, repr=False)
    start_cells: np.ndarray = field(init=False, repr=False)  # where robots may start: free cells, never a dirty tile

    def __post_init__(self):
        grid = np.asarray(self.grid, dtype=np.int8)
        grid.setflags(write=False)
        object.__setattr__(self, "grid", grid)
        flat = grid.ravel()
        object.__setattr__(self, "free_cells", np.flatnonzero(flat != SHELF))
        object.__setattr__(self, "pickup_cells", np.flatnonzero(flat == PICKUP))
        object.__setattr__(self, "drop_cells", np.flatnonzero(flat == DROP))
        object.__setattr__(self, "dirty_cells", np.flatnonzero(flat == DIRTY))
        starts = np.flatnonzero((flat != SHELF) & (flat != DIRTY)) if self.starts is None else self.starts
        object.__setattr__(self, "start_cells", np.asarray(starts, dtype=np.int64))
        if self.targets is not None:
            object.__setattr__(self, "targets", np.asarray(self.targets, dtype=np.int64))
        _validate(self)

    @property
    def height(self) -> int:
        return self.grid.shape[0]

    @property
    def width(self) -> int:
        return self.grid.shape[1]

    @property
    def n_cells(self) -> int:
        return self.grid.size

    @classmethod
    def from_text(cls, text: str, name: str = "custom") -> "Layout":
        """Parse a map of '#' shelf, '.' floor, 'P' pickup, 'D' drop and '*' dirty characters."""
        lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
        if not lines:
            raise ValueError("layout: the map is empty")
        widths = {len(line) for line in lines}
        if len(widths) != 1:
            raise ValueError(f"layout: ragged rows (row widths {sorted(widths)}); every row must be as wide")
        unknown = sorted({ch for line in lines for ch in line} - set(_CHAR_TO_CELL))
        if unknown:
            raise ValueError(f"layout: unknown characters {unknown}; use '#', '.', 'P', 'D', '*'")
        grid = np.array([[_CHAR_TO_CELL[ch] for ch in line] for line in lines], dtype=np.int8)
        return cls(grid, name)

    def to_text(self) -> str:
        """The map back as text, one row per line."""
        return "\n".join("".join(_CELL_TO_CHAR[int(v)] for v in row) for row in self.grid)

    def check_robot_count(self, n_robots, name: str = "n_robots") -> int:
        """`n_robots` as an int if that many robots fit on distinct start cells of this map, else a SettingError
        naming `name` (the field to blame). The one home of this rule and its message: the engine, the trainer,
        the CLIs and the app all refuse a fleet by it. A robot starts on a free cell, on a cleaning map a clean
        one (never a dirty tile), so a cleaning map holds fewer robots than its free cells."""
        room = len(self.start_cells)
        count = check_int(name, n_robots, None, None, expected=f"an integer from 1 to {room:,}")  # its type
        if count > room:
            cells = ("start cells" if self.targets is not None  # an arena's own ('@' and '.' on a POGEMA map)
                     else "clean cells (a robot never starts on a dirty tile)" if len(self.dirty_cells) else "free cells")
            raise SettingError(name, f"layout {self.name!r}: {shown(count)} robots do not fit on its {room:,} {cells}")
        return check_int(name, count, 1, room)  # at least one robot


def _validate(layout: Layout) -> None:
    if layout.grid.ndim != 2 or min(layout.grid.shape) < 2:
        raise ValueError(f"layout {layout.name!r}: the grid must be 2-D and at least 2x2")
    if not np.isin(layout.grid, list(_CELL_TO_CHAR)).all():
        raise ValueError(f"layout {layout.name!r}: cells must be FLOOR, SHELF, PICKUP, DROP or DIRTY")
    if layout.targets is not None:  # an arena's map: its goals are its target cells, not pickups and drops
        _validate_arena(layout)
    elif len(layout.dirty_cells) == 0:  # a delivery map (a cleaning map needs neither P nor D)
        if len(layout.pickup_cells) == 0:
            raise ValueError(f"layout {layout.name!r}: no pickup cell ('P') (nor a dirty tile '*' for cleaning)")
        if len(layout.drop_cells) == 0:
            raise ValueError(f"layout {layout.name!r}: no drop cell ('D')")
    # an arena keeps its own map as published (POGEMA's random maps may wall off a cell; its rules allow it)
    unreachable = _unreachable_cells(layout.grid) if layout.targets is None else []
    if unreachable:
        r, c = unreachable[0]
        raise ValueError(
            f"layout {layout.name!r}: {len(unreachable)} free cells cannot be reached from the others, e.g. (row {r}, col {c})"
        )


def _validate_arena(layout: Layout) -> None:
    """An arena's start and target cells are free cells of its grid, and there is at least one of each."""
    for what, cells in (("start", layout.start_cells), ("target", layout.targets)):
        if not len(cells):
            raise ValueError(f"layout {layout.name!r}: no {what} cell")
        if cells.min() < 0 or cells.max() >= layout.n_cells or (layout.grid.ravel()[cells] == SHELF).any():
            raise ValueError(f"layout {layout.name!r}: a {what} cell is off the grid or an obstacle")


def _unreachable_cells(grid: np.ndarray) -> list[tuple[int, int]]:
    """Free cells not connected to the first free cell (4-neighbour moves)."""
    free = np.argwhere(grid != SHELF)
    if len(free) == 0:
        return []
    seen = np.zeros(grid.shape, dtype=bool)
    start = tuple(free[0])
    seen[start] = True
    queue = deque([start])
    h, w = grid.shape
    while queue:
        r, c = queue.popleft()
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if 0 <= nr < h and 0 <= nc < w and not seen[nr, nc] and grid[nr, nc] != SHELF:
                seen[nr, nc] = True
                queue.append((nr, nc))
    return [tuple(map(int, cell)) for cell in free if not seen[tuple(cell)]]


@lru_cache(maxsize=32)
def random_layout(height: int = 12, width: int = 12, walls: int | None = None, seed: int = 0) -> Layout:
    """A seeded random map: a walled border, `walls` inner shelves that never cut the floor in two,
    pickups in the top rows and drops in the bottom rows."""
    if height < 5 or width < 5:
        raise ValueError(f"random layout: size must be at least 5x5, got {height}x{width}")
    if height * width > MAX_RANDOM_CELLS:
        raise ValueError(f"random layout: at most {MAX_RANDOM_CELLS:,} cells (e.g. 128x128), got {height}x{width}")
    inner = (height - 2) * (width - 2)
    walls = int(0.15 * inner) if walls is None else int(walls)
    if not 0 <= walls <= inner // 2:
        raise ValueError(f"random layout: walls must be in [0, {inner // 2}] for {height}x{width}, got {walls}")
    rng = np.random.default_rng(seed)
    grid = np.full((height, width), FLOOR, dtype=np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = SHELF
    n_ports = max(2, (width - 2) // 4)
    grid[1, rng.choice(np.arange(1, width - 1), n_ports, replace=False)] = PICKUP
    grid[-2, rng.choice(np.arange(1, width - 1), n_ports, replace=False)] = DROP
    candidates = [tuple(c) for c in np.argwhere(grid[2:-2, 1:-1] == FLOOR) + (2, 1)]
    free = (grid.ravel() != SHELF).tolist()  # a flat copy of the floor for the search, kept in step with grid
    placed = 0
    for idx in rng.permutation(len(candidates)):
        if placed == walls:
            break
        r, c = candidates[idx]
        # the rule is "a wall that cuts the floor in two is not placed"; the floor is connected before
        # each wall, so a local test decides it exactly (test_fulfilment checks it against a BFS per wall)
        if _is_simple(grid, r, c) or _neighbours_still_meet(free, width, r * width + c):
            grid[r, c] = SHELF
            free[r * width + c] = False
            placed += 1
    return Layout(grid, f"random-{height}x{width}-s{seed}")


def _neighbours_still_meet(free: list, width: int, cell: int) -> bool:
    """True if the free 4-neighbours of free `cell` stay connected to each other once `cell` is a
    shelf, on a connected floor `free` (flat, walled round: no search leaves the grid). Then the
    whole floor stays connected: every path that crossed the cell can go round it.

    One search per neighbour, taking turns a cell each; searches that touch merge. It ends when
    one search is left (connected) or a search runs dry (it has walled in a pocket), so its cost
    is the smaller side of the cut, not the whole floor as with one BFS per wall."""
    steps = (-width, width, -1, 1)
    starts = [cell + d for d in steps if free[cell + d]]
    owner = {cell: -1}  # cell -> the search that reached it first; the walled cell belongs to none
    root = list(range(len(starts)))  # union-find over searches

    def find(i):
        while root[i] != i:
            i = root[i]
        return i

    queues = {}
    for i, start in enumerate(starts):
        owner[start] = i
        queues[i] = deque([start])
    while len(queues) > 1:
        for i in list(queues):
            if i not in queues:  # merged into another search this round
                continue
            queue = queues[i]
            if not queue:  # this search's side is walled in, unless it is the only one left
                return len(queues) == 1
            here = queue.popleft()
            for d in steps:
                there = here + d
                if not free[there]:
                    continue
                j = owner.get(there)
                if j is None:
                    owner[there] = i
                    queue.append(there)
                elif j >= 0 and find(j) != i:
                    other = find(j)
                    root[other] = i
                    queue.extend(queues.pop(other))
    return True


FULFILMENT_SIDES = (20, 128)  # the shortest and longest side of a fulfilment floor, in cells
HIGHWAY_LANES = 2  # the ring road inside the wall
SHELF_BLOCK = (2, 5)  # rows x cols of a block of shelves: two deep, so every shelf faces an aisle (as pods do)


@lru_cache(maxsize=16)
def fulfilment_layout(height: int = 100, width: int = 100) -> Layout:
    """A goods-to-person floor: blocks of shelves separated by one-cell aisles, a two-lane highway
    round the edge inside the wall, pickup stations in alcoves of the top wall and drop stations in
    alcoves of the bottom wall, one every other column (in an alcove a robot at its station stands
    out of the highway's traffic)."""
    low, high = FULFILMENT_SIDES
    if not (low <= height <= high and low <= width <= high):
        raise ValueError(f"fulfilment layout: each side must be from {low} to {high} cells "
                         f"({low}x{low} to {high}x{high}), got {height}x{width}")
    grid = np.full((height, width), FLOOR, dtype=np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = SHELF
    edge = 1 + HIGHWAY_LANES  # the first row and column of the blocks
    rows, cols = _blocks(height - 2 * edge, SHELF_BLOCK[0]), _blocks(width - 2 * edge, SHELF_BLOCK[1])
    grid[edge:-edge, edge:-edge][np.ix_(rows, cols)] = SHELF
    stations = np.arange(edge, width - edge, 2)
    grid[0, stations] = PICKUP
    grid[-1, stations] = DROP
    return Layout(grid, f"fulfilment-{height}x{width}")


def _blocks(length: int, block: int) -> np.ndarray:
    """(length,) bool, True on shelves: blocks of at least `block` cells with one-cell aisles between
    them, filling `length` exactly (both ends are shelf: the highway beyond is their aisle, so it
    stays two lanes wide); the cells left over lengthen the first blocks by one each."""
    n = max(1, (length + 1) // (block + 1))
    spare = length + 1 - n * (block + 1)
    sizes = block + spare // n + (np.arange(n) < spare % n)
    mask = np.zeros(length, dtype=bool)
    starts = np.concatenate([[0], np.cumsum(sizes + 1)[:-1]])
    for start, size in zip(starts, sizes):
        mask[start:start + size] = True
    return mask


def cleaning_map(height: int = 12, width: int = 12, walls: int | None = None, dirty: int = 72,
                 seed: int = 0, name: str | None = None) -> Layout:
    """A seeded random cleaning map (the paper's kind: no border): `walls` shelves that never cut
    the floor in two, and `dirty` dirty tiles on random free cells. Walls default to a quarter of
    the area (36 on 12x12, 100 on 20x20)."""
    for what, value in (("height", height), ("width", width)):
        check_int(f"cleaning map {what}", value, 3, 256)
    if height * width > MAX_CLEANING_CELLS:
        raise ValueError(f"cleaning map: at most {MAX_CLEANING_CELLS:,} cells (e.g. 64x64), got {height}x{width}")
    area = height * width
    walls = area // 4 if walls is None else walls
    check_int("cleaning map walls", walls, 0, area // 2, why=f" for {height}x{width}")
    room = area - walls - 1  # every robot needs a clean cell to start on: at least one stays clean
    check_int("cleaning map dirty", dirty, 1, room, why=f" for {height}x{width} with {walls} walls")
    rng = np.random.default_rng(seed)
    grid = np.full((height, width), FLOOR, dtype=np.int8)
    placed = 0
    for cell in rng.permutation(area):
        if placed == walls:
            break
        r, c = divmod(int(cell), width)
        if _is_simple(grid, r, c):
            grid[r, c] = SHELF
            placed += 1
    if placed < walls:  # never seen at a quarter of the area; at half it can happen
        raise ValueError(f"cleaning map: could not place {walls} walls on {height}x{width} without cutting the floor")
    free = np.flatnonzero(grid.ravel() == FLOOR)
    grid.ravel()[rng.choice(free, int(dirty), replace=False)] = DIRTY
    return Layout(grid, name or f"clean-{height}x{width}-w{walls}-d{dirty}-s{seed}")


# The 8 cells round a cell, in order round the ring: consecutive ones are 4-neighbours.
_RING = ((-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1))


def _is_simple(grid: np.ndarray, r: int, c: int) -> bool:
    """True if walling free cell (r, c) keeps the floor connected, judged from its 8 neighbours:
    its free 4-neighbours must all lie in one run of free cells round the ring (then any path
    through the cell can go round it instead). Sufficient, not necessary; O(1) per cell."""
    if grid[r, c] == SHELF:
        return False
    h, w = grid.shape
    free = [0 <= r + dr < h and 0 <= c + dc < w and grid[r + dr, c + dc] != SHELF for dr, dc in _RING]
    if not any(free[0::2]):
        return False  # a cell with no free 4-neighbour: leave it alone
    if all(free):
        return True
    start = free.index(False)  # walk the ring from a blocked cell, numbering the runs of free cells
    runs, run, previous = set(), 0, False
    for k in range(1, 9):
        i = (start + k) % 8
        if free[i] and not previous:
            run += 1
        if free[i] and i % 2 == 0:
            runs.add(run)
        previous = free[i]
    return len(runs) == 1


MAX_RANDOM_CELLS = 128 * 128  # a random delivery map: under a second to build at 128x128 (the engine's scale)
MAX_CLEANING_CELLS = 64 * 64  # a cleaning map builds in O(cells), but its BFS tables grow with cells x tiles
_RANDOM_NAME = re.compile(r"^random(?:-(\d+)x(\d+))?(?:-s?(\d+))?$")
_FULFILMENT_NAME = re.compile(r"^fulfilment(?:-(\d+)x(\d+))?$")
_CLEANING_NAME = re.compile(r"^clean(?:-(\d+)x(\d+))?(?:-w(\d+))?(?:-d(\d+))?(?:-s?(\d+))?$")
PRESETS = {"classic": CLASSIC, "wide": _wide_map()}
PAPER12_SEED = 12  # the seed that fixes `paper12`: 12x12, 36 walls, 72 dirty tiles
CLEANING_PRESETS = ("paper12",)


# name prefix -> make(rest of the name, whole name) -> Layout: families of maps that modules above this one add
# (warehouse.pogema registers 'pogema-'; warehouse/__init__ imports it, so the family is there for every user)
FAMILIES: dict = {}


def get_layout(spec: "str | Layout") -> Layout:
    """A Layout from a preset name ('classic', 'wide', 'paper12'), 'random[-HxW][-sSEED]' or
    'fulfilment[-HxW]' (delivery maps), 'clean[-HxW][-wWALLS][-dDIRTY][-sSEED]' (a cleaning map), or a
    Layout itself."""
    if isinstance(spec, Layout):
        return spec
    if not isinstance(spec, str):
        raise ValueError(f"layout must be a preset name or a Layout, got {type(spec).__name__}")
    if spec in PRESETS or spec in CLEANING_PRESETS:
        return _preset(spec)
    for prefix, make in FAMILIES.items():  # maps of another world's making (warehouse.pogema's 'pogema-NAME')
        if spec.startswith(prefix):
            return make(spec[len(prefix):], spec)
    match = _RANDOM_NAME.match(spec)
    if match:
        h, w, seed = match.groups()
        return random_layout(int(h or 12), int(w or 12), seed=int(seed or 0))
    match = _FULFILMENT_NAME.match(spec)
    if match:
        h, w = match.groups()
        return fulfilment_layout(int(h or 100), int(w or 100))
    match = _CLEANING_NAME.match(spec)
    if match:
        h, w, walls, dirty, seed = match.groups()
        return _cleaning_map_cached(int(h or 12), int(w or 12), None if walls is None else int(walls),
                                    72 if dirty is None else int(dirty), int(seed or 0))
    raise ValueError(
        f"unknown layout {spec!r}; choose one of {sorted(PRESETS) + list(CLEANING_PRESETS)}, "
        "'random[-HxW][-sSEED]' (e.g. 'random-32x32-s7'), 'fulfilment[-HxW]' (e.g. 'fulfilment-100x100') or "
        "'clean[-HxW][-wWALLS][-dDIRTY][-sSEED]' (e.g. 'clean-20x20-s3') or 'pogema-NAME' (a POGEMA map, e.g. "
        "'pogema-wfi_warehouse')"
    )


@lru_cache(maxsize=32)
def _cleaning_map_cached(height: int, width: int, walls: int | None, dirty: int, seed: int) -> Layout:
    return cleaning_map(height, width, walls, dirty, seed)


_PRESET_CACHE: dict[str, Layout] = {}


def _preset(name: str) -> Layout:
    if name not in _PRESET_CACHE:
        if name == "paper12":
            _PRESET_CACHE[name] = cleaning_map(12, 12, walls=36, dirty=72, seed=PAPER12_SEED, name="paper12")
        else:
            _PRESET_CACHE[name] = Layout.from_text(PRESETS[name], name)
    return _PRESET_CACHE[name]
