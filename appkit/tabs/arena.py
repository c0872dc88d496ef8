"""Benchmark tab, the field's arena: POGEMA's lifelong warehouse (benchmarks.pogema's figure, read each time the
page loads): goals reached per step against robots, our planners beside the published methods (docs/pogema.md)."""
from __future__ import annotations

from pathlib import Path

from appkit import settings, updates
from appkit.tabs.fleet import read_figure

LATER = "It comes from `python -m benchmarks.pogema --preset warehouse --policy guided`."


class Arena(updates.outputs("shipped note")):
    """The shipped arena figure (or None) and the note under it."""


def arena_picture() -> Arena:
    """The shipped POGEMA warehouse figure and what it shows."""
    picture, problem = read_figure(Path(settings.POGEMA_PNG), "POGEMA figure", LATER)
    if picture is None:
        return Arena(shipped=None, note=problem)
    return Arena(shipped=picture, note=(
        "POGEMA's lifelong warehouse (pogema-benchmark's 03-warehouse: the 33x46 KIVA map of RHCR, 128 seeds of "
        "256 steps, POGEMA's own starts and goals and its soft collision rule): goals reached per step against "
        "robots. Ours is the learned guide behind the collision shield (a small network that orders each robot's "
        "moves from the traffic around it, learned from our planners; PIBT resolves them), beside the published "
        "methods' curves (RHCR, Follower, MATS-LP, QPLEX and others, from the benchmark's own result files). Our "
        "planners' figures (flow, windowed) and how each was measured: docs/pogema.md."))
