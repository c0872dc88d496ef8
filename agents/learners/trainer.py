"""TrainConfig + Trainer: PPO on the batched engine for any learner architecture (IPPO by
default) — rollouts, GAE, PPO updates, a metric stream."""
from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import asdict, dataclass
from typing import Iterator

import numpy as np
import torch

from agents.learners import ppo
from agents.learners.checkpoint import load_checkpoint, save_checkpoint
from agents.learners.networks import (
    ARCHS,
    check_arch,
    clip_grad_norm_per_robot,
    log_prob_and_entropy,
    make_network,
    preference_order,
    sample_actions,
)
from agents.planning.planner import PIBTPolicy
from warehouse.engine import MAX_FLEET, Engine, WorldConfig
from warehouse.layouts import get_layout
from warehouse.maps import check_pool_layout
from warehouse.settings import (
    SEED_RANGE,
    SettingError,
    check_int,
    check_settings,
    field_help,
    grouped,
    like,
    markdown_table,
    setting,
    shown,
    split_evenly,
)
from warehouse.tasks import TASKS, check_episode_end, reward_names, task_rewards
from warehouse.view import check_image, check_view

# Named settings: ours (the TrainConfig defaults), the paper's (Yi et al.'s PPO settings), and the
# coordinator that sees the map (the shipped view.pt: one narrow shared network on a 7 x 7 view).
PRESETS = {
    "default": {},
    "paper": {"lr": 1.5e-4, "gamma": 0.995, "target_kl": 0.0325, "entropy_coef": 1e-4},
    "view": {"arch": "shared", "view": 7, "hidden": 64},
}
REWARD_NAMES_TEXT = "; ".join(f"{task}: {' '.join(reward_names(task))}" for task in TASKS)  # what --reward may change
CONVERGED_RISE = 0.01  # converge_updates: a rise of less than this share of the earlier mean is no rise
REWARD_LIMIT = 1e6  # a changed reward's size at most: float32 sums of it over long episodes stay finite


