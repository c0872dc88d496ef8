"""The local view: an egocentric K x K window of the map around each robot, built for E x N robots
at once (no loop over robots), so one learned policy can drive on any map and any fleet size.

A robot's view observation is 4 numbers, then the solver features if asked for, then one K x K
plane per channel (row-major, the robot in the centre):

- scalars: task status (carrying its package; in cleaning the share of tiles still dirty), the
  goal's offset (drow, dcol) / 16 and its BFS distance / 32, each clipped to [-1, 1];
- `shelf`: 1 where the cell is a shelf or off the grid (cells off the grid count as shelves);
- `robot`: 1 where another robot stands;
- `carrying`: 1 where another robot stands that carries its package;
- `field`: how much closer to the robot's goal each cell is than the robot's own cell, by BFS
  distance, clipped to +-(K-1) and scaled to [-1, 1] (shelves -1): the walls and the shortest
  way at once;
- `intent`: how many other robots want to step into the cell next (each robot's first move that
  lowers its BFS distance, up/down/left/right in that order), / 4 (a cell has 4 neighbours):
  where a head-on or a pile-up is coming.

The paper's image (`ImageObserver`, Yi et al.) is the other frame of the same planes: the whole map,
not a window, the same for every robot but for the plane that marks the robot itself. A robot's image
observation is 3 numbers (its (row, col) scaled to [-1, 1], task status), then the solver features if
asked for, then H x W planes `shelf`, `dirty` (tiles still to clean), `self` and `robot` (the other
robots). Nothing in it comes from a solver unless the solver features are asked for: no goal, no
distance.
"""
from __future__ import annotations

import numpy as np

from .maps import MapPool
from .settings import SettingError, check_int, shown

CHANNELS = ("shelf", "robot", "carrying", "field", "intent")
N_SCALARS = 4  # status, goal drow, goal dcol, goal distance
GOAL_OFFSET_SCALE = 16.0  # cells: a goal 16 or more rows away reads +-1
GOAL_DISTANCE_SCALE = 32.0
MAX_VIEW = 15
IMAGE_CHANNELS = ("shelf", "dirty", "self", "robot")
N_IMAGE_SCALARS = 3  # row, col, status
MAX_IMAGE_CELLS = 64 * 64  # 4 x 4,096 numbers a robot: every cleaning map (MAX_CLEANING_CELLS), not a 100x100 floor
_NEIGHBOUR_STEPS = ((-1, 0), (1, 0), (0, -1), (0, 1))  # up, down, left, right, as the actions


def check_view(view, channels=None) -> tuple[str, ...]:
    """The channel names in use; ValueError naming `view` or `view_channels` if either is wrong."""
    expected = f"0 (no view) or an odd window size in 3..{MAX_VIEW}"
    number = check_int("view", view, 0, MAX_VIEW, expected=expected)
    if number != 0 and (number < 3 or number % 2 == 0):
        raise SettingError("view", f"view must be {expected}, got {shown(view)}")
    if channels is None:
        return CHANNELS
    if isinstance(channels, str) or not isinstance(channels, (tuple, list)) or not channels:
        raise ValueError(f"view_channels must be a non-empty list of {', '.join(CHANNELS)}, got {channels!r}")
    unknown = [c for c in channels if c not in CHANNELS]
    if unknown or len(set(channels)) != len(channels):
        raise ValueError(f"view_channels must be distinct names out of {', '.join(CHANNELS)}, got {list(channels)!r}")
    return tuple(c for c in CHANNELS if c in channels)  # one order, whatever order they were given in


def view_observation_size(view: int, channels=None, solver_features: bool = False) -> int:
    """Length of one robot's view observation."""
    return N_SCALARS + (4 if solver_features else 0) + len(check_view(view, channels)) * view * view


def image_observation_size(height: int, width: int, solver_features: bool = False) -> int:
    """Length of one robot's image observation on an H x W map."""
    return N_IMAGE_SCALARS + (4 if solver_features else 0) + len(IMAGE_CHANNELS) * height * width


