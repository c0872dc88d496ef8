"""Train the learned guide (agents.learners.guide) by imitation, DAgger-style, on POGEMA-like lifelong floors.

    python -m agents.experiments.train_guide --out assets/checkpoints/guide.pt

Each floor's teacher is our best planner measured on floors of its kind: the flow planner (one-way lanes) on the
warehouse, the windowed planner (plans ahead) on random maps (docs/pogema.md: the guide learned from windowed
plans on the warehouse up to 64 robots reached 2.00 goals a step at 64, from the lanes 2.21). Round 0 lets the
teacher drive; each later round lets the guide drive (behind the shield) and asks the teacher, at every state the
guide reached, which move it would make, so the guide learns to recover from its own mistakes (Ross et al.,
DAgger, 2011). The guide learns the teacher's first choice (cross-entropy over the five moves).

Floors: POGEMA's warehouse map with seeds from TRAIN_SEED on (the benchmark's scenarios are seeds 0-127) and
random obstacle maps drawn here like POGEMA's random maps (17-21 cells a side, 15-35% obstacles) and maze maps
drawn here like its mazes (17-21 a side: free cells where both coordinates are even, wall posts where both are
odd, wall segments between posts); no map or scenario of the benchmark is trained on.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from agents.learners.guide import GuideNet, GuidePolicy, save_guide
from agents.learners.guide_features import guide_features
from agents.planning.planner import FlowPIBTPolicy, PIBTPolicy
from agents.planning.windowed import WindowedPIBTPolicy
from warehouse.engine import Engine, WorldConfig
from warehouse.pogema import LAYOUT_PREFIX, PUBLISHED_WAREHOUSE, pogema_layout

WAREHOUSE = LAYOUT_PREFIX + PUBLISHED_WAREHOUSE
WAREHOUSE_FLEETS = (32, 48, 64, 96, 128, 160, 192)
RANDOM_FLEETS = (8, 16, 32, 48, 64)
ODD_SIDES = (17, 19, 21)  # a maze's sides: odd, so its border cells have even coordinates (free) or are posts
TRAIN_SEED = 10_000  # scenarios from here on: far from the benchmark's seeds
TEACHERS = {"flow": FlowPIBTPolicy, "windowed": WindowedPIBTPolicy}  # by name, as a floor names its teacher


@dataclass(frozen=True)
class Floor:
    layout: object  # a layout name or Layout
    robots: int
    seed: int
    teacher: str  # a key of TEACHERS


def random_map(rng: np.random.Generator) -> str:
    """A POGEMA-like random map's text: '#' obstacles, '.' free."""
    h, w = rng.integers(17, 22, size=2)
    obstacles = rng.random((h, w)) < rng.uniform(0.15, 0.35)
    return "\n".join("".join("#" if o else "." for o in row) for row in obstacles)


def maze_map(rng: np.random.Generator) -> str:
    """A POGEMA-like maze's text. Its mazes keep every cell with two even coordinates free and put a wall post
    on most cells with two odd ones (77% of them on the benchmark's maps, 30% obstacles in all); here a post
    stands with probability `posts`, and a cell between two posts (one odd coordinate) is a wall with probability
    `segments` when a post beside it stands."""
    h, w = rng.choice(ODD_SIDES, size=2)
    posts, segments = rng.uniform(0.5, 1.0), rng.uniform(0.15, 0.4)
    wall = np.zeros((h, w), dtype=bool)
    wall[1::2, 1::2] = rng.random(wall[1::2, 1::2].shape) < posts
    beside_post = np.zeros_like(wall)
    beside_post[1::2, :-1] |= wall[1::2, 1:]
    beside_post[1::2, 1:] |= wall[1::2, :-1]
    beside_post[:-1, 1::2] |= wall[1:, 1::2]
    beside_post[1:, 1::2] |= wall[:-1, 1::2]
    rows, cols = np.indices(wall.shape)
    between = (rows % 2) != (cols % 2)
    wall |= between & beside_post & (rng.random(wall.shape) < segments)
    return "\n".join("".join("#" if o else "." for o in row) for row in wall)


MAP_KINDS = {"random": random_map, "maze": maze_map}  # the drawn map families, by the name their floors carry


def floors(n_random_maps: int, warehouse_seeds: int, rng: np.random.Generator, n_maze_maps: int = 0) -> list[Floor]:
    """The training floors: the warehouse at every fleet, and random and maze maps at a fleet each."""
    out = [Floor(WAREHOUSE, n, TRAIN_SEED + k, "flow") for n in WAREHOUSE_FLEETS for k in range(warehouse_seeds)]
    for kind, count in (("random", n_random_maps), ("maze", n_maze_maps)):
        for k in range(count):
            layout = pogema_layout(MAP_KINDS[kind](rng), f"train-{kind}-{k}")
            fits = [n for n in RANDOM_FLEETS if 2 * n <= len(layout.free_cells)]
            if fits:
                out.append(Floor(layout, int(rng.choice(fits)), TRAIN_SEED + k, "windowed"))
    return out


