"""The paper's experiments (Yi et al., "Reducing Time Steps Needed of Multi-Agent Reinforcement
Methods in a Dynamic Navigation Environment") on our engine, with the cleaning task.

    python -m benchmarks.paper architectures     # Figure 8: four learner architectures on paper12
    python -m benchmarks.paper solver-features   # Figure 9: the same with and without solver features
    python -m benchmarks.paper scaling           # Figures 10-11: random 12x12 vs 20x20 maps
    python -m benchmarks.paper robot-counts      # the architectures with 2, 3 and 4 robots
    python -m benchmarks.paper all

Each writes a CSV of its curves (every seed's rows) and PNGs of the seeds' mean with a band (mean
+- std over seeds) under --out (default results/paper), and prints a table of per-seed figures
(mean +- std over seeds). The bar is the solver's average over --solver-episodes episodes: `pibt`
by default, which finishes every episode, like the paper's solver (`bfs` robots lock in corridors:
about 62% of paper12 episodes finish). --image gives the robots the paper's observation (the whole
map as planes, read by its CNN) instead of the 13 numbers. Every training run is also kept as its
own CSV under --out/runs, so experiments that share runs (solver-features reuses architectures'
runs without solver features, robot-counts their 2-robot runs) train them once; pass --fresh to
retrain. --quick runs a small budget to see it work (docs/paper.md says how long it takes).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.evaluate import run_episodes
from agents.experiments.progress import log, start_clock
from agents.learners.networks import ARCHS, MAX_CENTRAL_ROBOTS
from agents.learners.trainer import PRESETS, TrainConfig, Trainer
from agents.policies import make_policy
from benchmarks.curves import plot_bands, seed_band, seed_reaches, seed_tails, spread
from warehouse.settings import SEED_RANGE, int_in

CURVE_FIELDS = ("timesteps", "team_reward", "episode_length", "episodes", "completed", "shortest")
FULL = {"timesteps": 500_000, "scaling_timesteps": 1_000_000, "seeds": (0, 1, 2, 3, 4), "solver_episodes": 10_000}
QUICK = {"timesteps": 60_000, "scaling_timesteps": 100_000, "seeds": (0,), "solver_episodes": 1_000}
SCALING_WORLDS = (("12x12", "clean-12x12"), ("20x20", "clean-20x20"))  # label, layout (a random map pool)
MAP_POOL = 256  # random maps per pool: enough that no single map can be memorised
SOLVERS = ("pibt", "bfs")  # the bar: pibt finishes every episode (the paper's solver did); bfs robots can lock
ROBOT_COUNTS = (2, 3, 4)  # experiment 4 (central up to 4: 625 joint actions)
_TRAINED_NOW: set = set()  # keys of the runs this command trained: --fresh retrains a run once, not per experiment
PROGRESS_EVERY_S = 10.0  # a training run says how far it is at most this often (and after its last update)


@dataclass(frozen=True)
class Run:
    """One training run of the cleaning task: what is trained, on which maps, for how long."""

    arch: str
    solver_features: bool
    layout: str = "paper12"
    map_pool: int = 0
    robots: int = 2
    seed: int = 0
    timesteps: int = FULL["timesteps"]
    preset: str = "default"
    image: bool = False  # the paper's observation (the whole map, read by a CNN) instead of the 13 numbers
    converge: int | None = None  # TrainConfig.converge_updates: also stop once the reward has stopped rising

    @property
    def key(self) -> str:
        """A file name that names every setting of the run."""
        return (f"{self.arch}-sf{int(self.solver_features)}-{self.layout}-pool{self.map_pool}-r{self.robots}"
                f"-s{self.seed}-t{self.timesteps}-{self.preset}" + ("-image" if self.image else "")
                + (f"-converge{self.converge}" if self.converge else ""))

    def config(self, threads: int | None) -> TrainConfig:
        """The TrainConfig of this run."""
        return TrainConfig.preset(self.preset, task="cleaning", layout=self.layout, map_pool=self.map_pool,
                                  max_steps=None, n_robots=self.robots, arch=self.arch,
                                  solver_features=self.solver_features, seed=self.seed, image=self.image,
                                  total_timesteps=self.timesteps, converge_updates=self.converge,
                                  torch_threads=threads)


def train_curve(run: Run, runs_dir: Path, fresh: bool = False, threads: int | None = None) -> list[dict]:
    """The run's learning curve (one row per update; NaN where no episode ended), trained now or read back."""
    path = runs_dir / f"{run.key}.csv"
    if path.exists() and (not fresh or run.key in _TRAINED_NOW):
        log(f"reusing {run.key} (its curve is in {runs_dir})")
        with open(path, newline="") as handle:  # (a curve kept before a field was added reads NaN there)
            return [{k: float(row.get(k) or "nan") for k in CURVE_FIELDS} for row in csv.DictReader(handle)]
    log(f"training {run.key} ({run.timesteps:,} timesteps)")
    trainer, rows, start = Trainer(run.config(threads)), [], time.perf_counter()
    said = start
    for record in trainer.run():
        rows.append({k: float("nan") if record[k] is None else float(record[k]) for k in CURVE_FIELDS})
        if time.perf_counter() - said >= PROGRESS_EVERY_S:
            said = time.perf_counter()
            log(f"  {run.arch}, seed {run.seed}: {record['timesteps'] / run.timesteps:4.0%} "
                f"({record['timesteps']:,} of {run.timesteps:,} timesteps, {said - start:.0f} s)"
                + ("" if record["team_reward"] is None else f", reward per episode {record['team_reward']:.1f}"))
    log(f"  trained {run.key} in {time.perf_counter() - start:.0f} s")
    runs_dir.mkdir(parents=True, exist_ok=True)
    _write_csv(path, rows, CURVE_FIELDS)
    _TRAINED_NOW.add(run.key)
    return rows


