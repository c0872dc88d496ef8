"""Layouts and BFS distances: parsing, presets, random maps, validation errors."""
import numpy as np
import pytest

from warehouse.layouts import DROP, PICKUP, SHELF, Layout, get_layout, random_layout
from warehouse.paths import UNREACHABLE, distance_matrix, move_table


def test_classic_matches_the_architecture_map():
    classic = get_layout("classic")
    assert classic.grid.shape == (12, 12)
    assert classic.to_text().splitlines()[1] == "#PP......PP#"
    assert len(classic.pickup_cells) == 4 and len(classic.drop_cells) == 4
    assert len(classic.free_cells) == 80


def test_wide_is_20x20_with_pickups_on_top_and_drops_at_bottom():
    wide = get_layout("wide")
    assert wide.grid.shape == (20, 20)
    pickup_rows = np.unique(wide.pickup_cells // wide.width)
    drop_rows = np.unique(wide.drop_cells // wide.width)
    assert pickup_rows.tolist() == [1] and drop_rows.tolist() == [18]
    assert (wide.grid == SHELF).sum() > 100  # rows of shelves, not an empty room


@pytest.mark.parametrize("seed", range(5))
def test_random_maps_are_seeded_connected_and_have_the_wall_count(seed):
    a, b = random_layout(16, 20, walls=40, seed=seed), random_layout(16, 20, walls=40, seed=seed)
    assert np.array_equal(a.grid, b.grid)
    inner = a.grid[1:-1, 1:-1]
    assert (inner == SHELF).sum() == 40
    assert (a.grid == PICKUP).any() and (a.grid == DROP).any()
    dist = distance_matrix(a)
    free = a.free_cells
    assert (dist[np.ix_(free, free)] < UNREACHABLE).all()


def test_random_seeds_differ_and_names_parse():
    assert not np.array_equal(random_layout(seed=1).grid, random_layout(seed=2).grid)
    assert get_layout("random-32x32-s7").grid.shape == (32, 32)
    assert np.array_equal(get_layout("random-s3").grid, random_layout(12, 12, seed=3).grid)


@pytest.mark.parametrize(
    "text, message",
    [
        ("#####\n#...#\n#.D.#\n#####", "no pickup"),
        ("#####\n#P..#\n#...#\n#####", "no drop"),
        ("#####\n#P.#\n#..D#\n#####", "ragged"),
        ("#####\n#PxD#\n#####", "unknown characters"),
        ("#######\n#P.#..#\n#..#.D#\n#######", "cannot be reached"),
        ("", "empty"),
    ],
)
def test_bad_maps_raise_naming_the_problem(text, message):
    with pytest.raises(ValueError, match=message):
        Layout.from_text(text)


def test_bad_names_and_too_many_robots():
    with pytest.raises(ValueError, match="unknown layout"):
        get_layout("castle")
    with pytest.raises(ValueError, match="do not fit"):
        get_layout("classic").check_robot_count(81)
    with pytest.raises(ValueError, match="walls"):
        random_layout(12, 12, walls=1000)


def test_bfs_distances_go_round_shelves():
    layout = Layout.from_text("#####\n#P..#\n###.#\n#D..#\n#####")
    dist = distance_matrix(layout)
    cell = lambda r, c: r * layout.width + c  # noqa: E731
    assert dist[cell(1, 1), cell(3, 1)] == 6  # round the shelf row, not 2 straight down
    assert dist[cell(3, 1), cell(1, 1)] == 6
    assert dist[cell(1, 1), cell(2, 1)] == UNREACHABLE  # a shelf
    assert dist[cell(1, 3), cell(1, 3)] == 0


def test_move_table_stays_put_when_blocked():
    layout = get_layout("classic")
    table = move_table(layout)
    corner = 1 * 12 + 1  # (1, 1): walls above, below and to the left
    assert table[corner].tolist() == [corner, corner, corner, corner, corner + 1]


@pytest.mark.parametrize("name, message", [
    ("random-300x300", r"random layout: at most 16,384 cells \(e.g. 128x128\), got 300x300"),
    ("random-100000x100000-s1", "at most 16,384 cells"),
    ("clean-65x65", r"cleaning map: at most 4,096 cells \(e.g. 64x64\), got 65x65"),
])
def test_huge_maps_are_refused_before_anything_is_built(name, message):
    with pytest.raises(ValueError, match=message):
        get_layout(name)


@pytest.mark.parametrize("layout, task, message", [
    ("classic", "delivery", "layout 'classic': 81 robots do not fit on its 80 free cells"),
    ("paper12", "cleaning", "layout 'paper12': 37 robots do not fit on its 36 clean cells (a robot never starts on a "
                            "dirty tile)"),  # 108 free cells, 72 of them dirty
])
def test_one_robot_count_rule_refuses_alike_in_the_engine_the_trainer_the_cli_and_the_app(layout, task, message):
    from agents.experiments.train import flag_message
    from agents.learners.trainer import TrainConfig
    from appkit.inputs import robots_fit
    from warehouse.engine import Engine, WorldConfig

    n = 81 if layout == "classic" else 37
    steps = None if task == "cleaning" else 100
    refusals = {"layout": lambda: get_layout(layout).check_robot_count(n),
                "engine": lambda: Engine(WorldConfig(n_robots=n, layout=layout, task=task, max_steps=steps), n_envs=1),
                "trainer": lambda: TrainConfig(n_robots=n, layout=layout, task=task, max_steps=steps).validate(),
                "app": lambda: robots_fit(n, layout)}
    said = {}
    for who, refuse in refusals.items():
        with pytest.raises(Exception) as err:
            refuse()
        said[who] = getattr(err.value, "message", str(err.value))  # a Refusal (gr.Error) keeps its text there
        assert getattr(err.value, "field", "n_robots") == "n_robots"
    assert said == {"layout": message, "engine": message, "trainer": message, "app": f"robots: {message}"}
    with pytest.raises(ValueError) as err:
        TrainConfig(n_robots=n, layout=layout, task=task, max_steps=steps).validate()
    assert flag_message(err.value, None) == f"argument --robots: {message}"  # the train CLI names its flag


def test_a_robot_starts_on_a_free_cell_never_a_dirty_tile():
    world = get_layout("paper12")
    assert len(world.start_cells) == 36 and not set(world.start_cells) & set(world.dirty_cells)
    assert set(world.start_cells) | set(world.dirty_cells) == set(world.free_cells)
    assert (get_layout("classic").start_cells == get_layout("classic").free_cells).all()
