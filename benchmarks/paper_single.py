"""The paper's single-agent experiments (Yi et al., "Reducing Time Steps Needed of Multi-Agent
Reinforcement Methods in a Dynamic Navigation Environment") on our engine, one robot cleaning.

    python -m benchmarks.paper_single ppo-variants   # Figure 2: PPO with/without the KL stop and the completion bonus
    python -m benchmarks.paper_single dqn            # Figure 4: DQN, double DQN, double DQN + prioritised replay (and PPO)
    python -m benchmarks.paper_single tiles          # Figures 5-6: wall-free 7x7 maps with 9, 18 and 36 dirty tiles
    python -m benchmarks.paper_single map16          # the 16x16 map (paper12's proportions: 1/4 walls, 1/2 dirty)
    python -m benchmarks.paper_single all

Each writes single_<experiment>.csv (one row per seed per update) and PNGs of reward and episode
length (each curve the seeds' mean with a band of +- one std) under --out (default results/paper),
and prints a table: final reward and length (mean +- std over seeds), the completion rate, the share
of PPO updates the KL stop cut short (and the largest update's mean approx KL), and the timesteps
each seed's curve first reaches the solver's reward (pibt: for one robot, BFS to the nearest dirty
tile), with their spread. Runs are kept as CSVs under --out/runs, as benchmarks.paper keeps its
own, so a rerun (more seeds, another table) trains only what is new. DQN learns on every step, so
dqn has its own, smaller budget (--dqn-timesteps), its PPO curve too.

Rewards are compared without the completion bonus: a run with the bonus is plotted at its episode
reward minus the bonus it earned (completed x bonus), the reward the solver's level is measured in.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.evaluate import run_episodes
from agents.experiments.progress import log, start_clock
from agents.learners.dqn import DQNConfig, DQNTrainer
from agents.learners.trainer import PRESETS, TrainConfig, Trainer
from agents.policies import make_policy
from benchmarks.curves import plot_bands, seed_band, seed_reaches, seed_tails, spread
from benchmarks.paper import (
    PROGRESS_EVERY_S,
    _positive_int,
    _print_table,
    _write_csv,
    check_out_folder,
    run_experiments,
)
from warehouse.settings import SEED_RANGE, int_in

# PPO's epochs an update ran (fewer than 4: the KL stop fired) and its mean approx KL (NaN for DQN)
CURVE_FIELDS = ("timesteps", "team_reward", "task_reward", "episode_length", "episodes", "completed", "epochs_run",
                "approx_kl", "wall_time")
FULL = {"timesteps": 500_000, "dqn_timesteps": 200_000, "map16_timesteps": 1_000_000, "seeds": (0, 1, 2, 3, 4)}
QUICK = {"timesteps": 40_000, "dqn_timesteps": 20_000, "map16_timesteps": 40_000, "seeds": (0,)}
COMPLETION_BONUS = 100.0  # the bonus of the "+ completion bonus" runs: five times the last tile's reward on paper12
PAPER_KL = PRESETS["paper"]["target_kl"]
PPO_EPOCHS = TrainConfig.preset("paper").epochs  # an update that ran fewer was stopped by the KL
OUR_LR = TrainConfig().lr  # our default learning rate, beside the paper's
TILE_MAPS = (("9 tiles", "clean-7x7-w0-d9"), ("18 tiles", "clean-7x7-w0-d18"), ("36 tiles", "clean-7x7-w0-d36"))
MAP16 = "clean-16x16-w64-d128"  # paper12's proportions: a quarter of the cells walls, half of them dirty
SOLVER = "pibt"
SOLVER_EPISODES = 1_000  # one robot's pibt episodes vary only in where it starts: the mean is settled by then
NEAR_SOLVER = 0.8  # the table also says when each seed reaches this share of the solver's reward


@dataclass(frozen=True)
class SingleRun:
    """One single-robot training run of the cleaning task: PPO (the paper's settings, with or without its
    KL stop) or DQN (plain, double, double + prioritised replay), with or without a completion bonus."""

    learner: str  # "ppo" or "dqn"
    layout: str = "paper12"
    seed: int = 0
    timesteps: int = FULL["timesteps"]
    kl_stop: bool = True  # PPO: stop an update's epochs at the paper's approx KL
    lr: float | None = None  # PPO: None, the paper's learning rate
    completion: float = 0.0
    double: bool = True  # DQN
    prioritised: bool = True  # DQN

    @property
    def key(self) -> str:
        """A file name that names every setting of the run."""
        learner = (f"ppo-kl{int(self.kl_stop)}" + ("" if self.lr is None else f"-lr{self.lr:g}") if self.learner == "ppo"
                   else f"dqn-double{int(self.double)}-per{int(self.prioritised)}")
        return f"single-{learner}-c{self.completion:g}-{self.layout}-s{self.seed}-t{self.timesteps}"

    def config(self, threads: int | None) -> TrainConfig | DQNConfig:
        """The run's TrainConfig (PPO, the paper's preset) or DQNConfig."""
        rewards = (f"completion={self.completion:g}",) if self.completion else None
        if self.learner == "ppo":
            lr = {} if self.lr is None else {"lr": self.lr}
            return TrainConfig.preset("paper", task="cleaning", layout=self.layout, max_steps=None, n_robots=1,
                                      target_kl=PAPER_KL if self.kl_stop else None, reward_changes=rewards,
                                      seed=self.seed, total_timesteps=self.timesteps, torch_threads=threads, **lr)
        return DQNConfig(layout=self.layout, double=self.double, prioritised=self.prioritised,
                         reward_changes=rewards, seed=self.seed, total_timesteps=self.timesteps, torch_threads=threads)

    def trainer(self, threads: int | None) -> Trainer | DQNTrainer:
        return (Trainer if self.learner == "ppo" else DQNTrainer)(self.config(threads))


def curve_row(record: dict, completion: float) -> dict:
    """A record as a curve row: NaN where no episode ended; task_reward is the reward without the bonus."""
    row = {k: float("nan") if record.get(k) is None else float(record[k]) for k in CURVE_FIELDS if k != "task_reward"}
    row["task_reward"] = row["team_reward"] - completion * row["completed"]  # one robot: one bonus an episode
    return row


def train_curve(run: SingleRun, runs_dir: Path, fresh: bool, threads: int | None, trained_now: set) -> list[dict]:
    """The run's learning curve (one row per record), trained now or read back from runs_dir."""
    path = runs_dir / f"{run.key}.csv"
    if path.exists() and (not fresh or run.key in trained_now):
        log(f"reusing {run.key} (its curve is in {runs_dir})")
        with open(path, newline="") as handle:
            return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(handle)]
    log(f"training {run.key} ({run.timesteps:,} timesteps, load {os.getloadavg()[0]:.2f})")
    trainer, rows, start = run.trainer(threads), [], time.perf_counter()
    said = start
    for record in trainer.run():
        rows.append(curve_row(record, run.completion))
        if time.perf_counter() - said >= PROGRESS_EVERY_S:
            said = time.perf_counter()
            reward = rows[-1]["task_reward"]
            log(f"  {run.learner}, seed {run.seed}: {record['timesteps'] / run.timesteps:4.0%} "
                f"({record['timesteps']:,} timesteps, {said - start:.0f} s)"
                + ("" if reward != reward else f", reward per episode {reward:.1f}"))
    log(f"  trained {run.key} in {time.perf_counter() - start:.0f} s (load {os.getloadavg()[0]:.2f})")
    _write_csv(path, rows, CURVE_FIELDS)
    trained_now.add(run.key)
    return rows