@dataclass
class TrainConfig:
    """Every knob of a training run, each declared once with its default, help, range and flag (the app's
    Start button uses these defaults; agents.experiments.train makes its flags from them)."""

    GROUPS = {  # the parts of a run, as the help and the docs table show them (unannotated: not a field)
        "world": "the warehouses trained in: WorldConfig's settings (world_config() passes them on), the worlds "
                 "trained on at once, the rewards and the shield",
        "learner": "the networks and PPO",
        "budget": "how long it trains",
        "run": "seeding and threads",
    }

    n_robots: int = like(WorldConfig, "n_robots", group="world")
    robot_counts: tuple[int, ...] | None = setting(
        None, "shared arch only: train on worlds of these robot counts at once (envs split between them)",
        flag="--robot-counts", group="world")
    layout: str = like(WorldConfig, "layout", group="world")
    task: str = like(WorldConfig, "task", group="world")
    max_steps: int | None = like(WorldConfig, "max_steps", high=100_000, generated=False, group="world")
    map_pool: int = like(WorldConfig, "map_pool", group="world")
    solver_features: bool = like(WorldConfig, "solver_features", group="world")
    view: int = like(WorldConfig, "view", group="world")
    view_channels: tuple[str, ...] | None = like(WorldConfig, "view_channels", group="world")
    image: bool = like(WorldConfig, "image", group="world")
    layouts: tuple[str, ...] | None = setting(
        None, "shared arch only: train on all these maps at once (x robot_counts)", flag="--layouts", group="world")
    shield: bool = setting(False, "the collision shield (PIBT over the sampled move orderings) is part of the world",
                           flag="--shield", group="world")
    shared_delivery: bool = setting(True, "delivery: every robot earns each delivery (True); the flag: only the "
                                    "robot that delivers earns it", flag="--own-deliveries", flag_sets=False,
                                    group="world")
    reward_changes: tuple[str, ...] | None = setting(
        None, f"rewards changed from the task's table, NAME=VALUE each ({REWARD_NAMES_TEXT}); shared_delivery is "
              "its own setting", flag="--reward", metavar="NAME=VALUE", group="world")
    arch: str = setting("independent", "independent, shared (one for all), team-obs (sees the others), central "
                        "(joint)", flag="--arch", choices=ARCHS, group="learner")
    hidden: int = setting(128, "width of the networks' two hidden layers", flag="--hidden", low=1, high=4096,
                          group="learner")
    n_envs: int = setting(64, "warehouses stepped together", flag="--envs", low=1, high=4096, group="learner")
    rollout_steps: int = setting(100, "steps per env between updates", flag="--rollout-steps", low=1, high=10_000,
                                 group="learner")
    epochs: int = setting(4, "passes over each rollout", flag="--epochs", low=1, high=100, group="learner")
    minibatches: int = setting(8, "minibatches per pass (at most envs x rollout steps)", flag="--minibatches",
                               low=1, high=4096 * 10_000, group="learner")
    lr: float = setting(2.5e-3, "Adam learning rate", flag="--lr", low=0.0, high=1.0, low_open=True, group="learner")
    anneal_lr: bool = setting(False, "decay the learning rate linearly to 0 over the budget", flag="--anneal-lr",
                              group="learner")
    gamma: float = setting(0.99, "discount", flag="--gamma", low=0.0, high=1.0, group="learner")
    gae_lambda: float = setting(0.95, "GAE lambda", flag="--gae-lambda", low=0.0, high=1.0, group="learner")
    clip: float = setting(0.2, "PPO ratio clip", flag="--clip", low=0.0, high=10.0, low_open=True, group="learner")
    value_coef: float = setting(0.5, "critic loss weight", flag="--value-coef", low=0.0, high=100.0, group="learner")
    entropy_coef: float = setting(0.01, "entropy bonus weight", flag="--entropy-coef", low=0.0, high=10.0,
                                  group="learner")
    max_grad_norm: float = setting(0.5, "gradient-norm clip (per robot for independent networks)",
                                   flag="--max-grad-norm", low=0.0, high=1e6, low_open=True, group="learner")
    target_kl: float | None = setting(None, "stop an update's epochs once approx KL passes this (paper: 0.0325)",
                                      flag="--target-kl", low=0.0, high=10.0, low_open=True, group="learner")
    init_checkpoint: str | None = setting(None, "start from this model's weights (same arch, robots, observation)",
                                          flag="--init", group="learner")
    total_timesteps: int | None = setting(200_000, "budget in env steps (envs x steps); None for no cap",
                                          flag="--timesteps", low=1, high=10**10, generated=False, group="budget")
    time_budget_s: float | None = setting(None, "budget in wall-clock seconds; None for no cap", flag="--minutes",
                                          low=0.0, high=7 * 24 * 3600.0, low_open=True, generated=False,
                                          group="budget")
    converge_updates: int | None = setting(
        None, "also stop once the reward per episode has stopped rising: the mean of the last N updates with episodes "
              f"is less than {CONVERGED_RISE:.0%} above the mean of the N before (the paper trained to convergence)",
        flag="--converge", low=2, high=10_000, group="budget")
    seed: int = setting(0, "seeds the world, the networks and the sampling", flag="--seed", low=SEED_RANGE[0],
                        high=SEED_RANGE[1], group="run")
    torch_threads: int | None = setting(None, "torch threads; None: min(2, cpu count), waiting passively",
                                        flag="--threads", low=1, high=256, group="run")

    def validate(self) -> "TrainConfig":
        """Raise ValueError (a SettingError naming the field, where one field is to blame) if anything is out
        of range: every field by its declaration, then the rules between fields."""
        check_settings(self)
        self.rewards()  # reward_changes: names of the task's table, finite numbers
        check_episode_end(self.task, self.max_steps)
        if self.minibatches > self.n_envs * self.rollout_steps:
            raise SettingError("minibatches", f"minibatches must be at most n_envs x rollout_steps "
                                              f"({self.n_envs * self.rollout_steps}), got {self.minibatches}")
        check_arch(self.arch, self.n_robots)
        check_view(self.view, self.view_channels)
        check_image(self.image, self.view, *get_layout(self.layout).grid.shape)
        if self.shield and self.arch == "central":
            raise SettingError("shield", "shield needs per-robot moves to order: use it with independent, shared or "
                                         "team-obs, not central")
        if self.robot_counts is not None:
            self._check_robot_counts()
        if self.layouts is not None:
            self._check_layouts()
        get_layout(self.layout).check_robot_count(self.n_robots)
        check_pool_layout(get_layout(self.layout), self.map_pool)  # before the engine is built (its size: there)
        return self

    def _check_layouts(self) -> None:
        layouts = self.layouts
        if self.arch != "shared":
            raise ValueError("layouts needs arch='shared' (one network that drives on every map)")
        if isinstance(layouts, str) or not isinstance(layouts, (tuple, list)) or not layouts:
            raise ValueError(f"layouts must be a non-empty list of layout names, got {layouts!r}")
        sizes = {get_layout(name).grid.shape for name in layouts}
        if len(sizes) > 1 and not self.view:
            raise ValueError("layouts of different sizes need a view (view=K): the 13-number observation is "
                             "scaled by the map's size")
        if self.n_envs < len(self.worlds()):
            raise ValueError(f"n_envs ({self.n_envs}) must be at least the number of worlds, layouts x robot_counts "
                             f"({len(self.worlds())})")
        counts = "n_robots" if self.robot_counts is None else "robot_counts"  # the field the counts came from
        for layout, n in self.worlds():
            get_layout(layout).check_robot_count(n, counts)

    def _check_robot_counts(self) -> None:
        counts = self.robot_counts
        if self.arch != "shared":
            raise ValueError("robot_counts needs arch='shared' (an independent model has one network per robot)")
        for n in counts:  # (check_settings has made sure it is a non-empty list of integers)
            check_int("robot_counts", n, 1, MAX_FLEET, expected=f"a list of integers from 1 to {MAX_FLEET:,}")
        if self.n_envs < len(counts):
            raise ValueError(f"n_envs ({self.n_envs}) must be at least the number of robot_counts ({len(counts)})")
        if self.layouts is None:  # else every (layout, count) pair is checked with the layouts
            for n in counts:
                get_layout(self.layout).check_robot_count(int(n), "robot_counts")

    @classmethod
    def preset(cls, name: str, **overrides) -> "TrainConfig":
        """A config with the named preset's settings (see PRESETS), then `overrides` on top."""
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
        return cls(**{**PRESETS[name], **overrides})

    def world_config(self, layout: str | None = None, n_robots: int | None = None) -> WorldConfig:
        """The WorldConfig of one world trained on (a (layout, n_robots) of worlds(); by default `layout` with
        `n_robots`): every "world" setting that WorldConfig has, as it is, and the reward table. So a world
        setting added to WorldConfig and declared here with like(...) reaches the engine with nothing else edited."""
        has = {f.name for f in dataclasses.fields(WorldConfig)}
        world = {f.name: getattr(self, f.name) for f in grouped(type(self)).get("world", []) if f.name in has}
        return WorldConfig(**{**world, "layout": self.layout if layout is None else layout,
                              "n_robots": self.n_robots if n_robots is None else n_robots, "rewards": self.rewards()})

    def rewards(self):
        """The task's reward table: its defaults, shared_delivery (where the task has it), then reward_changes.
        A SettingError naming reward_changes if the table refuses them (cleaning: growth must be positive)."""
        changes = self.reward_changes_by_name()
        try:
            return task_rewards(self.task, shared_delivery=self.shared_delivery, **changes)
        except ValueError as err:
            raise SettingError("reward_changes", f"reward_changes: {err}") from None

    def reward_changes_by_name(self) -> dict[str, float]:
        """reward_changes as {name: value}; a SettingError naming reward_changes unless each is NAME=VALUE, NAME a
        reward of the task's table (once) and VALUE a number of size at most REWARD_LIMIT."""
        names, changes = reward_names(self.task), {}
        for change in self.reward_changes or ():
            name, _, text = change.partition("=")
            if name not in names:
                own = "; shared_delivery is its own setting" if name == "shared_delivery" else ""
                raise SettingError("reward_changes", f"reward_changes: the {self.task} task has no reward {shown(name)} "
                                                     f"(in {shown(change)}); its rewards are {', '.join(names)}{own}")
            if name in changes:
                raise SettingError("reward_changes", f"reward_changes: {name} is changed twice, got {shown(change)}")
            changes[name] = _reward_number(change, text)
        return changes

    def world_robot_counts(self) -> list[int]:
        """The robot counts trained on (one unless robot_counts is set)."""
        return [int(n) for n in self.robot_counts] if self.robot_counts else [self.n_robots]

    def worlds(self) -> list[tuple[str, int]]:
        """(layout, robot count) of each world trained on: every layout with every robot count."""
        return [(layout, n) for layout in (self.layouts or [self.layout]) for n in self.world_robot_counts()]


