"""The paper's experiments (Yi et al., "Reducing Time Steps Needed of Multi-Agent Reinforcement
Methods in a Dynamic Navigation Environment") on our engine, with the cleaning task.

    python -m benchmarks.paper architectures     # Figure 8: four learner architectures on paper12
    python -m benchmarks.paper solver-features   # Figure 9: the same with and without solver features
    python -m benchmarks.paper scaling           # Figures 10-11: random 12x12 vs 20x20 maps
    python -m benchmarks.paper all

Each writes a CSV of its curves and a PNG under --out (default results/paper) and prints a
table. Every training run is also kept as its own CSV under --out/runs, so experiments that share
runs (solver-features reuses architectures' runs without solver features) train them once; pass
--fresh to retrain. --quick runs a small budget to see it work (about a minute on two cores).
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
from agents.networks import ARCHS
from agents.policies import make_policy
from agents.progress import log, start_clock
from agents.trainer import PRESETS, TrainConfig, Trainer
from warehouse.settings import SEED_RANGE, int_in

CURVE_FIELDS = ("timesteps", "team_reward", "episode_length", "episodes")
FULL = {"timesteps": 500_000, "scaling_timesteps": 1_000_000, "seeds": (0, 1, 2)}
QUICK = {"timesteps": 60_000, "scaling_timesteps": 100_000, "seeds": (0,)}
SCALING_WORLDS = (("12x12", "clean-12x12"), ("20x20", "clean-20x20"))  # label, layout (a random map pool)
MAP_POOL = 256  # random maps per pool: enough that no single map can be memorised
SOLVER_EPISODES = 200
SMOOTH_UPDATES = 5  # curves are a running mean over this many updates, as noisy as PPO is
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

    @property
    def key(self) -> str:
        """A file name that names every setting of the run."""
        return (f"{self.arch}-sf{int(self.solver_features)}-{self.layout}-pool{self.map_pool}-r{self.robots}"
                f"-s{self.seed}-t{self.timesteps}-{self.preset}")

    def config(self, threads: int | None) -> TrainConfig:
        """The TrainConfig of this run."""
        return TrainConfig.preset(self.preset, task="cleaning", layout=self.layout, map_pool=self.map_pool,
                                  max_steps=None, n_robots=self.robots, arch=self.arch,
                                  solver_features=self.solver_features, seed=self.seed,
                                  total_timesteps=self.timesteps, torch_threads=threads)


def train_curve(run: Run, runs_dir: Path, fresh: bool = False, threads: int | None = None) -> list[dict]:
    """The run's learning curve (one row per update; NaN where no episode ended), trained now or read back."""
    path = runs_dir / f"{run.key}.csv"
    if path.exists() and (not fresh or run.key in _TRAINED_NOW):
        log(f"reusing {run.key} (its curve is in {runs_dir})")
        with open(path, newline="") as handle:
            return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(handle)]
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


def solver_average(run: Run, episodes: int = SOLVER_EPISODES) -> dict:
    """Mean episode reward and length of the paper's solver (bfs) in the world `run` trains in."""
    pool = f" (a pool of {run.map_pool} maps)" if run.map_pool else ""
    log(f"solver (bfs): {episodes} episodes on {run.layout}{pool}")
    stats = run_episodes(make_policy("bfs", seed=0), run.config(threads=None).world_config(), episodes, seed=12345)
    return {"team_reward": float(stats["team_reward"].mean()), "episode_length": float(stats["length"].mean())}


def mean_curve(curves: list[list[dict]], key: str) -> tuple[np.ndarray, np.ndarray]:
    """Timesteps and the seeds' mean of `key`, each point the mean of the (up to) SMOOTH_UPDATES
    updates ending there that saw episodes end. Runs of one config update at the same
    timesteps, so they align row by row; points before any episode ended are dropped."""
    n = min(len(c) for c in curves)
    steps = np.array([row["timesteps"] for row in curves[0][:n]]) if n else np.zeros(0)
    values = np.array([[row[key] for row in c[:n]] for c in curves]).reshape(len(curves), n)
    seen = ~np.isnan(values)
    totals = np.cumsum(np.where(seen, values, 0.0), axis=1).sum(axis=0)
    counts = np.cumsum(seen, axis=1).sum(axis=0)
    lag = lambda x: np.concatenate([np.zeros(SMOOTH_UPDATES), x])[:n]  # noqa: E731  (the sum SMOOTH_UPDATES back)
    window_sum, window_count = totals - lag(totals), counts - lag(counts)
    keep = window_count > 0
    return steps[keep], window_sum[keep] / window_count[keep]


def first_reach(steps: np.ndarray, values: np.ndarray, level: float, above: bool = True) -> int | None:
    """Timesteps at which the curve first reaches `level` (from below, or from above if not `above`)."""
    hit = values >= level if above else values <= level
    return int(steps[np.argmax(hit)]) if hit.any() else None


