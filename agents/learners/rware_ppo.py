"""PPO on RWARE's tasks (IPPO or MAPPO, agents.learners.rware_model): rollouts of many RwareWorld envs stepped
together, the team's reward (the sum of the robots', as EPyMARL trains and the paper reports), GAE, clipped
updates; a stream of metrics with each finished episode's return (the paper's measure: deliveries per episode,
summed over robots).

RWARE ends every episode after 500 steps as `done`; the observation holds no clock, so the learner treats that
end as a time limit (it bootstraps from the last state's value) rather than as a state worth nothing.

`workers` > 1 trains one model on that many processes (agents.learners.replicas): each steps its share of the envs
and the minibatch is the union of theirs (their gradients averaged, its advantages normalised over all of it), so
the run is the one-process run's algorithm on more cores.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Iterator

import numpy as np
import torch

from agents.learners import ppo
from agents.learners.networks import log_prob_and_entropy, sample_actions
from agents.learners.replicas import (
    MAX_WORKERS,
    Followers,
    ReplicaError,
    Replicas,
    average_gradients,
    take_leaders_weights,
    weights_agree,
)
from agents.learners.rware_model import ALGOS, RwareActorCritic, save_rware_model
from warehouse.rware import RwareWorld, observation_size, parse_task
from warehouse.rware.layout import MAX_STEPS
from warehouse.rware.world import REWARDS
from warehouse.settings import check_choice, check_int, check_number

# The returns our learners are measured against: (return, its 95% CI, algorithm) from arXiv:2006.07869v4 (the
# paper's NeurIPS 2021 version), Table 3: maximum returns with parameter sharing, mean over five seeds; tasks
# rware-*-v1 at 500 steps, on-policy methods 40M timesteps
PUBLISHED = {
    "rware-tiny-2ag-v2": (21.16, 1.50, "MAPPO"),
    "rware-tiny-4ag-v2": (49.42, 1.22, "MAPPO"),
    "rware-small-4ag-v2": (27.00, 1.80, "MAPPO"),
}
CREDITS = {"team": "every robot learns from the team's reward, the sum of the robots' (as EPyMARL trains)",
           "own": "each robot learns from its own reward (with rware's individual reward: its own deliveries)"}
# where a task trains best otherwise than by the defaults (docs/rware.md's log): small-4ag's robots each learning
# from their own deliveries reached 27.00 in 5 of 5 runs of 30 minutes, with the team's reward in 1 of 4; tiny-2ag
# with an entropy bonus from 0.03 down to 0.003 over the budget reached 21.16 in 5 of 5 (the defaults' fixed 0.01:
# 3 of 5, two seeds stuck near 19.5, their robots carrying shelves back the long way). Over those, each robot
# remembering its shelf's home (`home`): tiny-2ag ends at 27 in every run of five, small-4ag at 31-33 (the way back from a goal
# 14 steps against 20-28); tiny-4ag reaches 49.42 with the defaults (5 of 5). RwareTrainConfig.for_task applies
# them (the app's training, benchmarks.rware learn)
TASK_SETTINGS = {"rware-small-4ag-v2": {"credit": "own", "home": True},
                 "rware-tiny-2ag-v2": {"entropy_coef": 0.03, "entropy_end": 0.003, "home": True}}
SCHEDULES = {"lr": "lr_end", "entropy_coef": "entropy_end"}  # a value and the field that ends its schedule
PAPER = "Papoudakis et al. 2021, arXiv:2006.07869v4, Table 3 (max returns, parameter sharing, 40M steps)"


@dataclass
class RwareTrainConfig:
    """Every knob of an RWARE run, with its default (EPyMARL's RWARE MAPPO's lr 5e-4, 4 epochs, clip 0.2; 64
    wide, not its 128: twice the steps a second on one core, and it learned tiny-2ag as well in our runs; entropy
    0.01, not its 0.001, which collapsed to a policy of 2 deliveries an episode); `check()` refuses a bad value
    by its field's name."""

    task: str = "rware-tiny-2ag-v2"
    algo: str = "mappo"
    reward: str = "individual"  # rware's kind of reward
    credit: str = "team"  # what each robot learns from (CREDITS); the return reported is the team's either way
    max_steps: int = MAX_STEPS  # an episode's length (rware's: 500)
    envs: int = 64
    rollout_steps: int = 32
    epochs: int = 4
    minibatches: int = 2
    hidden: int = 64
    lr: float = 5e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    entropy_coef: float = 0.01
    # linear schedules over the budget (its steps or its seconds, whichever runs out first): lr and the entropy
    # coefficient go from their values above to these at the end; None keeps them fixed
    lr_end: float | None = None
    entropy_end: float | None = None
    value_coef: float = 0.5
    max_grad_norm: float = 10.0
    total_steps: int = 2_000_000  # env steps (every env's step counts one, as the paper counts timesteps)
    seconds: float | None = None  # a wall-clock budget as well, if set
    seed: int = 0
    torch_threads: int | None = None  # set torch's threads (process-wide) to this; None: leave them as they are
    scale_positions: bool = False  # x / columns, y / rows (RwareActorCritic): small-4ag sooner, tiny-2ag worse
    memory: bool = False  # a GRU in the actor (RwareActorCritic): minibatches are then of envs, not of steps
    workers: int = 1  # processes training the model together, `envs / workers` envs each (one core each, ideally)
    home: bool = False  # each robot remembers the cell it lifted its shelf from and reads the way there (RwareActorCritic)

    @classmethod
    def for_task(cls, task: str, **changes) -> "RwareTrainConfig":
        """The config of a run on `task`: the defaults, the task's TASK_SETTINGS over them, `changes` over those.
        A change of a value the task schedules (lr, entropy_coef) to another value, naming no end of its own,
        drops the task's end: the value asked for is the one the run keeps. Asking for the task's own start (as the
        app's page does, showing it) is no change: the schedule stays."""
        task_own = TASK_SETTINGS.get(task, {})
        dropped = {end for start, end in SCHEDULES.items()
                   if start in changes and end not in changes and changes[start] != task_own.get(start)}
        own = {name: value for name, value in task_own.items() if name not in dropped}
        return cls(task=task, **{**own, **changes})

    def check(self) -> "RwareTrainConfig":
        try:
            parse_task(self.task)
        except ValueError as err:
            raise ValueError(f"task: {err}") from None
        check_choice("algo", self.algo, tuple(ALGOS))
        check_choice("reward", self.reward, REWARDS)
        check_choice("credit", self.credit, tuple(CREDITS))
        for name in ("max_steps", "envs", "rollout_steps", "epochs", "minibatches", "hidden", "total_steps"):
            check_int(name, getattr(self, name), 1)
        for name in ("lr", "clip", "max_grad_norm"):
            check_number(name, getattr(self, name), 0, low_open=True)
        for name in ("gamma", "gae_lambda"):
            check_number(name, getattr(self, name), 0, 1)
        for name in ("entropy_coef", "value_coef"):
            check_number(name, getattr(self, name), 0)
        for name in ("lr_end", "entropy_end"):
            if getattr(self, name) is not None:
                check_number(name, getattr(self, name), 0)
        if self.seconds is not None:
            check_number("seconds", self.seconds, 0, low_open=True)
        if self.torch_threads is not None:
            check_int("torch_threads", self.torch_threads, 1)
        for name in ("scale_positions", "memory", "home"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false; got {getattr(self, name)!r}")
        if self.memory and self.home:
            raise ValueError("home and memory: a model has one memory, its shelf's home or a GRU; set one of them false")
        check_int("workers", self.workers, 1, MAX_WORKERS)
        if self.envs % self.workers:
            raise ValueError(f"workers ({self.workers}) must divide envs ({self.envs}): each steps as many")
        check_int("seed", self.seed, 0, 2**31 - 1)
        most = self.envs // self.workers * (1 if self.memory else self.rollout_steps)
        if self.minibatches > most:
            raise ValueError(f"minibatches ({self.minibatches}) must be at most {most} (envs / workers"
                             f"{'' if self.memory else ' x rollout_steps'}: the samples a replica has)")
        return self


class RwareTrainer:
    """Trains one model on `config.envs` envs of one RWARE task; `run()` yields a metrics dict per update.

    With `config.workers` > 1 this trainer is replica 0, the leader: it starts the others (spawned processes,
    `_follow`), decides when the run ends and reports the metrics, its episodes' and theirs together."""

    def __init__(self, config: RwareTrainConfig | None = None, rank: int = 0, replicas: Replicas | None = None):
        self.config = cfg = (config or RwareTrainConfig()).check()
        if cfg.torch_threads is not None:
            torch.set_num_threads(cfg.torch_threads)
        torch.manual_seed(cfg.seed)
        self.rank, local = rank, cfg.envs // cfg.workers
        self.generator = torch.Generator().manual_seed(cfg.seed + (rank << 32))
        self.world = RwareWorld(parse_task(cfg.task), envs=local, reward=cfg.reward, max_steps=cfg.max_steps)
        self.obs = self.world.reset([cfg.seed * cfg.envs + rank * local + k for k in range(local)])
        scale = (1 / self.world.layout.columns, 1 / self.world.layout.rows) if cfg.scale_positions else None
        self.model = RwareActorCritic(self.world.robots, observation_size(1), cfg.hidden, cfg.algo, scale, cfg.memory,
                                      own_values=cfg.credit == "own" and cfg.algo == "mappo", home=cfg.home)
        self.state = self.model.initial_state(local)  # the actor's memory before self.obs (None without one)
        self.starts = np.ones(local, bool)  # whether self.obs begins an episode
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=cfg.lr, eps=1e-5)
        self.steps, self.updates, self.started = 0, 0, time.perf_counter()
        self.stopped = False  # stop() asks the run to end after the update in progress
        self.episode_return = np.zeros(local)
        self.finished: list[float] = []  # the returns of the episodes ended since the last metrics
        self._progress: float | None = None  # the budget's fraction for this update, the leader's
        self.replicas, self.followers = replicas, None  # followers: the leader's, once started
        if cfg.workers > 1 and replicas is None:
            self._start_followers()
        if self.replicas is not None:
            take_leaders_weights(self.model, self.replicas)

    def _start_followers(self) -> None:
        context = torch.multiprocessing.get_context("spawn")  # torch's: it shares the exchange's tensor
        size = max(4, sum(p.numel() for p in self.model.parameters()))
        self.replicas = Replicas.create(self.config.workers, size, context)
        self.followers = Followers(_follow, self.config, self.replicas, context, name="rware-replica")

    def run(self) -> Iterator[dict]:
        try:
            while not self._agree_to_stop():
                yield self.train_step()
            self._check_replicas_agree()
        except GeneratorExit:  # the caller stopped reading: release the followers waiting for the next update
            self.close()
            raise
        except ReplicaError as err:
            failed = self._join_followers()
            raise ReplicaError(f"{err}: {failed}" if failed else str(err)) from None
        except BaseException:
            if self.replicas is not None:
                self.replicas.abort()  # the others stop at their next exchange instead of waiting for this one
            self._join_followers()
            raise
        failed = self._join_followers()
        if failed:
            raise RuntimeError(failed)

    def close(self) -> None:
        """End a run of several workers that will not be run to its end (or at all): its followers, waiting for
        the next update, are told to stop and exit. run() does this itself when its caller stops reading."""
        if self.followers is not None:
            self._agree_to_stop(leader_stops=True)
            self._check_replicas_agree()  # as the followers do once told to stop
            self._join_followers()

    def _agree_to_stop(self, leader_stops: bool = False) -> bool:
        """Whether the run ends now: the leader's budget rules, so every replica makes as many updates."""
        stop = leader_stops or not self.budget_left()
        if stop and self.followers is not None:
            self.followers.ending()
        return bool(self._leaders(float(stop)))

    def _leaders(self, value: float) -> float:
        """The leader's `value`, in every replica (its own, without replicas)."""
        if self.replicas is None:
            return value
        return self.replicas.sum(torch.tensor([value if self.rank == 0 else 0.0], dtype=torch.float64)).item()

    def _check_replicas_agree(self) -> None:
        if self.replicas is not None and not weights_agree(self.model, self.replicas):
            raise RuntimeError("the replicas' weights differ at the end of the run: their updates diverged")

    def _join_followers(self) -> str | None:
        failed, self.followers = (None if self.followers is None else self.followers.join()), None
        return failed

    def stop(self) -> None:
        """End the run after the update in progress (from any thread)."""
        self.stopped = True

    def budget_left(self) -> bool:
        cfg = self.config
        over_time = cfg.seconds is not None and time.perf_counter() - self.started >= cfg.seconds
        return self.steps < cfg.total_steps and not over_time and not self.stopped

    def progress(self) -> float:
        """The budget's fraction used, 0 to 1: its steps' or its seconds', whichever is further on."""
        cfg = self.config
        used = self.steps / cfg.total_steps
        if cfg.seconds is not None:
            used = max(used, (time.perf_counter() - self.started) / cfg.seconds)
        return min(1.0, used)

    def scheduled(self, start: float, end: float | None) -> float:
        """A setting's value now: `start` at the budget's start, linearly to `end` at its end (None: `start`)."""
        progress = self.progress() if self._progress is None else self._progress
        return start if end is None else start + (end - start) * progress

    def train_step(self) -> dict:
        rollout = self.collect()
        self._progress = self._leaders(self.progress())  # the schedules' point for this update, the same in all
        for group in self.optimizer.param_groups:
            group["lr"] = self.scheduled(self.config.lr, self.config.lr_end)
        losses = self.update(rollout)
        self.updates += 1
        episodes, mean_return = self._finished_episodes()
        return {"update": self.updates, "env_steps": self.steps, "seconds": time.perf_counter() - self.started,
                "episodes": episodes, "episode_return": mean_return,
                "lr": self.optimizer.param_groups[0]["lr"],
                "entropy_coef": self.scheduled(self.config.entropy_coef, self.config.entropy_end), **losses}

    def _finished_episodes(self) -> tuple[int, float | None]:
        """How many episodes ended since the last metrics, and their mean return: every replica's."""
        returns, self.finished = self.finished, []
        total, count = float(np.sum(returns)), len(returns)
        if self.replicas is not None:
            total, count = self.replicas.sum(torch.tensor([total, count], dtype=torch.float64)).tolist()
        return int(count), (total / count if count else None)

    def collect(self) -> dict:
        """T steps of every env: observations, actions, log-probs, values, the robots' rewards, episode ends and
        each step's next-state value (the last state's, where an episode ended); with memory also where each
        step starts an episode and the memory before the first step (the update replays the T steps from it)."""
        t_steps, cfg = self.config.rollout_steps, self.config
        keep = {k: [] for k in ("obs", "actions", "logp", "values", "rewards", "ended", "next_values", "starts")}
        first_state = self.state
        with torch.no_grad():
            logits, values, state = self.model.step(torch.from_numpy(self.obs), self.state)
            for _ in range(t_steps):
                actions, logp = sample_actions(logits, generator=self.generator)
                keep["obs"].append(self.model.inputs(torch.from_numpy(self.obs), state))  # as the actor read them
                keep["starts"].append(torch.from_numpy(self.starts))
                obs, rewards, done = self.world.step(actions.numpy())
                self.episode_return += rewards.sum(axis=1)
                next_logits, next_values, next_state = self.model.step(torch.from_numpy(obs), state)
                keep["next_values"].append(next_values)  # where an episode ended: its last state's, to bootstrap
                self.state, self.starts = state, done
                if done.any():  # every env ends at once (they start together and run max_steps): a new episode
                    self._end_episodes(done)
                    obs = self.world.reset(None)
                    self.state = self._forget(state, done)
                    next_logits, next_values, next_state = self.model.step(torch.from_numpy(obs), self.state)
                for key, value in (("actions", actions), ("logp", logp), ("values", values),
                                   ("rewards", torch.from_numpy(rewards).float()),
                                   ("ended", torch.from_numpy(done))):
                    keep[key].append(value)
                self.obs, logits, values, state = obs, next_logits, next_values, next_state
        self.steps += t_steps * cfg.envs
        rollout = {k: torch.stack([torch.as_tensor(v) for v in vs]) for k, vs in keep.items()}
        return rollout if first_state is None else {**rollout, "first_state": first_state}

    @staticmethod
    def _forget(state, done: np.ndarray):
        """The memory with the ended envs' robots' set to zeros (None stays None: no memory)."""
        if state is None:
            return None
        return torch.where(torch.from_numpy(done)[:, None, None], torch.zeros_like(state), state)

    def _end_episodes(self, done: np.ndarray) -> None:
        self.finished.extend(self.episode_return[done].tolist())
        self.episode_return[done] = 0.0

    def advantages(self, rollout: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Each robot's GAE advantages and returns (T, envs, robots), on the reward `config.credit` names."""
        cfg, robots = self.config, self.world.robots
        rewards = rollout["rewards"]  # (T, envs, robots)
        if cfg.credit == "team":
            rewards = rewards.sum(dim=2, keepdim=True).expand(-1, -1, robots)
        ended = rollout["ended"][:, :, None].expand(-1, -1, robots)
        return ppo.gae(rewards, rollout["values"], rollout["next_values"], torch.zeros_like(ended), ended,
                       cfg.gamma, cfg.gae_lambda)

    def update(self, rollout: dict) -> dict:
        cfg = self.config
        advantages, returns = self.advantages(rollout)
        samples = {"obs": rollout["obs"], "actions": rollout["actions"], "logp": rollout["logp"],
                   "advantages": advantages, "returns": returns}
        if self.model.memory:  # minibatches of envs, each its T steps in order: the memory is replayed through them
            samples = {**samples, "starts": rollout["starts"]}
            parts = [self._envs_of(samples, rollout["first_state"], envs) for _ in range(cfg.epochs)
                     for envs in torch.randperm(samples["actions"].shape[1], generator=self.generator)
                     .chunk(cfg.minibatches)]
        else:  # minibatches of steps drawn from the whole rollout
            samples = {k: v.reshape(-1, *v.shape[2:]) for k, v in samples.items()}  # (T x envs, robots, ...)
            parts = [{k: v[batch] for k, v in samples.items()} for _ in range(cfg.epochs)
                     for batch in torch.randperm(samples["actions"].shape[0], generator=self.generator)
                     .chunk(cfg.minibatches)]
        scales = self._advantage_scales([part["advantages"] for part in parts])
        terms = [self._minibatch(part, *scale) for part, scale in zip(parts, scales)]
        return {k: float(np.mean([t[k] for t in terms])) for k in terms[0]}

    @staticmethod
    def _envs_of(samples: dict, first_state: torch.Tensor, envs: torch.Tensor) -> dict:
        return {**{k: v[:, envs] for k, v in samples.items()}, "first_state": first_state[envs]}

    def _advantage_scales(self, parts: list[torch.Tensor]) -> list[tuple[float, float]]:
        """Each minibatch's advantage mean and std (unbiased, as torch.std): over every replica's part of it, all
        minibatches of the update in one exchange (the advantages do not change while it runs)."""
        sums = torch.stack([torch.stack([torch.tensor(a.numel(), dtype=torch.float64), a.double().sum(),
                                         a.double().square().sum()]) for a in parts])
        if self.replicas is not None:
            sums = self.replicas.sum(sums).reshape(-1, 3)
        n, total, squares = sums.unbind(dim=1)
        mean = total / n
        variance = ((squares - n * mean * mean) / (n - 1).clamp(min=1)).clamp(min=0)
        return list(zip(mean.tolist(), variance.sqrt().tolist()))

    def _minibatch(self, batch: dict, adv_mean: float, adv_std: float) -> dict:
        cfg = self.config
        if self.model.memory:
            logits, values = self.model.sequence(batch["obs"], batch["first_state"], batch["starts"])
        else:
            logits, values = self.model(batch["obs"])
        new_logp, entropy = log_prob_and_entropy(logits, batch["actions"])
        adv = (batch["advantages"] - adv_mean) / (adv_std + 1e-8)
        loss = ppo.ppo_loss(new_logp, batch["logp"], adv, values, batch["returns"], entropy, cfg.clip,
                            cfg.value_coef, self.scheduled(cfg.entropy_coef, cfg.entropy_end))
        self.optimizer.zero_grad()
        loss.total.backward()
        if self.replicas is not None:
            average_gradients(self.model.parameters(), self.replicas)
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.max_grad_norm)
        self.optimizer.step()
        return {"loss": loss.total.item(), "entropy": loss.entropy.item(), "approx_kl": loss.approx_kl.item()}

    def save(self, path) -> dict:
        return save_rware_model(path, self.model, task=self.config.task, sensor_range=1, training_steps=self.steps,
                                train_config=dataclasses.asdict(self.config))


def _follow(config: RwareTrainConfig, rank: int, replicas: Replicas) -> None:
    """A follower replica's life (a spawned process): train in step with the leader until it says stop."""
    if config.torch_threads is None:
        torch.set_num_threads(1)  # a replica is one core's work; torch's default threads busy-wait on shared cores
    try:
        for _ in RwareTrainer(config, rank=rank, replicas=replicas).run():
            pass
    except ReplicaError:
        raise SystemExit(1) from None  # the leader stopped first: its error is the one to report
    except BaseException:
        replicas.abort()
        raise  # multiprocessing prints it and the process ends with exit code 1
