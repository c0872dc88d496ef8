"""Where a fleet goes: visits and refused moves per cell, how evenly the floor is used, and a picture of it.

`FloorUse.record(engine, result)` after each step (`result` its StepResult) counts, for every robot of every env,
the cell it stands on (a visit: one robot-step spent there) and, for a robot whose move was refused this step, that
cell again as a refusal (it waited there: congestion). Counts add up over envs and steps, by cell of the layout
(envs of one engine share its shape). `evenness()` says how evenly the free floor was used: the share of free cells
visited at all, and the entropy of the visits over the free cells divided by its largest value (1.0: every free cell
equally often; 0.0: one cell only), so "the robots spread out instead of crowding one corner" can be checked per
strategy.
"""
from __future__ import annotations

import numpy as np

from .layouts import SHELF, Layout

SHELF_COLOUR = np.array((60, 64, 74), dtype=np.uint8)
COLD = np.array((238, 238, 232), dtype=np.float32)  # a free cell no robot visited
HOT = np.array((200, 30, 30), dtype=np.float32)  # the most visited cell


class FloorUse:
    """Visits and refused moves per cell of one layout's shape, summed over envs and steps."""

    def __init__(self, layout: Layout):
        self.layout = layout
        self.visits = np.zeros(layout.n_cells, dtype=np.int64)
        self.refused = np.zeros(layout.n_cells, dtype=np.int64)
        self.steps = 0

    def record(self, engine, result=None) -> None:
        """Count this step: each robot's cell as a visit, and again as a refusal where its move was refused (by
        `result`, the step's StepResult; None: a state no step led to, such as the first, where none was)."""
        if engine.layout.grid.shape != self.layout.grid.shape:
            raise ValueError(f"an engine on a {engine.layout.height}x{engine.layout.width} map, but this floor is "
                             f"{self.layout.height}x{self.layout.width}")
        cells = engine.cells.ravel()
        self.visits += np.bincount(cells, minlength=self.layout.n_cells)
        waited = None if result is None else result.collided.ravel()
        if waited is not None and waited.any():
            self.refused += np.bincount(cells[waited], minlength=self.layout.n_cells)
        self.steps += 1

    def evenness(self) -> dict[str, float]:
        """The share of free cells visited, and the visits' entropy over the free cells / log(free cells)."""
        free = self.layout.grid.ravel() != SHELF
        visits = self.visits[free].astype(np.float64)
        total = visits.sum()
        if total == 0:
            return {"floor_visited": 0.0, "visit_evenness": 0.0}
        p = visits[visits > 0] / total
        entropy = float(-(p * np.log(p)).sum())
        return {"floor_visited": float((visits > 0).mean()),
                "visit_evenness": entropy / np.log(len(visits)) if len(visits) > 1 else 1.0}

    def pictures(self, width: int) -> tuple[np.ndarray, np.ndarray]:
        """Visits and refused moves as heat pictures about `width` pixels wide (at least 2 pixels a cell)."""
        cell = max(2, width // self.layout.width)
        return heat_picture(self.layout, self.visits, cell), heat_picture(self.layout, self.refused, cell)


def heat_picture(layout: Layout, counts: np.ndarray, cell: int = 8) -> np.ndarray:
    """(H * cell, W * cell, 3) uint8: each free cell coloured from COLD (never) to HOT (the most), by the square
    root of its count (a few busy cells would otherwise leave the rest all cold); shelves dark."""
    counts = np.asarray(counts, dtype=np.float64).reshape(layout.grid.shape)
    top = counts.max()
    heat = np.sqrt(counts / top) if top > 0 else np.zeros_like(counts)
    colours = (COLD + (HOT - COLD) * heat[..., None]).astype(np.uint8)
    colours[layout.grid == SHELF] = SHELF_COLOUR
    return colours.repeat(cell, axis=0).repeat(cell, axis=1)