def solver_level(layout: str, episodes: int) -> dict:
    """Mean episode reward, length and completion rate of the solver (pibt) with one robot on `layout`,
    without any completion bonus."""
    log(f"solver ({SOLVER}): {episodes} episodes on {layout}")
    world = SingleRun("ppo", layout).config(threads=None).world_config()
    stats = run_episodes(make_policy(SOLVER, seed=0), world, episodes, seed=12345)
    return {"team_reward": float(stats["team_reward"].mean()), "episode_length": float(stats["length"].mean()),
            "completed": float(stats["completed"].mean())}


# ----- the experiments -----
def curves_of(args, runs: dict[str, list[SingleRun]]) -> dict[str, list[list[dict]]]:
    """Each label's curves, one per seed."""
    return {label: [train_curve(run, args.runs_dir, args.fresh, args.threads, args.trained_now) for run in seeded]
            for label, seeded in runs.items()}


def seeded(args, timesteps: int, **settings) -> list[SingleRun]:
    """One run per seed of --seeds."""
    return [SingleRun(seed=s, timesteps=timesteps, **settings) for s in args.seeds]


def summary(label: str, curves: list[list[dict]], solver: dict) -> dict:
    """A table row: where reward, length and completion rate ended (mean and std over seeds), the share of PPO
    updates the KL stop cut short, and when each seed first reached the solver's reward (and 80% of it)."""
    epochs = [row["epochs_run"] for curve in curves for row in curve if row["epochs_run"] == row["epochs_run"]]
    stopped = f"{sum(e < PPO_EPOCHS for e in epochs) / len(epochs):.0%}" if epochs else "-"
    kls = [row.get("approx_kl", math.nan) for curve in curves for row in curve]  # runs kept before it was recorded: none
    kls = [kl for kl in kls if kl == kl]
    row = {"curve": label, "seeds": len(curves), **over_seeds("final_reward", seed_tails(curves, "task_reward")),
           **over_seeds("final_length", seed_tails(curves, "episode_length")),
           **over_seeds("completion", seed_tails(curves, "completed")), "kl_stopped": stopped,
           "kl_max": f"{max(kls):.4f}" if kls else "-"}
    for name, share in (("solver", 1.0), (f"{NEAR_SOLVER:.0%}_solver", NEAR_SOLVER)):
        reaches = seed_reaches(curves, "task_reward", share * solver["team_reward"])
        row.update({**over_seeds(f"to_{name}", reaches), f"reached_{name}": f"{sum(r is not None for r in reaches)}/"
                    f"{len(reaches)} [{' '.join('-' if r is None else f'{r / 1000:.0f}k' for r in reaches)}]"})
    return row


