"""Tests of the numpy raster renderer and GIF export."""

import numpy as np
import pytest
from PIL import Image

from warehouse.engine import Engine, WorldConfig
from warehouse.layouts import DROP, FLOOR, PICKUP, SHELF, get_layout
from warehouse.render import (
    CELL_COLOURS,
    HUD_BACK,
    HUD_TEXT,
    MAX_GOAL_MARKS,
    ROBOT_COLOURS,
    Renderer,
    frames_to_gif,
    render_env,
    robot_colour,
    text_mask,
)

# Hand-placed robots on free cells of `classic` (row, col), goals elsewhere.
POS = np.array([[5, 2], [5, 5], [6, 8], [9, 4]])
GOALS = np.array([[1, 1], [1, 9], [10, 1], [10, 10]])
CARRY = np.zeros(4, dtype=bool)


@pytest.fixture(scope="module")
def renderer():
    return Renderer(get_layout("classic"), width=480)


def patch(frame, box):
    y0, y1, x0, x1 = box
    return frame[y0:y1, x0:x1].reshape(-1, 3)


def all_colour(frame, box, colour):
    return bool((patch(frame, box) == np.asarray(colour, dtype=np.uint8)).all())


def cell_pixels(frame, renderer, rc):
    y0, y1, x0, x1 = renderer.cell_box(*rc)
    return frame[y0:y1, x0:x1]


def test_frame_shape_and_dtype(renderer):
    frame = renderer.draw(POS, GOALS, CARRY)
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape == renderer.shape
    assert renderer.cell == 40 and frame.shape[1] == 480
    assert frame.shape[0] == renderer.hud_height + 12 * 40


def test_width_scales_the_frame():
    small, big = Renderer("classic", 240), Renderer("classic", 480)
    a, b = small.draw(POS, GOALS, CARRY), big.draw(POS, GOALS, CARRY)
    assert a.shape[1] == 240 and b.shape[1] == 480
    assert abs(b.shape[0] / a.shape[0] - 2) < 0.15
    assert Renderer("classic", 10).cell == 8  # never below 8 px per cell


def test_robot_colours_are_distinct():
    assert len(ROBOT_COLOURS) >= 8 and ROBOT_COLOURS.dtype == np.uint8
    c = ROBOT_COLOURS.astype(int)
    dist = np.abs(c[:, None] - c[None, :]).sum(-1)
    assert dist[~np.eye(len(c), dtype=bool)].min() > 80
    backgrounds = np.array(list(CELL_COLOURS.values()), dtype=int)
    assert np.abs(c[:, None] - backgrounds[None]).sum(-1).min() > 80
    assert (robot_colour(len(ROBOT_COLOURS) + 1) == ROBOT_COLOURS[1]).all()


def test_each_robot_shows_its_colour_at_its_cell(renderer):
    frame = renderer.draw(POS, GOALS, CARRY)
    for i, rc in enumerate(POS):
        assert all_colour(frame, renderer.centre_box(*rc), ROBOT_COLOURS[i]), f"robot {i}"
    # an empty floor cell keeps the floor colour
    assert all_colour(frame, renderer.centre_box(6, 5), CELL_COLOURS[FLOOR])


def test_robot_colour_moves_with_the_robot(renderer):
    before = renderer.draw(POS, GOALS, CARRY)
    moved = POS.copy()
    moved[0] = (6, 2)
    after = renderer.draw(moved, GOALS, CARRY)
    assert all_colour(before, renderer.centre_box(5, 2), ROBOT_COLOURS[0])
    assert all_colour(after, renderer.centre_box(6, 2), ROBOT_COLOURS[0])
    assert all_colour(after, renderer.centre_box(5, 2), CELL_COLOURS[FLOOR])
    assert not all_colour(before, renderer.centre_box(6, 2), ROBOT_COLOURS[0])