def solver_average(run: Run, episodes: int, solver: str = SOLVERS[0]) -> dict:
    """The solver's average episode in the world `run` trains in: reward (and its std over episodes), length,
    the share of episodes that clean every tile, and the shortest episode."""
    pool = f" (a pool of {run.map_pool} maps)" if run.map_pool else ""
    log(f"solver ({solver}): {episodes:,} episodes on {run.layout}{pool}, {run.robots} robots")
    world = run.config(threads=None).world_config()
    stats = run_episodes(make_policy(solver, seed=0), world, episodes, seed=12345)
    done = stats["completed"] > 0
    return {"solver": solver, "episodes": episodes, "team_reward": float(stats["team_reward"].mean()),
            "team_reward_std": float(stats["team_reward"].std()), "episode_length": float(stats["length"].mean()),
            "completion": float(done.mean()), "shortest": float(stats["length"][done].min()) if done.any() else None}


# ----- the experiments -----
def architectures(args, solver: dict, solver_features: bool = False, robots: int | None = None) -> dict:
    """Figure 8 (Figure 9 with solver features): reward and length per episode vs timesteps for each architecture
    (those that serve `robots`, by default --robots)."""
    robots = args.robots if robots is None else robots
    table, rows, bands = [], [], {"team_reward": {}, "episode_length": {}}
    for arch in args.archs:
        runs = architecture_runs(args, arch, solver_features, robots)
        per_seed = [train_curve(run, args.runs_dir, args.fresh, args.threads) for run in runs]
        rows += [{"arch": arch, "solver_features": solver_features, "robots": robots, "seed": run.seed, **row}
                 for run, curve in zip(runs, per_seed) for row in curve]
        for key in bands:
            bands[key][arch] = seed_band(per_seed, key)
        table.append({"arch": arch, **seed_summary(per_seed, solver)})
    return {"solver": solver, "table": table, "rows": rows, "bands": bands}


def seed_summary(per_seed: list[list[dict]], solver: dict) -> dict:
    """Per-seed figures of one curve's runs, each as mean and std over the seeds: where the reward and the
    length ended, when the reward first reached the solver's (and in how many seeds), the share of the last
    episodes that cleaned every tile, and the shortest episode of any seed."""
    reaches = seed_reaches(per_seed, "team_reward", solver["team_reward"])
    shortest = [row["shortest"] for curve in per_seed for row in curve if np.isfinite(row["shortest"])]
    return {**_stat("final_reward", seed_tails(per_seed, "team_reward")), **_stat("to_solver", reaches),
            "reached": f"{sum(r is not None for r in reaches)}/{len(reaches)}",
            **_stat("final_length", seed_tails(per_seed, "episode_length")),
            **_stat("completion", seed_tails(per_seed, "completed")),
            "shortest": min(shortest) if shortest else None}


def _stat(name: str, values: list) -> dict:
    """{name: mean, name_std: std} over the values that are not None."""
    mean, std, _ = spread(values)
    return {name: mean, f"{name}_std": std}


