"""Benchmark tab: every strategy (each learned per-robot one also through the collision shield) on the same
seeds; a bar chart with error bars and a table. The tab's coordination section is `appkit.tabs.fleet`."""
from __future__ import annotations

import logging
import time

import gradio as gr
import numpy as np
import pandas as pd

from agents.evaluate import evaluate
from appkit import inputs, settings, strategies, updates
from appkit.server.limits import Gate, at_batch_priority
from appkit.server.session import get_session
from appkit.text import failure
from warehouse.engine import WorldConfig
from warehouse.heat import FloorUse
from warehouse.layouts import get_layout

log = logging.getLogger(__name__)
BENCHMARKS = Gate(settings.MAX_BENCHMARKS, "benchmarks or fleet curves")  # the tab's two buttons share it


class Results(updates.outputs("chart table notes state floors")):
    """What a benchmark shows: the bar chart, the table, notes on strategies left out, the session, and per
    strategy where its robots went and where their moves were refused (a gallery of heat maps)."""


class OutOfTime(Exception):
    """The benchmark's time ran out in the middle of a strategy's episodes."""


def _until(deadline: float, record):
    """`record` as an after-step hook that ends the episodes at `deadline` (checked every step: checked between
    strategies only, 1,000 robots x 200 episodes x 500 steps held the benchmark's slot 271 s for Random alone)."""
    def after_step(engine, result):
        if time.perf_counter() > deadline:
            raise OutOfTime
        record(engine, result)
    return after_step


def run_all(robots: int, layout: str, episodes: int, steps: int, seed: int,
            session=None) -> tuple[list[dict], list[str]]:
    """Evaluate every strategy that exists (shipped and session models too) on the same seeds; a learned
    per-robot model also through the collision shield (its row is the label + SHIELD_SUFFIX)."""
    results, notes = [], []
    deadline = time.perf_counter() + settings.MAX_BENCHMARK_SECONDS
    for label in strategies.labels(session):
        choice = strategies.resolve(label, robots, seed, session)
        if choice.policy is None:
            notes.append(choice.note)
            continue
        if choice.n_robots != robots:
            notes.append(f"{label} skipped: its model is for {choice.n_robots} robots, not {robots}.")
            continue
        if label == "IPPO pretrained" and choice.note:
            notes.append(choice.note)
        variants = [(label, choice)]
        if strategies.is_learned(label) and strategies.shieldable(choice.policy):
            variants.append((label + settings.SHIELD_SUFFIX, strategies.resolve(label, robots, seed, session,
                                                                                shield=True)))
        for name, variant in variants:
            if time.perf_counter() > deadline:
                notes.append(f"{name} left out: a benchmark may run for {settings.MAX_BENCHMARK_SECONDS} s on this "
                             f"server (fewer episodes or steps fit more strategies).")
                continue
            floor = FloorUse(get_layout(layout))
            try:
                result = evaluate(variant.policy, WorldConfig(n_robots=robots, layout=layout, max_steps=steps),
                                  episodes, seed, after_step=_until(deadline, floor.record))
            except OutOfTime:
                notes.append(f"{name} left out: the benchmark's {settings.MAX_BENCHMARK_SECONDS} s on this server ran "
                             f"out during its episodes (fewer episodes or steps fit more strategies).")
                continue
            except Exception as err:  # noqa: BLE001  (one strategy that fails, e.g. an odd uploaded model, is skipped)
                log.exception("benchmark of %s failed", name)
                notes.append(f"{name} failed and is left out ({failure(err)}).")
                continue
            results.append({"strategy": name, "learned": strategies.is_learned(label), "floor": floor,
                            **result, **floor.evenness()})
    return results, notes


COLUMNS = ("strategy", "episodes", "deliveries mean", "deliveries std", "collisions mean", "collisions std",
           "team reward mean", "team reward std", "floor visited %", "evenness")
LEARNED_COLOUR, BASELINE_COLOUR = "#1f5fbf", "#8a8f99"