# ----- the experiments -----
def architectures(args, solver: dict, solver_features: bool = False) -> dict:
    """Figure 8 (Figure 9 with solver features): reward per episode vs timesteps for each architecture."""
    table, rows, curves = [], [], {}
    for arch in args.archs:
        runs = architecture_runs(args, arch, solver_features)
        per_seed = [train_curve(run, args.runs_dir, args.fresh, args.threads) for run in runs]
        rows += [{"arch": arch, "solver_features": solver_features, "seed": run.seed, **row}
                 for run, curve in zip(runs, per_seed) for row in curve]
        steps, reward = curves[arch] = mean_curve(per_seed, "team_reward")
        table.append({"arch": arch, "final_reward": _tail_mean(reward), "timesteps_to_solver":
                      first_reach(steps, reward, solver["team_reward"])})
    return {"solver": solver, "table": table, "rows": rows, "curves": curves}


def architecture_runs(args, arch: str, solver_features: bool) -> list[Run]:
    """The runs of one architecture in experiments 1-2: one per seed, on paper12."""
    return [Run(arch, solver_features, robots=args.robots, seed=s, timesteps=args.timesteps, preset=args.preset)
            for s in args.seeds]


def scaling_runs(args, layout: str) -> list[Run]:
    """The runs of experiment 3 on one map pool: one per seed."""
    return [Run(args.scaling_arch, True, layout, MAP_POOL, args.robots, s, args.scaling_timesteps, args.preset)
            for s in args.seeds]


def planned_runs(args, names: list[str]) -> list[Run]:
    """Every training run the experiments `names` read, each once (solver-features shares architectures')."""
    runs = []
    for name in names:
        if name in ("architectures", "solver-features"):
            for solver_features in (False, True) if name == "solver-features" else (False,):
                runs += [run for arch in args.archs for run in architecture_runs(args, arch, solver_features)]
        if name == "scaling":
            runs += [run for _, layout in SCALING_WORLDS for run in scaling_runs(args, layout)]
    return list(dict.fromkeys(runs))


def train_on_ray(args, runs: list[Run]) -> None:
    """Train the runs not already kept (all with --fresh) as one sweep on Ray (agents.sweep), each on one torch
    thread, and keep each curve as train_curve would, so the experiments then read them back."""
    from agents import sweep
    from agents.sweep_plan import Trial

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
        rows = [{k: float(row.get(k, float("nan"))) for k in CURVE_FIELDS} for row in curves[run.key]]
        _write_csv(args.runs_dir / f"{run.key}.csv", rows, CURVE_FIELDS)
        _TRAINED_NOW.add(run.key)


def run_architectures(args) -> dict:
    """Experiment 1: write architectures.csv/png and print the table."""
    result = architectures(args, _paper12_solver(args), solver_features=False)
    _write_csv(args.out / "architectures.csv", result["rows"], ("arch", "solver_features", "seed") + CURVE_FIELDS)
    _plot(args.out / "architectures.png", result["curves"], result["solver"]["team_reward"],
          f"Architectures on paper12, {args.robots} robots (no solver features)", "reward per episode")
    _print_table("architectures (reward per episode; solver %.1f)" % result["solver"]["team_reward"], result["table"])
    return {"solver": result["solver"], "table": result["table"]}


def run_solver_features(args) -> dict:
    """Experiment 2: each architecture with and without solver features; timesteps to the solver."""
    solver = _paper12_solver(args)
    off, on = architectures(args, solver, solver_features=False), architectures(args, solver, solver_features=True)
    table = [{"arch": a["arch"], "timesteps_to_solver_without": a["timesteps_to_solver"],
              "timesteps_to_solver_with": b["timesteps_to_solver"], "final_reward_without": a["final_reward"],
              "final_reward_with": b["final_reward"]} for a, b in zip(off["table"], on["table"])]
    _write_csv(args.out / "solver_features.csv", off["rows"] + on["rows"],
               ("arch", "solver_features", "seed") + CURVE_FIELDS)
    curves = {**off["curves"], **{f"{a} + SF": c for a, c in on["curves"].items()}}
    _plot(args.out / "solver_features.png", curves, off["solver"]["team_reward"],
          f"Solver features on paper12, {args.robots} robots", "reward per episode")
    _print_table("solver features (timesteps to the solver's reward %.1f)" % off["solver"]["team_reward"], table)
    return {"solver": off["solver"], "table": table}


def _paper12_solver(args) -> dict:
    paper12 = Run(args.archs[0], False, robots=args.robots, preset=args.preset)  # any run on paper12: its world
    return solver_average(paper12, args.solver_episodes)