def architecture_runs(args, arch: str, solver_features: bool, robots: int | None = None) -> list[Run]:
    """The runs of one architecture in experiments 1, 2 and 4: one per seed, on paper12."""
    robots = args.robots if robots is None else robots
    return [Run(arch, solver_features, robots=robots, seed=s, timesteps=args.timesteps, preset=args.preset,
                image=args.image, converge=args.converge) for s in args.seeds]


def scaling_runs(args, layout: str) -> list[Run]:
    """The runs of experiment 3 on one map pool: one per seed."""
    return [Run(args.scaling_arch, True, layout, MAP_POOL, args.robots, s, args.scaling_timesteps, args.preset,
                args.image, args.converge) for s in args.seeds]


def counted_archs(args, robots: int) -> list[str]:
    """The architectures of experiment 4 that serve `robots` robots (central: up to MAX_CENTRAL_ROBOTS)."""
    return [arch for arch in args.archs if arch != "central" or robots <= MAX_CENTRAL_ROBOTS]


def planned_runs(args, names: list[str]) -> list[Run]:
    """Every training run the experiments `names` read, each once (solver-features shares architectures')."""
    runs = []
    for name in names:
        if name in ("architectures", "solver-features"):
            for solver_features in (False, True) if name == "solver-features" else (False,):
                runs += [run for arch in args.archs for run in architecture_runs(args, arch, solver_features)]
        if name == "scaling":
            runs += [run for _, layout in SCALING_WORLDS for run in scaling_runs(args, layout)]
        if name == "robot-counts":
            runs += [run for n in args.robot_counts for arch in counted_archs(args, n)
                     for run in architecture_runs(args, arch, False, n)]
    return list(dict.fromkeys(runs))


def train_on_ray(args, runs: list[Run]) -> None:
    """Train the runs not already kept (all with --fresh) as one sweep on Ray (agents.experiments.sweep), each on one torch
    thread, and keep each curve as train_curve would, so the experiments then read them back."""
    from agents.experiments import sweep
    from agents.experiments.sweep_plan import Trial

    todo = [run for run in runs if args.fresh or not (args.runs_dir / f"{run.key}.csv").exists()]
    log(f"{len(runs) - len(todo)} of {len(runs)} runs kept already; training {len(todo)} on Ray")
    if not todo:
        return
    trials = [Trial(run.key, {}, run.config(threads=1)) for run in todo]
    ours = sweep.connect(args.address)
    try:
        curves = sweep.run_on_ray(trials, "paper", args.out, checkpoint_every=10, resume=args.resume)
    finally:
        if ours:
            import ray

            ray.shutdown()
    for run in todo:
        rows = [{k: float(row.get(k) if row.get(k) is not None else "nan") for k in CURVE_FIELDS}
                for row in curves[run.key]]
        _write_csv(args.out / "runs" / f"{run.key}.csv", rows, CURVE_FIELDS)
        _TRAINED_NOW.add(run.key)


def _observation(args) -> str:
    """The robots' observation and, if not ours, the training settings: for the plots' titles."""
    seen = "the image (CNN)" if args.image else "13 numbers"
    return seen if args.preset == "default" else f"{seen}, {args.preset} settings"


def run_architectures(args) -> dict:
    """Experiment 1: write architectures.csv, architectures.png (reward) and architectures_length.png."""
    result = architectures(args, _paper12_solver(args), solver_features=False)
    _write_csv(args.out / "architectures.csv", result["rows"], ARCH_COLUMNS)
    what = f"on paper12, {args.robots} robots, {_observation(args)}, no solver features"
    _plot_experiment(args, "architectures", result, f"Architectures {what}")
    _print_table("architectures (per seed, mean ± std over seeds; solver: %s)" % _solver_text(result["solver"]),
                 result["table"])
    return {"solver": result["solver"], "table": result["table"]}