def over_seeds(name: str, values: list) -> dict:
    """{name: mean, name_std: std} over the seeds that have a value (None or NaN: none), as benchmarks.paper's
    tables print a key and its key_std ("mean ± std")."""
    mean, std, _ = spread([v for v in values if v is not None and v == v])
    return {name: mean, f"{name}_std": std}


def report(args, name: str, title: str, curves: dict, solvers: dict, rows: list[dict], relative: bool) -> dict:
    """Write single_<name>.csv and its reward and length PNGs, print the table; `relative`: plot each curve
    minus its own map's solver (the tile counts, whose maps differ), else against one solver level."""
    table = [summary(label, seed_curves, solvers[label]) for label, seed_curves in curves.items()]
    fields = ("curve", "layout", "seed", "solver_reward", "solver_length") + CURVE_FIELDS
    _write_csv(args.out / f"single_{name}.csv", rows, fields)
    for key, solver_key, what in (("task_reward", "team_reward", "reward per episode"),
                                  ("episode_length", "episode_length", "episode length")):
        bands = {}
        for label, seed_curves in curves.items():
            steps, mean, std = seed_band(seed_curves, key)
            bands[label] = (steps, mean - (solvers[label][solver_key] if relative else 0.0), std)
        bands = merge_equal(bands)
        level = 0.0 if relative else next(iter(solvers.values()))[solver_key]
        suffix = f" minus the solver's ({SOLVER})" if relative else ""
        plot_bands(args.out / f"single_{name}_{key.split('_')[-1]}.png", bands, level, title, what + suffix,
                   level_label=f"solver ({SOLVER})")
    levels = {label if relative else SOLVER: f"{s['team_reward']:.1f} in {s['episode_length']:.1f} steps"
              for label, s in solvers.items()}
    _print_table(f"{name}: {title} (solver {'; '.join(f'{k}: {v}' for k, v in levels.items())}; "
                 f"seeds {list(args.seeds)})", table)
    return {"solver": solvers, "table": table}


