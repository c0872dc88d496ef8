"""RWARE's learners: one actor shared by every robot (its rware vector and its number in, one of RWARE's five
actions out, as EPyMARL shares parameters) and a critic, per robot on its own vector (IPPO) or one for the team on
every robot's vector (MAPPO, a centralised critic); their checkpoints and the policy that acts with one.

RWARE's actions (noop, forward, left, right, toggle_load) are relative to a robot's heading: never the absolute
moves of the delivery world's models. A checkpoint says its world ("rware") and task, and each loader refuses a
model of the other world, naming both (agents.learners.checkpoint.check_world).
"""
from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch
from torch import nn

from agents.learners.checkpoint import (
    FORMAT_VERSION,
    CheckpointError,
    check_world,
    payload_of,
    read_bytes,
    write_atomically,
)
from agents.learners.networks import HIDDEN_GAIN, POLICY_GAIN, VALUE_GAIN, mlp, orthogonal_linear, sample_actions
from warehouse.rware import observation_size, parse_task
from warehouse.rware.observe import CARRYING, X, Y
from warehouse.rware.world import ACTIONS

ALGOS = {"ippo": "a critic per robot on its own vector", "mappo": "one critic for the team on every robot's vector"}
WORLD = "rware"
FORMAT = FORMAT_VERSION  # one numbering for every checkpoint: a delivery loader reading this one meets its world
_METADATA = {"format_version": int, "world": str, "task": str, "algo": str, "hidden": int, "sensor_range": int,
             "training_steps": int, "train_config": dict, "saved_at": str}
MAX_HIDDEN = 1024
_CRITIC_HEAD = "critic.4.weight"  # the critic mlp's last layer: one row, or one a robot (own_values)
ACTIVATION = nn.ReLU  # EPyMARL's; on one core torch's tanh cost as much as the layers themselves (profiled)
HOME_NUMBERS = 2  # a home is a cell, x and y, as a robot's vector begins (X, Y); and the way there, dx and dy
_CELL = slice(X, Y + 1)  # a robot's x and y, side by side in its vector
_ACTOR_IN = "actor.0.weight"  # the feed-forward actor's first layer: its inputs say whether the model has `home`


