"""Numpy raster frames of a warehouse (H x W x 3 uint8) and animated GIF export.

Frame layout: a heads-up strip (step, deliveries, collisions) on top, then the grid, one
`cell` x `cell` pixel square per map cell. Each robot is a disc in its own colour with its
0-based number in the upper half; a carried package is a small brown box in the lower-right
corner of its disc; its goal is an outlined square in its colour at the goal cell, plus a thin
line from the robot. The centre patch of a robot's cell (`Renderer.centre_box`) always shows
the robot's colour when cells are at least 16 px (smaller cells centre the digit on it).

Everything per frame is a numpy copy of the background plus a few sprite blits per robot; text
uses a built-in 3x5 bitmap font, so no font file is looked up. Every frame holds only the
renderer's own few colours (`Renderer.colours`), so `Renderer.paletted` turns one into an exact
one-byte-per-pixel palette image. Pillow is imported only for that and to write GIFs.
"""
from __future__ import annotations

import os
import tempfile
import weakref

import numpy as np

from .layouts import DIRTY, DROP, FLOOR, PICKUP, SHELF, Layout, get_layout
from .settings import check_int, check_number

# Saturated colours, far from each other and from the pale floor / pickup / drop cells.
ROBOT_COLOURS = np.array(
    [
        (230, 25, 75),  # red
        (0, 110, 220),  # blue
        (40, 160, 60),  # green
        (245, 130, 20),  # orange
        (130, 50, 190),  # purple
        (0, 160, 160),  # teal
        (220, 40, 200),  # magenta
        (130, 130, 0),  # olive
        (20, 30, 130),  # navy
        (255, 105, 180),  # pink
    ],
    dtype=np.uint8,
)
CELL_COLOURS = {FLOOR: (238, 238, 232), SHELF: (70, 76, 92), PICKUP: (170, 225, 160), DROP: (250, 215, 130),
                DIRTY: (176, 142, 100)}
GRID_LINE = (208, 208, 202)
HUD_BACK, HUD_TEXT = (32, 32, 38), (245, 245, 245)
PACKAGE_FILL, PACKAGE_EDGE = (196, 140, 72), (70, 45, 20)
MIN_CELL = 8
# frame pixels per step of the counters' text size: the text is about a 48th of the frame's width tall whatever
# the map, so an 800-pixel frame of a 100x100 floor (8-pixel cells) reads as well as a 480-pixel one of classic
HUD_PIXELS_PER_TEXT_SCALE = 240
MAX_GOAL_MARKS = 64  # fleets whose goal lines and boxes are drawn; a larger fleet's would hide the floor
MIN_NUMBERED_CELL = 12  # pixels: a robot in a smaller cell is a plain dot (its number would not be legible)

# 3x5 glyphs of only the characters the frames need ('1' = ink).
_FONT_ROWS = {
    "0": "111 101 101 101 111", "1": "010 110 010 010 111", "2": "111 001 111 100 111",
    "3": "111 001 111 001 111", "4": "101 101 111 001 001", "5": "111 100 111 001 111",
    "6": "111 100 111 101 111", "7": "111 001 010 010 010", "8": "111 101 111 101 111",
    "9": "111 101 111 001 111", " ": "000 000 000 000 000", "-": "000 000 111 000 000",
    "A": "010 101 111 101 101", "K": "101 101 110 101 101",
    "C": "111 100 100 100 111", "D": "110 101 101 101 110", "E": "111 100 110 100 111",
    "I": "111 010 010 010 111", "L": "100 100 100 100 111", "N": "111 101 101 101 101",
    "O": "010 101 101 101 010", "P": "111 101 111 100 100", "R": "110 101 110 101 101",
    "S": "011 100 010 001 110", "T": "111 010 010 010 010", "V": "101 101 101 101 010",
    "/": "001 001 010 100 100",
}
_GLYPHS = {ch: np.array([[b == "1" for b in row] for row in rows.split()]) for ch, rows in _FONT_ROWS.items()}
_GAP = np.zeros((5, 1), dtype=bool)


