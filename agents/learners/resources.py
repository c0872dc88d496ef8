"""What a training run will cost, by arithmetic, before anything is built: its peak memory and its
checkpoint's size. The training CLI and the app's Training tab both refuse a run by these estimates."""
from __future__ import annotations

from agents.learners.checkpoint import MAX_CHECKPOINT_BYTES
from agents.learners.networks import conv_activations, parameter_count
from agents.learners.trainer import TrainConfig
from warehouse.observers import image_shape, observation_size
from warehouse.settings import split_evenly

MAX_TRAIN_MEMORY_BYTES = 4 * 1024**3  # the rollout and one update's tensors (estimated); the shipped view.pt's run: ~0.4 GiB
CHECKPOINT_OVERHEAD_BYTES = 64 * 1024  # a checkpoint file beyond its float32 weights (measured ~6 KB: metadata, records)
GIB = 1024**3


def check_resources(config: TrainConfig, flags: dict | None = None,
                    memory_limit: int = MAX_TRAIN_MEMORY_BYTES) -> None:
    """ValueError if the run would hold more than `memory_limit` bytes (a server may allow less than this CLI) or
    its model could not be saved (MAX_CHECKPOINT_BYTES): both estimated by arithmetic, before anything is built.
    The message names the fields by `flags` (a CLI's flags; None: TrainConfig's field names)."""
    robots = "robot_counts" if config.robot_counts else "n_robots"
    need = training_memory(config)
    if need > memory_limit:
        raise ValueError(f"{_named(flags, 'n_envs', robots)}: {config.n_envs:,} envs of {_robots_text(config)} robots, "
                         f"{config.rollout_steps} steps a rollout, need about {need / GIB:.1f} GiB to train; at most "
                         f"{memory_limit / GIB:g} GiB (use fewer envs, steps or robots)")
    weights = _weight_bytes(config)
    if weights + CHECKPOINT_OVERHEAD_BYTES > MAX_CHECKPOINT_BYTES:
        raise ValueError(f"{_named(flags, 'n_robots', 'arch', 'hidden')}: {config.n_robots} robots with arch "
                         f"{config.arch}, {config.hidden} wide, make {weights // 4:,} weights, a {weights / 2**20:.1f} "
                         f"MiB checkpoint; at most {MAX_CHECKPOINT_BYTES / 2**20:.0f} MiB can be saved (use fewer "
                         f"robots, smaller hidden layers or the shared arch)")


def _named(flags: dict | None, *fields: str) -> str:
    """'arguments --envs/--robots' for the fields (by `flags`), or 'n_envs/n_robots' without flags."""
    return f"arguments {'/'.join(flags[f] for f in fields)}" if flags else "/".join(fields)


def training_memory(config: TrainConfig) -> int:
    """Estimated peak bytes of a run (agents/learners/trainer.py): per robot-step of a rollout, its stored observation and
    24 bytes of action, log-prob, value, next value and reward, GAE's 8 and training_samples' pooled copy of
    both; then the largest batch through the network (a minibatch, or one collection step): its gathered
    samples, its input (team-obs builds a bigger one), actor + critic activations with their gradients (and the
    CNN's, with an image); and
    five copies of the weights (the model, its gradients, Adam's two moments, the last update's kept copy)."""
    obs = observation_size(config, config.layout)  # as the engine's observer will build it
    n_in = obs + 4 * (config.n_robots - 1) if config.arch == "team-obs" else obs
    per_step = _robots_per_step(config)
    robot_steps = config.rollout_steps * per_step
    stored = 2 * (4 * obs + 24) + 8
    image = image_shape(config, config.layout)
    through_network = (4 * obs + 24) + 8 * n_in + 32 * config.hidden + (8 * conv_activations(image) if image else 0)
    batch = max(robot_steps // config.minibatches, per_step)
    return robot_steps * stored + batch * through_network + 5 * _weight_bytes(config)


def _weight_bytes(config: TrainConfig) -> int:
    """Bytes of the model's float32 weights (what a checkpoint stores), by arithmetic."""
    return 4 * parameter_count(config.arch, config.n_robots, observation_size(config, config.layout), config.hidden,
                               image_shape(config, config.layout))


def _robots_per_step(config: TrainConfig) -> int:
    """Robots stepped together: each world's envs (split as the trainer splits them) times its robots."""
    worlds = config.worlds()
    envs = split_evenly(config.n_envs, len(worlds))
    return sum(e * n for e, (_, n) in zip(envs, worlds))


def _robots_text(config: TrainConfig) -> str:
    counts = config.world_robot_counts()
    return f"{counts[0]:,}" if len(counts) == 1 else "/".join(map(str, counts))
