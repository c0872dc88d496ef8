"""POGEMA's arena as a world of ours: its maps, and its lifelong scenario (starts, first goals and the goal
that follows each one reached) exactly as the `pogema` package draws them for a seed, so an episode here is the
published scenario, not a look-alike (tests/test_pogema_oracle.py has POGEMA itself check every step).

A POGEMA map is text: '.' free (a robot may start there, a goal may be drawn there), '#' obstacle, '@' free and
only a start, '$' free and only a goal, '!' free and neither. Rows are split on white space (as POGEMA does).

The scenario for a seed s (pogema 1.4.0, `on_target='restart'`, a map given as text):
- starts and first goals: one `default_rng(s)` shuffles the map's start cells, then its goal cells (each list in
  reading order); robot i starts on the i-th shuffled start and heads for the i-th shuffled goal;
- each robot's later goals come from a generator of its own, seeded by the i-th of N integers below 2**31 - 1
  that another `default_rng(s)` draws; on reaching a goal (after the step's moves) a robot gets a goal cell drawn
  uniformly from the map's goal cells, redrawn while it equals the robot's cell *shifted by POGEMA's observation
  radius on both axes* (POGEMA compares the draw, in map coordinates, with the robot's position in its bordered
  grid; so a new goal may be the very cell the robot stands on, and a robot that stays there reaches it again);
- a map with none of '@', '$', '!' (POGEMA's random and maze maps) is placed by connected areas instead
  (`_component_scenario`), and its later goals come from the robot's own area.
"""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np

from .layouts import FAMILIES, FLOOR, SHELF, Layout
from .paths import move_table

START_AND_TARGET, OBSTACLE, START, TARGET, NEITHER = ".", "#", "@", "$", "!"
MARKERS = (START_AND_TARGET, OBSTACLE, START, TARGET, NEITHER)
OBS_RADIUS = 5  # POGEMA's default observation radius: its border width, which its goal redraw depends on
INT32_MAX = np.iinfo(np.int32).max
# the maps of POGEMA's lifelong experiments (random, mazes, warehouse), their text as pogema-benchmark publishes
# it (the file names its source); a layout named "pogema-NAME" is map NAME
MAPS_FILE = Path(__file__).resolve().parent / "data" / "pogema_maps.json"
LAYOUT_PREFIX = "pogema-"
# the warehouse as pogema-benchmark's 03-warehouse results were made on it (docs/pogema.md, "Which warehouse map")
PUBLISHED_WAREHOUSE = "wfi_warehouse-2024-09"


@lru_cache(maxsize=1)
def _maps() -> dict:
    return json.loads(MAPS_FILE.read_text())["maps"]


def map_names() -> list[str]:
    """Every stored POGEMA map's name."""
    return list(_maps())


def map_text(name: str) -> str:
    """A stored POGEMA map's text ('.' free, '#' obstacle, '@' start-only, '$' goal-only cells)."""
    maps = _maps()
    if name not in maps:
        raise ValueError(f"unknown POGEMA map {name!r}: {len(maps)} maps are stored, e.g. {', '.join(list(maps)[:3])}")
    return maps[name]


def pogema_layout(text: str, name: str = "pogema") -> Layout:
    """A POGEMA map as a Layout: obstacles as shelves, its start and goal cells in POGEMA's order (ValueError,
    naming the map, for an unknown character, ragged rows, no free cell, or no start or goal cell)."""
    if not isinstance(text, str):
        raise ValueError(f"map {name!r}: expected the map's text, got {type(text).__name__}")
    rows = text.split()
    if not rows:
        raise ValueError(f"map {name!r}: the map is empty")
    unknown = sorted({ch for row in rows for ch in row} - set(MARKERS))
    if unknown:
        raise ValueError(f"map {name!r}: unknown characters {unknown}; a POGEMA map uses {' '.join(MARKERS)} "
                         "(robots and goals named by letters are not supported)")
    widths = [len(row) for row in rows]
    if len(set(widths)) > 1:
        ragged = next(i for i, w in enumerate(widths) if w != widths[0])
        raise ValueError(f"map {name!r}: ragged rows: row {ragged} is {widths[ragged]} wide, row 0 {widths[0]}")
    chars = np.array([list(row) for row in rows])
    if (chars == OBSTACLE).all():
        raise ValueError(f"map {name!r}: no free cell")
    flat = chars.ravel()
    starts = np.flatnonzero((flat == START_AND_TARGET) | (flat == START))
    targets = np.flatnonzero((flat == START_AND_TARGET) | (flat == TARGET))
    for what, cells in (("start ('.' or '@')", starts), ("goal ('.' or '$')", targets)):
        if not len(cells):
            raise ValueError(f"map {name!r}: no {what} cell")
    grid = np.where(chars == OBSTACLE, SHELF, FLOOR).astype(np.int8)
    marked = bool(np.isin(flat, [START, TARGET, NEITHER]).any())  # else POGEMA places robots by connected areas
    return Layout(grid, name, starts=starts, targets=targets, marked=marked)


