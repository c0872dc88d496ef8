"""Learning curves over seeds: each seed's curve smoothed over updates, their mean and spread at each
point, when each seed first reaches a level, and the plot with a band. The paper's experiments
(benchmarks.paper, benchmarks.paper_single) read their runs through these.

A curve is one training run's records, one dict per update with "timesteps" and the metrics (NaN
where no episode ended in that update). Runs of one config update at the same timesteps, so the
seeds' curves align row by row (a run that converged and stopped sooner holds its last value).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from agents.experiments.progress import log

SMOOTH_UPDATES = 5  # a point is the mean of the (up to) this many updates ending there that saw episodes end
BAND = "mean +- std over seeds"  # what the shaded band of a plot is


def smoothed(curve: list[dict], key: str, n: int | None = None) -> np.ndarray:
    """(n,) the running mean of `key` over the SMOOTH_UPDATES updates ending at each row that saw episodes
    end (NaN where none of them did), for the first `n` rows (all by default)."""
    n = len(curve) if n is None else n
    values = np.array([row[key] for row in curve[:n]], dtype=np.float64)
    seen = ~np.isnan(values)
    totals, counts = np.cumsum(np.where(seen, values, 0.0)), np.cumsum(seen)
    lag = lambda x: np.concatenate([np.zeros(SMOOTH_UPDATES), x])[:n]  # noqa: E731  (the sum SMOOTH_UPDATES back)
    window_sum, window_count = totals - lag(totals), counts - lag(counts)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(window_count > 0, window_sum / window_count, np.nan)


def seed_curves(curves: list[list[dict]], key: str) -> tuple[np.ndarray, np.ndarray]:
    """Timesteps (n,) of the longest run and each seed's smoothed `key` (seeds, n). A run that stopped sooner (it
    converged: TrainConfig.converge_updates) holds its last value to the end, as a converged learner would."""
    longest = max(curves, key=len) if curves else []
    n = len(longest)
    steps = np.array([row["timesteps"] for row in longest], dtype=np.float64)
    values = np.full((len(curves), n), np.nan)
    for row, curve in zip(values, curves):
        row[:len(curve)] = smoothed(curve, key)
        if 0 < len(curve) < n:
            row[len(curve):] = row[len(curve) - 1]
    return steps, values


def seed_band(curves: list[list[dict]], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Timesteps, the seeds' mean and their standard deviation (ddof 0: the spread of these seeds) of the
    smoothed `key`, at the points where at least one seed has a value (the mean is over those seeds)."""
    steps, values = seed_curves(curves, key)
    keep = (~np.isnan(values)).any(axis=0)
    values = values[:, keep]
    return steps[keep], np.nanmean(values, axis=0), np.nanstd(values, axis=0)


def first_reach(steps: np.ndarray, values: np.ndarray, level: float, above: bool = True) -> int | None:
    """Timesteps at which the curve first reaches `level` (from below, or from above if not `above`)."""
    with np.errstate(invalid="ignore"):
        hit = values >= level if above else values <= level
    return int(steps[np.argmax(hit)]) if hit.any() else None


def seed_reaches(curves: list[list[dict]], key: str, level: float, above: bool = True) -> list[int | None]:
    """When each seed's smoothed `key` first reaches `level` (None: never within its run)."""
    steps, values = seed_curves(curves, key)
    return [first_reach(steps, row, level, above) for row in values]


def spread(values: list) -> tuple[float | None, float | None, int]:
    """(mean, std, count) of the values that are not None (None, None, 0 if all are)."""
    got = np.array([v for v in values if v is not None], dtype=np.float64)
    return (float(got.mean()), float(got.std()), len(got)) if len(got) else (None, None, 0)


def tail_mean(values: np.ndarray) -> float | None:
    """Mean of the last fifth of a curve (its points with a value): where it ended, less noisily than its last
    point; None if none has a value."""
    tail = values[-max(1, len(values) // 5):]
    tail = tail[~np.isnan(tail)]
    return float(tail.mean()) if len(tail) else None


def seed_tails(curves: list[list[dict]], key: str) -> list[float | None]:
    """Each seed's tail_mean of its smoothed `key`."""
    _, values = seed_curves(curves, key)
    return [tail_mean(row) for row in values]


def own_tails(curves: list[list[dict]], key: str) -> list[float | None]:
    """Each run's tail_mean over its own rows only: for runs of one wall-clock budget, which end at different
    steps (seed_tails holds a shorter run's last point to the longest's end, as a converged run would stay)."""
    return [tail_mean(smoothed(curve, key)) for curve in curves]


def plot_bands(path: Path, bands: dict, level: float | None, title: str, ylabel: str,
               level_label: str = "solver") -> None:
    """One line per label of `bands` {label: (steps, mean, std)} with its band shaded, and a dotted line
    at `level` (if any). A label ending " + SF" keeps its base label's colour, dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    colours = {}
    for label, (steps, mean, std) in bands.items():
        base = label.removesuffix(" + SF")
        colour = colours.setdefault(base, f"C{len(colours)}")
        ax.plot(steps, mean, label=label, color=colour, linestyle="--" if label != base else "-")
        ax.fill_between(steps, mean - std, mean + std, color=colour, alpha=0.15, linewidth=0)
    if level is not None:
        ax.axhline(level, color="black", linewidth=1, linestyle=":", label=level_label)
    ax.set(title=title, xlabel=f"timesteps (env steps); band: {BAND}", ylabel=ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    log(f"wrote {path}")
