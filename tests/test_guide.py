"""The learned guide: its features against a literal per-robot reference, its file (kept, refused by name), its
policy behind the shield (never a collision), and imitation that learns the teacher's moves."""
import numpy as np
import pytest
import torch

from agents.experiments import train_guide
from agents.learners.guide import GuideNet, GuidePolicy, load_guide, save_guide
from agents.learners.guide_features import GUIDE_FEATURES, LOOK, NEAR, guide_features
from agents.policies import make_policy
from warehouse.engine import Engine, WorldConfig
from warehouse.flow import AGAINST, flow_distances_from
from warehouse.layouts import SHELF
from warehouse.paths import distances_from
from warehouse.pogema import pogema_layout

WAREHOUSE = "pogema-wfi_warehouse-2024-09"
MOVES = [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]  # stay, up, down, left, right


def reference_features(engine: Engine, previous=None) -> np.ndarray:
    """GUIDE_FEATURES written out robot by robot and move by move, from the grid itself."""
    layout = engine.layout
    grid, (h, w) = layout.grid, layout.grid.shape
    free = len(layout.free_cells)

    def step(cell, action):
        r, c = divmod(cell, w)
        nr, nc = r + MOVES[action][0], c + MOVES[action][1]
        return cell if not (0 <= nr < h and 0 <= nc < w) or grid[nr, nc] == SHELF else nr * w + nc

    out = np.zeros((*engine.cells.shape, 5, len(GUIDE_FEATURES)), dtype=np.float32)
    for e in range(engine.n_envs):
        cells, goals = engine.cells[e].tolist(), engine.goal_cells[e].tolist()
        bfs = {g: distances_from(layout, [g])[0] for g in set(goals)}
        lane = {g: flow_distances_from(layout, [g])[0] for g in set(goals)}
        for i, cell in enumerate(cells):
            goal = goals[i]
            options = [step(cell, a) for a in range(5)]
            bfs_change = [float(np.clip(int(bfs[goal][o]) - int(bfs[goal][cell]), -1, 1)) for o in options]
            lane_change = [float(np.clip(int(lane[goal][o]) - int(lane[goal][cell]), -AGAINST, AGAINST)) / AGAINST
                           for o in options]
            r, c = divmod(cell, w)
            near = sum(1 for j, other in enumerate(cells) if j != i
                       and abs(other // w - r) <= NEAR and abs(other % w - c) <= NEAR)
            open_cells = sum(1 for rr in range(r - NEAR, r + NEAR + 1) for cc in range(c - NEAR, c + NEAR + 1)
                             if (rr, cc) != (r, c) and 0 <= rr < h and 0 <= cc < w and grid[rr, cc] != SHELF)
            for a, o in enumerate(options):
                occupants = [j for j, other in enumerate(cells) if other == o and j != i]
                head_on = any(bfs[goals[j]][cell] < bfs[goals[j]][o] for j in occupants)
                beside = {step(o, b) for b in range(1, 5)} - {o, cell}
                crowd = sum(1 for j, other in enumerate(cells) if other in beside)
                ahead = coming = 0
                way = [cell]
                for k in range(LOOK if a else 0):
                    nxt = step(way[-1], a)
                    if nxt == way[-1]:
                        break
                    way.append(nxt)
                    for j, other in enumerate(cells):
                        if other == nxt and j != i:
                            ahead += 1
                            coming += k > 0 and bfs[goals[j]][way[-2]] < bfs[goals[j]][nxt]
                went_back = previous is not None and previous[e][i] != cell and o == previous[e][i]
                out[e, i, a] = [a == 0, a > 0 and o == cell, bfs_change[a], lane_change[a],
                                bfs_change[a] == min(bfs_change), lane_change[a] == min(lane_change),
                                bool(occupants), head_on, crowd / 4, o == goal, near / 24, len(cells) / free,
                                len(cells) / 100, ahead / LOOK, coming / (LOOK - 1), open_cells / 24, went_back]
    return out


def played(layout, robots, steps, seed=0, envs=2):
    """An engine after `steps` random moves (robots bunch up, block each other, stand beside goals), and each
    robot's cell a step before."""
    engine = Engine(WorldConfig(n_robots=robots, layout=layout, task="lifelong", collisions="soft",
                                max_steps=steps + 5), n_envs=envs, seed=seed)
    rng = np.random.default_rng(seed)
    previous = engine.cells.copy()
    for _ in range(steps):
        previous = engine.cells.copy()
        engine.step(rng.integers(0, 5, size=engine.cells.shape))
    return engine, previous


@pytest.mark.parametrize("layout, robots, steps", [
    (WAREHOUSE, 40, 7),
    (pogema_layout(".#...\n.....\n..#..\n#....\n....#", "small"), 9, 11),
    (pogema_layout(train_guide.random_map(np.random.default_rng(3)), "random"), 30, 5),
])
def test_features_equal_a_literal_reference(layout, robots, steps):
    engine, previous = played(layout, robots, steps)
    assert np.array_equal(guide_features(engine, previous), reference_features(engine, previous))
    assert np.array_equal(guide_features(engine), reference_features(engine))
    assert guide_features(engine, previous)[..., GUIDE_FEATURES.index("back")].any()


def test_features_see_a_robot_coming_head_on():
    # two robots in a corridor, each heading for the other's side: each sees the other in its way, coming at it
    engine = Engine(WorldConfig(n_robots=2, layout=pogema_layout(".....\n#####", "corridor"), task="lifelong",
                                collisions="soft", max_steps=10), n_envs=1, seed=0)
    engine.set_positions([[(0, 1), (0, 2)]])
    engine.set_goals([[(0, 4), (0, 0)]])
    f = guide_features(engine)[0]
    right, left = 4, 3
    occupied, head_on = GUIDE_FEATURES.index("occupied"), GUIDE_FEATURES.index("head_on")
    assert f[0, right, occupied] == f[0, right, head_on] == 1 and f[1, left, occupied] == f[1, left, head_on] == 1
    assert f[0, left, occupied] == 0 and f[0, right, GUIDE_FEATURES.index("bfs_change")] == -1


def test_features_refuse_a_map_pool():
    engine = Engine(WorldConfig(n_robots=2, layout="paper12", task="cleaning", map_pool=4), n_envs=1, seed=0)
    with pytest.raises(ValueError, match="map pool"):
        guide_features(engine)


def test_a_guide_file_keeps_its_weights_and_refuses_other_files(tmp_path):
    net = GuideNet(16)
    path = save_guide(net, tmp_path / "g.pt", {"teacher": "test"})
    loaded = load_guide(path)
    assert loaded.metadata == {"teacher": "test"} and loaded.net.hidden == 16
    x = torch.randn(3, 5, len(GUIDE_FEATURES))
    assert torch.equal(loaded.net(x), net(x))
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="other.pt: not a guide file"):
        load_guide(tmp_path / "other.pt")
    saved = torch.load(path, weights_only=True)
    torch.save({**saved, "features": ["stay"]}, tmp_path / "old.pt")
    with pytest.raises(ValueError, match="old.pt: the guide was trained on other features"):
        load_guide(tmp_path / "old.pt")
    torch.save({**saved, "hidden": 32}, tmp_path / "wrong.pt")
    with pytest.raises(ValueError, match="wrong.pt: the weights do not fit a guide of 32 hidden units"):
        load_guide(tmp_path / "wrong.pt")
    torch.save({**saved, "metadata": ["not", "a", "dict"]}, tmp_path / "odd.pt")
    assert load_guide(tmp_path / "odd.pt").metadata == {}  # what a file says of itself is never trusted to be right
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="junk.pt: not a readable guide file"):
        load_guide(tmp_path / "junk.pt")


