"""warehouse/tasks.py: the delivery and cleaning rules on their own, stepped by hand (no engine): who earns what,
where each robot heads next, when an episode ends (other tests, through the engine: test_engine.py,
test_cleaning.py)."""
import math

import numpy as np
import pytest

from warehouse.layouts import Layout, get_layout
from warehouse.maps import FAR, MapPool
from warehouse.paths import distance_matrix, move_table
from warehouse.tasks import (
    CleaningRewards,
    CleaningTask,
    DeliveryTask,
    Rewards,
    make_task,
    reward_names,
    task_class,
    task_rewards,
)

ONE_EACH = Layout.from_text("""
#####
#P.D#
#.#.#
#...#
#####
""", "one-each")  # one pickup, one drop: every new goal is known
TWO_DROPS = Layout.from_text("""
#####
#P.D#
#...#
#P.D#
#####
""", "two-drops")
ROOM = Layout.from_text("""
*..*
....
..**
""", "room")  # cleaning: tiles at cells 0, 3, 10, 11
F32 = np.float32


def delivery(layout=ONE_EACH, rewards=Rewards(), n_envs=1, n_robots=2):
    return DeliveryTask(MapPool(layout), rewards, n_envs, n_robots)


def cleaning(rewards=CleaningRewards(), n_envs=1, n_robots=2, layout=ROOM):
    return CleaningTask(MapPool(layout), rewards, n_envs, n_robots)


def at(layout, r, c):
    return r * layout.width + c


P, D = at(ONE_EACH, 1, 1), at(ONE_EACH, 1, 3)


# ----- delivery -----
def test_new_tasks_are_packages_at_pickup_cells_and_nothing_carried():
    task = delivery(get_layout("classic"), n_envs=3, n_robots=4)
    goals, carrying = task.reset(np.random.default_rng(0), None, np.zeros((3, 4), dtype=np.int64), 0)
    assert goals.shape == (3, 4) and np.isin(goals, get_layout("classic").pickup_cells).all()
    assert not carrying.any() and carrying.shape == (3, 4)
    assert len(np.unique(goals)) > 1  # drawn at random, not all the first pickup


def test_a_pickup_pays_the_robot_and_sends_it_to_a_drop_cell():
    task = delivery(n_envs=1)
    cells, goals = np.array([[P, at(ONE_EACH, 3, 2)]]), np.array([[P, P]])
    carrying, collided = np.zeros((1, 2), bool), np.zeros((1, 2), bool)
    reward, events = task.advance(np.random.default_rng(0), cells, goals, carrying, collided)
    assert reward.dtype == np.float32
    assert reward.tolist() == [[F32(-0.01) + F32(0.5), F32(-0.01)]]
    assert events.picked.tolist() == [[True, False]] and not events.delivered.any()
    assert goals.tolist() == [[D, P]] and carrying.tolist() == [[True, False]]  # updated in place
    assert events.terminated is None and events.exhausted is None  # delivery never ends by itself


def test_a_delivery_pays_every_robot_of_its_warehouse_only_and_fetches_a_new_package():
    task = delivery(n_envs=2)
    cells = np.array([[D, at(ONE_EACH, 3, 1)], [at(ONE_EACH, 3, 3), at(ONE_EACH, 3, 1)]])
    goals = np.array([[D, P], [D, P]])
    carrying = np.array([[True, False], [True, False]])
    reward, events = task.advance(np.random.default_rng(0), cells, goals, carrying, np.zeros((2, 2), bool))
    assert np.allclose(reward, [[1.99, 1.99], [-0.01, -0.01]], atol=1e-6)  # shared in env 0; env 1 delivered nothing
    assert events.delivered.tolist() == [[True, False], [False, False]]
    assert goals[0].tolist() == [P, P] and not carrying[0].any()
    assert carrying[1].tolist() == [True, False] and goals[1].tolist() == [D, P]


def test_without_shared_delivery_only_the_deliverer_earns_it():
    task = delivery(rewards=Rewards(shared_delivery=False))
    reward, _ = task.advance(np.random.default_rng(0), np.array([[D, P + 5]]), np.array([[D, P]]),
                             np.array([[True, False]]), np.zeros((1, 2), bool))
    assert np.allclose(reward, [[1.99, -0.01]], atol=1e-6)


