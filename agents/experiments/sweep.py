"""Sweeps on Ray Tune: many training runs (a grid or random search over TrainConfig fields, and seeds), each trial
one Trainer in its own process on one torch thread, as many at once as the Ray instance has cores.

    python -m agents.experiments.sweep --set n_robots=4 total_timesteps=100000 --grid lr=0.001,0.003 --seeds 0 1
    python -m agents.experiments.sweep --log-uniform lr=0.0003:0.01 --samples 8 --asha       # random search, early stopping
    python -m agents.experiments.sweep ... --resume                                         # carry on an interrupted sweep
    python -m agents.experiments.sweep ... --serial                                         # the same trials, one by one, no Ray

Every update's metrics go to Tune; every --checkpoint-every updates (and at the end) the trainer's state is a Tune
checkpoint, so a trial whose process dies resumes from its last one (up to --max-failures times) and a sweep that
was interrupted carries on with --resume. With nothing set, Ray starts on this machine, sized to its cores, with
no dashboard and its usage statistics off (it calls out to nothing), every one of its servers on 127.0.0.1; with
--address or RAY_ADDRESS it joins that cluster (an address that does not answer in seconds ends the command), and
the project's code travels to the workers in Ray's runtime environment. Results: --out/sweep.csv (a row per trial),
--out/runs/<trial>.csv (its curve, a row per update), --out/sweep.png, and Tune's own folder --out/tune/<name>.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path
from typing import Callable

import numpy as np

from agents.experiments import sweep_plan
from agents.experiments.progress import log, start_clock
from agents.experiments.sweep_plan import Trial
from agents.learners.trainer import PRESETS, TrainConfig, Trainer
from warehouse.settings import SEED_RANGE, int_in

ROOT = Path(__file__).resolve().parents[2]
CURVE_FIELDS = ("update", "timesteps", "wall_time", "team_reward", "deliveries", "collisions", "episode_length",
                "episodes", "cleaned", "completed", "lives_left", "shortest", "agent_steps_per_s")
LEARNING_FIELDS = CURVE_FIELDS[:2] + CURVE_FIELDS[3:-1]  # what two runs of one config share (not their speed)
STATE_FILE = "trainer.pt"
CURVE_KEY = "curve"  # a checkpoint's rows of the trial's curve, beside the trainer's state
# what a cluster's workers are not sent of the project folder (Ray's working_dir upload)
NOT_SENT = [".git", ".venv", "results", "runs", "**/__pycache__", "assets/paper", "*.gif"]
PROGRESS_EVERY_S = 10.0


# ----------------------------------------------------------------- one trial (serial or on a Ray worker)

def train_trial(config: TrainConfig, report: Callable[[dict, dict | None], None], state: dict | None = None,
                checkpoint_every: int = 5) -> int:
    """Train `config` (from `state`, the state of an earlier try, if given), calling report(metrics, state)
    after each update: `state` every `checkpoint_every` updates and after the last, None between. A state is
    Trainer.state plus the trial's curve so far (CURVE_KEY: every update's metrics), so the last one holds the
    whole curve whatever was lost in between. Returns the updates run in all."""
    trainer = Trainer(config)
    rows: list[dict] = []
    if state is not None:
        rows = list(state.get(CURVE_KEY, []))
        trainer.restore(state)
    for record in trainer.run():
        metrics = {key: record[key] for key in CURVE_FIELDS if record.get(key) is not None}  # Tune takes no None
        rows.append(metrics)
        last = not trainer.budget_left()
        report(metrics, {**trainer.state(), CURVE_KEY: list(rows)} if last or trainer.updates % checkpoint_every == 0
               else None)
    return trainer.updates


def _on_ray_worker(param: dict, configs: dict, checkpoint_every: int) -> None:
    """The Tune trainable: trial `param['trial']`, resumed from Tune's checkpoint after a failure."""
    import torch
    from ray import tune

    state = None
    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:
        with checkpoint.as_directory() as folder:
            state = torch.load(Path(folder) / STATE_FILE, weights_only=True)

    def report(metrics: dict, state: dict | None) -> None:
        if state is None:
            tune.report(metrics)
            return
        with tempfile.TemporaryDirectory() as folder:
            torch.save(state, Path(folder) / STATE_FILE)
            tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(folder))

    train_trial(TrainConfig(**configs[param["trial"]]), report, state, checkpoint_every)


