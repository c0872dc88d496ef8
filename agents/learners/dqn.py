"""DQN on the batched engine (the paper's Figure 4): epsilon-greedy exploration decayed linearly, a
target network, double DQN (the online network picks the next action, the target network values it)
and proportional prioritised replay (Schaul et al. 2016) on a numpy sum-tree; each part switchable.

The maths are pure functions (td_targets, priorities, sampling_probabilities, importance_weights,
linear_schedule) and the sum-tree a small class, apart from the loop (DQNTrainer), as agents.learners.ppo is
apart from agents.learners.trainer. Every robot of every env is one transition a step, so E envs x N robots
share one Q network; the paper's runs have N = 1. A truncation (the lives run out, a time limit)
bootstraps from the episode's true last state; only a termination (every tile clean) does not.
`DQNTrainer.run()` yields one record per `steps_per_record` engine steps with the keys Trainer.run()
gives (timesteps, team_reward, episode_length, episodes, completed, ...), so the same curve code
reads both.
"""
from __future__ import annotations

import copy
import os
import time
from dataclasses import dataclass
from typing import Iterator

import numpy as np
import torch
from torch import nn

from agents.learners.trainer import TrainConfig, TrainingDiverged
from warehouse.engine import Engine, WorldConfig
from warehouse.paths import N_ACTIONS
from warehouse.settings import SEED_RANGE, SettingError, check_settings, like, setting

WORLD_FIELDS = ("n_robots", "layout", "task", "max_steps", "map_pool", "solver_features", "reward_changes")


# ----------------------------------------------------------------- the maths

def linear_schedule(start: float, end: float, step, span: int) -> float:
    """`start` moving linearly to `end` over `span` steps, then `end` (epsilon, the IS exponent beta)."""
    share = min(max(float(step) / span, 0.0), 1.0) if span > 0 else 1.0
    return start + share * (end - start)


def td_targets(rewards: torch.Tensor, terminated: torch.Tensor, next_q_online: torch.Tensor,
               next_q_target: torch.Tensor, gamma: float, double: bool) -> torch.Tensor:
    """r + gamma * (1 - terminated) * Q_target(s', a'), with a' = argmax Q_target(s') (plain DQN) or
    argmax Q_online(s') (double DQN: the online network picks, the target network values, so one
    network's overestimate is not both chosen and believed). Q values are (B, A)."""
    chooser = next_q_online if double else next_q_target
    best = chooser.argmax(dim=1, keepdim=True)
    next_value = next_q_target.gather(1, best).squeeze(1)
    return rewards + gamma * (1.0 - terminated.to(rewards.dtype)) * next_value


def priorities(td_errors: np.ndarray, eps: float) -> np.ndarray:
    """p_i = |delta_i| + eps: every transition keeps some chance of being replayed."""
    return np.abs(td_errors) + eps


def sampling_probabilities(prios: np.ndarray, alpha: float) -> np.ndarray:
    """P(i) = p_i^alpha / sum_k p_k^alpha (alpha 0: uniform)."""
    scaled = prios ** alpha
    return scaled / scaled.sum()


def importance_weights(probs: np.ndarray, size: int, beta: float) -> np.ndarray:
    """w_i = (size * P(i))^-beta / max_j w_j over the batch: corrects the bias of replaying by priority
    (fully at beta 1) and only ever scales the step down."""
    weights = (size * probs) ** -beta
    return weights / weights.max()


