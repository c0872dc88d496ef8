"""Learning on RWARE (python -m benchmarks.rware learn): our IPPO or MAPPO on each task for a wall-clock budget,
several seeds two at a time (one core each) or, with `"workers": 2` in the settings, one at a time on both cores
(agents.learners.replicas), against the best return Papoudakis et al. (2021) published for the
task (agents.learners.rware_ppo.PUBLISHED) and the solver bar (agents.planning.rware_solver) measured in the same run.

Returns are the paper's measure: deliveries per 500-step episode summed over robots. Ours are the training
episodes' (the policy samples its actions, as it learns), smoothed over the last curves.SMOOTH_UPDATES rows
where episodes ended (the saved curve's rows, so learn and merge read the same figures); at the end
each seed's model plays CHECK_EPISODES episodes of its own, sampling and greedy. The paper's figure is its
"maximum return": the best of 41 evaluations (100 episodes each) over 40M steps, mean over five seeds; the runs
check their models so too, every CHECK_SECONDS ("best check").
"""
from __future__ import annotations

import json
import multiprocessing
import time
from pathlib import Path

import numpy as np

from agents.learners.rware_ppo import PAPER, PUBLISHED, TASK_SETTINGS
from benchmarks import curves
from benchmarks.server import load_average

# the paper's protocol as well: every CHECK_SECONDS of a run, its model plays CHECK_EPISODES episodes (the same
# ones each time), sampling and greedy; its "maximum return" is the best of them (the paper's: 41 evaluations
# of 100 episodes over 40M steps). The checks' time counts in the run's budget.
CHECK_SECONDS = 90.0
CHECK_EPISODES = 100
CORES = 2  # the cores the runs share: one each side by side, or a run of `workers` processes on them all


def one_run(job: dict) -> dict:
    """Train one seed for job['seconds'] (in a worker process with one torch thread); its curve and evaluation."""
    import torch

    from agents.learners.rware_ppo import RwareTrainConfig, RwareTrainer

    torch.set_num_threads(1)
    config = RwareTrainConfig.for_task(job["task"], algo=job["algo"], seed=job["seed"], seconds=job["seconds"],
                                       total_steps=2**62, **job.get("settings", {}))
    trainer = RwareTrainer(config)
    curve, checks = [], []
    for m in trainer.run():
        curve.append({"timesteps": m["env_steps"], "seconds": m["seconds"],
                      "return": np.nan if m["episode_return"] is None else m["episode_return"]})
        if m["seconds"] >= CHECK_SECONDS * (len(checks) + 1):
            checks.append({"timesteps": m["env_steps"], "seconds": m["seconds"],
                           **{how: evaluate(trainer.model, job["task"], how == "greedy", job["seed"], CHECK_EPISODES)
                              for how in ("sampling", "greedy")}})
    if job.get("save"):
        trainer.save(job["save"])
    return {**job, "config": {**TASK_SETTINGS.get(job["task"], {}), **job.get("settings", {})},
            "curve": curve, "checks": checks,
            "sampling": evaluate(trainer.model, job["task"], False, job["seed"], CHECK_EPISODES),
            "greedy": evaluate(trainer.model, job["task"], True, job["seed"], CHECK_EPISODES)}


def evaluate(model, task: str, deterministic: bool, seed: int, episodes: int = CHECK_EPISODES) -> float:
    """Mean return of `episodes` episodes (played side by side, seeds of their own) by the model's policy."""
    from agents.learners.rware_model import RwarePolicy
    from warehouse.rware import RwareWorld, parse_task

    world = RwareWorld(parse_task(task), envs=episodes)
    obs = world.reset(episode_seeds(seed, episodes))
    policy, total, done = RwarePolicy(model, deterministic, seed), np.zeros(episodes), np.zeros(episodes, bool)
    while not done.all():
        obs, rewards, done = world.step(policy.act(obs))
        total += rewards.sum(axis=1)
    return float(total.mean())


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """The seeds of a model's evaluation episodes, the same for every check of a run of seed `seed`."""
    return [10_000 + seed * episodes + k for k in range(episodes)]