# ----------------------------------------------------------------- running a sweep

def run_serial(trials: list[Trial], checkpoint_every: int = 5) -> dict[str, list[dict]]:
    """Each trial in this process, one after another: name -> its curve (a row per update)."""
    curves = {}
    for number, trial in enumerate(trials, 1):
        rows = curves[trial.name] = []
        started = time.perf_counter()
        train_trial(trial.config, lambda metrics, _state: rows.append(metrics), None, checkpoint_every)
        log(f"trial {number} of {len(trials)} ({trial.name}): {len(rows)} updates in "
            f"{time.perf_counter() - started:.1f} s")
    return curves


def run_on_ray(trials: list[Trial], name: str, out: Path, *, concurrent: int | None = None, checkpoint_every: int = 5,
               max_failures: int = 2, asha: dict | None = None, resume: bool = False) -> dict[str, list[dict]]:
    """The trials as one Tune experiment under out/tune/<name> (Ray must be running: see connect), at most
    `concurrent` at once (None: one per core); `asha` ({"metric", "mode", "grace", "max_t"}) stops poor trials
    early. resume: carry on the experiment found there. name -> its curve, a row per update (reported rows of a
    retried stretch counted once)."""
    from ray import tune

    trainable = tune.with_resources(tune.with_parameters(
        _on_ray_worker, configs={t.name: asdict(t.config) for t in trials}, checkpoint_every=checkpoint_every),
        {"cpu": 1})
    folder = (out / "tune").resolve()
    if resume:
        if not tune.Tuner.can_restore(str(folder / name)):
            raise ValueError(f"no sweep called {name!r} to resume in {folder}")
        tuner = tune.Tuner.restore(str(folder / name), trainable, resume_unfinished=True, resume_errored=True)
    else:
        scheduler = None
        if asha:
            from ray.tune.schedulers import ASHAScheduler

            scheduler = ASHAScheduler(time_attr="update", metric=asha["metric"], mode=asha["mode"],
                                      grace_period=asha["grace"], max_t=asha["max_t"])
        tuner = tune.Tuner(
            trainable, param_space={"trial": tune.grid_search([t.name for t in trials])},
            tune_config=tune.TuneConfig(max_concurrent_trials=concurrent, scheduler=scheduler,
                                        reuse_actors=True,  # a trial after the first skips the process start
                                        trial_name_creator=lambda t: t.config["trial"],
                                        trial_dirname_creator=lambda t: t.config["trial"]),
            run_config=tune.RunConfig(name=name, storage_path=str(folder), verbose=0, callbacks=[_Progress()],
                                      failure_config=tune.FailureConfig(max_failures=max_failures),
                                      checkpoint_config=tune.CheckpointConfig(num_to_keep=2)))
    with contextlib.redirect_stdout(sys.stderr):  # Tune's own tables: stdout keeps to our table or JSON object
        grid = tuner.fit()
    return {result.config["trial"]: _curve(result) for result in grid}


def _curve(result) -> list[dict]:
    """A Tune result's rows, one per update: its reported rows (a stretch reported again after a retry keeps its
    last report) with the rows of its last checkpoint filling any update missing. A killed trial's last reports
    can be lost though its checkpoint came through (rows 7-8 of 40 once, on CI); a trial ASHA stopped has
    reports after its last checkpoint."""
    frame = result.metrics_dataframe
    reported = [] if frame is None or "update" not in frame else frame.to_dict("records")
    saved = []
    if result.checkpoint is not None:
        import torch

        with result.checkpoint.as_directory() as folder:
            saved = torch.load(Path(folder) / STATE_FILE, weights_only=True).get(CURVE_KEY, [])
    return merged_curve(reported, saved)


def merged_curve(reported: list[dict], saved: list[dict]) -> list[dict]:
    """One row per update, in order: each update's last reported row, else its row in `saved`; fields of
    CURVE_FIELDS only, NaN (Tune's blank) left out."""
    rows = {int(row["update"]): row for row in saved}
    rows.update((int(row["update"]), row) for row in reported)
    return [{k: row[k] for k in CURVE_FIELDS if k in row and row[k] == row[k]} for _, row in sorted(rows.items())]