class SumTree:
    """Priorities (already raised to alpha) in a binary tree of sums, over a power-of-two number of
    leaves: updating B leaves and finding B prefix sums are log2(capacity) vectorised steps each."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.leaves = 1 << max(0, (capacity - 1).bit_length())
        self.tree = np.zeros(2 * self.leaves)  # node k's children are 2k and 2k + 1; the root is node 1

    @property
    def total(self) -> float:
        return float(self.tree[1])

    def get(self, indices: np.ndarray) -> np.ndarray:
        return self.tree[self.leaves + np.asarray(indices)]

    def update(self, indices: np.ndarray, values: np.ndarray) -> None:
        """Set leaves `indices` to `values` (a repeated index keeps its last value), then each level's sums."""
        nodes = self.leaves + np.asarray(indices)
        self.tree[nodes] = values
        nodes = np.sort(nodes)
        while nodes[0] > 1:
            nodes //= 2  # parents stay sorted: repeats are neighbours
            nodes = nodes[np.concatenate(([True], nodes[1:] != nodes[:-1]))]
            self.tree[nodes] = self.tree[2 * nodes] + self.tree[2 * nodes + 1]

    def find(self, prefix: np.ndarray) -> np.ndarray:
        """The leaf whose span of the running sum holds each value of `prefix` (in [0, total))."""
        prefix = np.array(prefix, dtype=np.float64)
        nodes = np.ones(len(prefix), dtype=np.int64)
        while nodes[0] < self.leaves:
            left = 2 * nodes
            right = prefix >= self.tree[left]
            prefix -= np.where(right, self.tree[left], 0.0)
            nodes = left + right
        # float round-off can land past the last filled leaf (an empty one): take the last filled
        return np.minimum(nodes - self.leaves, self.capacity - 1)


# ----------------------------------------------------------------- replay

class ReplayBuffer:
    """The last `capacity` transitions as preallocated arrays; uniform sampling, or proportional to
    priority with importance-sampling weights when `alpha` is given."""

    def __init__(self, capacity: int, obs_size: int, rng: np.random.Generator, alpha: float | None = None,
                 eps: float = 1e-6):
        self.capacity, self.rng, self.alpha, self.eps = capacity, rng, alpha, eps
        self.obs = np.zeros((capacity, obs_size), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_size), dtype=np.float32)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=bool)
        self.size = self.next = 0
        self.tree = SumTree(capacity) if alpha is not None else None
        self.max_priority = 1.0  # new transitions get the largest priority yet: each is replayed soon

    def add(self, obs, actions, rewards, next_obs, terminated) -> None:
        """Append a batch of transitions (B rows each), overwriting the oldest once full."""
        slots = (self.next + np.arange(len(actions))) % self.capacity
        self.obs[slots], self.next_obs[slots] = obs, next_obs
        self.actions[slots], self.rewards[slots], self.terminated[slots] = actions, rewards, terminated
        self.next = int((self.next + len(actions)) % self.capacity)
        self.size = min(self.size + len(actions), self.capacity)
        if self.tree is not None:
            self.tree.update(slots, np.full(len(slots), self.max_priority ** self.alpha))

    def sample(self, batch: int, beta: float) -> tuple[np.ndarray, np.ndarray]:
        """(slots, importance weights) of a batch: stratified over the priority mass (one draw from each
        of `batch` equal segments), or uniform with weights 1."""
        if self.tree is None:
            return self.rng.integers(self.size, size=batch), np.ones(batch, dtype=np.float32)
        segment = self.tree.total / batch
        # round-off may carry a draw past the filled slots (priority 0): those take the last filled one
        slots = np.minimum(self.tree.find((np.arange(batch) + self.rng.random(batch)) * segment), self.size - 1)
        probs = self.tree.get(slots) / self.tree.total
        return slots, importance_weights(probs, self.size, beta).astype(np.float32)

    def update_priorities(self, slots: np.ndarray, td_errors: np.ndarray) -> None:
        """New priorities |delta| + eps for the replayed transitions."""
        if self.tree is None:
            return
        prios = priorities(td_errors, self.eps)
        self.max_priority = max(self.max_priority, float(prios.max()))
        self.tree.update(slots, prios ** self.alpha)

    def batch(self, slots: np.ndarray) -> tuple[torch.Tensor, ...]:
        """(obs, actions, rewards, next_obs, terminated) of `slots` as tensors."""
        return tuple(torch.from_numpy(x[slots]) for x in
                     (self.obs, self.actions, self.rewards, self.next_obs, self.terminated))


