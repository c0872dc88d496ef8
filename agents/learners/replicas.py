"""Data-parallel training on one machine: `workers` processes, each with a replica of one model and its share of
the envs. Every minibatch, each replica's gradient goes into its row of one shared-memory tensor; after a barrier
every replica reads the same sum, so all take the same step from the same start and stay equal: one run of the
whole batch, on as many cores as there are workers. No sockets and no ports: a shared tensor and a barrier.
Exchanges alternate between two such tensors, so one barrier an exchange suffices: nobody writes a tensor again
before everyone has passed the next barrier, which they reach only after reading it.

A worker that fails aborts the barrier, so the others stop at their next exchange with ReplicaError instead of
waiting (the trainer's leader also watches its followers' processes); one that never answers is given up on
after WAIT_SECONDS.
"""
from __future__ import annotations

import multiprocessing.connection
import threading

import torch

WAIT_SECONDS = 600.0  # the longest one replica waits for the others (the leader's caller may pause between updates)
MAX_WORKERS = 64


class ReplicaError(RuntimeError):
    """Another replica of the run stopped (it failed, was killed, or did not answer in WAIT_SECONDS)."""


class Replicas:
    """One replica's view of the exchange: `sum(values)` is every replica's `values` summed, the same tensor in
    each. Build it with `create` (processes: the buffer in shared memory) and hand `for_rank(r)` to replica r."""

    def __init__(self, buffer: torch.Tensor, barrier, rank: int = 0):
        self.buffer, self.barrier, self.rank = buffer, barrier, rank  # buffer: (2, workers, size)
        self.workers, self.exchanges = buffer.shape[1], 0

    @classmethod
    def create(cls, workers: int, size: int, context=None) -> "Replicas":
        """Rank 0's view; `context` a multiprocessing context (spawned workers), None for threads."""
        buffer = torch.zeros(2, workers, size, dtype=torch.float64)
        if context is None:
            return cls(buffer, threading.Barrier(workers))
        return cls(buffer.share_memory_(), context.Barrier(workers))

    def for_rank(self, rank: int) -> "Replicas":
        return Replicas(self.buffer, self.barrier, rank)

    def sum(self, values: torch.Tensor) -> torch.Tensor:
        """Every replica's `values` (flattened; as many in each) summed in float64, the same bits in every replica,
        as a flat tensor of `values`' dtype."""
        flat = values.detach().reshape(-1)
        n = flat.numel()
        if n > self.buffer.shape[2]:
            raise ValueError(f"{n} values; the exchange holds {self.buffer.shape[2]}")
        rows = self.buffer[self.exchanges % 2]
        self.exchanges += 1
        rows[self.rank, :n].copy_(flat)
        self._wait()
        return rows[:, :n].sum(dim=0).to(values.dtype)

    def abort(self) -> None:
        """Release the others from the barrier with ReplicaError (this replica is stopping)."""
        self.barrier.abort()

    def _wait(self) -> None:
        try:
            self.barrier.wait(WAIT_SECONDS)
        except threading.BrokenBarrierError:
            raise ReplicaError(f"replica {self.rank}: another replica of this run stopped (failed, killed, or no "
                               f"answer in {WAIT_SECONDS:g} s)") from None


def average_gradients(parameters, replicas: Replicas) -> None:
    """Replace each parameter's gradient by the mean of every replica's (one exchange for them all)."""
    params = [p for p in parameters if p.grad is not None]
    mean = replicas.sum(torch.cat([p.grad.reshape(-1) for p in params])) / replicas.workers
    offset = 0
    for p in params:
        p.grad.copy_(mean[offset:offset + p.numel()].view_as(p))
        offset += p.numel()


def take_leaders_weights(model: torch.nn.Module, replicas: Replicas) -> None:
    """Give every replica's `model` replica 0's weights (one exchange, in every replica)."""
    flat = torch.nn.utils.parameters_to_vector(model.parameters()).detach()
    leaders = replicas.sum(flat if replicas.rank == 0 else torch.zeros_like(flat))
    torch.nn.utils.vector_to_parameters(leaders, model.parameters())


def weights_agree(model: torch.nn.Module, replicas: Replicas) -> bool:
    """Whether every replica's `model` holds the same weights, bit for bit (one exchange, in every replica)."""
    flat = torch.nn.utils.parameters_to_vector(model.parameters()).detach().double()
    return torch.equal(replicas.sum(flat), flat * replicas.workers)  # exact: a few float32 summed in float64


class Followers:
    """Replicas 1 .. workers-1 of a run as spawned processes, each running `target(config, rank, replicas)`.
    A follower that ends before the leader calls `ending()` (it failed before its first exchange, or was killed)
    aborts the exchange at once, so the leader is not left waiting."""

    def __init__(self, target, config, replicas: Replicas, context, name: str = "replica"):
        self._ending = threading.Event()
        self.processes = [context.Process(target=target, args=(config, r, replicas.for_rank(r)), daemon=True,
                                          name=f"{name}-{r}") for r in range(1, replicas.workers)]
        for process in self.processes:
            process.start()
        threading.Thread(target=self._watch, args=(replicas,), daemon=True, name=f"{name}-watch").start()

    def _watch(self, replicas: Replicas) -> None:
        multiprocessing.connection.wait([p.sentinel for p in self.processes])  # watch only: join reaps them
        if not self._ending.is_set():
            replicas.abort()

    def ending(self) -> None:
        """The leader has decided the run ends: the followers may now exit."""
        self._ending.set()

    def join(self, timeout: float = 30.0) -> str | None:
        """Wait for the followers to end (killing one that does not within `timeout`); what failed, if any."""
        for process in self.processes:
            process.join(timeout)
            if process.exitcode is None:
                process.kill()
                process.join()
        failed = [p for p in self.processes if p.exitcode != 0]
        return "; ".join(f"{p.name} failed with exit code {p.exitcode} (its traceback is on stderr)"
                         for p in failed) or None