def learn(tasks, algo: str, seeds, minutes: float, out: Path | None, settings: dict | None = None) -> dict:
    """Every (task, seed) run for `minutes`, a core for each process: CORES runs side by side, or one at a time of
    `workers` processes; prints and returns the table's figures."""
    from agents.planning.rware_solver import solver_return

    jobs = [{"task": t, "algo": algo, "seed": s, "seconds": 60 * minutes, "settings": settings or {},
             "save": None if out is None else str(out.with_name(f"{out.stem}_{t}_seed{s}.pt"))}
            for t in tasks for s in seeds]  # each run's model beside the JSON (RwarePolicy plays it)
    workers = (settings or {}).get("workers", 1)
    side_by_side = max(1, CORES // workers)
    own = {t: TASK_SETTINGS[t] for t in tasks if t in TASK_SETTINGS}
    own_text = f", and the tasks' own: {own}" if own else ""
    print(f"RWARE learning: {algo}, seeds {list(seeds)}, {minutes:g} min each, {side_by_side} run(s) at a time of "
          f"{workers} process(es) each, one core each; settings {settings or 'the defaults'}"
          f"{own_text}; {load_average()}", flush=True)
    started = time.perf_counter()
    if side_by_side == 1:  # one at a time, here: a pool's daemon processes may not start a run's replicas
        runs = [one_run(job) for job in jobs]
    else:
        with multiprocessing.get_context("spawn").Pool(side_by_side) as pool:
            runs = pool.map(one_run, jobs, chunksize=1)
    print(f"  trained in {time.perf_counter() - started:.0f} s; {load_average()}", flush=True)
    runs = [kept_rows(r) for r in runs]
    header = {"algo": algo, "minutes": minutes, "settings": settings, "load": load_average()}
    return report(header, runs, {t: solver_return(t) for t in tasks}, out)


def report(header: dict, runs: list[dict], solvers: dict, out: Path | None) -> dict:
    """Each task's figures over its runs: printed, and with `out` written as JSON (the header's fields, the
    results, the runs) with a plot of each task beside it; returns the results."""
    tasks = list(dict.fromkeys(r["task"] for r in runs))
    results = {t: summary(t, [r for r in runs if r["task"] == t], solvers[t]) for t in tasks}
    print_table(results, header["minutes"])
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({**header, "results": results, "runs": runs}, default=float))
        for task in tasks:
            plot(out.with_name(f"{out.stem}_{task}.png"), task, [r for r in runs if r["task"] == task],
                 header["algo"], results[task]["solver"])
    return results


def merge(paths: list[Path], out: Path | None) -> dict:
    """The runs of several learn() JSONs as one table (five seeds of 30 minutes are run a pair at a time):
    refused unless every file ran the same learner and minutes, every run of a task trained with the same settings
    (run_config), and no (task, seed) is in two files."""
    files = [json.loads(Path(p).read_text()) for p in paths]
    for key in ("algo", "minutes"):
        for path, data in zip(paths[1:], files[1:]):
            if data.get(key) != files[0].get(key):
                raise ValueError(f"{key}: {path} has {data.get(key)!r}, {paths[0]} {files[0].get(key)!r}: "
                                 f"runs of different {key} are not one experiment")
    runs, configs = [], {}
    for path, data in zip(paths, files):
        for run in data["runs"]:
            run = {**run, "config": run_config(run, data)}
            first_path, config = configs.setdefault(run["task"], (path, run["config"]))
            if run["config"] != config:
                raise ValueError(f"settings: {path}'s {run['task']} seed {run['seed']} trained with {run['config']}, "
                                 f"{first_path}'s with {config}: runs of different settings are not one experiment")
            runs.append(run)
    seen = [(r["task"], r["seed"]) for r in runs]
    twice = sorted({f"{t} seed {s}" for t, s in seen if seen.count((t, s)) > 1})
    if twice:
        raise ValueError(f"runs: {', '.join(twice)} in more than one file")
    solvers = {t: r["solver"] for data in files for t, r in data["results"].items()}  # the solver is deterministic
    configs = {task: config for task, (_, config) in configs.items()}
    header = {"algo": files[0]["algo"], "minutes": files[0]["minutes"], "settings": configs}
    print(f"RWARE learning, merged: {len(runs)} runs from {len(paths)} files; settings by task {configs}")
    loads = [load for data in files for load in _as_list(data.get("load"))]  # a merged file's are a list already
    return report({**header, "load": loads}, runs, solvers, out)


def _as_list(value) -> list:
    return value if isinstance(value, list) else [value]


def run_config(run: dict, data: dict) -> dict:
    """The settings a run trained with over the defaults (its task's TASK_SETTINGS and the command's): recorded
    with each run since TASK_SETTINGS could differ from the command's; an older file's are its command's (every
    one in assets/rware ran before a task's own settings, or named them)."""
    return run.get("config", data.get("settings") or {})


def kept_rows(run: dict) -> dict:
    """The run with only its curve's rows that saw episodes end (the others hold no return): a 25-minute run's
    9,000 updates are some 570 such rows."""
    return {**run, "curve": [row for row in run["curve"] if np.isfinite(row["return"])]}


