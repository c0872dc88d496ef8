"""Cleaning maps and map pools: seeded random maps with exact wall and dirt counts, every free
cell reachable, argument checks, `clean-...` specs, `_is_simple`, lazily built per-episode map
pools, and each env's robots moving, cleaning and starting on that env's own map."""
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from warehouse.engine import Engine, WorldConfig
from warehouse.layouts import DIRTY, FLOOR, SHELF, Layout, _is_simple, cleaning_map, get_layout
from warehouse.maps import MapPool


def connected(grid) -> bool:
    """Reference BFS: are all non-shelf cells one 4-connected region?"""
    free = {tuple(cell) for cell in np.argwhere(grid != SHELF)}
    if not free:
        return True
    start = next(iter(free))
    seen, queue = {start}, deque([start])
    while queue:
        r, c = queue.popleft()
        for n in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if n in free and n not in seen:
                seen.add(n)
                queue.append(n)
    return seen == free


def counts(layout):
    return int((layout.grid == SHELF).sum()), int((layout.grid == DIRTY).sum())


# ----- cleaning_map -----
def test_cleaning_maps_are_seeded():
    for seed in (0, 1, 2):
        assert np.array_equal(cleaning_map(seed=seed).grid, cleaning_map(seed=seed).grid)
    grids = {cleaning_map(20, 20, seed=seed).grid.tobytes() for seed in range(4)}
    assert len(grids) == 4


@pytest.mark.parametrize("shape, walls, dirty, expected_walls", [
    ((12, 12), None, 72, 36),  # a quarter of the area by default
    ((20, 20), None, 72, 100),
    ((12, 12), 60, 72, 60),
    ((9, 15), 30, 100, 30),  # tall odd shape; 135 - 30 = 105 free cells, 100 dirty
])
@pytest.mark.parametrize("seed", range(4))
def test_cleaning_maps_have_the_asked_counts_and_one_connected_floor(shape, walls, dirty, expected_walls, seed):
    layout = cleaning_map(*shape, walls=walls, dirty=dirty, seed=seed)
    assert layout.grid.shape == shape
    assert counts(layout) == (expected_walls, dirty)
    assert (layout.grid == FLOOR).any()  # a clean cell for a robot to start on
    assert connected(layout.grid)  # so every dirty tile can be reached from every start
    assert np.array_equal(get_layout(layout.name).grid, layout.grid)  # the name is a spec for it


def test_paper12_is_the_fixed_12x12_map_of_36_walls_and_72_tiles_without_a_border():
    paper = get_layout("paper12")
    assert paper.name == "paper12" and paper.grid.shape == (12, 12)
    assert counts(paper) == (36, 72) and connected(paper.grid)
    border = np.concatenate([paper.grid[0], paper.grid[-1], paper.grid[:, 0], paper.grid[:, -1]])
    assert (border != SHELF).any()
    assert get_layout("paper12") is paper
    assert np.array_equal(cleaning_map(12, 12, walls=36, dirty=72, seed=12).grid, paper.grid)


@pytest.mark.parametrize("kwargs, name", [
    ({"walls": 73}, "walls"),  # over half of 144
    ({"walls": -1}, "walls"),
    ({"walls": 3.5}, "walls"),
    ({"walls": True}, "walls"),
    ({"dirty": 108}, "dirty"),  # 144 - 36 walls = 108 free: one must stay clean
    ({"dirty": 0}, "dirty"),
    ({"dirty": "72"}, "dirty"),
    ({"height": 2}, "height"),
    ({"width": 2.5}, "width"),
    ({"height": 300}, "height"),
])
def test_bad_cleaning_map_arguments_raise_naming_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        cleaning_map(**kwargs)


def test_the_largest_dirt_count_leaves_exactly_one_clean_cell():
    assert int((cleaning_map(walls=36, dirty=107).grid == FLOOR).sum()) == 1


def test_clean_specs_parse():
    layout = get_layout("clean-20x20-s3")
    assert layout.grid.shape == (20, 20) and counts(layout) == (100, 72)
    assert np.array_equal(layout.grid, cleaning_map(20, 20, seed=3).grid)
    assert counts(get_layout("clean-12x12-w10-d20-s5")) == (10, 20)
    assert np.array_equal(get_layout("clean").grid, cleaning_map().grid)
    with pytest.raises(ValueError, match="height"):
        get_layout("clean-2x9")


# ----- _is_simple: walling a simple cell never cuts the floor -----
def test_is_simple_on_hand_made_cases():
    corridor = np.array([[1, 1, 1], [0, 0, 0], [1, 1, 1]], dtype=np.int8)
    assert not _is_simple(corridor, 1, 1)  # the middle of a corridor
    assert _is_simple(corridor, 1, 0)  # its dead end
    room = np.zeros((3, 3), dtype=np.int8)
    assert _is_simple(room, 1, 1) and _is_simple(room, 0, 0)
    diagonal = np.array([[0, 1, 1], [1, 0, 1], [1, 1, 0]], dtype=np.int8)  # not connected anyway
    assert not _is_simple(diagonal, 1, 1)
    bridge = np.array([[0, 1, 0], [0, 0, 0], [0, 1, 0]], dtype=np.int8)
    assert not _is_simple(bridge, 1, 1)  # the only link between the left and right columns
    assert _is_simple(bridge, 0, 0)


@settings(max_examples=300, deadline=None)
@given(st.integers(2, 6), st.integers(2, 6), st.data())
def test_walling_any_simple_cell_keeps_the_floor_connected(h, w, data):
    cells = data.draw(st.lists(st.booleans(), min_size=h * w, max_size=h * w))
    grid = np.where(np.array(cells).reshape(h, w), SHELF, FLOOR).astype(np.int8)
    if not connected(grid):
        return
    for r, c in np.argwhere(grid != SHELF):
        if _is_simple(grid, r, c):
            walled = grid.copy()
            walled[r, c] = SHELF
            assert connected(walled), (grid, r, c)


