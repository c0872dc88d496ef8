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
        """Every replica's 1-D `values` summed in float64, in rank order (so each replica gets the same bits)."""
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