def run_solver_features(args) -> dict:
    """Experiment 2: each architecture with and without solver features; timesteps to the solver."""
    solver = _paper12_solver(args)
    off, on = architectures(args, solver, solver_features=False), architectures(args, solver, solver_features=True)
    table = [{"arch": a["arch"], "to_solver_without": a["to_solver"], "to_solver_without_std": a["to_solver_std"],
              "reached_without": a["reached"], "to_solver_with": b["to_solver"], "to_solver_with_std": b["to_solver_std"],
              "reached_with": b["reached"], "speed_up": _ratio(a["to_solver"], b["to_solver"]),
              "final_reward_without": a["final_reward"], "final_reward_without_std": a["final_reward_std"],
              "final_reward_with": b["final_reward"], "final_reward_with_std": b["final_reward_std"]}
             for a, b in zip(off["table"], on["table"])]
    _write_csv(args.out / "solver_features.csv", off["rows"] + on["rows"], ARCH_COLUMNS)
    merged = {key: {**off["bands"][key], **{f"{a} + SF": band for a, band in on["bands"][key].items()}}
              for key in off["bands"]}
    _plot_experiment(args, "solver_features", {"solver": solver, "bands": merged},
                     f"Solver features on paper12, {args.robots} robots, {_observation(args)}")
    _print_table("solver features (timesteps to the solver's reward, per seed; solver: %s)" % _solver_text(solver),
                 table)
    return {"solver": solver, "table": table}


def run_robot_counts(args) -> dict:
    """Experiment 4: the architectures (no solver features) with each of --robot-counts robots on paper12."""
    rows, table, results = [], [], {}
    for n in args.robot_counts:
        solver = solver_average(Run(args.archs[0], False, robots=n, preset=args.preset), args.solver_episodes,
                                args.solver)
        kept = args.archs
        args.archs = counted_archs(args, n)
        try:
            result = architectures(args, solver, solver_features=False, robots=n)
        finally:
            args.archs = kept
        rows += result["rows"]
        table += [{"robots": n, **row} for row in result["table"]]
        results[n] = {"solver": solver}
        _plot_experiment(args, f"robot_counts_{n}", result, f"{n} robots on paper12, {_observation(args)}")
    _write_csv(args.out / "robot_counts.csv", rows, ARCH_COLUMNS)
    _print_table("robot counts (per seed, mean ± std over seeds; solver per count: "
                 + ", ".join(f"{n}: {_solver_text(r['solver'])}" for n, r in results.items()) + ")", table)
    return {"solvers": {n: r["solver"] for n, r in results.items()}, "table": table}


ARCH_COLUMNS = ("arch", "solver_features", "robots", "seed") + CURVE_FIELDS


def _paper12_solver(args) -> dict:
    paper12 = Run(args.archs[0], False, robots=args.robots, preset=args.preset)  # any run on paper12: its world
    return solver_average(paper12, args.solver_episodes, args.solver)


def _solver_text(solver: dict) -> str:
    return (f"{solver['solver']} reward {solver['team_reward']:.1f} ± {solver['team_reward_std']:.1f}, length "
            f"{solver['episode_length']:.1f}, completes {solver['completion']:.1%} of {solver['episodes']:,} episodes")


def _ratio(slow, fast) -> float | None:
    return slow / fast if slow and fast else None


def _plot_experiment(args, name: str, result: dict, title: str) -> None:
    """name.png (reward per episode, the solver's dotted) and name_length.png (episode length), with bands."""
    solver = result["solver"]
    label = f"solver ({solver['solver']})"
    plot_bands(args.out / f"{name}.png", result["bands"]["team_reward"], solver["team_reward"], title,
               "reward per episode", label)
    plot_bands(args.out / f"{name}_length.png", result["bands"]["episode_length"], solver["episode_length"], title,
               "episode length (steps)", label)