class RwareActorCritic(nn.Module):
    """(envs, robots, observation) -> logits (envs, robots, 5) and values (envs, robots); under MAPPO every
    robot's value is the team's.

    `position_scale` multiplies a robot's x and y (the vector's first two numbers, whole cells up to the
    warehouse's size, where every other number is 0 or 1) before the networks read them: (1 / columns, 1 / rows)
    puts them on the others' scale. It is saved with the weights (`input_scale`); a model saved before it existed
    read positions as they are (a scale of 1).

    `memory=True` gives the actor a GRU (EPyMARL's MAPPO has one: `use_rnn`): a robot sees 3 x 3 cells, and a
    memory of where it has looked could let it search for requested shelves. Its state (envs, robots, hidden) goes in
    and out of `step`; `forward` is for the feed-forward actor only.

    `own_values=True` (MAPPO only) makes the centralised critic give each robot the value of its own reward, one
    head a robot on every robot's vector, for a learner that credits each robot with its own deliveries.

    `home=True` makes each robot remember its shelf's home, the cell it lifted the shelf from (where it last stood
    unloaded: lifting does not move it), and gives the actor and the critic the way there, home minus the robot's
    cell (0, 0 while unloaded). A memory made by hand from the robot's own vectors, not learned: rware's robot sees
    3 x 3 cells, and a shelf carried back after its delivery needs a free cell, its home always one unless another
    robot filled it. Its state (envs, robots, 2), the home's x and y, goes in and out of `step` as the GRU's does;
    `forward` reads the vectors with the way home appended (`inputs`)."""

    def __init__(self, robots: int, obs_size: int, hidden: int = 128, algo: str = "mappo",
                 position_scale: tuple[float, float] | None = None, memory: bool = False, own_values: bool = False,
                 home: bool = False):
        super().__init__()
        if algo not in ALGOS:
            raise ValueError(f"algo must be one of {', '.join(ALGOS)}; got {algo!r}")
        if own_values and algo != "mappo":
            raise ValueError("own_values is MAPPO's: an IPPO critic values each robot on its own vector already")
        if memory and home:
            raise ValueError("memory and home: a model has one memory, the GRU or its shelf's home")
        self.robots, self.obs_size, self.hidden, self.algo, self.memory = robots, obs_size, hidden, algo, memory
        self.own_values, self.home = own_values, home
        self.inputs_size = obs_size + (HOME_NUMBERS if home else 0)  # a robot's vector as the networks read it
        if memory:
            self.encoder = nn.Sequential(orthogonal_linear(obs_size + robots, hidden, HIDDEN_GAIN), ACTIVATION())
            self.gru = nn.GRU(hidden, hidden)  # torch's loop over time (C++), not one Python call a step
            self.head = orthogonal_linear(hidden, len(ACTIONS), POLICY_GAIN)
        else:
            self.actor = mlp(self.inputs_size + robots, len(ACTIONS), POLICY_GAIN, hidden, ACTIVATION)
        critic_in = robots * self.inputs_size if algo == "mappo" else self.inputs_size + robots
        self.critic = mlp(critic_in, robots if own_values else 1, VALUE_GAIN, hidden, ACTIVATION)
        self.register_buffer("numbers", torch.eye(robots), persistent=False)
        scale = torch.ones(self.inputs_size)
        if position_scale is not None:
            scale[_CELL] = torch.tensor(position_scale)
            if home:
                scale[obs_size:] = torch.tensor(position_scale)  # the way home, in cells as x and y are
        self.register_buffer("input_scale", scale)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits and values of robot vectors (..., robots, inputs_size): rware's, and with `home` the way home."""
        if self.memory:
            raise TypeError("a model with memory acts through step(obs, state)")
        own, values = self._read(obs)
        return self.actor(own), values

    @property
    def remembers(self) -> bool:
        """Whether it carries a state from step to step (a GRU's or the shelves' homes)."""
        return self.memory or self.home

    def initial_state(self, envs: int) -> torch.Tensor | None:
        """The memory at an episode's start (zeros; a home is set at the first step, every robot unloaded then),
        None without memory."""
        if self.home:
            return torch.zeros(envs, self.robots, HOME_NUMBERS)
        return torch.zeros(envs, self.robots, self.hidden) if self.memory else None

    def inputs(self, obs: torch.Tensor, state: torch.Tensor | None) -> torch.Tensor:
        """The vectors the networks read after `obs` with the memory `state` after it: with `home`, each robot's
        way home appended (the shelf's home minus its cell); rware's vectors as they are otherwise."""
        if not self.home:
            return obs
        return torch.cat([obs, state - obs[..., _CELL]], dim=-1)

    def step(self, obs: torch.Tensor, state: torch.Tensor | None
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """One step of every robot: logits, values and the memory after it (None without memory)."""
        if self.home:
            carrying = obs[..., CARRYING:CARRYING + 1] > 0
            state = torch.where(carrying, state, obs[..., _CELL])  # unloaded: its cell is the next home
            return (*self.forward(self.inputs(obs, state)), state)
        if not self.memory:
            return (*self.forward(obs), None)
        own, values = self._read(obs)
        envs = obs.shape[0]
        _, state = self.gru(self.encoder(own).reshape(1, envs * self.robots, -1),
                            state.reshape(1, envs * self.robots, -1))
        state = state.reshape(envs, self.robots, -1)
        return self.head(state), values, state

    def sequence(self, obs: torch.Tensor, state: torch.Tensor, starts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits and values of T steps (T, envs, robots, ...) from the memory before the first, set to zeros where
        an episode starts (`starts` (T, envs)): the update's pass through time, gradients through the memory. The
        GRU runs over the stretches between steps where some episode starts (RwareWorld's envs start together:
        one or two stretches a rollout); the layers before and after it, and the critic, take all T at once."""
        steps, envs = obs.shape[:2]
        own, values = self._read(obs.reshape(steps * envs, *obs.shape[2:]))
        encoded = self.encoder(own).reshape(steps, envs * self.robots, -1)
        keep = (~starts).repeat_interleave(self.robots, dim=1)[..., None].to(encoded.dtype)  # 0 where one starts
        cuts = [0, *(t for t in range(1, steps) if bool(starts[t].any())), steps]
        state, outputs = state.reshape(1, envs * self.robots, -1), []
        for begin, end in zip(cuts, cuts[1:]):
            out, state = self.gru(encoded[begin:end], state * keep[begin])
            outputs.append(out)
        logits = self.head(torch.cat(outputs)).reshape(steps, envs, self.robots, -1)
        return logits, values.reshape(steps, envs, self.robots)

    def _read(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each robot's scaled vector and number (the actor's input), and the critic's values."""
        envs = obs.shape[0]
        obs = obs * self.input_scale
        own = torch.cat([obs, self.numbers.expand(envs, -1, -1)], dim=-1)
        if self.algo == "mappo":
            return own, self.critic(obs.reshape(envs, -1)).expand(envs, self.robots)  # own_values: one a robot
        return own, self.critic(own).squeeze(-1)


def save_rware_model(path, model: RwareActorCritic, *, task: str, sensor_range: int, training_steps: int,
                     train_config: dict) -> dict:
    """Write the model and its metadata atomically (a crash leaves the old file); return the metadata."""
    metadata = {"format_version": FORMAT, "world": WORLD, "task": task, "algo": model.algo, "hidden": model.hidden,
                "sensor_range": sensor_range, "training_steps": int(training_steps), "train_config": train_config,
                "saved_at": datetime.now(timezone.utc).isoformat(timespec="seconds")}
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    write_atomically(Path(path), {"metadata": metadata, "state_dict": state})
    return metadata


def load_rware_model(path, task: str | None = None) -> tuple[RwareActorCritic, dict]:
    """The model (eval mode) and metadata at `path`: CheckpointError if it is not an RWARE model, or one of
    another task than `task` (robots and warehouse must match: the actor reads absolute positions)."""
    source = str(path)
    metadata, state = payload_of(read_bytes(Path(path)), source)
    if not isinstance(metadata, dict):
        raise CheckpointError(f"{source}: metadata must be a dict, found {type(metadata).__name__}")
    try:
        check_world(metadata, WORLD)
    except CheckpointError as err:
        raise CheckpointError(f"{source}: {err}") from None
    _check_metadata(metadata, source)
    if task is not None and metadata["task"] != task:
        raise CheckpointError(f"{source}: a model of {metadata['task']}, this world is {task}")
    trained = parse_task(metadata["task"])
    # the weights say whether the actor has memory and whether the critic values each robot's own reward
    memory = isinstance(state, dict) and "gru.weight_ih_l0" in state
    head = state.get(_CRITIC_HEAD) if isinstance(state, dict) else None
    own_values = metadata["algo"] == "mappo" and trained.robots > 1 and getattr(head, "shape", (1,))[0] == trained.robots
    obs_size = observation_size(metadata["sensor_range"])
    actor_in = state.get(_ACTOR_IN) if isinstance(state, dict) else None
    home = not memory and getattr(actor_in, "shape", (0, 0))[-1] == obs_size + HOME_NUMBERS + trained.robots
    model = RwareActorCritic(trained.robots, obs_size, metadata["hidden"], metadata["algo"], memory=memory,
                             own_values=own_values, home=home)
    if isinstance(state, dict) and "input_scale" not in state:  # saved before positions were scaled: raw
        state = {**state, "input_scale": torch.ones(model.inputs_size)}
    try:
        model.load_state_dict(state)
        if not bool(torch.isfinite(model.input_scale).all() and (model.input_scale > 0).all()):
            raise CheckpointError(f"{source}: input_scale must be finite and positive")
    except (RuntimeError, TypeError, AttributeError) as err:
        raise CheckpointError(f"{source}: weights do not fit an RWARE {metadata['algo']} model of "
                              f"{metadata['task']}: {str(err).splitlines()[0][:200]}") from None
    return model.eval(), metadata


def _check_metadata(metadata: dict, source: str) -> None:
    if set(metadata) != set(_METADATA):
        raise CheckpointError(f"{source}: RWARE metadata keys must be {', '.join(_METADATA)}; got "
                              f"{', '.join(sorted(map(str, metadata)))[:200]}")
    for key, kind in _METADATA.items():
        if not isinstance(metadata[key], kind) or isinstance(metadata[key], bool):
            raise CheckpointError(f"{source}: RWARE metadata {key!r} must be {kind.__name__}")
    if metadata["format_version"] != FORMAT:
        raise CheckpointError(f"{source}: RWARE checkpoint format {metadata['format_version']}, this code reads {FORMAT}")
    if metadata["algo"] not in ALGOS or not 1 <= metadata["hidden"] <= MAX_HIDDEN \
            or not 1 <= metadata["sensor_range"] <= 5:
        raise CheckpointError(f"{source}: RWARE metadata out of range (algo {metadata['algo']!r}, hidden "
                              f"{metadata['hidden']}, sensor_range {metadata['sensor_range']})")
    try:
        parse_task(metadata["task"])
    except ValueError as err:
        raise CheckpointError(f"{source}: {err}") from None


class RwarePolicy:
    """Acts in an RwareWorld with a trained model: actions (envs, robots) of RWARE's vocabulary. A model with
    memory remembers from one call to the next: one policy plays one run of episodes that start together (as
    an RwareWorld's do); `reset()` forgets, for episodes that start afresh."""

    def __init__(self, model: RwareActorCritic, deterministic: bool = False, seed: int = 0):
        self.model, self.deterministic = model, deterministic
        self.generator = torch.Generator().manual_seed(seed)
        self.state = None

    def reset(self) -> None:
        self.state = None

    def act(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            if self.model.remembers and (self.state is None or self.state.shape[0] != obs.shape[0]):
                self.state = self.model.initial_state(obs.shape[0])
            logits, _, self.state = self.model.step(torch.from_numpy(obs), self.state)
            actions, _ = sample_actions(logits, self.deterministic, self.generator)
        return actions.numpy()