def check_image(image, view, height: int, width: int) -> None:
    """SettingError naming `image` if the image is asked for with a view or on a map too big for it."""
    if not image:
        return
    if view:
        raise SettingError("image", f"image (the whole map) and view (a window) are two observations: ask for one, "
                                    f"got image with view={shown(view)}")
    if height * width > MAX_IMAGE_CELLS:
        raise SettingError("image", f"image needs a map of at most {MAX_IMAGE_CELLS:,} cells (4 planes of them a "
                                    f"robot), got {height}x{width}")


class ViewObserver:
    """Builds (E, N, D) float32 view observations on the maps of a pool; the window table (which
    cell each window slot shows, from each cell) is made once per grid size."""

    def __init__(self, pool: MapPool, view: int, channels=None, solver_features: bool = False):
        self.channels = check_view(view, channels)
        self.view, self.solver_features = int(view), bool(solver_features)
        self.size = view_observation_size(view, self.channels, solver_features)
        self.pool = pool
        h, w = pool.template.grid.shape
        self.width, self.n_cells = w, h * w
        radius = view // 2
        self.centre = (view * view) // 2
        self.reach = 2 * radius  # the field's clip: the Manhattan radius of the window's corners
        rows, cols = np.divmod(np.arange(h * w), w)
        dr, dc = np.divmod(np.arange(view * view), view)
        wr, wc = rows[:, None] + dr - radius, cols[:, None] + dc - radius
        inside = (wr >= 0) & (wr < h) & (wc >= 0) & (wc < w)
        self.off_grid = ~inside  # (cells, K*K)
        self.window = np.where(inside, wr * w + wc, rows[:, None] * w + cols[:, None])  # off the grid: own cell
        self.neighbour_slots = np.array([self.centre + r * view + c for r, c in _NEIGHBOUR_STEPS])

    def __call__(self, sight) -> np.ndarray:
        """View observations of the robots of `sight` (a warehouse.observers.Sight): at flat cells (E, N) heading
        for flat goals, with their task status and carrying; `sight.goal_distance(query)` gives (E, N, M) BFS
        steps from each robot's query cells to its goal; `sight.map_base` is 0 or (E, 1) map offsets."""
        cells, goals = sight.cells, sight.goals
        e, n = cells.shape
        window = self.window[cells]  # (E, N, K*K) flat cells on each robot's own map
        off = self.off_grid[cells]
        blocked = off | self.pool.shelf[np.asarray(sight.map_base)[..., None] + window]
        dist = sight.goal_distance(window).astype(np.int64)
        own = dist[..., self.centre]
        planes = {}
        if "shelf" in self.channels:
            planes["shelf"] = blocked
        if {"robot", "carrying"} & set(self.channels):
            code = self._gather_counts(cells, window, off, 1 + sight.carrying.astype(np.int64), exclude_centre=True)
            planes["robot"], planes["carrying"] = code > 0, code > 1
        if "field" in self.channels:
            field = np.clip(own[..., None] - dist, -self.reach, self.reach) * (1.0 / self.reach)
            planes["field"] = np.where(blocked, -1.0, field)
        if "intent" in self.channels:
            planes["intent"] = self._intent(cells, window, off, dist, own, blocked)
        obs = np.empty((e, n, self.size), dtype=np.float32)
        obs[..., 0] = sight.status
        goal_rc = np.stack(np.divmod(goals, self.width), -1) - np.stack(np.divmod(cells, self.width), -1)
        obs[..., 1:3] = np.clip(goal_rc * (1.0 / GOAL_OFFSET_SCALE), -1.0, 1.0)
        obs[..., 3] = np.minimum(own * (1.0 / GOAL_DISTANCE_SCALE), 1.0)
        start = N_SCALARS
        if self.solver_features:
            obs[..., start:start + 4] = sight.solver
            start += 4
        k2 = self.view * self.view
        for name in self.channels:
            obs[..., start:start + k2] = planes[name]
            start += k2
        return obs

    def _intent(self, cells, window, off, dist, own, blocked) -> np.ndarray:
        """(E, N, K*K): how many other robots' first goal-ward move leads into each window cell."""
        slots = self.neighbour_slots
        lowers = (dist[..., slots] < own[..., None]) & ~blocked[..., slots]  # (E, N, 4)
        wants = lowers.any(axis=-1)
        first = lowers.argmax(axis=-1)
        slot = slots[first]
        target = np.take_along_axis(window, slot[..., None], axis=-1)[..., 0]
        counts = self._gather_counts(np.where(wants, target, -1), window, off, np.ones_like(cells), exclude_centre=False)
        # a robot's own wish is not another robot's: take it back out of its own view
        own_wish = np.zeros(counts.shape, dtype=bool)
        np.put_along_axis(own_wish, slot[..., None], wants[..., None], axis=-1)
        return (counts - own_wish) * 0.25

    def _gather_counts(self, cells, window, off, values, exclude_centre: bool) -> np.ndarray:
        """Sum `values` (E, N) by the cell each robot names in `cells` (-1: none), per env, read
        back at every robot's window cells (E, N, K*K); slots off the grid (`off`) read 0, and with
        `exclude_centre` so does the robot's own cell (a robot is not its own neighbour)."""
        e, n = cells.shape
        stride = self.n_cells + 1  # one slot more per env: where "none" (-1) goes
        flat = (np.arange(e)[:, None] * stride + np.where(cells < 0, self.n_cells, cells)).ravel()
        grid = np.bincount(flat, weights=values.ravel(), minlength=e * stride).astype(np.int64)
        grid[self.n_cells::stride] = 0
        out = grid[np.arange(e)[:, None, None] * stride + window]
        out[off] = 0
        if exclude_centre:
            out[..., self.centre] = 0
        return out