def test_two_deliveries_in_one_step_pay_every_robot_twice():
    task = delivery(TWO_DROPS, n_robots=3)
    d1, d2, p1 = at(TWO_DROPS, 1, 3), at(TWO_DROPS, 3, 3), at(TWO_DROPS, 1, 1)
    reward, events = task.advance(np.random.default_rng(0), np.array([[d1, d2, at(TWO_DROPS, 2, 2)]]),
                                  np.array([[d1, d2, p1]]), np.array([[True, True, False]]), np.zeros((1, 3), bool))
    assert np.allclose(reward, [[3.99, 3.99, 3.99]], atol=1e-6)
    assert events.delivered.sum() == 2


def test_a_collision_costs_the_refused_robot_on_top_of_the_step_and_of_what_it_earns():
    task = delivery()
    collided = np.array([[True, True]])
    reward, _ = task.advance(np.random.default_rng(0), np.array([[P, at(ONE_EACH, 3, 2)]]), np.array([[P, P]]),
                             np.zeros((1, 2), bool), collided)
    assert reward.tolist() == [[F32(-0.3) * 1 + F32(-0.01) + F32(0.5), F32(-0.3) + F32(-0.01)]]


def test_a_quiet_step_pays_the_step_cost_and_a_fresh_array_each_time():
    task = delivery()
    rng = np.random.default_rng(0)
    first, _ = task.advance(rng, np.array([[P, P + 10]]), np.array([[P, P]]), np.zeros((1, 2), bool),
                            np.zeros((1, 2), bool))
    quiet, events = task.advance(rng, np.array([[at(ONE_EACH, 3, 1), at(ONE_EACH, 3, 2)]]), np.array([[D, P]]),
                                 np.array([[True, False]]), np.zeros((1, 2), bool))
    assert quiet.tolist() == [[F32(-0.01), F32(-0.01)]]  # the pickup bonus of the step before is not left in it
    assert first[0, 0] == F32(-0.01) + F32(0.5)  # and the earlier result was not changed by the later step
    assert not (events.picked.any() or events.delivered.any() or events.cleaned.any())


def test_delivery_goal_distances_and_solver_features_are_the_bfs():
    layout = get_layout("classic")
    task = delivery(layout, n_robots=len(layout.free_cells))
    dist = distance_matrix(layout)
    cells = layout.free_cells[None, :]  # one robot on every free cell (descent does not mind overlaps)
    goals = np.random.default_rng(1).choice(np.concatenate([layout.pickup_cells, layout.drop_cells]), cells.shape)
    query = np.broadcast_to(layout.free_cells, cells.shape + (len(layout.free_cells),))
    assert np.array_equal(task.goal_distance(query, goals), dist[goals[..., None], query])
    descent = task.descent(cells, goals)
    nxt = move_table(layout)[cells, 1:]  # up, down, left, right
    assert descent.shape == cells.shape + (4,)
    assert np.array_equal(descent, dist[goals[..., None], nxt] < dist[goals, cells][..., None])
    assert descent.sum(axis=2)[cells != goals].min() >= 1  # off its goal, some move always gets closer


def test_delivery_has_no_tiles_no_lives_and_shows_carrying():
    task = delivery(n_envs=3)
    carrying = np.array([[True, False]] * 3)
    assert task.status(carrying) is carrying
    assert task.status(carrying, np.array([True, False, True])).shape == (2, 2)
    assert task.lives_left().tolist() == [0, 0, 0]
    assert task.dirty_tiles().shape == (3, 0) and task.dirty_tiles(np.array([True, False, False])).shape == (1, 0)
    assert task.dirty_cells(0).size == 0
    goals = np.array([[P, D]])
    assert task.retarget(np.array([[D, P]]), goals) is goals  # a package stays where it was


def test_delivery_refuses_what_it_cannot_play():
    with pytest.raises(ValueError, match="takes delivery Rewards"):
        delivery(rewards=CleaningRewards())
    with pytest.raises(ValueError, match="no pickup and drop cells"):
        DeliveryTask(MapPool(ROOM), Rewards(), 1, 1)
    mixed = Layout.from_text("P.*\n..D", "mixed")  # tiles beside a pickup and a drop: a pool can be drawn
    with pytest.raises(ValueError, match="use it with task='cleaning', not 'delivery'"):
        DeliveryTask(MapPool(mixed, 2), Rewards(), 1, 1)


# ----- cleaning -----
def test_the_team_starts_with_lives_by_the_area_and_the_robots():
    assert cleaning(n_robots=1).start_lives == round(1.5 * 12)
    assert cleaning(n_robots=3).start_lives == round((1.5 + 0.5 * 2) * 12)