def test_robots_carry_their_number(renderer):
    frame = renderer.draw(POS, GOALS, CARRY)
    c = renderer.cell
    # the upper half of the disc, above the centre patch, holds the digit's ink
    def digit_area(i):
        return cell_pixels(frame, renderer, POS[i])[c // 4 : c // 2 - renderer.patch, c // 2 - 4 : c // 2 + 4]
    ink = [~(digit_area(i) == ROBOT_COLOURS[i]).all(-1) for i in range(len(POS))]
    for i in range(len(POS)):
        assert ink[i].any() and not ink[i].all(), f"robot {i} has no number"
    assert not np.array_equal(ink[0], ink[1])  # '0' and '1' differ
    # two-digit numbers still fit the cell and leave the centre patch clear
    many = np.array([[r, col] for r in (5, 6) for col in range(1, 11)] + [[2, 3], [2, 4]])
    frame = renderer.draw(many, many, np.zeros(len(many), bool))
    assert all_colour(frame, renderer.centre_box(*many[11]), ROBOT_COLOURS[11 % len(ROBOT_COLOURS)])


def test_cell_kinds_have_distinct_colours(renderer):
    frame = renderer.draw(np.zeros((0, 2), int), np.zeros((0, 2), int), np.zeros(0, bool))
    samples = {SHELF: (0, 0), PICKUP: (1, 1), DROP: (10, 1), FLOOR: (5, 5)}
    grid = get_layout("classic").grid
    seen = []
    for kind, rc in samples.items():
        assert grid[rc] == kind
        assert all_colour(frame, renderer.centre_box(*rc), CELL_COLOURS[kind])
        seen.append(tuple(patch(frame, renderer.centre_box(*rc))[0]))
    assert len(set(seen)) == 4
    # thin grid lines: the first pixel row of a floor cell differs from its middle
    y0, y1, x0, x1 = renderer.cell_box(5, 5)
    assert not (frame[y0, x0:x1] == CELL_COLOURS[FLOOR]).all()
    assert (frame[y0 + 5, x0 + 5 : x1 - 5] == CELL_COLOURS[FLOOR]).all()


def test_carried_package_changes_robot_cell(renderer):
    carry = CARRY.copy()
    carry[2] = True
    plain, loaded = renderer.draw(POS, GOALS, CARRY), renderer.draw(POS, GOALS, carry)
    assert not np.array_equal(cell_pixels(plain, renderer, POS[2]), cell_pixels(loaded, renderer, POS[2]))
    # only that robot's cell changes, and it keeps its colour at the centre
    diff = np.argwhere((plain != loaded).any(-1))
    y0, y1, x0, x1 = renderer.cell_box(*POS[2])
    assert ((diff[:, 0] >= y0) & (diff[:, 0] < y1) & (diff[:, 1] >= x0) & (diff[:, 1] < x1)).all()
    assert all_colour(loaded, renderer.centre_box(*POS[2]), ROBOT_COLOURS[2])


def test_goal_marker_at_goal_cell(renderer):
    frame = renderer.draw(POS, GOALS, CARRY)
    for i, goal in enumerate(GOALS):
        border = cell_pixels(frame, renderer, goal)[1:3, 5:-5].reshape(-1, 3)
        assert (border == ROBOT_COLOURS[i]).all(), f"goal of robot {i}"
    # moving the goal moves the marker
    goals = GOALS.copy()
    goals[1] = (1, 10)
    moved = renderer.draw(POS, goals, CARRY)
    assert (cell_pixels(moved, renderer, (1, 10))[1:3, 5:-5] == ROBOT_COLOURS[1]).all()
    assert not (cell_pixels(moved, renderer, (1, 9))[1:3, 5:-5] == ROBOT_COLOURS[1]).all()


def test_goal_line_runs_toward_goal():
    lines, bare = Renderer("classic", 480), Renderer("classic", 480, goal_lines=False)
    pos, goal = np.array([[5, 2]]), np.array([[5, 8]])
    a, b = lines.draw(pos, goal, [False]), bare.draw(pos, goal, [False])
    y0, _, x0, _ = lines.cell_box(5, 5)  # a floor cell between robot and goal
    row = a[y0 + lines.cell // 2, x0 : x0 + lines.cell]
    assert (row == ROBOT_COLOURS[0]).all()
    assert not (b[y0 + lines.cell // 2, x0 : x0 + lines.cell] == ROBOT_COLOURS[0]).any()


def test_hud_shows_the_counts(renderer):
    hud = slice(0, renderer.hud_height)
    a = renderer.draw(POS, GOALS, CARRY, step=5, deliveries=1, collisions=2)
    b = renderer.draw(POS, GOALS, CARRY, step=5, deliveries=7, collisions=2)
    c = renderer.draw(POS, GOALS, CARRY, step=6, deliveries=1, collisions=2)
    d = renderer.draw(POS, GOALS, CARRY, step=5, deliveries=1, collisions=3)
    assert not np.array_equal(a[hud], b[hud])
    assert not np.array_equal(a[hud], c[hud])
    assert not np.array_equal(a[hud], d[hud])
    assert np.array_equal(a[renderer.hud_height :], b[renderer.hud_height :])
    assert (a[hud] != HUD_BACK).any(-1).sum() > 50  # text is drawn


def test_narrow_hud_stays_in_frame():
    small = Renderer("classic", 96)
    frame = small.draw(POS, GOALS, CARRY, step=100, deliveries=99, collisions=999)
    assert frame.shape == small.shape


def test_text_mask():
    assert text_mask("10", 2).shape == (10, 14)
    assert not np.array_equal(text_mask("1"), text_mask("7"))
    with pytest.raises(ValueError, match="glyph"):
        text_mask("x?")


def test_render_env_matches_engine():
    engine = Engine(WorldConfig(n_robots=4, layout="classic"), n_envs=2, seed=0)
    engine.set_positions(np.stack([POS, POS[::-1]]))
    engine.set_goals(np.stack([GOALS, GOALS]), carrying=np.zeros((2, 4), bool))
    engine.step(np.zeros((2, 4), dtype=int))
    renderer = Renderer("classic", 480)
    frame = render_env(engine, env=1, renderer=renderer)
    expected = renderer.draw(POS[::-1], GOALS, CARRY, step=1, deliveries=0, collisions=0)
    assert np.array_equal(frame, expected)
    assert render_env(engine).shape == renderer.shape  # cached default renderer
    with pytest.raises(ValueError, match="env"):
        render_env(engine, env=2)
    with pytest.raises(ValueError, match="layout"):
        render_env(engine, renderer=Renderer("wide", 480))


def test_frames_to_gif_round_trip(tmp_path, renderer):
    frames = [renderer.draw(POS, GOALS, CARRY, step=t) for t in range(5)]
    path = frames_to_gif(frames, fps=10, path=tmp_path / "run.gif")
    with Image.open(path) as gif:
        assert gif.format == "GIF" and gif.n_frames == 5
        assert gif.info.get("loop") == 0 and gif.info.get("duration") == 100
        assert gif.size == (frames[0].shape[1], frames[0].shape[0])
        gif.seek(3)
        back = np.asarray(gif.convert("RGB"))
    assert np.array_equal(back, frames[3])  # few colours: the palette is exact
    temp = frames_to_gif(frames[:2], fps=4)
    with Image.open(temp) as gif:
        assert gif.n_frames == 2


@pytest.mark.parametrize("frames, fps, field", [([], 10, "frames"), (None, 0, "fps"), (None, -1, "fps"),
                                                  (None, float("nan"), "fps"), ("bad", 10, "frames")])
def test_frames_to_gif_rejects_bad_input(renderer, frames, fps, field):
    if frames is None:
        frames = [renderer.draw(POS, GOALS, CARRY)]
    elif frames == "bad":
        frames = [np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8)]
    with pytest.raises(ValueError, match=field):
        frames_to_gif(frames, fps)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(positions=POS[:, :1]), "positions"),
        (dict(positions=POS.astype(float)), "positions"),
        (dict(positions=np.array([[5, 2], [5, 5], [6, 8], [12, 4]])), "off the 12x12 grid"),
        (dict(positions=np.array([[5, 2], [5, 5], [6, 8], [9, -1]])), "off the 12x12 grid"),
        (dict(goals=GOALS[:3]), "goals"),
        (dict(goals=np.array([[1, 1], [1, 9], [10, 1], [10, 12]])), "goals"),
        (dict(carrying=np.zeros(3, bool)), "carrying"),
        (dict(step=-1), "step"),
        (dict(deliveries="three"), "deliveries"),
    ],
)
def test_bad_inputs_raise(renderer, kwargs, field):
    args = dict(positions=POS, goals=GOALS, carrying=CARRY)
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        renderer.draw(**args)


