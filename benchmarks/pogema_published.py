"""Published results of POGEMA's lifelong MAPF benchmark (pogema-benchmark, ICLR 2025), read from the snapshot in
benchmarks/data/ (issue 24): per-seed throughput of each published method on the experiments 01-random,
02-mazes and 03-warehouse and their environment settings (their maps' text grids are the world's:
warehouse.pogema.map_text).

    python -m benchmarks.pogema_published                            # every experiment's table of means
    python -m benchmarks.pogema_published --experiment 03-warehouse  # one

A table is methods x agent counts of mean avg_throughput (targets reached per step), the best of each column
marked `*`; a method measured on fewer seeds than the experiment lists says so under the table. The data files
name their source (repository, commit, paths): the numbers and map texts are POGEMA's, stored as data.
"""
from __future__ import annotations

import argparse
import json
import sys
from functools import lru_cache
from pathlib import Path

from warehouse.pogema import map_text  # noqa: F401  (the maps are the world's: warehouse/data/pogema_maps.json)

DATA = Path(__file__).resolve().parent / "data"
RESULTS_FILE = DATA / "pogema_lmapf.json"


@lru_cache(maxsize=None)
def _results() -> dict:
    return json.loads(RESULTS_FILE.read_text())


def source() -> dict:
    """Where the numbers come from: repository, commit and the paths read there."""
    return dict(_results()["source"])


def experiments() -> list[str]:
    """The experiments stored, e.g. ['01-random', '02-mazes', '03-warehouse']."""
    return list(_results()["experiments"])


def _experiment(experiment: str) -> dict:
    stored = _results()["experiments"]
    if experiment not in stored:
        raise ValueError(f"unknown POGEMA experiment {experiment!r}: stored are {', '.join(stored)}")
    return stored[experiment]


def _method(experiment: str, method: str) -> dict:
    methods = _experiment(experiment)["methods"]
    if method not in methods:
        raise ValueError(f"unknown method {method!r} in POGEMA experiment {experiment!r}: "
                         f"published are {', '.join(methods)}")
    return methods[method]


def methods(experiment: str) -> list[str]:
    """The methods published for the experiment, in the stored order."""
    return list(_experiment(experiment)["methods"])


def experiment_settings(experiment: str) -> dict:
    """The experiment's environment: on_target, max_episode_steps, collision_system, observation_type, seeds,
    num_agents and map_names (lists), as its yaml gives them."""
    env = _experiment(experiment)["environment"]
    return {k: list(v) if isinstance(v, list) else v for k, v in env.items()}


def map_names(experiment: str) -> list[str]:
    """The maps the experiment runs on, in its yaml's order."""
    return list(_experiment(experiment)["environment"]["map_names"])


def published(experiment: str, method: str | None = None) -> list[dict]:
    """One row per method and agent count: {"method", "agents", "mean", "n"} (n: the seeds, or map-seed pairs,
    the mean is over). `method` keeps one method's rows."""
    names = [method] if method is not None else methods(experiment)
    rows = []
    for name in names:
        for agents, cell in _method(experiment, name).items():
            rows.append({"method": name, "agents": int(agents), "mean": cell["mean"], "n": cell["n"]})
    return rows


def published_means(experiment: str) -> dict[str, dict[int, float]]:
    """{method: {agents: mean throughput}}."""
    means: dict[str, dict[int, float]] = {}
    for row in published(experiment):
        means.setdefault(row["method"], {})[row["agents"]] = row["mean"]
    return means


def per_seed(experiment: str, method: str, agents: int) -> list:
    """The stored per-seed values of one cell: throughputs in seed order, or [map, seed, throughput] triples
    where the experiment has several maps."""
    cells = _method(experiment, method)
    if str(agents) not in cells:
        raise ValueError(f"method {method!r} in POGEMA experiment {experiment!r} has no result at {agents} agents: "
                         f"it has {', '.join(cells)}")
    return list(cells[str(agents)]["seeds"])


def runs_per_cell(experiment: str) -> int:
    """How many runs a complete cell holds: seeds x maps."""
    env = _experiment(experiment)["environment"]
    return len(env["seeds"]) * len(env["map_names"])


def table(experiment: str) -> str:
    """The methods x agent counts table of means, the best of each column marked `*`."""
    settings = experiment_settings(experiment)
    means = published_means(experiment)
    counts = settings["num_agents"]
    best = {a: max(m[a] for m in means.values() if a in m) for a in counts}
    width = max(len(name) for name in means)
    lines = [f"{experiment}: mean avg_throughput over {runs_per_cell(experiment)} runs "
             f"({len(settings['map_names'])} map(s) x {len(settings['seeds'])} seed(s)), "
             f"{settings['max_episode_steps']} steps, on_target={settings['on_target']}, "
             f"collisions={settings['collision_system']}",
             f"{'method':<{width}} " + " ".join(f"{a:>7}" for a in counts)]
    for name, row in means.items():
        cells = [(f"{row[a]:.3f}" + ("*" if row[a] == best[a] else " ")) if a in row else "      -" for a in counts]
        lines.append((f"{name:<{width}} " + " ".join(f"{c:>7}" for c in cells)).rstrip())
    full = runs_per_cell(experiment)
    short = [r for r in published(experiment) if r["n"] < full]
    for name in dict.fromkeys(r["method"] for r in short):
        ns = sorted({r["n"] for r in short if r["method"] == name})
        lines.append(f"  {name}: n={'/'.join(map(str, ns))} of {full} runs per agent count")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.pogema_published", description=__doc__.split("\n\n")[0])
    parser.add_argument("--experiment", help=f"one of {', '.join(experiments())} (default: all)")
    args = parser.parse_args(argv)
    try:
        chosen = [args.experiment] if args.experiment else experiments()
        tables = [table(name) for name in chosen]
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    src = source()
    print(f"source: {src['repository']} @ {src['commit']}\n")
    print("\n\n".join(tables))
    return 0


if __name__ == "__main__":
    sys.exit(main())