def test_guided_never_collides_and_unshielded_takes_each_robots_best_move(tmp_path):
    path = save_guide(GuideNet(8), tmp_path / "g.pt", {})  # untrained: its moves are arbitrary, the shield's job
    guided, guide = make_policy("guided", checkpoint=path), make_policy("guide", checkpoint=path)
    assert guided.name == "guided" and isinstance(guide, GuidePolicy)
    engine = Engine(WorldConfig(n_robots=160, layout=WAREHOUSE, task="lifelong", collisions="soft", max_steps=40),
                    n_envs=2, seed=0)
    for _ in range(30):
        result = engine.step(guided.act(engine))
        assert result.collided.sum() == 0
    scores = guide.scores(engine)
    assert np.array_equal(guide.act(engine), scores.argmax(axis=-1))
    assert np.array_equal(np.take_along_axis(scores, guide.preferences(engine), -1),
                          -np.sort(-scores, axis=-1))  # best first


def test_imitation_learns_the_teachers_moves():
    floor = train_guide.Floor(WAREHOUSE, 48, train_guide.TRAIN_SEED, "windowed")
    x, y = train_guide.collect(floor, steps=12, envs=1, guide=None)
    torch.manual_seed(0)
    net = GuideNet(32)
    before = (net(torch.from_numpy(x)).argmax(-1).numpy() == y).mean()
    accuracy = train_guide.fit(net, x, y, epochs=30, seed=0)
    after = (GuidePolicy(net).net(torch.from_numpy(x)).argmax(-1).numpy() == y).mean()
    assert after > 0.7 and after > before + 0.3 and accuracy > 0.5  # 30 updates of Adam, one episode
    # each floor names its teacher: the lanes on the warehouse, windowed plans on random maps
    plan = train_guide.floors(3, 1, np.random.default_rng(0))
    assert {f.teacher for f in plan if f.layout == WAREHOUSE} == {"flow"}
    assert {f.teacher for f in plan if f.layout != WAREHOUSE} == {"windowed"} and len(plan) > 7