def check_arena(layout: Layout, n_robots: int) -> None:
    """ValueError unless `layout` is an arena map (pogema_layout's) holding `n_robots` on distinct start cells
    and as many distinct first goals (POGEMA draws both without repeats)."""
    if layout.targets is None:
        raise ValueError(f"layout {layout.name!r} is not a POGEMA map (warehouse.pogema.pogema_layout makes one)")
    layout.check_robot_count(n_robots)
    if n_robots > len(layout.targets):  # each robot's first goal is a goal cell of its own
        raise ValueError(f"layout {layout.name!r}: {n_robots} robots do not fit on its {len(layout.targets):,} "
                         "goal cells (POGEMA gives each robot a first goal of its own)")


def scenario_starts(layout: Layout, n_robots: int, seed: int):
    """(starts, first goals, draw): POGEMA's placement for `seed`, (n_robots,) flat cells each, and
    `draw(rng, cell)`, the goal POGEMA gives a robot (drawing from its own `rng`) after it reached one on `cell`."""
    check_arena(layout, n_robots)
    if layout.marked:
        return _marked_scenario(layout, n_robots, seed)
    return _component_scenario(layout, n_robots, seed)


def _marked_scenario(layout: Layout, n_robots: int, seed: int):
    """A map with '@', '$' or '!': one generator shuffles the start cells, then the goal cells (module doc)."""
    rng = np.random.default_rng(seed)
    starts, targets = layout.start_cells.copy(), layout.targets.copy()
    rng.shuffle(starts)  # the same Fisher-Yates draws as POGEMA's shuffle of its list of (row, col)
    rng.shuffle(targets)  # POGEMA's later draws index its list as this shuffle left it

    def draw(rng, cell):
        return next_goal(rng, targets, cell, layout.width)
    return starts[:n_robots], targets[:n_robots], draw


def _component_scenario(layout: Layout, n_robots: int, seed: int):
    """A map of '.' and '#' only, as POGEMA places robots there: the free cells in reading order, shuffled by
    `default_rng(seed)`, are walked; a cell starts a robot if its connected component still has room for a start
    and a goal (two cells), and a later cell of the same component becomes that robot's first goal (the most
    recent robot waiting there first). Later goals are drawn uniformly from the robot's component, redrawn while
    equal to its cell."""
    labels, members = components(layout)
    order = layout.free_cells.copy()
    np.random.default_rng(seed).shuffle(order)
    room = {c: len(cells) for c, cells in members.items()}
    waiting: dict[int, list[int]] = {c: [] for c in members}
    starts: list[int] = []
    goals = [-1] * n_robots
    placed = 0
    for cell in order.tolist():
        label = int(labels[cell])
        if waiting[label]:
            goals[waiting[label].pop()] = cell
            placed += 1
            continue
        if len(starts) >= n_robots:
            if placed >= n_robots:
                break
            continue
        if room[label] >= 2:
            room[label] -= 2
            waiting[label].append(len(starts))
            starts.append(cell)
    if len(starts) < n_robots or min(goals) < 0:
        raise ValueError(f"layout {layout.name!r}: POGEMA cannot place {n_robots} robots with goals of their own "
                         "in its connected areas")

    def draw(rng, cell):
        area = members[int(labels[cell])]
        while True:
            goal = int(area[rng.integers(0, len(area), size=1)[0]])
            if goal != cell:
                return goal
    return np.array(starts, dtype=np.int64), np.array(goals, dtype=np.int64), draw


@lru_cache(maxsize=64)
def components(layout: Layout) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """(labels, members): each cell's 4-connected free area (-1 on an obstacle), and each area's cells in reading
    order (a walk in reading order, as POGEMA labels them)."""
    moves = move_table(layout)
    labels = np.full(layout.n_cells, -1, dtype=np.int64)
    for first in layout.free_cells.tolist():
        if labels[first] >= 0:
            continue
        label, frontier = int(first), [first]
        labels[first] = label
        while frontier:
            reached = np.unique(moves[frontier].ravel())
            frontier = reached[labels[reached] < 0].tolist()
            labels[frontier] = label
    members = {int(c): np.flatnonzero(labels == c) for c in np.unique(labels[labels >= 0])}
    return labels, members