class _Progress:
    """A Tune callback that says how trials go, at most every PROGRESS_EVERY_S seconds, and every failure."""

    def __new__(cls):
        from ray.tune import Callback

        class Progress(Callback):
            def __init__(self):
                self.said = 0.0

            def on_trial_result(self, iteration, trials, trial, result, **info):
                if time.perf_counter() - self.said >= PROGRESS_EVERY_S:
                    self.said = time.perf_counter()
                    reward = result.get("team_reward")
                    log(f"{trial.config['trial']}: update {result.get('update')}, {result.get('timesteps'):,} "
                         f"timesteps" + ("" if reward is None else f", team reward {reward:.2f}"))

            def on_trial_error(self, iteration, trials, trial, **info):
                log(f"{trial.config['trial']} failed; Tune retries it from its last checkpoint if it may")

        return Progress()


RAY_REACH_S = 5.0  # how long a Ray address given may take to answer before the command fails (Ray retries for minutes)
# Ray's own switch for a one-machine Ray (its default on macOS and Windows): node address 127.0.0.1 and every server
# on the loopback. Without it Ray takes the machine's outward address for its node, listens there and rewrites a
# 127.0.0.1 address given to it (RAY_ADDRESS=127.0.0.1:1 then retried the outward address for over 200 s).
ONE_MACHINE = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}