# ----------------------------------------------------------------- settings

@dataclass
class DQNConfig:
    """Every knob of a DQN run, each declared once (the world's as TrainConfig declares them)."""

    GROUPS = {"world": "the warehouses trained in (as TrainConfig's)", "learner": "DQN and its replay",
              "budget": "how long it trains", "run": "seeding and threads"}

    n_robots: int = like(TrainConfig, "n_robots", default=1)  # the paper's DQN runs: one robot
    layout: str = like(TrainConfig, "layout", default="paper12")
    task: str = like(TrainConfig, "task", default="cleaning")
    max_steps: int | None = like(TrainConfig, "max_steps", default=None, generated=True)
    map_pool: int = like(TrainConfig, "map_pool")
    solver_features: bool = like(TrainConfig, "solver_features")
    reward_changes: tuple[str, ...] | None = like(TrainConfig, "reward_changes")
    n_envs: int = setting(16, "warehouses stepped together (each step adds envs x robots transitions)",
                          flag="--envs", low=1, high=4096, group="learner")
    hidden: int = setting(128, "width of the Q network's two hidden layers", flag="--hidden", low=1, high=4096,
                          group="learner")
    lr: float = setting(5e-4, "Adam learning rate", flag="--lr", low=0.0, high=1.0, low_open=True, group="learner")
    gamma: float = setting(0.99, "discount", flag="--gamma", low=0.0, high=1.0, group="learner")
    buffer_size: int = setting(100_000, "transitions the replay keeps", flag="--buffer", low=1, high=10**7,
                               group="learner")
    batch_size: int = setting(128, "transitions per gradient step", flag="--batch", low=1, high=65_536,
                              group="learner")
    learning_starts: int = setting(2_000, "transitions gathered before the first gradient step",
                                   flag="--learning-starts", low=0, high=10**9, group="learner")
    train_every: int = setting(1, "engine steps between gradient steps", flag="--train-every", low=1, high=10_000,
                               group="learner")
    target_every: int = setting(500, "gradient steps between copies of the online network to the target",
                                flag="--target-every", low=1, high=10**7, group="learner")
    epsilon_start: float = setting(1.0, "exploration rate at the start", flag="--epsilon-start", low=0.0, high=1.0,
                                   group="learner")
    epsilon_end: float = setting(0.05, "exploration rate after the decay", flag="--epsilon-end", low=0.0, high=1.0,
                                 group="learner")
    epsilon_fraction: float = setting(0.3, "share of the budget over which epsilon decays linearly",
                                      flag="--epsilon-fraction", low=0.0, high=1.0, group="learner")
    double: bool = setting(True, "double DQN targets (the flag: plain DQN's max over the target network)",
                           flag="--no-double", flag_sets=False, group="learner")
    prioritised: bool = setting(True, "proportional prioritised replay (the flag: uniform replay)",
                                flag="--uniform-replay", flag_sets=False, group="learner")
    alpha: float = setting(0.6, "priority exponent: P(i) ~ p_i^alpha", flag="--alpha", low=0.0, high=1.0,
                           group="learner")
    beta_start: float = setting(0.4, "importance-sampling exponent at the start, annealed linearly to 1",
                                flag="--beta", low=0.0, high=1.0, group="learner")
    priority_eps: float = setting(1e-6, "added to |TD error| so no priority is 0", flag="--priority-eps", low=0.0,
                                  high=1.0, low_open=True, group="learner")
    max_grad_norm: float = setting(10.0, "gradient-norm clip", flag="--max-grad-norm", low=0.0, high=1e6,
                                   low_open=True, group="learner")
    steps_per_record: int = setting(100, "engine steps between records (the curves' points)",
                                    flag="--steps-per-record", low=1, high=100_000, group="learner")
    total_timesteps: int = setting(200_000, "budget in env steps (envs x engine steps)", flag="--timesteps", low=1,
                                   high=10**10, group="budget")
    seed: int = setting(0, "seeds the world, the network, exploration and replay", flag="--seed",
                        low=SEED_RANGE[0], high=SEED_RANGE[1], group="run")
    torch_threads: int | None = setting(None, "torch threads; None: min(2, cpu count)", flag="--threads", low=1,
                                        high=256, group="run")

    def validate(self) -> "DQNConfig":
        """SettingError naming the field if anything is out of range (the world's by TrainConfig's rules)."""
        check_settings(self)
        if self.epsilon_end > self.epsilon_start:
            raise SettingError("epsilon_end", f"epsilon_end must be at most epsilon_start ({self.epsilon_start}), "
                                              f"got {self.epsilon_end}")
        if self.batch_size > self.buffer_size:
            raise SettingError("batch_size", f"batch_size must be at most buffer_size ({self.buffer_size:,}), got "
                                             f"{self.batch_size:,}")
        self.world_config()
        return self

    def world_config(self) -> WorldConfig:
        """The world, made and checked by TrainConfig from the same settings (one place for the rules)."""
        train = TrainConfig(**{name: getattr(self, name) for name in WORLD_FIELDS}, n_envs=self.n_envs,
                            minibatches=1)
        return train.validate().world_config()