def merge_equal(bands: dict) -> dict:
    """The bands with curves equal point for point drawn once, their labels one a line, "= ..." (the runs a setting
    never changed, e.g. a KL stop that never fires, would otherwise hide one another)."""
    groups: list[tuple[list[str], tuple]] = []
    for label, band in bands.items():
        same = next((labels for labels, other in groups if len(other[0]) == len(band[0]) and
                     all(np.array_equal(a, b, equal_nan=True) for a, b in zip(other, band))), None)
        if same is None:
            groups.append(([label], band))
        else:
            same.append(label)
    return {"\n= ".join(labels): band for labels, band in groups}


def rows_of(curves: dict, runs: dict, solvers: dict) -> list[dict]:
    """The CSV rows: every seed's every update, with its curve, map and solver level."""
    return [{"curve": label, "layout": run.layout, "seed": run.seed, "solver_reward": solvers[label]["team_reward"],
             "solver_length": solvers[label]["episode_length"], **row}
            for label in curves for run, curve in zip(runs[label], curves[label]) for row in curve]


def experiment(args, name: str, title: str, runs: dict[str, list[SingleRun]], relative: bool = False) -> dict:
    """Train (or read back) `runs` {label: one run per seed}, then write and print the experiment."""
    solvers_by_map = {layout: solver_level(layout, args.solver_episodes)
                      for layout in dict.fromkeys(r[0].layout for r in runs.values())}
    solvers = {label: solvers_by_map[seeded_runs[0].layout] for label, seeded_runs in runs.items()}
    curves = curves_of(args, runs)
    return report(args, name, title, curves, solvers, rows_of(curves, runs, solvers), relative)


def ppo_variant_runs(args) -> dict[str, list[SingleRun]]:
    t, bonus = args.timesteps, args.completion_bonus
    return {"PPO": seeded(args, t, learner="ppo", kl_stop=False),
            "PPO + KL stop": seeded(args, t, learner="ppo", kl_stop=True),
            "PPO + completion bonus": seeded(args, t, learner="ppo", kl_stop=False, completion=bonus),
            "PPO + KL stop + completion bonus": seeded(args, t, learner="ppo", kl_stop=True, completion=bonus),
            # at the paper's learning rate the KL never reaches the stop; at ours (16x larger) it does
            f"PPO, lr {OUR_LR:g}": seeded(args, t, learner="ppo", kl_stop=False, lr=OUR_LR),
            f"PPO, lr {OUR_LR:g} + KL stop": seeded(args, t, learner="ppo", kl_stop=True, lr=OUR_LR),
            # at the paper's rate no episode is completed, so a bonus is never earned; at ours some are
            f"PPO, lr {OUR_LR:g} + completion bonus": seeded(args, t, learner="ppo", kl_stop=False, lr=OUR_LR,
                                                             completion=bonus),
            f"PPO, lr {OUR_LR:g} + KL stop + completion bonus": seeded(args, t, learner="ppo", kl_stop=True, lr=OUR_LR,
                                                                       completion=bonus)}


def run_ppo_variants(args) -> dict:
    """Figure 2: PPO with and without the KL stop and the completion bonus, one robot on paper12; and the KL stop
    at our learning rate, where it fires."""
    return experiment(args, "ppo_variants", "PPO, one robot on paper12", ppo_variant_runs(args))


def run_dqn(args) -> dict:
    """Figure 4: DQN, double DQN and double DQN + prioritised replay, beside PPO (the paper's, and at our learning
    rate), on paper12."""
    t = args.dqn_timesteps  # DQN learns on every step: a few times PPO's cost a timestep
    runs = {"DQN": seeded(args, t, learner="dqn", double=False, prioritised=False),
            "double DQN": seeded(args, t, learner="dqn", double=True, prioritised=False),
            "double DQN + prioritised replay": seeded(args, t, learner="dqn", double=True, prioritised=True),
            "PPO + KL stop": seeded(args, t, learner="ppo", kl_stop=True),
            f"PPO, lr {OUR_LR:g}": seeded(args, t, learner="ppo", kl_stop=False, lr=OUR_LR)}
    return experiment(args, "dqn", "DQN variants and PPO, one robot on paper12", runs)