def run_scaling(args) -> dict:
    """Experiment 3: `--scaling-arch` with solver features on random 12x12 and 20x20 map pools: each seed's curve
    minus the solver's average, and when each seed breaks even."""
    rows, table, gaps = [], [], {"team_reward": {}, "episode_length": {}}
    for label, layout in SCALING_WORLDS:
        runs = scaling_runs(args, layout)
        solver = solver_average(runs[0], args.solver_episodes, args.solver)
        per_seed = [train_curve(run, args.runs_dir, args.fresh, args.threads) for run in runs]
        level = {"team_reward": solver["team_reward"], "episode_length": solver["episode_length"]}
        shifted = [[{**row, **{k: row[k] - v for k, v in level.items()}} for row in curve] for curve in per_seed]
        for key in gaps:
            gaps[key][label] = seed_band(shifted, key)
        rows += [{"world": label, "seed": run.seed, "solver_reward": solver["team_reward"],
                  "solver_length": solver["episode_length"], **row}
                 for run, curve in zip(runs, per_seed) for row in curve]
        reward_even = seed_reaches(shifted, "team_reward", 0.0)
        length_even = seed_reaches(shifted, "episode_length", 0.0, above=False)
        table.append({"world": label, "solver_reward": solver["team_reward"], "solver_length": solver["episode_length"],
                      "solver_completion": solver["completion"],
                      **_stat("final_reward_gap", seed_tails(shifted, "team_reward")),
                      **_stat("final_length_gap", seed_tails(shifted, "episode_length")),
                      **_stat("reward_break_even", reward_even),
                      "reward_reached": f"{sum(r is not None for r in reward_even)}/{len(reward_even)}",
                      **_stat("length_break_even", length_even),
                      "length_reached": f"{sum(r is not None for r in length_even)}/{len(length_even)}"})
    small, large = (row["reward_break_even"] for row in table)
    ratio = _ratio(large, small)
    _write_csv(args.out / "scaling.csv", rows, ("world", "seed", "solver_reward", "solver_length") + CURVE_FIELDS)
    what = f"{args.scaling_arch} + solver features, {_observation(args)}"
    plot_bands(args.out / "scaling_reward.png", gaps["team_reward"], 0.0, f"{what}: reward minus solver's",
               "reward - solver reward", "solver level")
    plot_bands(args.out / "scaling_length.png", gaps["episode_length"], 0.0, f"{what}: length minus solver's",
               "length - solver length", "solver level")
    _print_table(f"scaling ({args.scaling_arch}, solver features, per seed; solver: {args.solver}; reward "
                 f"break-even ratio 20x20/12x12: {'n/a' if ratio is None else f'{ratio:.2f}'})", table)
    return {"table": table, "break_even_ratio_20_over_12": ratio}


EXPERIMENTS = {"architectures": run_architectures, "solver-features": run_solver_features, "scaling": run_scaling,
               "robot-counts": run_robot_counts}


# ----- output -----


def _say(text: str) -> None:
    """A table line on stderr, as it is."""
    print(text, file=sys.stderr, flush=True)


def _write_csv(path: Path, rows: list[dict], fields: tuple) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def _cell(v, key: str = "") -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and "completion" in key:  # a share of episodes
        return f"{v:.1%}"
    return f"{v:,.1f}" if isinstance(v, float) else f"{v:,}" if isinstance(v, int) else str(v)


def _print_table(title: str, rows: list[dict]) -> None:
    """The rows as columns; a key and its key_std share one column, "mean ± std"."""
    _say(f"\n{title}")
    if not rows:
        return
    keys = [k for k in rows[0] if not (k.endswith("_std") and k.removesuffix("_std") in rows[0])]

    def cell(row, key):
        std = row.get(f"{key}_std")
        return _cell(row[key], key) + (f" ± {_cell(std, key)}" if std is not None and row[key] is not None else "")

    widths = [max(len(k), *(len(cell(r, k)) for r in rows)) for k in keys]
    _say("  ".join(k.ljust(w) for k, w in zip(keys, widths)))
    for r in rows:
        _say("  ".join(cell(r, k).ljust(w) for k, w in zip(keys, widths)))


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The command-line flags of `python -m benchmarks.paper`."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.paper", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", choices=[*EXPERIMENTS, "all"])
    p.add_argument("--quick", action="store_true", help="small budgets and one seed, to see it work (about a minute)")
    p.add_argument("--timesteps", type=_positive_int,
                   help=f"per run of experiments 1-2 (default {FULL['timesteps']:,})")
    p.add_argument("--scaling-timesteps", type=_positive_int,
                   help=f"per run of experiment 3 (default {FULL['scaling_timesteps']:,})")
    p.add_argument("--seeds", type=int_in(*SEED_RANGE), nargs="+", help="training seeds (default 0 1 2 3 4; --quick: 0)")
    p.add_argument("--archs", nargs="+", choices=ARCHS, default=list(ARCHS), help="architectures of experiments 1-2")
    p.add_argument("--scaling-arch", choices=("shared", "independent"), default="shared")
    p.add_argument("--robots", type=_positive_int, default=2)
    p.add_argument("--robot-counts", type=_positive_int, nargs="+", default=list(ROBOT_COUNTS),
                   help="robot counts of experiment 4 (default 2 3 4; central only up to %d)" % MAX_CENTRAL_ROBOTS)
    p.add_argument("--converge", type=int_in(2, 10_000), metavar="N",
                   help="also stop a run once its reward per episode has stopped rising over N updates "
                        "(TrainConfig.converge_updates; the paper trained to convergence); a run's curve then ends there")
    p.add_argument("--image", action="store_true",
                   help="the paper's observation: the whole map as planes, read by its CNN (default: 13 numbers)")
    p.add_argument("--preset", choices=sorted(PRESETS), default="default",
                   help="training settings: ours or the paper's")
    p.add_argument("--solver", choices=SOLVERS, default=SOLVERS[0],
                   help="the bar the learners are measured against (pibt finishes every episode; bfs robots lock)")
    p.add_argument("--solver-episodes", type=_positive_int,
                   help=f"episodes the solver's average is taken over (default {FULL['solver_episodes']:,}; --quick: "
                        f"{QUICK['solver_episodes']:,})")
    p.add_argument("--threads", type=_positive_int, default=None, help="torch threads per run")
    p.add_argument("--out", type=Path, default=Path("results/paper"))
    p.add_argument("--fresh", action="store_true", help="retrain runs even if their CSV exists")
    p.add_argument("--json", action="store_true", help="print one JSON object of the tables")
    p.add_argument("--ray", action="store_true",
                   help="train the runs as one sweep on Ray first, as many at once as it has cores (agents.experiments.sweep; "
                        "each on one torch thread: the same curves as --threads 1 without it)")
    p.add_argument("--address", default=None, help="with --ray: a Ray cluster to join (default: RAY_ADDRESS, else "
                                                   "this machine)")
    p.add_argument("--resume", action="store_true", help="with --ray: carry on an interrupted sweep (--out/tune/paper)")
    return p