# ----------------------------------------------------------------- the loop

def q_network(obs_size: int, hidden: int) -> nn.Sequential:
    """obs -> hidden -> hidden -> one Q value per move (ReLU, as DQN's networks are)."""
    return nn.Sequential(nn.Linear(obs_size, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, N_ACTIONS))


class DQNTrainer:
    """DQN for the robots of a batched engine. Iterate `run()` for one record per `steps_per_record`
    engine steps; `stop()` ends the run after the record in progress."""

    def __init__(self, config: DQNConfig | None = None):
        self.config = cfg = (config or DQNConfig()).validate()
        torch.set_num_threads(cfg.torch_threads or min(2, os.cpu_count() or 1))
        self.engine = Engine(cfg.world_config(), n_envs=cfg.n_envs, seed=cfg.seed)
        self.rng = np.random.default_rng([cfg.seed, 2])  # exploration and replay sampling
        with torch.random.fork_rng():  # seeded init without touching the caller's global RNG
            torch.manual_seed(cfg.seed)
            self.online = q_network(self.engine.obs_size, cfg.hidden)
        self.target = copy.deepcopy(self.online).requires_grad_(False)
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=cfg.lr)
        self.replay = ReplayBuffer(cfg.buffer_size, self.engine.obs_size, self.rng,
                                   cfg.alpha if cfg.prioritised else None, cfg.priority_eps)
        self.obs = self.engine.observe().reshape(-1, self.engine.obs_size)
        self.timesteps = self.updates = self.gradient_steps = 0
        self.wall_time = 0.0
        self._stop = False
        self._logs: list[tuple[float, float, float]] = []  # (loss, mean Q, mean |TD error|) since the last record

    def stop(self) -> None:
        """Ask the run to end after the record in progress."""
        self._stop = True

    def run(self) -> Iterator[dict]:
        """Train until the budget is spent or stop() is called, yielding a record every steps_per_record steps."""
        while not self._stop and self.timesteps < self.config.total_timesteps:
            yield self.train_block()

    @property
    def epsilon(self) -> float:
        cfg = self.config
        return linear_schedule(cfg.epsilon_start, cfg.epsilon_end, self.timesteps,
                               int(cfg.epsilon_fraction * cfg.total_timesteps))

    @property
    def beta(self) -> float:
        return linear_schedule(self.config.beta_start, 1.0, self.timesteps, self.config.total_timesteps)

    def train_block(self) -> dict:
        """`steps_per_record` engine steps, each acting, storing and (every train_every) learning; its record."""
        start = time.perf_counter()
        steps = 0
        while steps < self.config.steps_per_record and self.timesteps < self.config.total_timesteps:
            self.env_step()
            steps += 1
            if self.replay.size >= max(self.config.learning_starts, self.config.batch_size) and \
                    (self.timesteps // self.engine.n_envs) % self.config.train_every == 0:
                self.learn()
        elapsed = time.perf_counter() - start
        self.wall_time += elapsed
        self.updates += 1
        return {"update": self.updates, "timesteps": self.timesteps, "wall_time": round(self.wall_time, 3),
                "epsilon": self.epsilon, "gradient_steps": self.gradient_steps,
                "agent_steps_per_s": steps * self.engine.n_envs * self.engine.n_robots / elapsed,
                **episode_metrics(self.engine), **self._pop_logs()}

    @torch.inference_mode()
    def act(self, obs: np.ndarray, epsilon: float) -> np.ndarray:
        """Epsilon-greedy moves of (B, D) observations: the greedy move, or with probability epsilon a random one."""
        greedy = self.online(torch.from_numpy(obs)).argmax(dim=1).numpy()
        explore = self.rng.random(len(obs)) < epsilon
        return np.where(explore, self.rng.integers(N_ACTIONS, size=len(obs)), greedy)

    def env_step(self):
        """One engine step of every env; its transitions into the replay (next state: the true last one).
        Returns the engine's StepResult."""
        engine, size = self.engine, self.engine.obs_size
        actions = self.act(self.obs, self.epsilon)
        result = engine.step(actions.reshape(engine.n_envs, engine.n_robots))
        terminated = np.repeat(result.terminated, engine.n_robots)  # a truncation is bootstrapped: not stored
        self.replay.add(self.obs, actions, result.rewards.reshape(-1), result.final_obs.reshape(-1, size), terminated)
        self.obs = result.obs.reshape(-1, size)
        self.timesteps += engine.n_envs
        return result

    def learn(self) -> None:
        """One gradient step on a replayed batch: Huber loss to the TD targets, weighted by importance."""
        cfg = self.config
        slots, weights = self.replay.sample(cfg.batch_size, self.beta)
        obs, actions, rewards, next_obs, terminated = self.replay.batch(slots)
        with torch.no_grad():
            next_q_online = self.online(next_obs) if cfg.double else None
            targets = td_targets(rewards, terminated, next_q_online, self.target(next_obs), cfg.gamma, cfg.double)
        q = self.online(obs).gather(1, actions[:, None]).squeeze(1)
        loss = (torch.from_numpy(weights) * nn.functional.smooth_l1_loss(q, targets, reduction="none")).mean()
        if not torch.isfinite(loss):
            raise TrainingDiverged(f"non-finite loss ({loss.item()}) at gradient step {self.gradient_steps + 1}; "
                                   "try a smaller learning rate")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.online.parameters(), cfg.max_grad_norm)
        self.optimizer.step()
        td_errors = (targets - q).detach().numpy()
        self.replay.update_priorities(slots, td_errors)
        self.gradient_steps += 1
        if self.gradient_steps % cfg.target_every == 0:
            self.target.load_state_dict(self.online.state_dict())
        self._logs.append((loss.item(), float(q.detach().mean()), float(np.abs(td_errors).mean())))

    def _pop_logs(self) -> dict:
        logs, self._logs = self._logs, []
        if not logs:
            return {"loss": None, "q_mean": None, "td_error": None}
        loss, q_mean, td_error = np.mean(logs, axis=0).tolist()
        return {"loss": loss, "q_mean": q_mean, "td_error": td_error}


def episode_metrics(engine: Engine) -> dict:
    """Means over the episodes finished since the last call (None when none finished), as Trainer's records say them."""
    finished = engine.pop_finished()
    count = len(finished["length"])
    mean = (lambda key: float(finished[key].mean())) if count else (lambda key: None)
    return {"episodes": count, "team_reward": mean("team_reward"), "deliveries": mean("deliveries"),
            "cleaned": mean("cleaned"), "collisions": mean("collisions"), "episode_length": mean("length"),
            "completed": mean("completed"), "lives_left": mean("lives_left")}

