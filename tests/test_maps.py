"""warehouse/maps.py: a pool of same-shaped maps stacked as flat tables, built the first time an episode draws them
(other tests, through the engine: test_cleaning_maps.py)."""
import numpy as np
import pytest

from warehouse.layouts import SHELF, get_layout
from warehouse.maps import FAR, MAX_MAP_POOL, MAX_POOL_BYTES, MapPool
from warehouse.paths import N_ACTIONS, distance_matrix, move_table

PAPER = get_layout("paper12")


def test_a_fixed_map_is_a_pool_of_one_built_at_once():
    layout = get_layout("classic")
    pool = MapPool(layout)
    assert (pool.size, pool.random, pool.built.tolist()) == (1, False, [True])
    assert pool.layout(0) is layout
    assert pool.draw(np.random.default_rng(0), 3).tolist() == [0, 0, 0]
    assert np.array_equal(pool.move_target, move_table(layout).ravel())
    assert np.array_equal(pool.shelf, layout.grid.ravel() == SHELF)
    assert np.array_equal(pool.spawn_cells[0], layout.free_cells)  # delivery robots start on any free cell
    assert pool.n_tiles == 0 and pool.tile_distance.shape == (layout.n_cells, 0)


def test_a_bump_is_a_move_that_stays_put_but_staying_is_no_bump():
    pool = MapPool(get_layout("classic"))
    table = move_table(get_layout("classic"))
    bumps = pool.move_bumps.reshape(-1, N_ACTIONS)
    assert not bumps[:, 0].any()
    assert np.array_equal(bumps[:, 1:], table[:, 1:] == np.arange(len(table))[:, None])
    corner = 1 * 12 + 1  # (1, 1) of classic: the border up and left, a shelf below ("##...."), floor right
    assert bumps[corner].tolist() == [False, True, True, True, False]


def test_a_cleaning_map_knows_its_tiles_and_each_cells_distance_to_each_tile():
    pool = MapPool(PAPER)
    tiles = PAPER.dirty_cells
    assert np.array_equal(pool.tile_cells[0], tiles)
    dist = distance_matrix(PAPER)
    expected = np.minimum(dist[tiles].T, FAR)  # (cells, tiles); shelves: FAR
    assert pool.tile_distance.dtype == np.int16 and np.array_equal(pool.tile_distance, expected)
    # robots start on clean floor only
    spawn = pool.spawn_cells[0]
    assert not np.isin(spawn, tiles).any() and (PAPER.grid.ravel()[spawn] != SHELF).all()
    assert len(spawn) == len(PAPER.free_cells) - len(tiles)


def test_a_random_pool_builds_only_the_maps_drawn_each_shaped_like_the_template():
    pool = MapPool(PAPER, size=50, seed=3)
    assert pool.random and pool.size == 50 and not pool.built.any()
    maps = pool.draw(np.random.default_rng(0), 4)
    assert ((0 <= maps) & (maps < 50)).all()
    assert np.array_equal(np.flatnonzero(pool.built), np.unique(maps))
    for k in np.unique(maps):
        layout = pool.layouts[k]
        assert layout.grid.shape == PAPER.grid.shape
        assert (layout.grid == SHELF).sum() == (PAPER.grid == SHELF).sum()
        assert len(layout.dirty_cells) == len(PAPER.dirty_cells)
        rows = slice(k * PAPER.n_cells * N_ACTIONS, (k + 1) * PAPER.n_cells * N_ACTIONS)
        assert np.array_equal(pool.move_target[rows], move_table(layout).ravel())  # each map in its own rows
        assert np.array_equal(pool.tile_cells[k], layout.dirty_cells)
    unbuilt = int(np.flatnonzero(~pool.built)[0])
    assert pool.layout(unbuilt) is pool.layouts[unbuilt] and pool.built[unbuilt]  # made when asked for


def test_a_pools_maps_differ_from_each_other_and_come_again_with_the_same_seed():
    one, again, other = MapPool(PAPER, 5, seed=1), MapPool(PAPER, 5, seed=1), MapPool(PAPER, 5, seed=2)
    grids = [one.layout(k).grid for k in range(5)]
    assert len({g.tobytes() for g in grids}) == 5
    assert all(np.array_equal(one.layout(k).grid, again.layout(k).grid) for k in range(5))
    assert not np.array_equal(one.layout(0).grid, other.layout(0).grid)


def test_a_pool_needs_a_cleaning_layout():
    with pytest.raises(ValueError, match="map_pool draws random cleaning maps: it needs a cleaning layout"):
        MapPool(get_layout("classic"), 2)


def test_a_pool_is_capped_by_count_and_by_the_memory_its_tables_take():
    with pytest.raises(ValueError, match="map_pool"):
        MapPool(PAPER, MAX_MAP_POOL + 1)
    cells, tiles = PAPER.n_cells, len(PAPER.dirty_cells)
    per_map = cells * (2 * tiles + 9 * N_ACTIONS + 1)  # int16 distances, int64 targets + bool bumps, bool shelf
    most = MAX_POOL_BYTES // per_map
    with pytest.raises(ValueError, match=f"map_pool must be at most {most:,} for 12x12 maps with 72 dirty tiles"):
        MapPool(PAPER, most + 1)
    pool = MapPool(PAPER, 7)  # the tables it sets aside are what the cap counts
    tables = pool.move_target.nbytes + pool.move_bumps.nbytes + pool.shelf.nbytes + pool.tile_distance.nbytes
    assert tables == 7 * per_map


def test_a_negative_or_fractional_pool_size_is_refused():
    for size in (-1, 2.5):
        with pytest.raises(ValueError, match="map_pool"):
            MapPool(PAPER, size)