def run_scaling(args) -> dict:
    """Experiment 3: `--scaling-arch` with solver features on random 12x12 and 20x20 map pools."""
    rows, table, gaps = [], [], {"team_reward": {}, "episode_length": {}}
    for label, layout in SCALING_WORLDS:
        runs = scaling_runs(args, layout)
        solver = solver_average(runs[0], args.solver_episodes)
        per_seed = [train_curve(run, args.runs_dir, args.fresh, args.threads) for run in runs]
        for key in gaps:
            steps, values = mean_curve(per_seed, key)
            gaps[key][label] = (steps, values - solver[key])
        rows += [{"world": label, "seed": run.seed, "solver_reward": solver["team_reward"],
                  "solver_length": solver["episode_length"], **row}
                 for run, curve in zip(runs, per_seed) for row in curve]
        steps, reward_gap = gaps["team_reward"][label]
        table.append({"world": label, "solver_reward": solver["team_reward"], "solver_length": solver["episode_length"],
                      "final_reward_gap": _tail_mean(reward_gap),
                      "final_length_gap": _tail_mean(gaps["episode_length"][label][1]),
                      "timesteps_to_break_even": first_reach(steps, reward_gap, 0.0)})
    small, large = (row["timesteps_to_break_even"] for row in table)
    ratio = large / small if small and large else None
    _write_csv(args.out / "scaling.csv", rows, ("world", "seed", "solver_reward", "solver_length") + CURVE_FIELDS)
    _plot(args.out / "scaling_reward.png", gaps["team_reward"], 0.0,
          f"{args.scaling_arch} + solver features: reward minus solver's", "reward - solver reward")
    _plot(args.out / "scaling_length.png", gaps["episode_length"], 0.0,
          f"{args.scaling_arch} + solver features: episode length minus solver's", "length - solver length")
    _print_table(f"scaling ({args.scaling_arch}, solver features; break-even ratio 20x20/12x12: "
                 f"{'n/a' if ratio is None else f'{ratio:.2f}'})", table)
    return {"table": table, "break_even_ratio_20_over_12": ratio}


EXPERIMENTS = {"architectures": run_architectures, "solver-features": run_solver_features, "scaling": run_scaling}


# ----- output -----


def _say(text: str) -> None:
    """A table line on stderr, as it is."""
    print(text, file=sys.stderr, flush=True)


def _tail_mean(values: np.ndarray) -> float | None:
    """Mean of the last fifth of a curve: where it ended, less noisily than its last point."""
    return float(values[-max(1, len(values) // 5):].mean()) if len(values) else None


def _write_csv(path: Path, rows: list[dict], fields: tuple) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def _plot(path: Path, curves: dict, level: float, title: str, ylabel: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    colours = {}  # an architecture keeps its colour with and without solver features (dashed)
    for label, (steps, values) in curves.items():
        base = label.removesuffix(" + SF")
        colours.setdefault(base, f"C{len(colours)}")
        ax.plot(steps, values, label=label, color=colours[base], linestyle="--" if label != base else "-")
    ax.axhline(level, color="black", linewidth=1, linestyle=":", label="solver (bfs)" if level else "solver level")
    ax.set(title=title, xlabel="timesteps (env steps)", ylabel=ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    log(f"wrote {path}")


def _cell(v) -> str:
    if v is None:
        return "-"
    return f"{v:,.1f}" if isinstance(v, float) else f"{v:,}" if isinstance(v, int) else str(v)


def _print_table(title: str, rows: list[dict]) -> None:
    _say(f"\n{title}")
    if not rows:
        return
    keys = list(rows[0])
    widths = [max(len(k), *(len(_cell(r[k])) for r in rows)) for k in keys]
    _say("  ".join(k.ljust(w) for k, w in zip(keys, widths)))
    for r in rows:
        _say("  ".join(_cell(r[k]).ljust(w) for k, w in zip(keys, widths)))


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
    p.add_argument("--seeds", type=int_in(*SEED_RANGE), nargs="+", help="training seeds (default 0 1 2; --quick: 0)")
    p.add_argument("--archs", nargs="+", choices=ARCHS, default=list(ARCHS), help="architectures of experiments 1-2")
    p.add_argument("--scaling-arch", choices=("shared", "independent"), default="shared")
    p.add_argument("--robots", type=_positive_int, default=2)
    p.add_argument("--preset", choices=sorted(PRESETS), default="default",
                   help="training settings: ours or the paper's")
    p.add_argument("--solver-episodes", type=_positive_int, default=SOLVER_EPISODES,
                   help="episodes the solver's average is taken over")
    p.add_argument("--threads", type=_positive_int, default=None, help="torch threads per run")
    p.add_argument("--out", type=Path, default=Path("results/paper"))
    p.add_argument("--fresh", action="store_true", help="retrain runs even if their CSV exists")
    p.add_argument("--json", action="store_true", help="print one JSON object of the tables")
    p.add_argument("--ray", action="store_true",
                   help="train the runs as one sweep on Ray first, as many at once as it has cores (agents.sweep; "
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
    args.runs_dir = args.out / "runs"
    names = list(EXPERIMENTS) if args.experiment == "all" else [args.experiment]
    settings = {"robots": args.robots, "preset": args.preset, "seeds": list(args.seeds), "timesteps": args.timesteps,
                "scaling_timesteps": args.scaling_timesteps, "cpus": os.cpu_count(),
                "load_average": round(os.getloadavg()[0], 2)}
    log(f"settings: {settings}")
    try:
        if args.ray:
            train_on_ray(args, planned_runs(args, names))
        results = {}
        for number, name in enumerate(names, 1):
            log(f"experiment {number} of {len(names)}: {name}")
            results[name] = EXPERIMENTS[name](args)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"settings": settings, **results}))
    log(f"done: results in {args.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