def test_bad_width_raises():
    for width in (0, -5, 2.5, "480"):
        with pytest.raises(ValueError, match="width"):
            Renderer("classic", width)


def test_a_gif_from_a_generator_is_the_gif_from_a_list(tmp_path):
    # the app streams frames into the GIF (a 500-step GIF once peaked at 514 MB as a list of RGB frames)
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, size=(24, 32, 3), dtype=np.uint8) for _ in range(5)]
    listed = frames_to_gif(frames, fps=10, path=tmp_path / "list.gif")
    streamed = frames_to_gif((f for f in frames), fps=10, path=tmp_path / "stream.gif")
    assert open(listed, "rb").read() == open(streamed, "rb").read()
    with pytest.raises(ValueError, match="frame 2 is"):
        frames_to_gif((f if i != 2 else f[:, :5] for i, f in enumerate(frames)), fps=10, path=tmp_path / "x.gif")


def drawn_one_robot_at_a_time(renderer, pos, goal, carry):
    """The literal reference: each robot's goal line, goal box, sprite and package, one robot at a time, with
    np.linspace for the line's points (the drawing as it was before it was done for all robots at once)."""
    frame = renderer.draw(np.zeros((0, 2), int), np.zeros((0, 2), int), np.zeros(0, bool))  # background, HUD
    half, marked = renderer.cell // 2, len(pos) <= MAX_GOAL_MARKS  # a bigger fleet's goal marks are left out
    for i in range(len(pos) if marked else 0):
        if renderer.goal_lines and (pos[i] != goal[i]).any():
            (ya, _, xa, _), (yb, _, xb, _) = renderer.cell_box(*pos[i]), renderer.cell_box(*goal[i])
            n = max(abs(yb - ya), abs(xb - xa)) + 1
            ys = np.rint(np.linspace(ya, yb, n)).astype(np.intp) + half
            xs = np.rint(np.linspace(xa, xb, n)).astype(np.intp) + half
            for k in range(renderer.line_width):
                frame[ys + k, xs] = robot_colour(i)
                frame[ys, xs + k] = robot_colour(i)
    for i in range(len(pos) if marked else 0):
        y0, y1, x0, x1 = renderer.cell_box(*goal[i])
        frame[y0:y1, x0:x1][renderer._ring] = robot_colour(i)
    for i in range(len(pos)):
        package = [(renderer._package, renderer._package_mask)] if carry[i] else []
        for sprite, mask in [renderer._robot_sprite(i)] + package:
            y0, y1, x0, x1 = renderer.cell_box(*pos[i])
            np.copyto(frame[y0:y1, x0:x1], sprite, where=mask[..., None])
    return frame


