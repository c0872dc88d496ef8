"""The trials of a sweep, worked out and checked before any Ray starts: a grid of TrainConfig values, random
samples from ranges, and seeds, each trial one validated TrainConfig.

    fixed   {"n_robots": 4}                      every trial (--set)
    grid    {"lr": [1e-3, 3e-3]}                 every combination (--grid lr=0.001,0.003)
    ranges  {"entropy_coef": Range(0, 0.05)}     `samples` draws per grid point (--uniform, --log-uniform)
    seeds   (0, 1)                               each of the above once per seed (--seeds)

Random draws come from `sample_seed` here, not from Ray, so the trial list is known (and every value checked by
TrainConfig.validate) before anything runs, and the same command makes the same trials again.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np

from agents.experiments.overrides import check_field, split_pair, typed
from agents.learners.trainer import TrainConfig

MAX_TRIALS = 10_000  # a grid whose product is larger is surely a typo (and its plan would not fit in memory)
# set by the sweep itself, or meaningless to vary: a sweep varies seeds with --seeds
SWEEP_SETS = {"seed": "--seeds", "torch_threads": "the sweep (one torch thread per trial)"}


@dataclass(frozen=True)
class Range:
    """Values drawn uniformly from [low, high], or uniformly in log space with `log` (both ends above 0)."""

    low: float
    high: float
    log: bool = False

    def draw(self, rng: np.random.Generator) -> float:
        if self.log:
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        return float(rng.uniform(self.low, self.high))


@dataclass(frozen=True)
class Trial:
    """One training run of a sweep: its name (unique, names its values), what it varies, and its config."""

    name: str
    params: dict
    config: TrainConfig


def parse_grid(pairs: list[str], flag: str = "--grid") -> dict[str, list]:
    """{field: [values]} from 'FIELD=V1,V2,...' (a list field's values are separated by ';': layouts=classic;wide);
    a ValueError names the field: unknown, set by the sweep, given twice, no value, or a value of the wrong type."""
    grid = {}
    for pair in pairs:
        key, text = split_pair(pair)
        kind = check_field(key, flag, SWEEP_SETS)
        if key in grid:
            raise ValueError(f"{key} is given twice")
        parts = text.split(";" if kind is tuple else ",")
        if not text or not all(part.strip() for part in parts):
            raise ValueError(f"{key} needs at least one value, comma-separated (got {text!r}): an empty grid has no "
                             "trials")
        grid[key] = [typed(key, part.strip(), kind) for part in parts]
    return grid


def parse_ranges(pairs: list[str], log: bool, flag: str) -> dict[str, Range]:
    """{field: Range} from 'FIELD=LOW:HIGH' for a float field; a ValueError names the field and what is wrong."""
    ranges = {}
    for pair in pairs:
        key, text = split_pair(pair)
        kind = check_field(key, flag, SWEEP_SETS)
        if kind is not float:
            raise ValueError(f"{key} is not a number setting to draw from a range (it takes {kind.__name__}): "
                             f"give its values with --grid")
        low, sep, high = text.partition(":")
        try:
            low, high = float(low), float(high)
        except ValueError:
            raise ValueError(f"{key} needs LOW:HIGH, two numbers, got {text!r}") from None
        if not sep or not (math.isfinite(low) and math.isfinite(high)) or low >= high:
            raise ValueError(f"{key} needs LOW:HIGH with LOW below HIGH, got {text!r}")
        if log and low <= 0:
            raise ValueError(f"{key}: a log-uniform range must be above 0, got {text!r}")
        ranges[key] = Range(low, high, log)
    return ranges


def plan(fixed: dict, grid: dict[str, list], ranges: dict[str, Range], samples: int, seeds: tuple[int, ...],
         sample_seed: int = 0, base: TrainConfig | None = None) -> list[Trial]:
    """Every trial of the sweep, each config validated (a ValueError names the field and the trial)."""
    overlap = (set(fixed) & set(grid)) | (set(fixed) & set(ranges)) | (set(grid) & set(ranges))
    if overlap:
        raise ValueError(f"{sorted(overlap)[0]} is both fixed and varied, or varied twice")
    if not seeds:
        raise ValueError("seeds: at least one seed")
    if ranges and samples < 1:
        raise ValueError(f"samples must be at least 1 with a range to draw from, got {samples}")
    # counted before the grid's points are made: 1000 x 999 x 100 values once took 33 s and 7.3 GB to refuse
    count = math.prod(len(values) for values in grid.values()) * (samples if ranges else 1) * len(seeds)
    if count > MAX_TRIALS:
        raise ValueError(f"the sweep has {count:,} trials; at most {MAX_TRIALS:,}")
    points = list(itertools.product(*grid.values())) if grid else [()]
    rng, trials = np.random.default_rng(sample_seed), []
    base = base or TrainConfig()
    for point in points:
        for _ in range(samples if ranges else 1):
            varied = {**dict(zip(grid, point)), **{key: r.draw(rng) for key, r in ranges.items()}}
            for seed in seeds:
                params = {**varied, "seed": seed}
                name = f"t{len(trials):03d}-" + "-".join(f"{k}={_short(v)}" for k, v in params.items())
                try:
                    config = dataclasses.replace(base, **fixed, **params, torch_threads=1).validate()
                except (TypeError, ValueError) as err:
                    raise ValueError(f"trial {name}: {err}") from None
                trials.append(Trial(name, params, config))
    return trials


def _short(value) -> str:
    """A value as a trial name shows it: short and file-name safe."""
    text = f"{value:.3g}" if isinstance(value, float) else ";".join(map(str, value)) if isinstance(value, tuple) \
        else str(value)
    return "".join(c if c.isalnum() or c in ".-_;e" else "_" for c in text)