def test_the_shipped_guide_loads_and_plays_the_arena(tmp_path):
    def goals_reached(policy):
        engine = Engine(WorldConfig(n_robots=64, layout=WAREHOUSE, task="lifelong", collisions="soft",
                                    max_steps=40), n_envs=1, seed=0)
        return sum(int(engine.step(policy.act(engine)).delivered.sum()) for _ in range(32))

    shipped = goals_reached(make_policy("guided"))
    # the same seeds behind the same shield, an untrained network: the shipped weights are what reach the goals
    untrained = goals_reached(make_policy("guided", checkpoint=save_guide(GuideNet(), tmp_path / "g.pt", {})))
    assert shipped > 2 * untrained and shipped > 0


def test_the_guide_remembers_where_each_robot_was_a_step_ago(tmp_path):
    guide = load_guide(save_guide(GuideNet(8), tmp_path / "g.pt", {}))
    engine = Engine(WorldConfig(n_robots=8, layout=WAREHOUSE, task="lifelong", max_steps=3), n_envs=2, seed=0)
    start = engine.cells.copy()
    assert np.array_equal(guide.previous_cells(engine), start)  # nothing seen yet: nowhere to go back to
    engine.step(guide.act(engine))
    moved = engine.cells.copy()
    assert not np.array_equal(moved, start)
    assert np.array_equal(guide.previous_cells(engine), start)
    assert np.array_equal(guide.previous_cells(engine), start)  # asked again at the same step: the same
    engine.step(guide.act(engine))
    assert np.array_equal(guide.previous_cells(engine), moved)
    engine.step(guide.act(engine))  # the third step ends the episodes: they begin again
    assert (engine.t == 0).all() and np.array_equal(guide.previous_cells(engine), engine.cells)


@pytest.mark.parametrize("flags, named", [(["--rounds", "0"], "--rounds"), (["--steps", "-3"], "--steps"),
                                          (["--random-maps", "-1"], "--random-maps"), (["--envs", "x"], "--envs"),
                                          ([], "--out")])
def test_the_training_cli_refuses_bad_flags_naming_them(flags, named, capsys, tmp_path):
    out = [] if not flags else ["--out", str(tmp_path / "g.pt")]
    with pytest.raises(SystemExit) as exited:
        train_guide.main([*out, *flags])
    assert exited.value.code == 2 and named in capsys.readouterr().err
    assert not (tmp_path / "g.pt").exists()


@pytest.mark.parametrize("seed", range(6))
def test_drawn_mazes_are_shaped_like_pogemas(seed):
    text = train_guide.maze_map(np.random.default_rng(seed))
    wall = np.array([list(row) for row in text.split()]) == "#"
    assert wall.shape[0] in train_guide.ODD_SIDES and wall.shape[1] in train_guide.ODD_SIDES
    rows, cols = np.indices(wall.shape)
    assert not wall[(rows % 2 == 0) & (cols % 2 == 0)].any()  # the corridors' crossings stay free
    segments = np.argwhere(wall & ((rows % 2) != (cols % 2)))
    for r, c in segments:  # a wall between posts leans on a standing post
        beside = [(r + dr, c + dc) for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0))
                  if 0 <= r + dr < wall.shape[0] and 0 <= c + dc < wall.shape[1]]
        assert any(wall[p] and p[0] % 2 == 1 and p[1] % 2 == 1 for p in beside)
    assert 0.1 < wall.mean() < 0.45  # the benchmark's mazes: 30% obstacles on average
    pogema_layout(text, "maze")  # a map the arena's loader takes


def test_training_floors_hold_the_warehouse_random_maps_and_mazes_each_taught_by_its_planner():
    plan = train_guide.floors(2, 1, np.random.default_rng(0), n_maze_maps=3)
    names = [getattr(f.layout, "name", f.layout) for f in plan]
    assert sum(n.startswith("train-random-") for n in names) == 2 and sum(n.startswith("train-maze-") for n in names) == 3
    assert {f.teacher for f in plan if f.layout != train_guide.WAREHOUSE} == {"windowed"}
    assert all(2 * f.robots <= len(f.layout.free_cells) for f in plan if f.layout != train_guide.WAREHOUSE)
    again = train_guide.floors(2, 1, np.random.default_rng(0))  # without mazes: the random maps drawn as before
    assert [f.layout.grid.tolist() for f in again[-2:]] == [f.layout.grid.tolist() for f in plan[-5:-3]]