def test_each_robot_heads_for_its_nearest_tile_ties_to_the_first_in_cell_order():
    task = cleaning(n_robots=3)
    goals, carrying = task.reset(np.random.default_rng(0), np.array([True]), np.array([[1, 9, 5]]), 0)
    # (0, 1) is next to tile 0; (2, 1) next to tile 10; (1, 1) is 2 from both tile 0 and tile 10: the first
    assert goals.tolist() == [[0, 10, 0]] and not carrying.any()
    assert task.status(carrying).tolist() == [[1.0, 1.0, 1.0]]


def test_tiles_pay_more_as_the_map_gets_cleaner_robots_counted_in_order():
    rewards = CleaningRewards()
    task = cleaning(rewards)
    rng, collided = np.random.default_rng(0), np.zeros((1, 2), bool)
    goals, carrying = task.reset(rng, np.array([True]), np.array([[1, 9]]), 0)

    def tile(k):  # the k-th tile of T = 4 cleaned
        return F32(rewards.first_tile * rewards.growth ** (k / 4))

    reward, events = task.advance(rng, np.array([[0, 9]]), goals, carrying, collided)
    assert reward.tolist() == [[tile(0), F32(-0.5)]] and events.cleaned.tolist() == [[True, False]]
    assert task.lives.tolist() == [task.start_lives - 1]  # the idle robot-step spends a life
    assert goals.tolist() == [[3, 10]]  # robot 0's nearest tile left; goals updated in place
    reward, _ = task.advance(rng, np.array([[3, 10]]), goals, carrying, collided)
    assert reward.tolist() == [[tile(1), tile(2)]]  # both in one step: robot 0 first
    assert task.lives.tolist() == [task.start_lives - 1] and task.cleaned.tolist() == [3]
    assert np.allclose(task.status(carrying), 0.25)
    assert task.dirty_tiles().tolist() == [[-1, -1, -1, 11]] and task.dirty_cells(0).tolist() == [11]
    reward, events = task.advance(rng, np.array([[2, 11]]), goals, carrying, collided)
    assert reward.tolist() == [[F32(-0.5), tile(3)]]
    assert math.isclose(tile(3), 5.0 * 4 ** 0.75, rel_tol=1e-6)  # near first_tile * growth for the last tile
    assert events.terminated.tolist() == [True] and events.exhausted.tolist() == [False]
    assert goals.tolist() == [[2, 11]]  # nothing left to clean: each robot's goal is its own cell
    assert (task.goal_distance(np.array([[[0, 1]]] * 1).repeat(2, axis=1), goals) == FAR).all()


def test_a_tile_already_clean_pays_nothing():
    task = cleaning()
    rng, collided = np.random.default_rng(0), np.zeros((1, 2), bool)
    goals, carrying = task.reset(rng, np.array([True]), np.array([[1, 9]]), 0)
    task.advance(rng, np.array([[0, 9]]), goals, carrying, collided)
    reward, events = task.advance(rng, np.array([[0, 9]]), goals, carrying, collided)  # still on tile 0
    assert reward.tolist() == [[F32(-0.5), F32(-0.5)]] and not events.cleaned.any()
    assert task.cleaned.tolist() == [1]


def test_the_last_tile_pays_the_completion_bonus_to_all_and_a_collision_costs_its_robot():
    rewards = CleaningRewards(completion=3.0, collision=-0.25)
    task = cleaning(rewards, n_robots=2)
    rng, calm = np.random.default_rng(0), np.zeros((1, 2), bool)
    goals, carrying = task.reset(rng, np.array([True]), np.array([[1, 9]]), 0)
    reward, events = task.advance(rng, np.array([[0, 10]]), goals, carrying, np.array([[False, True]]))
    assert np.allclose(reward, [[5.0, 5.0 * 4 ** 0.25 - 0.25]]) and not events.terminated.any()  # no bonus yet
    task.advance(rng, np.array([[3, 9]]), goals, carrying, calm)
    reward, events = task.advance(rng, np.array([[2, 11]]), goals, carrying, np.array([[True, False]]))
    assert task.cleaned.tolist() == [4] and events.terminated.tolist() == [True]
    assert np.allclose(reward, [[-0.5 - 0.25 + 3.0, 5.0 * 4 ** 0.75 + 3.0]])


