"""Data-parallel RWARE training (agents.learners.replicas, RwareTrainer with workers > 1): the exchange sums
every replica's values in each, an aborted replica releases the others, two replicas on halves of a rollout take
exactly the step one trainer takes on all of it, and a spawned run ends with its replicas equal."""
import dataclasses
import threading
import time

import numpy as np
import pytest
import torch

from agents.learners.replicas import Followers, ReplicaError, Replicas
from agents.learners.rware_ppo import RwareTrainConfig, RwareTrainer


def small(**changes) -> RwareTrainConfig:
    return RwareTrainConfig(**{"envs": 4, "rollout_steps": 6, "max_steps": 5, "hidden": 16, "epochs": 2,
                               "minibatches": 2, "total_steps": 48, **changes})


def in_threads(work, workers: int):
    """work(rank) in a thread per rank; their results by rank (an exception in one is raised here)."""
    results, errors = [None] * workers, []

    def one(rank):
        try:
            results[rank] = work(rank)
        except Exception as err:  # noqa: BLE001 - handed to the test below
            errors.append(err)

    threads = [threading.Thread(target=one, args=(r,)) for r in range(workers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    if errors:
        raise errors[0]
    return results


def test_every_exchange_gives_each_replica_the_sum_of_all_of_them():
    replicas = Replicas.create(3, 50)
    values = torch.randn(3, 40, 50, generator=torch.Generator().manual_seed(0))

    def exchanges(rank):  # 40 exchanges back to back, of changing lengths: a replica never reads the next's
        view = replicas.for_rank(rank)
        return [view.sum(values[rank, k, :10 + k]) for k in range(40)]

    for got in in_threads(exchanges, 3):
        for k, total in enumerate(got):
            assert torch.equal(total, values[:, k, :10 + k].double().sum(dim=0).float())


def test_a_replica_that_stops_releases_the_others_with_an_error_saying_so():
    replicas = Replicas.create(2, 4)

    def work(rank):
        if rank == 1:
            replicas.for_rank(1).abort()
            return None
        with pytest.raises(ReplicaError, match="another replica of this run stopped"):
            replicas.sum(torch.ones(4))
        return "released"

    assert in_threads(work, 2)[0] == "released"


def test_more_values_than_the_exchange_holds_are_refused():
    with pytest.raises(ValueError, match="5 values; the exchange holds 4"):
        Replicas.create(1, 4).sum(torch.ones(5))


def test_two_replicas_on_halves_of_a_rollout_take_the_steps_one_trainer_takes_on_all_of_it():
    config = small(epochs=2, minibatches=1)  # each minibatch the whole rollout: the same whatever the shuffles
    one = RwareTrainer(config)
    rollout = one.collect()
    halves = [{k: v[:, 2 * r:2 * r + 2] for k, v in rollout.items()} for r in range(2)]  # (T, envs, ...): by env
    replicas = Replicas.create(2, 100_000)
    pair = in_threads(lambda r: RwareTrainer(dataclasses.replace(config, workers=2), rank=r,
                                             replicas=replicas.for_rank(r)), 2)
    assert [t.world.envs for t in pair] == [2, 2]
    start = {k: v.clone() for k, v in one.model.state_dict().items()}
    for trainer in pair:  # threads share torch's seed, so they drew other weights (processes draw these)
        trainer.model.load_state_dict(start)
    in_threads(lambda r: pair[r].update(halves[r]), 2)
    one.update(rollout)
    for mine, theirs, partner in zip(pair[0].model.parameters(), one.model.parameters(), pair[1].model.parameters()):
        assert torch.allclose(mine, theirs, atol=1e-6) and torch.equal(mine, partner)
    moved = [not torch.allclose(p, start[name]) for name, p in one.model.named_parameters()]
    assert all(moved)  # the updates did change every weight: equal because both took the same steps


@pytest.mark.parametrize("field, value, message", [
    ("workers", 0, "^workers"), ("workers", 65, "^workers"), ("workers", 3, "workers .3. must divide envs .4.")])
def test_a_bad_number_of_workers_is_refused_by_name(field, value, message):
    with pytest.raises(ValueError, match=message):
        small(**{field: value}).check()


@pytest.mark.slow
def test_a_run_of_two_spawned_replicas_reports_both_and_ends_with_them_equal():
    trainer = RwareTrainer(small(workers=2, envs=4, total_steps=72))
    followers = trainer.followers.processes
    metrics = list(trainer.run())  # the run checks at its end that the replicas' weights are equal
    assert [m["env_steps"] for m in metrics] == [24, 48, 72]  # every env's steps, both replicas'
    assert sum(m["episodes"] for m in metrics) == 4 * 3  # 18 steps of 4 envs, 5 an episode: 3 ended in each env
    assert all(np.isfinite(m["loss"]) for m in metrics)
    assert [p.exitcode for p in followers] == [0] and trainer.followers is None


@pytest.mark.slow
def test_a_caller_that_stops_reading_releases_the_spawned_replicas():
    trainer = RwareTrainer(small(workers=2, total_steps=10**6))
    followers = trainer.followers.processes
    run = trainer.run()
    next(run)
    run.close()
    assert [p.exitcode for p in followers] == [0]


def _fail_at_once(config, rank, replicas):
    raise RuntimeError(f"replica {rank} cannot start")


@pytest.mark.slow
def test_a_follower_that_dies_before_its_first_exchange_releases_the_leader_at_once():
    context = torch.multiprocessing.get_context("spawn")
    replicas = Replicas.create(2, 4, context)
    followers = Followers(_fail_at_once, None, replicas, context, name="doomed")
    started = time.perf_counter()
    with pytest.raises(ReplicaError):
        replicas.sum(torch.ones(4))
    assert time.perf_counter() - started < 60  # the watcher's abort, not WAIT_SECONDS (600)
    assert followers.join() == "doomed-1 failed with exit code 1 (its traceback is on stderr)"


@pytest.mark.slow
def test_a_trainer_never_run_releases_its_replicas_when_closed():
    trainer = RwareTrainer(small(workers=2))
    followers = trainer.followers.processes
    trainer.close()
    assert [p.exitcode for p in followers] == [0] and trainer.followers is None
    trainer.close()  # twice: nothing left to release