class ImageObserver:
    """Builds (E, N, D) float32 image observations (the paper's) on the maps of a pool: the planes every robot of
    an env shares are made once per env, then broadcast."""

    def __init__(self, pool: MapPool, solver_features: bool = False):
        h, w = pool.template.grid.shape
        self.pool, self.solver_features = pool, bool(solver_features)
        self.n_cells, self.shape = h * w, (len(IMAGE_CHANNELS), h, w)
        self.size = image_observation_size(h, w, solver_features)
        self.start = N_IMAGE_SCALARS + (4 if solver_features else 0)
        rows, cols = np.divmod(np.arange(h * w), w)
        self.scaled = np.stack([2 * rows / max(h - 1, 1) - 1, 2 * cols / max(w - 1, 1) - 1], -1).astype(np.float32)

    def __call__(self, sight) -> np.ndarray:
        """Image observations of the robots of `sight` (a warehouse.observers.Sight): at flat cells (E, N) with
        their task status; `sight.dirty_cells()` (E, T) the tiles still dirty (-1: none); `sight.map_base` 0 or
        (E, 1) map offsets."""
        cells = sight.cells
        e, n = cells.shape
        hw = self.n_cells
        obs = np.zeros((e, n, self.size), dtype=np.float32)
        obs[..., 0:2] = self.scaled[cells]
        obs[..., 2] = sight.status
        if self.solver_features:
            obs[..., N_IMAGE_SCALARS:self.start] = sight.solver
        planes = obs[..., self.start:].reshape(e, n, len(IMAGE_CHANNELS), hw)
        base = np.broadcast_to(np.asarray(sight.map_base).reshape(-1, 1), (e, 1))
        planes[:, :, 0] = self.pool.shelf[base + np.arange(hw)][:, None, :]
        planes[:, :, 1] = self._marks(sight.dirty_cells())[:, None, :]
        planes[:, :, 3] = self._marks(cells)[:, None, :]
        env, robot = np.divmod(np.arange(e * n), n)
        planes[env, robot, 3, cells.ravel()] = 0.0  # a robot is not one of the others
        planes[env, robot, 2, cells.ravel()] = 1.0
        return obs

    def _marks(self, cells: np.ndarray) -> np.ndarray:
        """(E, H*W) float32: 1 at each env's `cells` (E, K) (-1: none)."""
        e = cells.shape[0]
        grid = np.zeros((e, self.n_cells + 1), dtype=np.float32)  # one slot more: where "none" (-1) goes
        grid[np.arange(e)[:, None], np.where(cells < 0, self.n_cells, cells)] = 1.0
        return grid[:, :-1]