def connect(address: str | None = None) -> bool:
    """Join the Ray cluster at `address` (or RAY_ADDRESS), sending it the project's code, or start one on this
    machine's loopback; nothing if Ray already runs here (a test's). True if this call started or joined it (then
    shut it down). An address that does not answer within RAY_REACH_S ends the command, naming it."""
    # Ray reports usage statistics to its makers unless told not to: this project never calls out
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    address = address or os.environ.get("RAY_ADDRESS")
    if address:
        check_reachable(address)
    if not address or _is_loopback(address):
        stay_on_loopback()
    import ray

    if ray.is_initialized():
        return False
    env = {"OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}  # one torch thread a trial, not busy-waiting
    if address:
        ray.init(address=address, runtime_env={"working_dir": str(ROOT), "excludes": NOT_SENT, "env_vars": env})
    else:
        ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": {**env, "PYTHONPATH": str(ROOT)}})
    return True


def stay_on_loopback() -> None:
    """Make the Ray started from this process (and its own processes) one machine's, on 127.0.0.1 only."""
    os.environ.update(ONE_MACHINE)
    if "ray" in sys.modules:  # Ray reads the switch when imported: one imported already reads it here
        from ray._private import ray_constants

        ray_constants.ENABLE_RAY_CLUSTER = False


def _host_port(address: str) -> tuple[str, int]:
    """(host, port) of a Ray address "host:port" or "ray://host:port"; SystemExit naming it if it is neither."""
    bare = address.split("://", 1)[1] if "://" in address else address
    host, _, port = bare.rstrip("/").rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise SystemExit(f"Ray address {address!r} is not host:port (or ray://host:port)")
    return host.strip("[]"), int(port)


def _is_loopback(address: str) -> bool:
    if address in ("auto", "local"):
        return address == "local"
    host, _ = _host_port(address)
    return host in ("127.0.0.1", "localhost", "::1")


def check_reachable(address: str) -> None:
    """SystemExit naming `address` unless something accepts a connection there within RAY_REACH_S."""
    if address in ("auto", "local"):  # Ray finds (or starts) the cluster on this machine itself
        return
    import socket

    host, port = _host_port(address)
    try:
        socket.create_connection((host, port), timeout=RAY_REACH_S).close()
    except OSError as err:
        raise SystemExit(f"Ray at {address} does not answer ({err.strerror or err}); start it there "
                         f"(`ray start --head`) or leave --address and RAY_ADDRESS out to use this machine") from None


# ----------------------------------------------------------------- results

def write_results(trials: list[Trial], curves: dict[str, list[dict]], out: Path, metric: str) -> dict:
    """out/runs/<trial>.csv, out/sweep.csv and out/sweep.png; returns the summary rows."""
    (out / "runs").mkdir(parents=True, exist_ok=True)
    summary = []
    for trial in trials:
        rows = curves.get(trial.name, [])
        _write_csv(out / "runs" / f"{trial.name}.csv", rows, CURVE_FIELDS)
        summary.append({"trial": trial.name, **trial.params, "updates": len(rows),
                        "timesteps": rows[-1]["timesteps"] if rows else 0,
                        **{f"final_{key}": _tail_mean(rows, key) for key in ("team_reward", "deliveries", "collisions")}})
    fields = list(dict.fromkeys(key for row in summary for key in row))
    _write_csv(out / "sweep.csv", summary, fields)
    _plot(out / "sweep.png", trials, curves, metric)
    return {"trials": summary, "csv": str(out / "sweep.csv"), "png": str(out / "sweep.png")}


def _tail_mean(rows: list[dict], key: str) -> float | None:
    """Mean of `key` over the last fifth of a curve's updates that have it: where the trial ended."""
    values = [row[key] for row in rows if row.get(key) is not None]
    return float(np.mean(values[-max(1, len(values) // 5):])) if values else None


def _write_csv(path: Path, rows: list[dict], fields) -> None:
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(fields), extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def _plot(path: Path, trials: list[Trial], curves: dict[str, list[dict]], metric: str) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.2), dpi=110, layout="constrained")
    ax = fig.subplots()
    for trial in trials:
        rows = [r for r in curves.get(trial.name, []) if metric in r]
        ax.plot([r["timesteps"] for r in rows], [r[metric] for r in rows], label=trial.name, linewidth=1)
    ax.set(title=f"{len(trials)} trials", xlabel="timesteps (env steps)", ylabel=metric.replace("_", " "))
    ax.grid(alpha=0.3)
    if len(trials) <= 12:
        ax.legend(fontsize=7)
    fig.savefig(path)


# ----------------------------------------------------------------- command line

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m agents.experiments.sweep", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=sorted(PRESETS), default="default", help="the settings every trial starts from")
    p.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE", help="a TrainConfig field for every trial")
    p.add_argument("--grid", nargs="+", default=[], metavar="FIELD=V1,V2", help="every combination of these values")
    p.add_argument("--uniform", nargs="+", default=[], metavar="FIELD=LOW:HIGH", help="draws from [LOW, HIGH]")
    p.add_argument("--log-uniform", nargs="+", default=[], metavar="FIELD=LOW:HIGH", help="draws, uniform in log")
    p.add_argument("--samples", type=int_in(1, sweep_plan.MAX_TRIALS), default=4,
                   help="draws per grid point (with --uniform or --log-uniform)")
    p.add_argument("--sample-seed", type=int_in(*SEED_RANGE), default=0, help="seeds the draws (not the trials)")
    p.add_argument("--seeds", type=int_in(*SEED_RANGE), nargs="+", default=[0], help="training seeds of each point")
    p.add_argument("--concurrent", type=int_in(1, 10_000), default=None,
                   help="trials at once (default: one per core of the Ray instance)")
    p.add_argument("--checkpoint-every", type=int_in(1, 10**6), default=5, help="updates between checkpoints")
    p.add_argument("--max-failures", type=int_in(0, 100), default=2, help="retries of a trial whose process dies")
    p.add_argument("--asha", action="store_true", help="stop poor trials early (Tune's ASHA scheduler)")
    p.add_argument("--metric", choices=("team_reward", "deliveries"), default="team_reward",
                   help="what --asha and the plot compare (higher is better)")
    p.add_argument("--grace-updates", type=int_in(1, 10**6), default=None,
                   help="updates every trial gets before --asha may stop it (default: a quarter of its budget)")
    p.add_argument("--serial", action="store_true", help="run the trials here, one by one, without Ray")
    p.add_argument("--resume", action="store_true", help="carry on the interrupted sweep of this --name in --out")
    p.add_argument("--address", default=None, help="a Ray cluster to join (default: RAY_ADDRESS, else this machine)")
    p.add_argument("--name", default="sweep", help="the Tune experiment's name (its folder under --out/tune)")
    p.add_argument("--out", type=Path, default=Path("results/sweep"))
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def trials_from(args, parser: argparse.ArgumentParser) -> list[Trial]:
    """The sweep's trials from the flags; parser.error (exit 2, naming the flag) for anything wrong."""
    from agents.experiments.overrides import parse_overrides

    parts = {}
    for flag, read in (("--set", lambda: parse_overrides(args.set, sweep_plan.SWEEP_SETS)),
                       ("--grid", lambda: sweep_plan.parse_grid(args.grid)),
                       ("--uniform", lambda: sweep_plan.parse_ranges(args.uniform, False, "--uniform")),
                       ("--log-uniform", lambda: sweep_plan.parse_ranges(args.log_uniform, True, "--log-uniform"))):
        try:
            parts[flag] = read()
        except ValueError as err:
            parser.error(f"argument {flag}: {err}")
    try:
        return sweep_plan.plan(parts["--set"], parts["--grid"], {**parts["--uniform"], **parts["--log-uniform"]},
                               args.samples, tuple(args.seeds), args.sample_seed, TrainConfig.preset(args.preset))
    except ValueError as err:
        parser.error(str(err))


def asha_settings(args, trials: list[Trial]) -> dict | None:
    """ASHA's settings: updates are its clock, up to the longest trial's budget in updates."""
    if not args.asha:
        return None
    budgets = [_updates_in(t.config) for t in trials]
    if None in budgets:
        raise SystemExit("error: argument --asha: needs every trial to have a timesteps budget (total_timesteps), "
                         "as it stops trials by updates")
    longest = max(budgets)
    return {"metric": args.metric, "mode": "max", "max_t": longest,
            "grace": min(args.grace_updates or max(1, longest // 4), longest)}


def _updates_in(config: TrainConfig) -> int | None:
    """The updates a timesteps budget makes (None without one)."""
    if config.total_timesteps is None:
        return None
    return -(-config.total_timesteps // (config.n_envs * config.rollout_steps * max(1, len(config.worlds()))))


def writable_folder(out: Path, parser: argparse.ArgumentParser) -> None:
    """Make `out` (a folder) and check a file can be written in it, before any trial runs; else a usage error
    naming --out (a file, /dev/full or /proc ended in a traceback)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-check-") as probe:
            probe.write(b"x")
            probe.flush()
            os.fsync(probe.fileno())
    except OSError as err:
        parser.error(f"argument --out: {out} is not a folder this sweep can write in ({err.strerror or err})")


def main(argv=None) -> int:
    start_clock()
    parser = build_parser()
    args = parser.parse_args(argv)
    trials = trials_from(args, parser)  # every trial checked before Ray starts
    asha = asha_settings(args, trials)
    writable_folder(args.out, parser)
    load = os.getloadavg()[0]
    log(f"{len(trials)} trials" + ("" if args.serial else f" on Ray ({'resuming ' if args.resume else ''}"
                                    f"{args.out / 'tune' / args.name})"))
    started = time.perf_counter()
    if args.serial:
        curves = run_serial(trials, args.checkpoint_every)
    else:
        ours = connect(args.address)
        try:
            curves = run_on_ray(trials, args.name, args.out, concurrent=args.concurrent,
                                checkpoint_every=args.checkpoint_every, max_failures=args.max_failures, asha=asha,
                                resume=args.resume)
        except ValueError as err:
            parser.error(f"argument --resume: {err}")
        finally:
            if ours:
                import ray

                ray.shutdown()
    seconds = round(time.perf_counter() - started, 1)
    try:
        written = write_results(trials, curves, args.out, args.metric)
    except OSError as err:  # a disk filled while the trials ran: Tune's folder still holds them
        raise SystemExit(f"could not write the results in {args.out}: {err.strerror or err} (Tune's own record is "
                         f"in {args.out / 'tune' / args.name}; --resume reads it)") from None
    result = {**written, "seconds": seconds,
              "serial": args.serial, "load_average": [round(load, 2), round(os.getloadavg()[0], 2)]}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{len(trials)} trials in {seconds} s ({'serial' if args.serial else 'Ray'}), load average "
              f"{result['load_average'][0]} -> {result['load_average'][1]}")
        for row in result["trials"]:
            print(f"  {row['trial']}: {row['updates']} updates, final team reward {row['final_team_reward']}, "
                  f"deliveries {row['final_deliveries']}")
        print(f"wrote {result['csv']}, {result['png']} and {args.out / 'runs'}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
