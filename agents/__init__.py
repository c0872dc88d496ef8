"""The minds: baselines, the PIBT planner, the collision shield, learners, trainer, checkpoints and CLIs."""
import os

# Torch's OpenMP threads busy-wait between parallel regions: with 2 threads on 2 cores that also run
# anything else (the app streaming, a second process) a PPO update ran ~2x slower than one thread
# here, where passive waiting made 2 threads the fastest (benchmarks in docs/results.md). OpenMP reads
# this once, when torch loads, so it is set before any module of ours imports torch; a value the
# user set wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
