"""The one observer factory: which observation a world's robots get (the 13 numbers, the K x K view, the
paper's image) is decided here and nowhere else. The engine builds its observer with `make_observer`; the
trainer's memory estimate and the checkpoint checks ask `observation_size` and `image_shape`, so a world, a
run and a model file can never disagree on what a robot sees.

`config` is anything with the world's observation settings (`view`, `view_channels`, `image`,
`solver_features`): a WorldConfig, a TrainConfig, or one made from a checkpoint's metadata. A view wins over
an image, as the engine does; its checks (and the checkpoint's) refuse both at once before anything asks here.

Every observer is called the same way, `observer(sight) -> (E, N, D) float32`, with a `Sight` of the robots
(all envs, or those a mask selects), so the engine never asks which kind it holds.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .layouts import Layout, get_layout
from .maps import MapPool
from .observe import Observer, numbers_observation_size
from .view import IMAGE_CHANNELS, ImageObserver, ViewObserver, image_observation_size, view_observation_size


class Sight(NamedTuple):
    """What an observer is shown of E envs x N robots: their state, and the task to ask what only it knows (the
    distance to each robot's goal on its own map, the tiles still dirty)."""

    cells: np.ndarray  # (E, N) int64 flat cell of each robot
    goals: np.ndarray  # (E, N) int64 flat cell of each robot's goal
    carrying: np.ndarray  # (E, N) bool
    status: np.ndarray  # (E, N) the task's status slot (carrying; cleaning: the share of tiles still dirty)
    map_base: "np.ndarray | int"  # 0, or (E, 1) int64 offsets of each env's map in the pool
    solver: "np.ndarray | None"  # (E, N, 4) bool solver features, when the observer has them
    task: object  # the engine's task (warehouse.tasks.Task)
    envs: "np.ndarray | None"  # the (E_all,) bool mask these envs were selected by, or None: all

    def goal_distance(self, query: np.ndarray) -> np.ndarray:
        """(E, N, M) BFS steps from each robot's M `query` cells to its goal, on its env's map."""
        return self.task.goal_distance(query, self.goals, self.map_base, self.envs)

    def dirty_cells(self) -> np.ndarray:
        """(E, T) flat cells of each env's tiles still dirty (-1: clean; T = 0 without tiles)."""
        return self.task.dirty_tiles(self.envs)


def _kind(config) -> str:
    return "view" if config.view else "image" if config.image else "numbers"


def make_observer(config, pool: MapPool):
    """The observer `config` asks for, on the maps of `pool` (its `size` is observation_size's)."""
    kind = _kind(config)
    if kind == "view":
        return ViewObserver(pool, config.view, config.view_channels, config.solver_features)
    if kind == "image":
        return ImageObserver(pool, config.solver_features)
    return Observer(pool.template, config.solver_features)


def observation_size(config, layout: "Layout | str | tuple[int, int] | None") -> int:
    """Numbers in one robot's observation under `config` on `layout` (a Layout, a layout's name, or its
    (height, width)); only the image reads the layout (None will do for the others). ValueError for a view
    or view channels out of range."""
    kind = _kind(config)
    if kind == "view":
        return view_observation_size(config.view, config.view_channels, config.solver_features)
    if kind == "image":
        return image_observation_size(*_grid_shape(layout), config.solver_features)
    return numbers_observation_size(config.solver_features)


def image_shape(config, layout: "Layout | str | tuple[int, int] | None") -> tuple[int, int, int] | None:
    """(planes, H, W) of the image a CNN reads under `config` on `layout` (as observation_size), or None."""
    return (len(IMAGE_CHANNELS), *_grid_shape(layout)) if _kind(config) == "image" else None


def _grid_shape(layout) -> tuple[int, int]:
    if isinstance(layout, tuple):
        return int(layout[0]), int(layout[1])
    height, width = get_layout(layout).grid.shape
    return int(height), int(width)