@pytest.mark.parametrize("n_robots, lines", [(3, True), (40, False), (200, False)])
def test_the_whole_fleet_drawn_at_once_is_the_fleet_drawn_one_robot_at_a_time(n_robots, lines):
    layout = get_layout("random-32x32-s2")
    renderer = Renderer(layout, width=640, goal_lines=lines)
    rng = np.random.default_rng(n_robots)
    free = layout.free_cells
    cells = free[rng.choice(len(free), n_robots, replace=False)]
    pos = np.stack(np.divmod(cells, layout.width), 1)
    if lines:  # lines that never cross: the order in which crossing lines are drawn is the one difference
        pos = np.array([[3, 2], [15, 4], [27, 3]])
        goal = np.array([[3, 20], [15, 28], [28, 25]])
    else:
        goal = np.stack(np.divmod(free[rng.choice(len(free), n_robots)], layout.width), 1)  # shared goals too
    carry = rng.random(n_robots) < 0.5
    expected = drawn_one_robot_at_a_time(renderer, pos, goal, carry)
    assert np.array_equal(renderer.draw(pos, goal, carry), expected)


def test_a_big_fleet_on_a_big_floor_is_drawn_as_dots_without_goal_marks():
    layout = get_layout("random-48x48-s0")
    renderer = Renderer(layout, width=480)  # 10 px cells: too small for a number
    pos, goal = (np.stack(np.divmod(layout.free_cells[part], layout.width), 1) for part in (slice(100), slice(100, 200)))
    frame = renderer.draw(pos, goal, np.zeros(100, bool))
    robot = cell_pixels(frame, renderer, pos[7])
    assert (robot == robot_colour(7)).all(axis=2).sum() == renderer._disc.sum()  # a plain dot: no digits in it
    empty = renderer.draw(np.zeros((0, 2), int), np.zeros((0, 2), int), np.zeros(0, bool))
    away = np.ones(layout.grid.shape, bool)
    away[pos[:, 0], pos[:, 1]] = False
    ys, xs = np.nonzero(away.repeat(renderer.cell, 0).repeat(renderer.cell, 1))
    assert np.array_equal(frame[renderer.hud_height + ys, xs], empty[renderer.hud_height + ys, xs])  # no lines, boxes