def check_out_folder(parser: argparse.ArgumentParser, out: Path) -> None:
    """parser.error naming --out unless `out` and `out`/runs are folders (made if missing) that take files;
    checked before anything trains (a file there was a traceback after training)."""
    for folder in (out, out / "runs"):
        if folder.exists() and not folder.is_dir():
            parser.error(f"argument --out: {folder} is not a folder (the results go in --out, its runs in --out/runs)")
        try:
            folder.mkdir(parents=True, exist_ok=True)
            tempfile.TemporaryFile(dir=folder).close()
        except OSError as err:
            parser.error(f"argument --out: cannot write in {folder} ({err.strerror})")


def main(argv=None) -> int:
    start_clock()
    _TRAINED_NOW.clear()
    parser = build_parser()
    args = parser.parse_args(argv)
    check_out_folder(parser, args.out)
    budget = QUICK if args.quick else FULL
    args.timesteps = args.timesteps or budget["timesteps"]
    args.scaling_timesteps = args.scaling_timesteps or budget["scaling_timesteps"]
    args.seeds = tuple(args.seeds) if args.seeds else budget["seeds"]
    args.solver_episodes = args.solver_episodes or budget["solver_episodes"]
    args.runs_dir = args.out / "runs"
    names = list(EXPERIMENTS) if args.experiment == "all" else [args.experiment]
    settings = {"robots": args.robots, "preset": args.preset, "seeds": list(args.seeds), "timesteps": args.timesteps,
                "observation": "image" if args.image else "vector", "solver": args.solver,
                "solver_episodes": args.solver_episodes,
                "scaling_timesteps": args.scaling_timesteps, "cpus": os.cpu_count(),
                "load_average": round(os.getloadavg()[0], 2)}
    log(f"settings: {settings}")
    before = (lambda: train_on_ray(args, planned_runs(args, names))) if args.ray else None
    return run_experiments(EXPERIMENTS, names, args, settings, before)


def run_experiments(experiments: dict, names: list[str], args, settings: dict, before=None) -> int:
    """Run the experiments `names` in order (after `before`, if any), each result with its wall time and the load
    average at its end; print the JSON of all (--json); 2 if a run's settings are refused (none of ours should be)."""
    results, start = {}, time.perf_counter()
    try:
        if before is not None:
            before()
        for number, name in enumerate(names, 1):
            log(f"experiment {number} of {len(names)}: {name}")
            began = time.perf_counter()
            results[name] = experiments[name](args)
            results[name].update(wall_s=round(time.perf_counter() - began, 1),
                                 load_average=[round(x, 2) for x in os.getloadavg()])
            log(f"{name}: {results[name]['wall_s']:.0f} s, load average {results[name]['load_average']}")
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"settings": settings, **results}))
    log(f"done in {time.perf_counter() - start:.0f} s: results in {args.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