class TrainingDiverged(RuntimeError):
    """The loss or the weights became non-finite; the run stops instead of saving a broken model."""


class Rollout:
    """One world (an engine of E envs x N robots), its current observation, and preallocated
    storage of its rollout: observations (steps, envs, robots, D), and the rest (steps, envs,
    learners): a learner is a robot, except for the central model, one learner for the team."""

    def __init__(self, engine: Engine, steps: int, learners: int, shield_seed: int | None = None):
        self.engine = engine
        # the collision shield of this world, if it has one (PIBT keeps per-engine memory)
        self.shield = PIBTPolicy(shield_seed) if shield_seed is not None else None
        self.current_obs = torch.from_numpy(engine.observe())
        envs, robots, obs_size = engine.n_envs, engine.n_robots, engine.obs_size
        self.obs = torch.zeros(steps, envs, robots, obs_size)
        shape = (steps, envs, learners)
        self.actions = torch.zeros(shape, dtype=torch.long)
        self.logp = torch.zeros(shape)
        self.values = torch.zeros(shape)
        self.next_values = torch.zeros(shape)
        self.rewards = torch.zeros(shape)
        self.terminated = torch.zeros(steps, envs, 1, dtype=torch.bool)
        self.ended = torch.zeros(steps, envs, 1, dtype=torch.bool)


