"""Map pools: K same-shaped layouts stacked as flat arrays, so each env can stand on its own map.

A world on one fixed map is a pool of one. A cleaning world with `map_pool=K` draws each
episode's map from K seeded random maps shaped like its layout (same size, wall and dirt counts);
the maps are made the first time an episode draws them, so a large pool costs nothing up front.
"""
from __future__ import annotations

import numpy as np

from .layouts import SHELF, Layout, cleaning_map
from .paths import N_ACTIONS, distances_from, move_table
from .settings import SettingError, check_int

MAX_MAP_POOL = 100_000  # maps in one pool (which bounds a pool's memory)

MAX_POOL_BYTES = 512 * 2**20  # the stacked tables of one pool
FAR = np.iinfo(np.int16).max  # the distance to a tile that cannot be reached (never, in our maps)


def check_pool_layout(template: Layout, size: int) -> None:
    """SettingError naming map_pool unless a pool of `size` maps can be drawn like `template`: its maps are random
    cleaning maps, so it needs a cleaning layout. The one home of this rule: MapPool and TrainConfig.validate."""
    if size and not len(template.dirty_cells):
        raise SettingError("map_pool", f"map_pool draws random cleaning maps: it needs a cleaning layout (with dirty "
                                       f"tiles, e.g. 'paper12' or 'clean-20x20'), got layout {template.name!r}")


class MapPool:
    """Per-map facts by map index k: its layout, move table, cells robots start on and, for a
    cleaning map, its dirty tiles and the BFS distance from every cell to each of them."""

    def __init__(self, template: Layout, size: int = 0, seed: int | None = 0):
        check_int("map_pool", size, 0, MAX_MAP_POOL)
        check_pool_layout(template, size)
        per_map = template.n_cells * (len(template.dirty_cells) * 2 + N_ACTIONS * 9 + 1)  # bytes of tables
        if size * per_map > MAX_POOL_BYTES:
            raise ValueError(f"map_pool must be at most {MAX_POOL_BYTES // per_map:,} for {template.height}x"
                             f"{template.width} maps with {len(template.dirty_cells)} dirty tiles (memory), got {size:,}")
        self.template = template
        self.size = max(1, int(size))
        self.random = bool(size)
        n, cells = self.size, template.n_cells
        self.n_cells = cells
        self.n_tiles = len(template.dirty_cells)
        self.n_walls = int((template.grid == SHELF).sum())
        self.map_seeds = np.random.default_rng(seed).integers(2**62, size=n) if size else None
        self.layouts: list[Layout | None] = [None] * n
        self.move_target = np.zeros(n * cells * N_ACTIONS, dtype=np.int64)  # by (k*cells + cell)*5 + action
        self.move_bumps = np.zeros(n * cells * N_ACTIONS, dtype=bool)
        self.shelf = np.zeros(n * cells, dtype=bool)  # by k*cells + cell
        self.spawn_cells = np.zeros((n, len(template.start_cells)), dtype=np.int64)  # where robots may start
        self.tile_cells = np.zeros((n, self.n_tiles), dtype=np.int64)
        self.tile_distance = np.zeros((n * cells, self.n_tiles), dtype=np.int16)  # by k*cells + cell
        self.built = np.zeros(n, dtype=bool)
        if not size:
            self._build(0, template)

    def layout(self, k: int) -> Layout:
        """The layout of map k (made now if no episode has drawn it yet)."""
        self.ensure(np.array([k]))
        return self.layouts[k]

    def draw(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """(count,) map indices for new episodes, their maps made ready."""
        if not self.random:
            return np.zeros(count, dtype=np.int64)
        maps = rng.integers(self.size, size=count)
        self.ensure(maps)
        return maps

    def ensure(self, maps: np.ndarray) -> None:
        """Make every map in `maps` that is not made yet."""
        for k in np.unique(maps[~self.built[maps]]):
            t = self.template
            self._build(int(k), cleaning_map(t.height, t.width, self.n_walls, self.n_tiles, int(self.map_seeds[k]),
                                             name=f"{t.name}-pool{k}"))

    def _build(self, k: int, layout: Layout) -> None:
        cells = self.n_cells
        moves = move_table(layout)
        rows = slice(k * cells * N_ACTIONS, (k + 1) * cells * N_ACTIONS)
        self.move_target[rows] = moves.ravel()
        bumps = moves == np.arange(cells)[:, None]
        bumps[:, 0] = False  # "stay" is not a bump
        self.move_bumps[rows] = bumps.ravel()
        self.shelf[k * cells:(k + 1) * cells] = layout.grid.ravel() == SHELF
        self.spawn_cells[k] = layout.start_cells
        if self.n_tiles:
            self.tile_cells[k] = layout.dirty_cells
            dist = distances_from(layout, layout.dirty_cells)  # (tiles, cells)
            self.tile_distance[k * cells:(k + 1) * cells] = np.minimum(dist, FAR).T
        self.layouts[k] = layout
        self.built[k] = True