def text_mask(text: str, scale: int = 1) -> np.ndarray:
    """Bool mask (5*scale, (4*len-1)*scale) of `text` in the built-in 3x5 font."""
    unknown = sorted(set(text) - set(_GLYPHS))
    if unknown:
        raise ValueError(f"text: no glyph for {unknown}; the font has {''.join(sorted(_GLYPHS))!r}")
    parts = []
    for i, ch in enumerate(text):
        parts += [_GAP, _GLYPHS[ch]] if i else [_GLYPHS[ch]]
    mask = np.concatenate(parts, axis=1) if parts else np.zeros((5, 0), dtype=bool)
    return mask.repeat(scale, axis=0).repeat(scale, axis=1)


def robot_colour(index: int) -> np.ndarray:
    """The (3,) uint8 colour of robot `index` (the palette cycles beyond its length)."""
    return ROBOT_COLOURS[int(index) % len(ROBOT_COLOURS)]


class Renderer:
    """Draws frames of one layout: a background made once, plus robots, goals and a heads-up strip."""

    def __init__(self, layout: "str | Layout", width: int = 480, goal_lines: bool = True):
        self.layout = get_layout(layout)
        check_int("width", width, 1, expected="a positive integer number of pixels")
        self.cell = c = max(MIN_CELL, int(width) // self.layout.width)
        self.goal_lines = bool(goal_lines)
        self.text_scale = max(1, c * self.layout.width // HUD_PIXELS_PER_TEXT_SCALE)
        self.hud_pad = max(2, 2 * self.text_scale)
        self.hud_height = 5 * self.text_scale + 2 * self.hud_pad
        self.shape = (self.hud_height + c * self.layout.height, c * self.layout.width, 3)
        # geometry inside one cell, shared by every sprite
        self.inset = max(1, c // 10)
        self.patch = max(1, c // 12)
        self.line_width = max(1, c // 24)
        self._disc = _disc_mask(c, c / 2 - self.inset)
        self._ring = _ring_mask(c, max(1, c // 20))
        self._package, self._package_mask = self._package_sprite()
        self._robots: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._stacked = (np.zeros((0, c, c, 3), np.uint8), np.zeros((0, c, c), bool))  # see _sprites
        self.background = self._background()
        self.background.setflags(write=False)
        self._floor_tile = np.empty((c, c, 3), dtype=np.uint8)  # a floor cell with its grid lines
        self._floor_tile[:] = CELL_COLOURS[FLOOR]
        self._floor_tile[0, :] = self._floor_tile[:, 0] = GRID_LINE
        self.colours = self._colours()
        self._palette = None  # the Pillow palette image of `colours`, made on the first paletted frame

    # ----- geometry -----
    def cell_box(self, row: int, col: int) -> tuple[int, int, int, int]:
        """Pixel box (y0, y1, x0, x1), half-open, of grid cell (row, col) in the frame."""
        y0, x0 = self.hud_height + int(row) * self.cell, int(col) * self.cell
        return y0, y0 + self.cell, x0, x0 + self.cell

    def centre_box(self, row: int, col: int) -> tuple[int, int, int, int]:
        """Pixel box of the centre patch of a cell: a robot there shows its own colour in it."""
        y0, _, x0, _ = self.cell_box(row, col)
        lo, hi = self.cell // 2 - self.patch, self.cell // 2 + self.patch
        return y0 + lo, y0 + hi, x0 + lo, x0 + hi

    # ----- drawing -----
    def draw(self, positions, goals, carrying, step=0, deliveries=0, collisions=0, clean_cells=None) -> np.ndarray:
        """One (H, W, 3) uint8 frame of robots at (N, 2) (row, col) positions with their goals.
        On a cleaning map, `clean_cells` lists the flat cells of tiles already cleaned (drawn as
        floor) and `deliveries` counts tiles cleaned."""
        pos = self._check_cells(positions, "positions")
        goal = self._check_cells(goals, "goals", len(pos))
        carry = _check_flags(carrying, len(pos))
        counts = [_check_count(v, name) for v, name in ((step, "step"), (deliveries, "deliveries"), (collisions, "collisions"))]
        frame = self.background.copy()
        if clean_cells is not None:
            self._draw_clean(frame, clean_cells)
        self._draw_hud(frame, *counts)
        # goals first, so that robots standing on someone's goal stay on top; every robot at once (a fleet of a
        # thousand is drawn in a few numpy operations, not a Python loop per robot)
        colours = ROBOT_COLOURS[np.arange(len(pos)) % len(ROBOT_COLOURS)]
        moving = (pos != goal).any(axis=1)
        if len(pos) <= MAX_GOAL_MARKS:
            if self.goal_lines:
                self._draw_lines(frame, pos[moving], goal[moving], colours[moving])
            self._stamp(frame, goal, self._ring, colours)
        sprites, masks = self._sprites(len(pos))
        tops, lefts = self._corners(pos)
        span = np.arange(self.cell)
        ys = np.broadcast_to(tops[:, None, None] + span[None, :, None], masks.shape)
        xs = np.broadcast_to(lefts[:, None, None] + span[None, None, :], masks.shape)
        frame[ys[masks], xs[masks]] = sprites[masks]
        if carry.any():
            self._stamp(frame, pos[carry], self._package_mask, self._package[self._package_mask][None])
        return frame

    def paletted(self, frame: np.ndarray):
        """A frame of this renderer as a Pillow palette ("P") image of the same pixels: mapping the pixels costs
        little and a PNG of it is then written several times faster than one of the RGB frame, so the app streams
        big floors this way (measured: docs/app.md)."""
        from PIL import Image

        if self._palette is None:
            self._palette = Image.new("P", (1, 1))
            self._palette.putpalette(self.colours.reshape(-1).tolist())
        frame = np.asarray(frame)
        if frame.shape != self.shape or frame.dtype != np.uint8:
            raise ValueError(f"frame: {frame.dtype} {frame.shape}; expected uint8 {self.shape}, a frame of this renderer")
        return Image.fromarray(frame).quantize(palette=self._palette, dither=Image.Dither.NONE)

    def _corners(self, rc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Top and left pixel of each cell (row, col) of `rc`, (M, 2)."""
        return self.hud_height + rc[:, 0] * self.cell, rc[:, 1] * self.cell

    def _stamp(self, frame: np.ndarray, rc: np.ndarray, mask: np.ndarray, colours: np.ndarray) -> None:
        """Paint the pixels of `mask` (a cell's c x c) in each cell of `rc`: colours (M, 3) one per cell, or
        (1, P, 3) one per pixel of the mask."""
        dy, dx = np.nonzero(mask)
        tops, lefts = self._corners(rc)
        frame[tops[:, None] + dy, lefts[:, None] + dx] = colours if colours.ndim == 3 else colours[:, None, :]

    def _draw_lines(self, frame: np.ndarray, start: np.ndarray, end: np.ndarray, colours: np.ndarray) -> None:
        """A thin line from each robot's cell centre to its goal's, all at once (points as np.linspace makes them,
        each line up to its own length)."""
        if not len(start):
            return
        (ya, xa), (yb, xb) = self._corners(start), self._corners(end)
        n = np.maximum(np.abs(yb - ya), np.abs(xb - xa)) + 1
        i = np.arange(n.max())[None, :]
        on = i < n[:, None]
        last = i == (n - 1)[:, None]
        half = self.cell // 2

        def along(a, b):
            step = (b - a) / np.maximum(n - 1, 1)
            points = np.rint(i * step[:, None] + a[:, None]).astype(np.intp)
            return np.where(last, b[:, None], points)[on] + half

        ys, xs = along(ya, yb), along(xa, xb)
        ink = np.broadcast_to(colours[:, None, :], (*on.shape, 3))[on]
        for k in range(self.line_width):
            frame[ys + k, xs] = ink
            frame[ys, xs + k] = ink

    def _draw_clean(self, frame: np.ndarray, clean_cells) -> None:
        cells = np.asarray(clean_cells, dtype=np.int64).reshape(-1)
        if not np.isin(cells, self.layout.dirty_cells).all():
            raise ValueError("clean_cells: every cleaned cell must be a dirty tile of the layout")
        floor = self._floor_tile
        for r, c in zip(*np.divmod(cells, self.layout.width)):
            y0, y1, x0, x1 = self.cell_box(r, c)
            frame[y0:y1, x0:x1] = floor

    def _draw_hud(self, frame: np.ndarray, step: int, deliveries: int, collisions: int) -> None:
        room = self.shape[1] - 2 * self.hud_pad
        tiles = len(self.layout.dirty_cells)
        done, short = ("CLEANED", "K") if tiles else ("DELIVERED", "D")
        count = f"{deliveries}/{tiles}" if tiles else f"{deliveries}"  # tiles cleaned of the map's
        mask = text_mask(f"STEP {step}  {done} {count}  COLLISIONS {collisions}", self.text_scale)
        if mask.shape[1] > room:  # narrow frames get the short form, then clip
            mask = text_mask(f"T {step} {short} {count} C {collisions}", self.text_scale)[:, :room]
        y, x = self.hud_pad, self.hud_pad
        frame[y : y + mask.shape[0], x : x + mask.shape[1]][mask] = HUD_TEXT

    # ----- things made once -----
    def _background(self) -> np.ndarray:
        c, grid = self.cell, self.layout.grid
        palette = np.zeros((max(CELL_COLOURS) + 1, 3), dtype=np.uint8)
        for kind, colour in CELL_COLOURS.items():
            palette[kind] = colour
        cells = palette[grid].repeat(c, axis=0).repeat(c, axis=1)
        cells[::c, :] = GRID_LINE
        cells[:, ::c] = GRID_LINE
        # a dark P / D letter in the top-left corner of pickup and drop cells, beside any robot
        at = max(1, c // 20) + 2
        for kind, letter in ((PICKUP, "P"), (DROP, "D")):
            ink = (np.array(CELL_COLOURS[kind]) * 0.55).astype(np.uint8)
            glyph = text_mask(letter, max(1, c // 40))
            if c < 3 * glyph.shape[0]:
                continue  # too small to leave room for the robot
            for r, col in np.argwhere(grid == kind):
                y, x = r * c + at, col * c + at
                cells[y : y + glyph.shape[0], x : x + glyph.shape[1]][glyph] = ink
        hud = np.empty((self.hud_height, cells.shape[1], 3), dtype=np.uint8)
        hud[:] = HUD_BACK
        return np.concatenate([hud, cells], axis=0)

    def _colours(self) -> np.ndarray:
        """(K, 3) uint8: every colour `draw` can paint, the background's and each mark's (robots, rings and lines
        in the robot colours, digits in black or white, packages, the counters' text); at most 256, so that a
        frame fits a palette."""
        marks = np.array([(0, 0, 0), (255, 255, 255), PACKAGE_FILL, PACKAGE_EDGE, HUD_TEXT, GRID_LINE,
                          CELL_COLOURS[FLOOR]], dtype=np.uint8)
        pixels = np.concatenate([self.background.reshape(-1, 3), ROBOT_COLOURS, marks])
        # unique over packed 24-bit numbers: np.unique(axis=0) made the 800-px fulfilment floor's renderer take
        # 1.7 s to start instead of 0.1 s
        packed = np.unique(pixels.astype(np.uint32) @ np.array([1 << 16, 1 << 8, 1], np.uint32))
        colours = np.stack([packed >> 16, (packed >> 8) & 255, packed & 255], axis=1).astype(np.uint8)
        assert len(colours) <= 256, f"{len(colours)} colours do not fit a palette"
        return colours

    def _sprites(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(n, c, c, 3) sprites and (n, c, c) masks of robots 0..n-1, stacked (made once, for the largest fleet
        drawn yet; a smaller one takes the first n)."""
        if self._stacked[0].shape[0] < n:
            pairs = [self._robot_sprite(i) for i in range(n)]
            self._stacked = (np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs]))
        return self._stacked[0][:n], self._stacked[1][:n]

    def _robot_sprite(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        if index not in self._robots:
            c, colour = self.cell, robot_colour(index)
            sprite = np.empty((c, c, 3), dtype=np.uint8)
            sprite[:] = colour
            mask = self._disc.copy()
            # the number sits just above the centre patch so that the patch keeps the robot colour
            digits = text_mask(str(index), max(1, c // 20))[:, :c] if c >= MIN_NUMBERED_CELL else np.zeros((0, 0), bool)
            h, w = digits.shape
            top = c // 2 - self.patch - 1 - h
            top = top if top >= 0 else (c - h) // 2
            left = (c - w) // 2
            ink = (0, 0, 0) if _luminance(colour) > 150 else (255, 255, 255)
            sprite[top : top + h, left : left + w][digits] = ink
            mask[top : top + h, left : left + w] |= digits
            self._robots[index] = (sprite, mask)
        return self._robots[index]

    def _package_sprite(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.cell
        end = c - self.inset
        start = max(end - max(2, c * 3 // 10), c // 2 + self.patch)  # stays clear of the centre patch
        sprite = np.zeros((c, c, 3), dtype=np.uint8)
        mask = np.zeros((c, c), dtype=bool)
        mask[start:end, start:end] = True
        sprite[start:end, start:end] = PACKAGE_EDGE
        if end - start >= 4:
            sprite[start + 1 : end - 1, start + 1 : end - 1] = PACKAGE_FILL
        return sprite, mask

    # ----- input checks -----
    def _check_cells(self, value, name: str, n: int | None = None) -> np.ndarray:
        rc = np.asarray(value)
        wanted = "(N, 2)" if n is None else f"({n}, 2)"
        if rc.ndim != 2 or rc.shape[1] != 2 or (n is not None and len(rc) != n) or not np.issubdtype(rc.dtype, np.integer):
            raise ValueError(f"{name}: expected an int array of shape {wanted} of (row, col), got {rc.dtype} {rc.shape}")
        h, w = self.layout.height, self.layout.width
        off = (rc[:, 0] < 0) | (rc[:, 0] >= h) | (rc[:, 1] < 0) | (rc[:, 1] >= w)
        if off.any():
            i = int(np.flatnonzero(off)[0])
            raise ValueError(f"{name}: robot {i} at {tuple(map(int, rc[i]))} is off the {h}x{w} grid")
        return rc


def _check_flags(value, n: int) -> np.ndarray:
    flags = np.asarray(value)
    if flags.shape != (n,) or not (flags.dtype == bool or np.issubdtype(flags.dtype, np.integer)):
        raise ValueError(f"carrying: expected a bool array of shape ({n},), got {flags.dtype} {flags.shape}")
    return flags.astype(bool)


def _check_count(value, name: str) -> int:
    return int(round(check_number(name, value, 0)))


def _disc_mask(size: int, radius: float) -> np.ndarray:
    centres = np.arange(size) + 0.5 - size / 2
    return centres[:, None] ** 2 + centres[None, :] ** 2 <= radius**2


def _ring_mask(size: int, thickness: int) -> np.ndarray:
    # an outlined square one pixel inside the cell, clear of the grid line
    mask = np.zeros((size, size), dtype=bool)
    mask[1 : size - 1, 1 : size - 1] = True
    mask[1 + thickness : size - 1 - thickness, 1 + thickness : size - 1 - thickness] = False
    return mask


def _luminance(colour) -> float:
    r, g, b = (float(v) for v in colour)
    return 0.299 * r + 0.587 * g + 0.114 * b


def legend() -> list[dict]:
    """A key to the frames: each mark ("pickup", "drop", "shelf", "robot", "goal", "line", "package"), its colour
    (and "edge" colour, "letter"), and what it means, for a legend drawn beside the picture."""
    return [
        {"mark": "pickup", "colour": CELL_COLOURS[PICKUP], "letter": "P", "text": "pickup cell: packages wait here"},
        {"mark": "drop", "colour": CELL_COLOURS[DROP], "letter": "D", "text": "drop cell: deliver here"},
        {"mark": "shelf", "colour": CELL_COLOURS[SHELF], "text": "shelf (no way through)"},
        {"mark": "robot", "colour": ROBOT_COLOURS[0], "text": "robot, with its number"},
        {"mark": "goal", "colour": ROBOT_COLOURS[1], "text": "outlined square in a robot's colour: its goal"},
        {"mark": "line", "colour": ROBOT_COLOURS[1], "text": "thin line: from the robot to its goal"},
        {"mark": "package", "colour": PACKAGE_FILL, "edge": PACKAGE_EDGE, "text": "small box on a robot: it carries "
         "its package (its goal is then a drop cell)"},
    ]


_RENDERERS: "weakref.WeakKeyDictionary[Layout, Renderer]" = weakref.WeakKeyDictionary()


def renderer_for(layout: Layout) -> Renderer:
    """The default Renderer of a layout, made once and cached."""
    renderer = _RENDERERS.get(layout)
    if renderer is None:
        renderer = _RENDERERS[layout] = Renderer(layout)
    return renderer


def render_env(engine, env: int = 0, renderer: Renderer | None = None, paletted: bool = False):
    """One frame of env `env` of an Engine (a default Renderer per layout is made once and cached): an (H, W, 3)
    uint8 array, or with `paletted` the same picture as a Pillow palette image (`Renderer.paletted`)."""
    check_int("env", env, 0, engine.n_envs - 1)
    layout = engine.env_layout(env)
    if renderer is None:
        renderer = renderer_for(layout)
    elif not np.array_equal(renderer.layout.grid, layout.grid):
        raise ValueError(f"renderer: made for layout {renderer.layout.name!r}, but the engine runs {layout.name!r}")
    stats = engine.episode
    tiles = len(layout.dirty_cells) > 0 and engine.task.ends_itself  # a task of tiles: show the cleaned ones
    clean_cells = np.setdiff1d(layout.dirty_cells, engine.dirty_cells(env)) if tiles else None
    frame = renderer.draw(
        engine.positions[env], engine.goals[env], engine.carrying[env],
        step=int(engine.t[env]), deliveries=stats[engine.task.score][env],
        collisions=stats["collisions"][env], clean_cells=clean_cells,
    )
    return renderer.paletted(frame) if paletted else frame


def frames_to_gif(frames, fps: float, path: "str | os.PathLike | None" = None) -> str:
    """Write frames (each H x W x 3 uint8) as a forever-looping GIF to `path` or a temp file; return the path.

    Frames may come from a generator: each is turned into a one-byte-per-pixel palette image as it
    arrives (what the GIF writer would do anyway), so a 500-step GIF holds a third of the RGB frames'
    memory. Pillow merges consecutive identical frames into one longer frame, so playback time is kept."""
    check_number("fps", fps, 0, low_open=True)
    from PIL import Image  # only here: the world itself needs numpy only

    images, shape = [], None
    for i, frame in enumerate(frames):
        f = np.asarray(frame)
        shape = f.shape if shape is None else shape
        if f.ndim != 3 or f.shape[2] != 3 or f.dtype != np.uint8 or f.shape != shape:
            raise ValueError(f"frames: frame {i} is {f.dtype} {f.shape}; expected uint8 (H, W, 3) like frame 0 {shape}")
        images.append(Image.fromarray(f).convert("P", palette=Image.Palette.ADAPTIVE))
    if not images:
        raise ValueError("frames: need at least one frame, got none")
    if path is None:
        fd, path = tempfile.mkstemp(prefix="warehouse-", suffix=".gif")
        os.close(fd)
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:],
                   duration=gif_delays(len(images), fps), loop=0)
    return os.fspath(path)


def gif_delays(n_frames: int, fps: float) -> list[int]:
    """Each frame's delay in ms. GIF delays are whole hundredths of a second (Pillow drops the rest: 33 ms would be
    30, a 30 fps GIF 10% fast), so each frame gets its share of the running total rounded to 10 ms and the GIF
    lasts n_frames / fps; at least 20 ms a frame, as viewers slow shorter delays to 100 ms."""
    step = max(20.0, 1000 / float(fps))
    ends = np.round(np.arange(1, n_frames + 1) * step / 10).astype(np.int64) * 10
    return np.diff(ends, prepend=0).tolist()