def test_the_episode_is_exhausted_when_the_lives_run_out_and_lives_left_stays_at_zero():
    task = cleaning(n_robots=3)  # 30 lives; three idle robot-steps a step
    rng, collided = np.random.default_rng(0), np.zeros((1, 3), bool)
    goals, carrying = task.reset(rng, np.array([True]), np.array([[1, 5, 6]]), 0)
    for step in range(1, 11):
        _, events = task.advance(rng, np.array([[1, 5, 6]]), goals, carrying, collided)
        assert events.exhausted.tolist() == [step == 10] and not events.terminated.any()
    task.advance(rng, np.array([[1, 5, 6]]), goals, carrying, collided)
    assert task.lives.tolist() == [-3] and task.lives_left().tolist() == [0]


def test_a_reset_makes_every_tile_dirty_and_the_lives_full_in_those_envs_only():
    task = cleaning(n_envs=2, n_robots=1)
    rng = np.random.default_rng(0)
    goals, carrying = task.reset(rng, np.array([True, True]), np.array([[1], [1]]), 0)
    task.advance(rng, np.array([[0], [2]]), goals, carrying, np.zeros((2, 1), bool))
    task.reset(rng, np.array([True, False]), np.array([[1]]), 0)
    assert task.cleaned.tolist() == [0, 0] and task.dirty.all(axis=1).tolist() == [True, True]
    assert task.lives.tolist() == [task.start_lives, task.start_lives - 1]


def test_cleaning_distances_and_solver_features_lead_to_the_nearest_dirty_tile():
    layout = get_layout("paper12")
    task = cleaning(layout=layout, n_robots=1)
    dist = distance_matrix(layout)
    free = layout.free_cells
    cells = free[None, :]
    goals = np.zeros_like(cells)
    tiles = layout.dirty_cells
    nearest = dist[tiles][:, free].min(axis=0)  # BFS steps from each free cell to its nearest tile
    assert np.array_equal(task.goal_distance(cells[..., None], goals)[0, :, 0], nearest)
    nxt = move_table(layout)[free, 1:]
    expected = dist[tiles][:, nxt].min(axis=0) < nearest[:, None]
    assert np.array_equal(task.descent(cells, goals)[0], expected)


def test_cleaning_refuses_what_it_cannot_play():
    with pytest.raises(ValueError, match="takes CleaningRewards"):
        cleaning(Rewards())
    with pytest.raises(ValueError, match="no dirty tiles"):
        CleaningTask(MapPool(ONE_EACH), CleaningRewards(), 1, 1)
    with pytest.raises(ValueError, match="3 robots do not fit on its 2 clean cells"):
        cleaning(layout=Layout.from_text("*.*\n*.*"), n_robots=3)


@pytest.mark.parametrize("growth", [0.0, -1.0, float("nan")])
def test_a_growth_that_is_not_positive_is_refused(growth):
    with pytest.raises(ValueError, match="growth must be positive"):
        CleaningRewards(growth=growth)


# ----- the task registry -----
def test_tasks_are_found_by_name_with_their_facts():
    assert task_class("delivery") is DeliveryTask and task_class("cleaning") is CleaningTask
    assert (DeliveryTask.ends_itself, CleaningTask.ends_itself) == (False, True)
    assert (DeliveryTask.score, CleaningTask.score) == ("deliveries", "cleaned")
    with pytest.raises(ValueError, match="unknown task 'mopping'; choose one of delivery, cleaning"):
        task_class("mopping")
    with pytest.raises(ValueError, match="unknown task"):
        make_task("mopping", MapPool(ONE_EACH), None, 1, 1)


def test_a_reward_table_takes_the_changes_it_has_and_ignores_the_others():
    assert task_rewards("delivery", pickup=1.0, shared_delivery=False) == Rewards(pickup=1.0, shared_delivery=False)
    assert task_rewards("cleaning", idle=-1.0, shared_delivery=False) == CleaningRewards(idle=-1.0)


def test_the_reward_names_are_the_tables_numbers_not_its_switches():
    assert reward_names("delivery") == ("step", "collision", "pickup", "delivery")
    assert reward_names("cleaning") == ("first_tile", "growth", "idle", "collision", "completion")


def test_make_task_gives_the_default_table_when_none_is_given():
    assert make_task("delivery", MapPool(ONE_EACH), None, 1, 1).rewards == Rewards()
    custom = CleaningRewards(idle=-1.0)
    assert make_task("cleaning", MapPool(ROOM), custom, 1, 1).rewards is custom
