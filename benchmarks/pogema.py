"""POGEMA's lifelong MAPF experiments (pogema-benchmark, ICLR 2025) for any of our policies, on POGEMA's own
scenarios (warehouse.pogema: starts, goals and the soft collision rule as pogema 1.4.0 plays them; POGEMA itself
checks that in tests/test_pogema_oracle.py), beside the published methods' throughput.

    python -m benchmarks.pogema --preset warehouse --policy pibt            # exactly the 03-warehouse experiment
    python -m benchmarks.pogema --preset random --policy flow                # 01-random (mazes: 02-mazes)
    python -m benchmarks.pogema --map wfi_warehouse --agents 32 192 --seeds 8 --steps 256 --json
    python -m benchmarks.pogema --maps my_maps.yaml --agents 16 --policy shielded

Throughput is goals reached per step (POGEMA's avg_throughput), one number per map, robot count and seed; each
seed is one env of a batch, and `ms_per_step` is the batch's wall time per step divided by its envs (what one
episode's step costs the policy and the world, on one core with --threads 1). Writes pogema.csv and pogema.png
(throughput against robots, with the published methods' curves) under --out; prints the settings, a table and
the load average, or one JSON object with --json (its `rows`: map, agents, seed, throughput, ms_per_step, and
collisions: refused moves per robot per 100 steps, 0 for a policy behind the shield).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from agents.policies import LEARNED_POLICIES, POLICY_NAMES, act, display_name, make_policy, world_options
from benchmarks.pogema_published import experiment_settings, published_means
from warehouse.engine import Engine, WorldConfig
from warehouse.layouts import FAMILIES
from warehouse.pogema import LAYOUT_PREFIX, PUBLISHED_WAREHOUSE, check_arena, pogema_layout
from warehouse.settings import int_in

# a preset runs a published experiment exactly: its agents, seeds and steps, on the map its results were measured
# on: 03-warehouse's results fit the warehouse map as pogema-benchmark held it in 2024-09 (starts at the 192
# stations, goals at the shelf sides), not the snapshot's later text (warehouse/data/pogema_maps.json says why)
PRESETS = {"warehouse": ("03-warehouse", [PUBLISHED_WAREHOUSE]), "random": ("01-random", None),
           "mazes": ("02-mazes", None)}  # None: the experiment's own maps
PUBLISHED_ON = {PUBLISHED_WAREHOUSE: "03-warehouse"}  # a map whose published curves the table and plot show
CSV_FIELDS = ("map", "agents", "seed", "throughput", "ms_per_step", "collisions")  # collisions per robot per 100 steps
MAX_ENVS = 128  # seeds stepped together as one batch


def play(layout, agents: int, seeds: list[int], steps: int, policy_name: str, checkpoint, threads: int) -> list[dict]:
    """One row per seed: POGEMA's scenario of that seed on `layout`, `steps` steps of `policy_name`."""
    rows = []
    for start in range(0, len(seeds), MAX_ENVS):
        batch = seeds[start:start + MAX_ENVS]
        if batch != list(range(batch[0], batch[0] + len(batch))):  # env e plays seed s + e
            raise ValueError(f"seeds of one batch must run consecutively, got {batch[:5]}...")
        policy = make_policy(policy_name, seed=0, checkpoint=checkpoint)
        config = WorldConfig(n_robots=agents, layout=layout, task="lifelong", max_steps=steps + 1,
                             collisions="soft", **{k: v for k, v in world_options(policy).items() if v})
        engine = Engine(config, n_envs=len(batch), seed=batch[0])
        reached, collided, obs = np.zeros(len(batch)), np.zeros(len(batch)), engine.observe()
        begun = time.perf_counter()
        for _ in range(steps):
            result = engine.step(act(policy, engine, obs))
            obs, reached = result.obs, reached + result.delivered.sum(axis=1)
            collided += result.collided.sum(axis=1)
        per_step = (time.perf_counter() - begun) * 1000 / steps / len(batch)
        rows += [{"map": layout.name.removeprefix(LAYOUT_PREFIX), "agents": agents, "seed": seed,
                  "throughput": float(r / steps), "ms_per_step": round(per_step, 3),
                  "collisions": round(float(c * 100 / steps / agents), 4)} for seed, r, c in zip(batch, reached, collided)]
    return rows


def maps_from(args) -> dict:
    """name -> Layout of the maps asked for: --maps FILE (a POGEMA maps.yaml), --map NAME... or the preset's."""
    if args.maps:
        import yaml  # Gradio's dependency; only this flag needs it

        texts = yaml.safe_load(Path(args.maps).read_text())
        if not isinstance(texts, dict) or not all(isinstance(v, str) for v in texts.values()):
            raise ValueError(f"--maps: {args.maps} is not a POGEMA maps.yaml (a mapping of names to map text)")
        return {name: pogema_layout(text, name) for name, text in texts.items()
                if not args.map or name in args.map}
    return {name: FAMILIES[LAYOUT_PREFIX](name, LAYOUT_PREFIX + name) for name in args.map}