def collect(floor: Floor, steps: int, envs: int, guide: GuidePolicy | None) -> tuple[np.ndarray, np.ndarray]:
    """(features (S, 5, F), teacher's first moves (S,)) of every robot-step of `envs` episodes on `floor`, driven
    by the teacher (guide None) or by the guide behind the shield."""
    config = WorldConfig(n_robots=floor.robots, layout=floor.layout, task="lifelong", max_steps=steps + 1,
                         collisions="soft")
    engine = Engine(config, n_envs=envs, seed=floor.seed)
    teacher, shield = TEACHERS[floor.teacher](0), PIBTPolicy(floor.seed)
    features, labels, previous = [], [], engine.cells.copy()
    for _ in range(steps):
        seen, taught = guide_features(engine, previous), teacher.ranking(engine)
        features.append(seen.reshape(-1, *seen.shape[2:]))
        labels.append(taught[..., 0].reshape(-1))
        actions = teacher.plan(engine, taught) if guide is None else shield.plan(engine, guide.preferences(engine))
        previous = engine.cells.copy()
        engine.step(actions)
    return np.concatenate(features), np.concatenate(labels)


def fit(net: GuideNet, features: np.ndarray, labels: np.ndarray, epochs: int, seed: int) -> float:
    """Cross-entropy of the teacher's moves, Adam; returns the last epoch's accuracy."""
    gen = torch.Generator().manual_seed(seed)
    x, y = torch.from_numpy(features), torch.from_numpy(labels)
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-3)
    loss_fn, batch = nn.CrossEntropyLoss(), 4096
    net.train()
    for _ in range(epochs):
        order, hits = torch.randperm(len(x), generator=gen), 0
        for start in range(0, len(x), batch):
            idx = order[start:start + batch]
            logits = net(x[idx])
            loss = loss_fn(logits, y[idx])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            hits += int((logits.argmax(-1) == y[idx]).sum())
    net.eval()
    return hits / len(x)


def train(args) -> dict:
    rng = np.random.default_rng(args.seed)
    torch.manual_seed(args.seed)
    plan = floors(args.random_maps, args.warehouse_seeds, rng, args.maze_maps)
    net, guide = GuideNet(), None
    data_x, data_y, log = [], [], []
    for round_ in range(args.rounds):
        begun = time.perf_counter()
        for floor in plan:
            x, y = collect(floor, args.steps, args.envs, guide)
            data_x.append(x)
            data_y.append(y)
        x, y = np.concatenate(data_x), np.concatenate(data_y)
        accuracy = fit(net, x, y, args.epochs, args.seed + round_)
        guide = GuidePolicy(net)
        log.append({"round": round_, "samples": len(y), "accuracy": round(accuracy, 4),
                    "seconds": round(time.perf_counter() - begun, 1)})
        print(json.dumps(log[-1]), flush=True)
    metadata = {"teacher": "flow on the warehouse, windowed on random and maze maps", "floors": len(plan), "log": log,
                "settings": {k: v for k, v in vars(args).items() if k != "out"}}
    save_guide(net, args.out, metadata)
    return metadata


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m agents.experiments.train_guide", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="the guide file to write")
    p.add_argument("--rounds", type=int, default=3, help="DAgger rounds (the first driven by the teacher)")
    p.add_argument("--steps", type=int, default=128, help="steps of each episode")
    p.add_argument("--envs", type=int, default=2, help="episodes played together on each floor")
    p.add_argument("--warehouse-seeds", type=int, default=1, help="warehouse scenarios at each fleet size")
    p.add_argument("--random-maps", type=int, default=16, help="random maps to train on")
    p.add_argument("--maze-maps", type=int, default=16, help="maze maps to train on")
    p.add_argument("--epochs", type=int, default=4, help="passes over all data after each round")
    p.add_argument("--seed", type=int, default=0)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    for field in ("rounds", "steps", "envs", "warehouse_seeds", "epochs"):
        if getattr(args, field) < 1:
            parser.error(f"argument --{field.replace('_', '-')}: must be 1 or more, got {getattr(args, field)}")
    for field in ("random_maps", "maze_maps"):
        if getattr(args, field) < 0:
            parser.error(f"argument --{field.replace('_', '-')}: must be 0 or more, got {getattr(args, field)}")
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    train(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