class Trainer:
    """PPO for the robots of a batched warehouse engine: independent (IPPO), shared, team-obs or central.

    Iterate `run()` for one metrics record per update; `stop()` ends the run between updates.
    """

    def __init__(self, config: TrainConfig | None = None):
        self.config = cfg = (config or TrainConfig()).validate()
        torch.set_num_threads(cfg.torch_threads or min(2, os.cpu_count() or 1))
        engines = _make_engines(cfg)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        with torch.random.fork_rng():  # seeded init without touching the caller's global RNG
            torch.manual_seed(cfg.seed)
            self.model = make_network(cfg.arch, cfg.n_robots, engines[0].obs_size, cfg.hidden, engines[0].image_shape)
        per_robot = self.model.per_robot  # else one learner for the team (central)
        self.rollouts = [Rollout(engine, cfg.rollout_steps, engine.n_robots if per_robot else 1,
                                 cfg.seed + 104729 * i if cfg.shield else None) for i, engine in enumerate(engines)]
        if cfg.init_checkpoint:
            self._load_initial_weights(cfg.init_checkpoint)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=cfg.lr, eps=1e-5)
        self.timesteps = 0
        self.updates = 0
        self.wall_time = 0.0
        self._stop = False
        self._rewards: list[float] = []  # each update's reward per episode (updates where episodes ended)

    def _load_initial_weights(self, path: str) -> None:
        model, meta = load_checkpoint(path, n_robots=self.config.n_robots, obs_size=self.engine.obs_size,
                                      image=self.engine.image_shape)
        if meta["arch"] != self.config.arch:
            raise ValueError(f"init_checkpoint {path} holds a {meta['arch']} model, the run trains {self.config.arch}")
        if meta["hidden"] != self.config.hidden:
            raise ValueError(f"init_checkpoint {path} holds a {meta['hidden']}-wide network, the run trains "
                             f"{self.config.hidden}-wide ones (hidden)")
        self.model.load_state_dict(model.state_dict())

    @property
    def engine(self) -> Engine:
        """The (first) world being trained on."""
        return self.rollouts[0].engine

    @property
    def rollout(self) -> Rollout:
        """The (first) world's rollout storage."""
        return self.rollouts[0]

    # ----- control -----
    def stop(self) -> None:
        """Ask the run to end after the update in progress."""
        self._stop = True

    def budget_left(self) -> bool:
        """False once the step or time budget is spent or a stop was asked for."""
        cfg = self.config
        if self._stop or (cfg.converge_updates and converged(self._rewards, cfg.converge_updates)):
            return False
        if cfg.total_timesteps is not None and self.timesteps >= cfg.total_timesteps:
            return False
        return cfg.time_budget_s is None or self.wall_time < cfg.time_budget_s

    def run(self) -> Iterator[dict]:
        """Train until the budget is spent or stop() is called, yielding a record per update."""
        while self.budget_left():
            yield self.train_step()

    def budget_used(self) -> float:
        """Share of the step or time budget spent so far (0 when there is no budget)."""
        cfg = self.config
        shares = [self.timesteps / cfg.total_timesteps if cfg.total_timesteps else 0.0,
                  self.wall_time / cfg.time_budget_s if cfg.time_budget_s else 0.0]
        return min(1.0, max(shares))

    def train_step(self) -> dict:
        """One rollout and one PPO update; returns the metrics record."""
        start = time.perf_counter()
        if self.config.anneal_lr:
            for group in self.optimizer.param_groups:
                group["lr"] = self.config.lr * max(1.0 - self.budget_used(), 0.02)
        self.collect_rollout()
        diagnostics = self.update()
        elapsed = time.perf_counter() - start
        self.wall_time += elapsed
        self.updates += 1
        steps = sum(r.engine.n_envs for r in self.rollouts) * self.config.rollout_steps
        agent_steps = sum(r.engine.n_envs * r.engine.n_robots for r in self.rollouts) * self.config.rollout_steps
        self.timesteps += steps
        episodes = self.episode_metrics()
        if episodes["team_reward"] is not None:
            self._rewards.append(episodes["team_reward"])
        return {"update": self.updates, "timesteps": self.timesteps, "wall_time": round(self.wall_time, 3),
                "lr": self.optimizer.param_groups[0]["lr"],
                "agent_steps_per_s": agent_steps / elapsed, **episodes, **diagnostics}

    def episode_metrics(self) -> dict:
        """Means over the episodes finished since the last call (None when none finished)."""
        per_world = [r.engine.pop_finished() for r in self.rollouts]
        finished = {key: np.concatenate([f[key] for f in per_world]) for key in per_world[0]}
        count = len(finished["deliveries"])
        mean = (lambda key: float(finished[key].mean())) if count else (lambda key: None)
        completed = finished["completed"] > 0
        return {"episodes": count, "team_reward": mean("team_reward"), "deliveries": mean("deliveries"),
                "cleaned": mean("cleaned"), "collisions": mean("collisions"), "episode_length": mean("length"),
                "completed": mean("completed"), "lives_left": mean("lives_left"),
                "shortest": float(finished["length"][completed].min()) if completed.any() else None}

    # ----- rollout -----
    def collect_rollout(self) -> None:
        """Fill every world's rollout storage with `rollout_steps` steps of all its envs. A shared
        network (the only one that trains on several worlds) acts for the robots of every world in
        one forward pass."""
        self._collect(self.rollouts)

    @torch.inference_mode()
    def _collect(self, bufs: list[Rollout]) -> None:
        model = self.model
        for t in range(self.config.rollout_steps):
            outputs = self._act_all(bufs)
            for buf, (logits, values) in zip(bufs, outputs):
                self._step_world(buf, t, logits, values)
        for buf, (_, last_values) in zip(bufs, _forward_worlds(model, [buf.current_obs for buf in bufs])):
            keep = ~buf.ended[-1]
            buf.next_values[-1] = torch.where(keep, last_values, buf.next_values[-1])

    def _act_all(self, bufs: list[Rollout]) -> list[tuple[torch.Tensor, torch.Tensor]]:
        outputs = _forward_worlds(self.model, [buf.current_obs for buf in bufs])
        if not all(torch.isfinite(logits).all() for logits, _ in outputs):
            raise TrainingDiverged(f"non-finite policy outputs at update {self.updates + 1}; "
                                   "try a smaller learning rate")
        return outputs

    def _step_world(self, buf: Rollout, t: int, logits: torch.Tensor, values: torch.Tensor) -> None:
        engine, model = buf.engine, self.model
        buf.obs[t] = buf.current_obs
        if buf.shield is None:
            actions, logp = sample_actions(logits, generator=self.generator)
            moves = model.robot_actions(actions).numpy()
        else:  # the learner is credited with its sampled move; the shield decides what happens
            order = preference_order(logits, generator=self.generator)
            actions = order[..., 0]
            logp = log_prob_and_entropy(logits, actions)[0]
            moves = buf.shield.plan(engine, order.numpy())
        buf.actions[t], buf.logp[t], buf.values[t] = actions, logp, values
        result = engine.step(moves)
        buf.rewards[t] = model.learner_rewards(torch.from_numpy(result.rewards))
        buf.terminated[t, :, 0] = torch.from_numpy(result.terminated)
        ended = result.terminated | result.truncated
        buf.ended[t, :, 0] = torch.from_numpy(ended)
        buf.current_obs = torch.from_numpy(result.obs)
        if ended.any():  # bootstrap an ended episode from its true last state, not the reset one
            buf.next_values[t] = model(torch.from_numpy(result.final_obs))[1]
        if t > 0:
            keep = ~buf.ended[t - 1]
            buf.next_values[t - 1] = torch.where(keep, values, buf.next_values[t - 1])

    # ----- update -----
    def update(self) -> dict:
        """PPO epochs over the rollout; returns the mean diagnostics of the minibatches run."""
        cfg = self.config
        data, values, returns = self.training_samples()
        samples = len(data[0])
        size = samples // cfg.minibatches
        logs, epochs_run = [], 0
        for _ in range(cfg.epochs):
            epochs_run += 1
            order = torch.randperm(samples, generator=self.generator)
            for start in range(0, size * cfg.minibatches, size):
                terms = self.minibatch_step(*(x[order[start:start + size]] for x in data))
                logs.append(terms)
            if cfg.target_kl is not None and logs[-1]["approx_kl"] > cfg.target_kl:
                break
        self._check_weights_finite()
        summary = {key: float(np.mean([log[key] for log in logs])) for key in logs[0]}
        summary["explained_variance"] = ppo.explained_variance(values, returns)
        summary["epochs_run"] = epochs_run
        return summary

    def training_samples(self) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
        """GAE per world, then every world's steps x envs flattened into samples: [obs, actions,
        logp, advantages, returns] (samples, robots, ...), plus flat values and returns. A shared
        network sees robots as samples too, so worlds of different robot counts pool."""
        cfg, parts = self.config, []
        for buf in self.rollouts:
            advantages, returns = ppo.gae(buf.rewards, buf.values, buf.next_values, buf.terminated, buf.ended,
                                          cfg.gamma, cfg.gae_lambda)
            lead = 3 if cfg.arch == "shared" else 2  # (steps, envs[, robots]) become samples
            parts.append([x.reshape(-1, *([1] if lead == 3 else []), *x.shape[lead:])
                          for x in (buf.obs, buf.actions, buf.logp, advantages, returns, buf.values)])
        columns = [torch.cat(column) for column in zip(*parts)]
        return columns[:5], columns[5].flatten(), columns[4].flatten()

    def minibatch_step(self, obs, actions, old_logp, advantages, returns) -> dict:
        """One gradient step on a minibatch (samples x robots); returns its loss terms."""
        cfg = self.config
        # each independent learner normalises its own advantages; a shared one pools all robots
        independent = self.model.independent_learners
        dims = 0 if independent else None
        advantages = (advantages - advantages.mean(dims, keepdim=dims is not None)) / (
            advantages.std(dims, keepdim=dims is not None) + 1e-8)
        logits, values = self.model(obs)
        new_logp, entropy = log_prob_and_entropy(logits, actions)
        terms = ppo.ppo_loss(new_logp, old_logp, advantages, values, returns, entropy,
                             cfg.clip, cfg.value_coef, cfg.entropy_coef)
        # the mean over robots x samples, times N, is the sum of each robot's own PPO loss
        loss = terms.total * (cfg.n_robots if independent else 1)
        if not torch.isfinite(loss):
            raise TrainingDiverged(f"non-finite loss ({loss.item()}) at update {self.updates + 1}; "
                                   "try a smaller learning rate")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        clip_grad_norm_per_robot(self.model, cfg.max_grad_norm)
        self.optimizer.step()
        return {"actor_loss": terms.actor.item(), "critic_loss": terms.critic.item(),
                "entropy": terms.entropy.item(), "approx_kl": terms.approx_kl.item(),
                "clip_fraction": terms.clip_fraction.item()}

    def _check_weights_finite(self) -> None:
        if not all(torch.isfinite(p).all() for p in self.model.parameters()):
            raise TrainingDiverged(f"weights became non-finite at update {self.updates + 1}")

    # ----- saving -----
    def world_metadata(self) -> dict:
        """What a policy of this model needs of its world: solver features, the view or the image."""
        cfg, image = self.config, self.engine.image_shape
        return {"solver_features": cfg.solver_features, "view": cfg.view,
                "view_channels": None if cfg.view_channels is None else list(cfg.view_channels),
                "image": None if image is None else list(image)}

    def state(self) -> dict:
        """What a run resumes from (agents.experiments.sweep's checkpoints): the weights, the optimizer, the sampling generator
        and the counters; tensors and plain values only, so torch.load(weights_only=True) reads it back. The
        worlds are not in it: a resumed run starts fresh episodes (its budget and updates carry on)."""
        return {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "generator": self.generator.get_state(), "timesteps": self.timesteps, "updates": self.updates,
                "wall_time": self.wall_time, "config": asdict(self.config), "rewards": list(self._rewards)}

    def restore(self, state: dict) -> None:
        """Carry on from `state` (Trainer.state of a run of the same config; a ValueError otherwise)."""
        if state.get("config") != asdict(self.config):
            changed = sorted(k for k, v in asdict(self.config).items() if state.get("config", {}).get(k) != v)
            raise ValueError(f"this state is of another run (its {', '.join(changed) or 'config'} differ)")
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        self.timesteps, self.updates, self.wall_time = state["timesteps"], state["updates"], state["wall_time"]
        self._rewards = list(state.get("rewards", []))  # (a state saved before converge_updates has none)

    def save(self, path) -> dict:
        """Write a checkpoint of the current model (atomically); returns its metadata."""
        self._check_weights_finite()
        cfg = self.config
        return save_checkpoint(path, self.model, layout=cfg.layout, training_steps=self.timesteps,
                               train_config=asdict(cfg), **self.world_metadata())