def settings_from(args) -> dict:
    """The run's maps, agent counts, seeds and steps: the preset's experiment, overridden by any flag given."""
    if args.preset:
        experiment, maps = PRESETS[args.preset]
        env = experiment_settings(experiment)
        args.map = args.map or maps or env["map_names"]
        agents, seeds, steps = env["num_agents"], env["seeds"], env["max_episode_steps"]
    else:
        if not args.map and not args.maps:
            raise ValueError("argument --map: name a map (e.g. wfi_warehouse), or give --maps FILE or --preset")
        agents, seeds, steps = [32], list(range(8)), 256
    return {"maps": maps_from(args), "agents": args.agents or agents,
            "seeds": list(range(args.seeds)) if args.seeds else seeds, "steps": args.steps or steps}


def run(args) -> dict:
    if args.checkpoint is not None and args.policy not in LEARNED_POLICIES:
        raise ValueError(f"argument --checkpoint: only --policy {', '.join(LEARNED_POLICIES)} read a checkpoint")
    plan = settings_from(args)
    for layout in plan["maps"].values():
        for n in plan["agents"]:
            check_arena(layout, n)  # every refusal before the first step
    rows = []
    for layout in plan["maps"].values():
        for n in plan["agents"]:
            rows += play(layout, n, plan["seeds"], plan["steps"], args.policy, args.checkpoint, args.threads)
            if not args.json:
                done = np.mean([r["throughput"] for r in rows[-len(plan["seeds"]):]])
                print(f"{layout.name}: {n} robots, throughput {done:.3f}", file=sys.stderr)
    return {"policy": args.policy, "preset": args.preset, "steps": plan["steps"], "seeds": len(plan["seeds"]),
            "load_average": list(os.getloadavg()), "rows": rows}


def means(rows: list[dict]) -> dict[int, float]:
    """Mean throughput per robot count over every map and seed."""
    counts = sorted({r["agents"] for r in rows})
    return {n: float(np.mean([r["throughput"] for r in rows if r["agents"] == n])) for n in counts}


def table(result: dict, experiment: str | None) -> str:
    ours = means(result["rows"])
    lines = [f"{'agents':>7} {'ours (' + result['policy'] + ')':>16} {'ms/step':>8} {'coll.':>6}"
             + ("  best published" if experiment else "")]
    theirs = published_means(experiment) if experiment else {}
    for n, value in ours.items():
        ms = np.median([r["ms_per_step"] for r in result["rows"] if r["agents"] == n])
        collisions = np.mean([r["collisions"] for r in result["rows"] if r["agents"] == n])
        line = f"{n:>7} {value:>16.3f} {ms:>8.2f} {collisions:>6.2f}"
        if experiment and any(n in curve for curve in theirs.values()):
            best = max(theirs, key=lambda m: theirs[m].get(n, -1))
            line += f"  {best} {theirs[best][n]:.3f} (x{value / theirs[best][n]:.2f})"
        lines.append(line)
    return "\n".join(lines)


def write(result: dict, out: Path, experiment: str | None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "pogema.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        writer.writeheader()
        writer.writerows(result["rows"])
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for method, curve in (published_means(experiment) if experiment else {}).items():
        ax.plot(list(curve), list(curve.values()), lw=1, alpha=0.6, label=method)
    ours = means(result["rows"])
    ax.plot(list(ours), list(ours.values()), "k-o", lw=2.5, label=f"ours: {display_name(result['policy'])}")
    ax.set_xlabel("robots")
    ax.set_ylabel("throughput (goals reached per step)")
    ax.set_title(f"POGEMA {experiment or 'lifelong'}: {result['seeds']} seeds, {result['steps']} steps")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "pogema.png", dpi=120)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks.pogema", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=sorted(PRESETS), help="run a published experiment exactly")
    p.add_argument("--maps", help="a POGEMA maps.yaml (name: map text); without --map, every map in it")
    p.add_argument("--map", nargs="+", default=[], help="map names (of --maps, or of the stored POGEMA maps)")
    p.add_argument("--agents", nargs="+", type=int_in(1, 10_000), help="robot counts")
    p.add_argument("--steps", type=int_in(1, 100_000), help="steps per episode")
    p.add_argument("--seeds", type=int_in(1, 100_000), help="seeds 0..K-1 (default: the preset's, else 8)")
    p.add_argument("--policy", choices=POLICY_NAMES, default="pibt")
    p.add_argument("--checkpoint", help=f"model file for --policy {', '.join(LEARNED_POLICIES)}")
    p.add_argument("--threads", type=int_in(1, 256), default=1, help="torch threads (learned policies)")
    p.add_argument("--out", default="results/pogema", help="folder for pogema.csv and pogema.png")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.policy in LEARNED_POLICIES:
        import torch

        torch.set_num_threads(args.threads)
    try:
        begun = time.perf_counter()
        result = run(args)
    except (ValueError, OSError) as err:
        parser.error(str(err))
    result["seconds"] = round(time.perf_counter() - begun, 1)
    experiment = PRESETS[args.preset][0] if args.preset else (
        PUBLISHED_ON.get(args.map[0]) if len(args.map) == 1 and not args.maps else None)
    write(result, Path(args.out), experiment)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"POGEMA lifelong, policy {args.policy}: {result['seeds']} seeds, {result['steps']} steps, "
              f"soft collisions; load average {result['load_average']}, {result['seconds']} s")
        print(table(result, experiment))
    return 0


if __name__ == "__main__":
    sys.exit(main())