def table(results: list[dict]) -> pd.DataFrame:
    """One row per strategy (columns COLUMNS, also when there is none)."""
    return pd.DataFrame([{
        "strategy": r["strategy"], "episodes": r["episodes"],
        "deliveries mean": round(r["deliveries_mean"], 2), "deliveries std": round(r["deliveries_std"], 2),
        "collisions mean": round(r["collisions_mean"], 1), "collisions std": round(r["collisions_std"], 1),
        "team reward mean": round(r["team_reward_mean"], 2), "team reward std": round(r["team_reward_std"], 2),
        "floor visited %": round(100 * r["floor_visited"], 1), "evenness": round(r["visit_evenness"], 3),
    } for r in results], columns=list(COLUMNS))


GAP = np.full((1, 6, 3), 255, dtype=np.uint8)  # white pixels between a strategy's two heat maps


def floor_gallery(results: list[dict]) -> list[tuple]:
    """Per strategy, in the table's order, one picture captioned with its name: its heat map of visits on the
    left and of refused moves on the right."""
    pictures = []
    for r in results:
        visits, refused = r["floor"].pictures(settings.HEAT_PIXELS)
        gap = GAP.repeat(len(visits), axis=0)
        pictures.append((np.concatenate([visits, gap, refused], axis=1), r["strategy"]))
    return pictures


def chart(results: list[dict]):
    """A matplotlib figure: deliveries and collisions per episode, mean with a one-std error bar; one
    horizontal bar per strategy (long labels read across), the first strategy on top."""
    from matplotlib.figure import Figure  # not pyplot: no global figure registry to leak into
    from matplotlib.patches import Patch

    fig = Figure(figsize=(9, 1.7 + 0.32 * max(len(results), 1)), layout="constrained")
    names = [r["strategy"] for r in results]
    colours = [LEARNED_COLOUR if r["learned"] else BASELINE_COLOUR for r in results]
    axes = fig.subplots(1, 2, sharey=True)
    for ax, key in zip(axes, ("deliveries", "collisions")):
        means = [r[f"{key}_mean"] for r in results]
        stds = [r[f"{key}_std"] for r in results]
        ax.barh(names, means, xerr=stds, capsize=3, color=colours)
        ax.set_title(f"{key} per episode (mean ± std)", fontsize=10)
        ax.tick_params(axis="y", labelsize=8)
        ax.grid(axis="x", alpha=0.3)
    axes[0].invert_yaxis()  # shared: both panels list the strategies top to bottom in the table's order
    fig.suptitle("Deliveries and collisions per episode, every strategy on the same seeds", fontsize=11)
    fig.legend(handles=[Patch(color=LEARNED_COLOUR, label="learned model"), Patch(color=BASELINE_COLOUR,
               label="baseline (no learning)")], loc="outside lower center", ncols=2, fontsize=9, frameon=False)
    return fig


def benchmark(robots, layout, map_seed, episodes, steps, seed, state=None, request: gr.Request = None) -> Results:
    """Run button of the Benchmark tab."""
    session = get_session(state, request)
    robots = inputs.integer(robots, "robots", settings.FLEET)
    layout = settings.layout_name(inputs.choice(layout, "layout", settings.LAYOUTS),
                                  inputs.integer(map_seed, "map seed", settings.SEED))
    episodes = inputs.integer(episodes, "episodes", settings.BENCH_EPISODES)
    steps = inputs.integer(steps, "episode length (steps)", settings.STEPS)
    seed = inputs.integer(seed, "seed", settings.SEED)
    inputs.robots_fit(robots, layout)
    with BENCHMARKS.entered():
        results, notes = at_batch_priority(run_all, robots, layout, episodes, steps, seed, session)
    title = f"{robots} robots on {layout}, {episodes} episodes of {steps} steps, seeds from {seed} (same for all)"
    text = "\n".join([f"**{title}.** Evenness: the entropy of the robots' visits over the free cells, 1 when every "
                      "cell is used as often; the heat maps below show where each strategy's robots went.",
                      *(f"- {n}" for n in notes)])
    return Results(chart=chart(results), table=table(results), notes=text, state=session,
                   floors=floor_gallery(results))