def converged(rewards: list[float], n: int, rise: float = CONVERGED_RISE) -> bool:
    """Whether the mean of the last `n` rewards is less than `rise` x |mean of the n before| above that mean (False
    until there are 2n)."""
    if len(rewards) < 2 * n:
        return False
    last, before = float(np.mean(rewards[-n:])), float(np.mean(rewards[-2 * n:-n]))
    return last - before < rise * abs(before)


def _forward_worlds(model, observations: list[torch.Tensor]) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """(logits, values) of each world's (E, N, D) observations; several worlds (a shared network)
    go through the network as one batch of robots."""
    if len(observations) == 1:
        return [model(observations[0])]
    flat = torch.cat([obs.reshape(1, -1, obs.shape[-1]) for obs in observations], dim=1)
    logits, values = model(flat)
    sizes = [obs.shape[0] * obs.shape[1] for obs in observations]
    return [(lg.reshape(*obs.shape[:2], -1), v.reshape(obs.shape[:2]))
            for obs, lg, v in zip(observations, logits.split(sizes, dim=1), values.split(sizes, dim=1))]


def _make_engines(cfg: TrainConfig) -> list[Engine]:
    """One engine per world (layout x robot count), the envs split between them as evenly as they go."""
    worlds = cfg.worlds()
    envs = split_evenly(cfg.n_envs, len(worlds))
    return [Engine(cfg.world_config(layout, n), n_envs=e, seed=cfg.seed + 7919 * i)
            for i, ((layout, n), e) in enumerate(zip(worlds, envs))]


def _reward_number(change: str, text: str) -> float:
    """The VALUE of a reward change NAME=VALUE, or a SettingError naming reward_changes."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or abs(value) > REWARD_LIMIT:
        raise SettingError("reward_changes", f"reward_changes must be NAME=VALUE with VALUE a number from "
                                             f"{-REWARD_LIMIT:g} to {REWARD_LIMIT:g}, got {shown(change)}")
    return value


def config_field_help() -> dict[str, str]:
    """Field name -> its one-line meaning, as declared."""
    return field_help(TrainConfig)


def benchmark_throughput(updates: int = 3, **overrides) -> float:
    """End-to-end training agent-steps/s with the default config and `overrides` (median over updates
    after a warm-up)."""
    trainer = Trainer(TrainConfig(total_timesteps=None, **overrides))
    trainer.train_step()
    return float(np.median([trainer.train_step()["agent_steps_per_s"] for _ in range(updates)]))


if __name__ == "__main__":  # python -m agents.learners.trainer: docs/learning.md's table of training settings
    print(markdown_table(TrainConfig))