# ----- map pools -----
def test_map_pool_builds_maps_lazily_and_by_seed():
    template = get_layout("paper12")
    pool = MapPool(template, size=50, seed=0)
    assert not pool.built.any()
    layout = pool.layout(7)
    assert pool.built.tolist() == [k == 7 for k in range(50)]
    assert layout.grid.shape == (12, 12) and counts(layout) == (36, 72) and connected(layout.grid)
    assert np.array_equal(MapPool(template, size=50, seed=0).layout(7).grid, layout.grid)
    assert not np.array_equal(MapPool(template, size=50, seed=1).layout(7).grid, layout.grid)
    assert not np.array_equal(pool.layout(8).grid, layout.grid)


def pool_engine(seed, map_pool=30, n_envs=4, layout="paper12", n_robots=2):
    config = WorldConfig(n_robots=n_robots, layout=layout, task="cleaning", max_steps=None, map_pool=map_pool)
    return Engine(config, n_envs=n_envs, seed=seed)


def grids(engine):
    return [engine.env_layout(e).grid.tobytes() for e in range(engine.n_envs)]


def test_map_pool_draws_different_maps_the_same_for_the_same_seed():
    a, b, c = pool_engine(0), pool_engine(0), pool_engine(1)
    assert 1 <= a.maps.built.sum() <= 4  # only the maps the first episodes drew
    seen_a, seen_b, seen_c = [], [], []
    for episode in range(5):
        for engine, seen in ((a, seen_a), (b, seen_b), (c, seen_c)):
            if episode:
                engine.reset()
            seen += grids(engine)
            for e in range(engine.n_envs):  # each env's task uses that env's map's tiles
                assert sorted(engine.dirty_cells(e).tolist()) == engine.env_layout(e).dirty_cells.tolist()
    assert seen_a == seen_b and seen_a != seen_c
    assert len(set(seen_a)) >= 8  # 20 draws from 30 maps
    assert a.maps.built.sum() == len(set(seen_a)) < 30
    assert all(counts(a.maps.layout(k)) == (36, 72) for k in np.flatnonzero(a.maps.built))


def test_map_pool_20x20_maps_keep_the_template_counts():
    engine = pool_engine(3, map_pool=10, n_envs=2, layout="clean-20x20")
    assert engine.task.lives.tolist() == [800, 800]  # (1.5 + 0.5) * 400
    assert all(counts(engine.env_layout(e)) == (100, 72) for e in range(2))


@pytest.mark.parametrize("config", [
    {"task": "cleaning", "layout": "classic"},
    {"task": "delivery", "layout": "classic"},
])
def test_map_pool_on_a_delivery_layout_is_refused(config):
    with pytest.raises(ValueError, match="map_pool.*cleaning layout"):
        Engine(WorldConfig(map_pool=4, **config), n_envs=1)


def test_map_pool_is_refused_for_the_delivery_task_even_on_a_map_with_dirt():
    # pool maps have no pickup or drop cells: delivery goals would lie on another map's shelves
    mixed = Layout.from_text("P....\n.....\n..*..\n....D")
    with pytest.raises(ValueError, match="map_pool"):
        Engine(WorldConfig(n_robots=2, layout=mixed, task="delivery", map_pool=4), n_envs=2)
    with pytest.raises(ValueError, match="map_pool"):
        MapPool(get_layout("paper12"), size=2.5)


def test_robots_move_clean_and_start_on_their_own_envs_map():
    engine = pool_engine(5, map_pool=16, n_envs=6, n_robots=4)
    rng = np.random.default_rng(0)
    restarts = 0

    def check_start(e):
        layout = engine.env_layout(e)
        assert not set(engine.cells[e].tolist()) & set(layout.dirty_cells.tolist())
        assert len(engine.dirty_cells(e)) == 72 and engine.task.lives[e] == 432  # (1.5 + 3 * 0.5) * 144

    for e in range(engine.n_envs):
        check_start(e)
    # set_positions checks shelves on each env's own map, not on the template
    own, template = engine.env_layout(1).grid.ravel(), engine.layout.grid.ravel()
    placed = engine.positions.copy()
    placed[1] = np.stack(np.divmod(np.flatnonzero((template == SHELF) & (own == FLOOR))[:4], 12), axis=-1)
    engine.set_positions(placed)  # shelves of the template, floor of env 1's map
    placed[1, 0] = divmod(int(np.flatnonzero((own == SHELF) & (template != SHELF))[0]), 12)
    with pytest.raises(ValueError, match="shelf"):
        engine.set_positions(placed)
    for _ in range(400):
        dirty_before = [set(engine.dirty_cells(e).tolist()) for e in range(engine.n_envs)]
        result = engine.step(rng.integers(5, size=(6, 4)))
        for e in range(engine.n_envs):
            layout = engine.env_layout(e)
            cells = engine.cells[e].tolist()
            assert all(layout.grid.ravel()[cell] != SHELF for cell in cells)
            assert len(set(cells)) == 4
            if result.terminated[e] or result.truncated[e]:
                restarts += 1
                check_start(e)
                continue
            assert result.cleaned[e].tolist() == [cell in dirty_before[e] for cell in cells]
            paid = result.rewards[e][~result.cleaned[e]]
            assert (paid == -0.5).all()
    assert restarts >= 6  # random walkers run out of lives: new maps were drawn and checked
