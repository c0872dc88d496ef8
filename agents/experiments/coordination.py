"""Coordination over fleet sizes: deliveries per episode against robot count, for several
policies on the same seeds, on three map families (the benchmark `benchmarks.coordination` and
the app's Benchmark tab both draw this picture).

- classic: the 12x12 map, 2-16 robots, 100-step episodes;
- wide: the 20x20 warehouse, 4-48 robots, 200 steps;
- unseen: 10 random 16x16 maps that no shipped model trained on, 8-32 robots, 200 steps (the
  episodes of a point are split evenly between the maps).

FULFILMENT (the 100x100 floor, 50-1,000 robots) is the throughput curve at scale that
`benchmarks.throughput` draws; it is not in FAMILIES, which must stay quick (the Benchmark tab and
the default coordination run).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from agents.evaluate import run_episodes
from agents.policies import display_name, world_options
from warehouse.engine import WorldConfig
from warehouse.settings import split_evenly

UNSEEN_SEEDS = tuple(range(1000, 1010))  # the shipped view model trains on random maps with seeds below 100


@dataclass(frozen=True)
class Family:
    """A family of maps, the fleet sizes to try on them, and the episode length."""

    name: str
    layouts: tuple[str, ...]
    robots: tuple[int, ...]
    steps: int


FAMILIES = {
    "classic": Family("classic", ("classic",), (2, 4, 8, 12, 16), 100),
    "wide": Family("wide", ("wide",), (4, 8, 16, 32, 48), 200),
    "unseen": Family("unseen", tuple(f"random-16x16-s{s}" for s in UNSEEN_SEEDS), (8, 16, 24, 32), 200),
}

# 500 steps: pickups are on the top wall and drops on the bottom one, ~100 rows apart, so a robot's
# first delivery takes 100-200 steps (pibt delivers nothing in a 100-step episode, at 50 or 1,000
# robots); 500 steps hold that first trip and two or three more, while 1,000 robots for 500 steps
# stay about a second an episode for pibt. The start still weighs at 500-1,000 robots (pibt at
# 1,000: 0.03 deliveries per robot per 100 steps in steps 1-250, ~0.17 after), so read the curve as
# an episode's from a cold start. Not in FAMILIES: a point costs seconds, not milliseconds.
FULFILMENT = Family("fulfilment", ("fulfilment-100x100",), (50, 100, 200, 500, 1000), 500)


def check_episodes(family: Family, episodes: int) -> None:
    """ValueError unless a point of `family` has an episode on each of its maps: the one rule (and message) by
    which fleet_curve, the app's fleet curve and benchmarks.coordination refuse too few episodes."""
    if episodes < len(family.layouts):
        raise ValueError(f"episodes must be at least {len(family.layouts)} for the {family.name} family (one per map), "
                         f"got {episodes}")


def fleet_curve(policies: dict[str, Callable[[], object]], family: Family, episodes: int = 100, seed: int = 0,
                robots: tuple[int, ...] | None = None, progress: Callable[[dict], None] | None = None) -> list[dict]:
    """One row per (robot count, policy): deliveries and collisions per episode, mean and spread,
    over `episodes` episodes on the family's maps, every policy on the same seeds. `policies` maps
    a name to a function making a fresh policy (so no policy carries memory from one point on)."""
    check_episodes(family, episodes)
    rows = []
    for n in robots or family.robots:
        for name, make in policies.items():
            stats = _family_episodes(make(), family, n, episodes, seed)
            rows.append(_row(family.name, n, name, stats))
            if progress is not None:
                progress(rows[-1])
    return rows


def _family_episodes(policy, family: Family, n_robots: int, episodes: int, seed: int) -> dict[str, np.ndarray]:
    """Episode statistics of `policy` with `n_robots` robots, `episodes` split between the family's maps."""
    share = split_evenly(episodes, len(family.layouts))
    chunks = []
    for i, (layout, count) in enumerate(zip(family.layouts, share)):
        config = WorldConfig(n_robots=n_robots, layout=layout, max_steps=family.steps, **world_options(policy))
        chunks.append(run_episodes(policy, config, count, seed=seed + 7 * i))
    return {key: np.concatenate([c[key] for c in chunks]) for key in chunks[0]}


def _row(family: str, n_robots: int, policy: str, stats: dict[str, np.ndarray]) -> dict:
    deliveries = stats["deliveries"]
    return {"family": family, "robots": n_robots, "policy": policy, "episodes": int(len(deliveries)),
            "deliveries_mean": float(deliveries.mean()), "deliveries_std": float(deliveries.std()),
            "deliveries_p10": float(np.percentile(deliveries, 10)), "deliveries_p90": float(np.percentile(deliveries, 90)),
            "collisions_mean": float(stats["collisions"].mean()), "collisions_max": float(stats["collisions"].max())}


def ratios(rows: list[dict], reference: str = "pibt") -> dict[tuple[str, int, str], float]:
    """(family, robots, policy) -> the policy's mean deliveries over the reference policy's at that point."""
    base = {(r["family"], r["robots"]): r["deliveries_mean"] for r in rows if r["policy"] == reference}
    return {(r["family"], r["robots"], r["policy"]): r["deliveries_mean"] / base[(r["family"], r["robots"])]
            for r in rows if base.get((r["family"], r["robots"]))}


def plot_curves(rows: list[dict], title: str = "Deliveries per episode against fleet size",
                columns: tuple[str, str, str] = ("deliveries_mean", "deliveries_p10", "deliveries_p90"),
                ylabel: str = "deliveries / episode"):
    """A matplotlib Figure: one panel per family, a line per policy, a band from its 10th to 90th
    percentile episode. `columns` names the rows' mean, 10th and 90th percentile (another
    measure than deliveries per episode, e.g. per robot), `ylabel` says what it is."""
    mean, low, high = columns
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    families = list(dict.fromkeys(r["family"] for r in rows))
    fig = Figure(figsize=(4.2 * max(len(families), 1), 3.6), layout="constrained")
    axes = fig.subplots(1, max(len(families), 1), squeeze=False)[0]
    for ax, family in zip(axes, families):
        mine = [r for r in rows if r["family"] == family]
        for policy in dict.fromkeys(r["policy"] for r in mine):
            line = sorted((r for r in mine if r["policy"] == policy), key=lambda r: r["robots"])
            x = [r["robots"] for r in line]
            ax.plot(x, [r[mean] for r in line], marker="o", label=display_name(policy))
            ax.fill_between(x, [r[low] for r in line], [r[high] for r in line], alpha=0.15)
        known = {**FAMILIES, FULFILMENT.name: FULFILMENT}
        steps = known[family].steps if family in known else None
        ax.set_title(f"{family}" + (f" ({steps} steps)" if steps else ""))
        ax.set_xlabel("robots")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    return fig