@pytest.mark.parametrize("layout, width", [("classic", 480), ("wide", 480), ("fulfilment-100x100", 480),
                                           ("fulfilment-100x100", 1000)])
def test_the_counters_grow_with_the_frame_so_a_big_floor_keeps_them_legible(layout, width):
    renderer = Renderer(layout, width=width)
    frame = renderer.draw(*([[0, 0]],) * 2, [False], step=123, deliveries=45, collisions=6)
    lit = np.argwhere((frame[: renderer.hud_height] == HUD_TEXT).all(axis=2))
    text_height = lit[:, 0].max() - lit[:, 0].min() + 1
    # 5 rows of the 3x5 font at text_scale: a 48th of the frame's width (an 800-pixel 100x100 frame: 15 pixels)
    assert text_height == 5 * renderer.text_scale >= frame.shape[1] // 48 - 4 and text_height >= 5
    assert lit[:, 1].max() < frame.shape[1]  # the long form fits: "STEP 123  DELIVERED 45  COLLISIONS 6"
    assert renderer.hud_height < frame.shape[0] // 10  # and the strip leaves the floor its room


@pytest.mark.parametrize("fps, n_frames", [(30, 30), (30, 101), (7, 15), (50, 40), (80, 40)])
def test_a_gif_lasts_its_frames_at_the_asked_rate_though_delays_are_hundredths(tmp_path, renderer, fps, n_frames):
    frames = [renderer.draw(POS, GOALS, CARRY, step=t) for t in range(n_frames)]  # each differs: none merged
    delays = []
    with Image.open(frames_to_gif(frames, fps=fps, path=tmp_path / "run.gif")) as gif:
        for i in range(gif.n_frames):
            gif.seek(i)
            delays.append(gif.info["duration"])
    assert len(delays) == n_frames and all(d % 10 == 0 and d >= 20 for d in delays)
    # within 5 ms of n / fps (rates over 50 fps are played at 50: viewers slow shorter delays)
    assert abs(sum(delays) - n_frames * 1000 / min(fps, 50)) <= 5
    assert max(delays) - min(delays) <= 10  # evenly spread, not one long frame at the end