def run_tiles(args) -> dict:
    """Figures 5-6: PPO (KL stop) on wall-free 7x7 maps with 9, 18 and 36 dirty tiles."""
    runs = {label: seeded(args, args.timesteps, learner="ppo", layout=layout) for label, layout in TILE_MAPS}
    return experiment(args, "tiles", "PPO, one robot, wall-free 7x7 maps", runs, relative=True)


def run_map16(args) -> dict:
    """The 16x16 map: the paper's PPO (KL stop) and PPO at our learning rate, one robot."""
    t = args.map16_timesteps
    runs = {"PPO + KL stop": seeded(args, t, learner="ppo", layout=MAP16),
            f"PPO, lr {OUR_LR:g}": seeded(args, t, learner="ppo", layout=MAP16, kl_stop=False, lr=OUR_LR)}
    return experiment(args, "map16", f"PPO, one robot on {MAP16}", runs)


EXPERIMENTS = {"ppo-variants": run_ppo_variants, "dqn": run_dqn, "tiles": run_tiles, "map16": run_map16}


# ----- command line -----
def build_parser() -> argparse.ArgumentParser:
    """The command-line flags of `python -m benchmarks.paper_single`."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.paper_single", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", choices=[*EXPERIMENTS, "all"])
    p.add_argument("--quick", action="store_true", help="small budgets and one seed, to see it work")
    p.add_argument("--timesteps", type=_positive_int,
                   help=f"per run of ppo-variants, dqn and tiles (default {FULL['timesteps']:,}; --quick "
                        f"{QUICK['timesteps']:,})")
    p.add_argument("--dqn-timesteps", type=_positive_int,
                   help=f"per run of dqn, its PPO curve too (default {FULL['dqn_timesteps']:,}; --quick "
                        f"{QUICK['dqn_timesteps']:,})")
    p.add_argument("--map16-timesteps", type=_positive_int,
                   help=f"per run of map16 (default {FULL['map16_timesteps']:,}; --quick {QUICK['map16_timesteps']:,})")
    p.add_argument("--seeds", type=int_in(*SEED_RANGE), nargs="+",
                   help=f"training seeds (default {' '.join(map(str, FULL['seeds']))}; --quick: 0)")
    p.add_argument("--completion-bonus", type=float, default=COMPLETION_BONUS,
                   help="the completion bonus of ppo-variants' bonus runs")
    p.add_argument("--solver-episodes", type=_positive_int, default=SOLVER_EPISODES,
                   help="episodes the solver's level is taken over")
    p.add_argument("--threads", type=_positive_int, default=1, help="torch threads per run (default 1)")
    p.add_argument("--out", type=Path, default=Path("results/paper"))
    p.add_argument("--fresh", action="store_true", help="retrain runs even if their CSV exists")
    p.add_argument("--json", action="store_true", help="print one JSON object of the tables")
    return p


def parse(argv=None) -> argparse.Namespace:
    """The flags, the budgets filled in, and every refusal a parser.error naming its flag (before any training)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not 0 < args.completion_bonus <= 1e6:
        parser.error(f"argument --completion-bonus: must be above 0 and at most 1e6, got {args.completion_bonus:g}")
    check_out_folder(parser, args.out)
    budget = QUICK if args.quick else FULL
    args.timesteps = args.timesteps or budget["timesteps"]
    args.map16_timesteps = args.map16_timesteps or budget["map16_timesteps"]
    args.dqn_timesteps = args.dqn_timesteps or budget["dqn_timesteps"]
    args.seeds = tuple(dict.fromkeys(args.seeds)) if args.seeds else budget["seeds"]
    args.runs_dir, args.trained_now = args.out / "runs", set()
    return args


def main(argv=None) -> int:
    start_clock()
    args = parse(argv)
    names = list(EXPERIMENTS) if args.experiment == "all" else [args.experiment]
    settings = {"seeds": list(args.seeds), "timesteps": args.timesteps, "dqn_timesteps": args.dqn_timesteps,
                "map16_timesteps": args.map16_timesteps,
                "completion_bonus": args.completion_bonus, "threads": args.threads, "cpus": os.cpu_count(),
                "load_average": [round(x, 2) for x in os.getloadavg()]}
    log(f"settings: {settings}")
    return run_experiments(EXPERIMENTS, names, args, settings)


if __name__ == "__main__":
    sys.exit(main())