def goal_generators(n_robots: int, seed: int) -> list[np.random.Generator]:
    """Each robot's own generator of later goals, seeded as POGEMA seeds them for `seed`."""
    seeds = np.random.default_rng(seed).integers(INT32_MAX, size=n_robots)
    return [np.random.default_rng(s) for s in seeds]


def next_goal(rng: np.random.Generator, targets: np.ndarray, cell: int, width: int) -> int:
    """A robot's next goal after reaching one on flat `cell` of a map `width` wide: POGEMA's draw (module doc),
    redrawn while it equals the cell shifted by OBS_RADIUS rows and columns."""
    row, col = divmod(int(cell), width)
    shifted = (row + OBS_RADIUS) * width + (col + OBS_RADIUS) if col + OBS_RADIUS < width else -1
    while True:
        goal = int(targets[rng.integers(0, len(targets), size=1)[0]])
        if goal != shifted:
            return goal


def soft_granted(current: np.ndarray, target: np.ndarray, n_cells: int, resolver) -> np.ndarray:
    """(E, N) bool: the moves POGEMA's "soft" collision rule grants, for flat cells current -> target (a move
    into an obstacle already reads as staying). Where no two robots wish the same cell (a robot that stays
    wishes its own) and none swap, the rule grants what ours does (`resolver`: a move into the cell of a robot
    that stays is refused, chains follow, cycles rotate); envs with such a conflict are resolved one by one by
    POGEMA's own procedure (`soft_env`), which lets the lowest-indexed robot take a contested cell."""
    granted = resolver(current, target)
    for env in np.flatnonzero(_conflicted(current, target, n_cells)):
        granted[env] = soft_env(current[env].tolist(), target[env].tolist())
    return granted


def _conflicted(current: np.ndarray, target: np.ndarray, n_cells: int) -> np.ndarray:
    """(E,) bool: envs where two robots wish one cell, or two swap."""
    e, n = current.shape
    offset = (np.arange(e, dtype=np.int64) * n_cells)[:, None]
    wish, here = (target + offset).ravel(), (current + offset).ravel()
    ordered = np.sort(wish)
    shared = np.zeros(e, dtype=bool)
    shared[ordered[1:][ordered[1:] == ordered[:-1]] // n_cells] = True
    occupant = np.full(e * n_cells, -1, dtype=np.int64)
    occupant[here] = np.arange(e * n)
    ahead = occupant[wish]  # the robot standing where each robot wishes to go, or -1
    met = (ahead >= 0) & (wish != here)
    swapped = np.zeros(e, dtype=bool)
    swapped[np.flatnonzero(met)[wish[ahead[met]] == here[met]] // n] = True
    return shared | swapped


def soft_env(here: list[int], wish: list[int]) -> np.ndarray:
    """One env's granted moves by POGEMA's soft rule, step for step as pogema 1.4.0 runs it (a slow reference):
    a swap's moves are undone (edge claims, in index order), then in reverse index order every robot whose cell
    is wished by others too is sent back, and each robot sent back sends back the first to wish its own cell."""
    wish = list(wish)
    cells: dict[int, list[int]] = {}
    edges: dict[tuple[int, int], list[int]] = {}
    for i, (a, b) in enumerate(zip(here, wish)):
        cells.setdefault(b, []).append(i)
        edges[a, b] = [i]  # assigned, not appended: POGEMA's own bookkeeping, kept as it is
        if a != b:
            edges.setdefault((b, a), []).append(i)
    for i, (a, b) in enumerate(zip(here, list(wish))):
        if len(edges[a, b]) > 1:
            cells[b].remove(i)
            cells.setdefault(a, []).append(i)
            wish[i] = a

    def send_back(i: int, cell: int) -> None:
        wish[i] = here[i]
        cells[cell].remove(i)
        home = here[i]
        if cells.get(home):
            cells[home].append(i)
            send_back(cells[home][0], home)
        else:
            cells.setdefault(home, []).append(i)

    for i in reversed(range(len(here))):
        if len(cells[wish[i]]) > 1:
            send_back(i, wish[i])
    return np.array(wish) != np.array(here)


@lru_cache(maxsize=32)
def _named_layout(name: str, spec: str) -> Layout:
    """get_layout("pogema-NAME"): one Layout per map, so its distance tables are made once."""
    return pogema_layout(map_text(name), spec)


FAMILIES[LAYOUT_PREFIX] = _named_layout