def test_a_cleaning_frame_counts_the_tiles_cleaned_of_the_maps():
    paper12 = get_layout("paper12")
    robots = paper12.free_cells[:2]
    rows, cols = np.divmod(robots, paper12.width)
    where = np.stack([rows, cols], -1)
    renderer = Renderer(paper12)
    frame = renderer.draw(where, where, [False, False], step=3, deliveries=5)
    room = frame.shape[1] - 2 * renderer.hud_pad
    said = text_mask("STEP 3  CLEANED 5/72  COLLISIONS 0", renderer.text_scale)
    if said.shape[1] > room:
        said = text_mask("T 3 K 5/72 C 0", renderer.text_scale)[:, :room]
    y, x = renderer.hud_pad, renderer.hud_pad
    lit = (frame[y:y + said.shape[0], x:x + said.shape[1]] == HUD_TEXT).all(-1)
    assert (lit == said).all()


def paletted_scenes():
    """(renderer, frame) pairs that between them paint every kind of mark: goal lines and rings, numbered and
    plain robots of every colour, black and white digits, packages, pickup and drop letters, cleaned tiles."""
    classic = Renderer("classic", width=480)
    yield classic, classic.draw(POS, GOALS, [True, False, True, False], step=12, deliveries=3, collisions=1)
    wide = Renderer("random-32x32-s2", width=640)  # 20-px cells: numbered robots, all ten colours and beyond
    cells = wide.layout.free_cells[:24]
    where = np.stack(np.divmod(cells, wide.layout.width), 1)
    yield wide, wide.draw(where, where[::-1], np.arange(24) % 3 == 0, step=999, deliveries=77, collisions=55)
    floor = Renderer("fulfilment-100x100", width=800)  # 8-px cells, a fleet of dots
    cells = floor.layout.free_cells[::3][:1000]
    where = np.stack(np.divmod(cells, floor.layout.width), 1)
    yield floor, floor.draw(where, where, np.arange(1000) % 2 == 0, step=60, deliveries=1234, collisions=9)
    paper12 = Renderer("paper12")
    robots = np.stack(np.divmod(paper12.layout.free_cells[:2], paper12.layout.width), 1)
    yield paper12, paper12.draw(robots, robots, [False, False], step=3, deliveries=5,
                                clean_cells=paper12.layout.dirty_cells[:5])


def test_a_paletted_frame_is_the_frame_pixel_for_pixel():
    for renderer, frame in paletted_scenes():
        image = renderer.paletted(frame)
        assert image.mode == "P" and len(renderer.colours) <= 256
        assert np.array_equal(np.asarray(image.convert("RGB")), frame), renderer.layout.name
        packed = frame.reshape(-1, 3).astype(np.uint32) @ np.array([1 << 16, 1 << 8, 1], np.uint32)
        listed = renderer.colours.astype(np.uint32) @ np.array([1 << 16, 1 << 8, 1], np.uint32)
        assert np.isin(np.unique(packed), listed).all()  # every painted colour is listed


def test_render_env_paletted_is_render_env():
    engine = Engine(WorldConfig(n_robots=6, layout="classic"), n_envs=1, seed=3)
    for _ in range(5):
        engine.step(engine.rng.integers(0, 5, size=(1, 6)))
    image = render_env(engine, paletted=True)
    assert image.mode == "P" and np.array_equal(np.asarray(image.convert("RGB")), render_env(engine))


def test_a_frame_of_another_renderer_is_refused(renderer):
    with pytest.raises(ValueError, match="frame: .*expected uint8"):
        renderer.paletted(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="frame: float"):
        renderer.paletted(np.zeros(renderer.shape))