def summary(task: str, runs: list[dict], solver: float) -> dict:
    best, _, _ = PUBLISHED[task]
    curves_ = [r["curve"] for r in runs]
    reach_steps = curves.seed_reaches(curves_, "return", best)
    reach_seconds = [None if s is None else next(row["seconds"] for row in c if row["timesteps"] == s)
                     for s, c in zip(reach_steps, curves_)]
    tails = curves.own_tails(curves_, "return")  # runs of one wall-clock budget end at different steps
    return {"published": best, "solver": solver, "reached": sum(s is not None for s in reach_steps),
            "seeds": len(runs), "reach_seconds": reach_seconds, "reach_steps": reach_steps,
            "final": curves.spread(tails), "sampling": curves.spread([r["sampling"] for r in runs]),
            "greedy": curves.spread([r["greedy"] for r in runs]),
            "best_check": curves.spread([best_check(r) for r in runs]),
            "env_steps": [r["curve"][-1]["timesteps"] if r["curve"] else 0 for r in runs]}


def best_check(run: dict) -> float | None:
    """The paper's "maximum return" of a run: its best check, sampling (how our models play best; None: it made
    none). One way of playing, not the better of two: the best of more noisy figures would read higher still."""
    return max((c["sampling"] for c in run.get("checks") or []), default=None)


def print_table(results: dict, minutes: float) -> None:
    print(f"  {'task':20s} {'published':>10s} {'solver':>7s} {'reached':>8s} {'median min':>10s} "
          f"{'end (train)':>13s} {'eval sample':>12s} {'eval greedy':>12s} {'best check':>11s} {'env steps':>10s}")
    for task, r in results.items():
        times = [s / 60 for s in r["reach_seconds"] if s is not None]
        when = f"{np.median(times):.1f}" if times else "-"
        print(f"  {task:20s} {r['published']:>10.2f} {r['solver']:>7.2f} {r['reached']:>3d} of {r['seeds']:<2d} "
              f"{when:>10s} {_mean_std(r['final']):>13s} {_mean_std(r['sampling']):>12s} "
              f"{_mean_std(r['greedy']):>12s} {_mean_std(r['best_check']):>11s} "
              f"{np.median(r['env_steps']) / 1e6:>9.1f}M")
    print(f"  published: {PAPER}; reached: seeds whose smoothed training return reached it within {minutes:g} "
          f"min (median minutes among them); end: mean +- std over seeds of the last fifth of each curve; eval: "
          f"the last model, {CHECK_EPISODES} episodes; best check: the best of its models every {CHECK_SECONDS:g} s "
          f"({CHECK_EPISODES} episodes, sampling), as the paper takes its maximum return")


def _mean_std(spread: tuple) -> str:
    mean, std, _ = spread
    return "-" if mean is None else f"{mean:.2f}+-{std:.2f}"


def plot(path: Path, task: str, runs: list[dict], algo: str, solver: float) -> None:
    """Two panels: return against env steps and against wall-clock minutes, each run on its own axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), dpi=110, sharey=True)
    for ax, (key, scale, label) in zip(axes, (("timesteps", 1e6, "env steps (millions)"),
                                              ("seconds", 60, "minutes (wall clock)"))):
        x, mean, std = band_over(runs, key)
        ax.plot(x / scale, mean, color="C0", label=f"our {algo.upper()} ({len(runs)} seeds)")
        ax.fill_between(x / scale, mean - std, mean + std, color="C0", alpha=0.2, linewidth=0)
        first_end = min((r["curve"][-1][key] for r in runs if r["curve"]), default=0.0)
        if len(x) and first_end < x[-1]:  # beyond it fewer runs make the band (runs of one budget end at different steps)
            ax.axvline(first_end / scale, color="C0", linestyle=":", linewidth=0.8)
        ax.axhline(PUBLISHED[task][0], color="C3", linestyle="--", linewidth=1,
                   label=f"published best ({PUBLISHED[task][2]}, 40M steps)")
        ax.axhline(solver, color="black", linestyle=":", linewidth=1, label="PIBT solver (rotation-aware)")
        ax.set(xlabel=label)
        ax.grid(alpha=0.3)
    axes[0].set(ylabel="return (deliveries per episode)", title=task)
    axes[1].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    print(f"  wrote {path}")


def band_over(runs: list[dict], key: str, points: int = 400) -> tuple[np.ndarray, ...]:
    """The runs' smoothed returns on a common grid of `key` (timesteps or seconds), each run read off its own
    curve (linearly between its points) and only where it ran: the grid, and the mean and std over the runs
    there."""
    end = max((r["curve"][-1][key] for r in runs if r["curve"]), default=0.0)
    grid = np.linspace(0.0, end, points)
    values = np.full((len(runs), points), np.nan)
    for row, run in zip(values, runs):
        at = np.array([point[key] for point in run["curve"]], dtype=np.float64)
        smooth = curves.smoothed(run["curve"], "return")
        seen = ~np.isnan(smooth)
        if seen.any():
            row[:] = np.interp(grid, at[seen], smooth[seen], left=np.nan, right=np.nan)
    keep = (~np.isnan(values)).any(axis=0)
    return grid[keep], np.nanmean(values[:, keep], axis=0), np.nanstd(values[:, keep], axis=0)
