"""Benchmark tab, coordination over fleet sizes: the shipped figure (benchmarks.coordination's PNG, read each
time the page loads) and a quick fleet curve computed live with `agents.experiments.coordination`, the same evaluation
with fewer episodes: deliveries per episode against robot count, every strategy on the same seeds.
"""
from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import gradio as gr
import pandas as pd

from agents.experiments.coordination import FAMILIES, check_episodes, plot_curves, ratios
from agents.experiments.coordination import fleet_curve as coordination_curve
from appkit import inputs, settings, strategies, updates
from appkit.server.limits import at_batch_priority
from appkit.server.session import get_session
from appkit.tabs.benchmark import BENCHMARKS
from appkit.text import failure

log = logging.getLogger(__name__)
REFERENCE = settings.PIBT_STRATEGY  # the ratio column compares with this strategy
# the curves drawn: baselines, and the shipped learned coordinator as it is and through the shield
CURVES = (("BFS solver", False), (REFERENCE, False), (settings.VIEW_STRATEGY, False), (settings.VIEW_STRATEGY, True))


class Shipped(updates.outputs("shipped note")):
    """The shipped coordination figure (or None) and the note under it."""


class FamilyControls(updates.outputs("robots episodes")):
    """A map family's robot counts and the episode slider it allows."""


class Curve(updates.outputs("chart table notes state")):
    """The quick fleet curve so far: its figure, its table of points, notes, and the session (given once)."""


def families_text() -> str:
    """The three families in words, from agents.experiments.coordination.FAMILIES."""
    parts = []
    for family in FAMILIES.values():
        maps = f"{len(family.layouts)} random maps no shipped model trained on" if len(family.layouts) > 1 \
            else f"the {family.layouts[0]} map"
        parts.append(f"**{family.name}** ({maps}, {family.robots[0]} to {family.robots[-1]} robots, "
                     f"{family.steps}-step episodes)")
    return "; ".join(parts)


def read_figure(path: Path, what: str, later: str):
    """(picture or None, a note on why not) of a shipped figure read from disk now: it may be replaced while the
    server runs, and a missing or unreadable file is said, while the page goes on."""
    from PIL import Image

    if not path.is_file():
        return None, f"The shipped {what} ({path.name}) is not there yet. {later}"
    try:
        with Image.open(path) as image:
            return image.convert("RGB"), ""
    except Exception as err:  # noqa: BLE001  (a half-copied or odd file)
        log.warning("%s %s could not be read: %s", what, path, err)
        return None, f"The shipped {what} ({path.name}) could not be read ({type(err).__name__}). {later}"


def shipped_picture() -> Shipped:
    """The shipped coordination figure (see read_figure) and what it shows."""
    later = "Compute a quick curve below; the full figure comes from `python -m benchmarks.coordination`."
    picture, problem = read_figure(Path(settings.COORDINATION_PNG), "coordination figure", later)
    if picture is None:
        return Shipped(shipped=None, note=problem)
    return Shipped(shipped=picture, note=f"The shipped figure: deliveries per episode against fleet size on "
                                         f"{families_text()}; every strategy on the same seeds, bands from the 10th to "
                                         f"the 90th percentile episode.")


def episodes_low(family: str) -> int:
    """The fewest episodes a point of this family can have: one per map."""
    return max(settings.FLEET_EPISODES[0], len(FAMILIES[family].layouts))


def family_controls(family, episodes) -> FamilyControls:
    """When the family changes: its robot counts (all ticked) and the episode slider's lower end."""
    try:
        family = inputs.choice(family, "map family", FAMILIES)
    except gr.Error:
        return FamilyControls()
    low = episodes_low(family)
    try:
        value = max(low, inputs.integer(episodes, "episodes", settings.FLEET_EPISODES))
    except gr.Error:
        value = low
    counts = list(FAMILIES[family].robots)
    return FamilyControls(robots=gr.CheckboxGroup(choices=counts, value=counts),
                          episodes=gr.Slider(minimum=low, value=value))


def check_inputs(family, robots, episodes, seed) -> tuple[str, tuple[int, ...], int, int]:
    """Validated (family, robot counts, episodes, seed); gr.Error names a bad one."""
    family = inputs.choice(family, "map family", FAMILIES)
    allowed = FAMILIES[family].robots
    if isinstance(robots, (int, float, str)) and not isinstance(robots, bool):
        robots = [robots]  # one count from a script
    if not isinstance(robots, (list, tuple)) or not robots:
        raise inputs.Refusal(f"robot counts must be one or more of {', '.join(map(str, allowed))} for the {family} "
                       f"family, got {inputs.shown(robots)}")
    counts = set()
    for value in robots:
        number = inputs.integer(value, "robot counts", (min(allowed), max(allowed)))
        if number not in allowed:
            raise inputs.Refusal(f"robot counts must be among {', '.join(map(str, allowed))} for the {family} family, "
                           f"got {number}")
        counts.add(number)
    episodes = inputs.integer(episodes, "episodes", settings.FLEET_EPISODES)
    try:
        check_episodes(FAMILIES[family], episodes)  # the slider's low end is FLEET_EPISODES', checked above
    except ValueError as err:
        raise inputs.Refusal(str(err)) from None
    return family, tuple(sorted(counts)), episodes, inputs.integer(seed, "seed", settings.SEED)


def curve_makers(seed: int, session) -> tuple[dict, list[str]]:
    """{curve label: function making a fresh policy} and notes on the curves left out."""
    wanted = list(CURVES)
    own = [(label, session.model(strategies.run_number(label)).meta if strategies.run_number(label) is not None
            else session.model_meta) for _, label in strategies.session_labels(session)]
    own.append((settings.UPLOADED_STRATEGY, session.upload_meta))
    for label, meta in own:  # the session's own delivery models, when one network drives every fleet size
        if meta is not None and meta["n_robots"] is None and strategies.model_task(meta) == "delivery":
            wanted.append((label, False))
    makers, notes = {}, []
    for label, shield in wanted:
        probe = strategies.resolve(label, 2, seed, session, shield=shield)
        if probe.policy is None:
            notes.append(probe.note)
            continue
        if shield and not probe.shielded:
            continue  # the shield does not apply to this model (said in the Simulation tab)
        makers[label + (settings.SHIELD_SUFFIX if shield else "")] = (
            lambda label=label, shield=shield: strategies.resolve(label, 2, seed, session, shield=shield).policy)
    return makers, list(dict.fromkeys(notes))


COLUMNS = ("robots", "strategy", "episodes", "deliveries mean", "deliveries p10", "deliveries p90", "collisions mean",
           f"vs {REFERENCE}")


def table(rows: list[dict]) -> pd.DataFrame:
    """One line per (robot count, strategy), with the ratio of its deliveries to PIBT's (columns COLUMNS)."""
    ratio = ratios(rows, reference=REFERENCE) if rows else {}
    return pd.DataFrame([{
        "robots": r["robots"], "strategy": r["policy"], "episodes": r["episodes"],
        "deliveries mean": round(r["deliveries_mean"], 2), "deliveries p10": round(r["deliveries_p10"], 1),
        "deliveries p90": round(r["deliveries_p90"], 1), "collisions mean": round(r["collisions_mean"], 1),
        f"vs {REFERENCE}": (round(ratio[(r["family"], r["robots"], r["policy"])], 2)
                            if (r["family"], r["robots"], r["policy"]) in ratio else None),
    } for r in rows], columns=list(COLUMNS))


def fleet_curve(family, robots, episodes, seed, state=None, request: gr.Request = None) -> Iterator[Curve]:
    """The 'Compute a quick fleet curve' button: the curve so far after each robot count."""
    session = get_session(state, request)
    family, counts, episodes, seed = check_inputs(family, robots, episodes, seed)
    makers, notes = curve_makers(seed, session)
    with BENCHMARKS.entered():
        yield from _curve_points(family, counts, episodes, seed, makers, notes, session)


def _curve_points(family, counts, episodes, seed, makers, notes, session) -> Iterator[Curve]:
    """The curve point by point, after each robot count."""
    title = (f"{family}: {episodes} episodes per point, seeds from {seed} (the same for every strategy); "
             f"live, so noisier than the shipped figure")
    short = f"Live: {episodes} episodes per point, seeds from {seed}"
    rows: list[dict] = []
    for done, n in enumerate(counts, start=1):
        try:
            rows += at_batch_priority(coordination_curve, makers, FAMILIES[family], episodes, seed, (n,))
        except Exception as err:  # noqa: BLE001  (said to this user; the server goes on)
            log.exception("fleet curve on %s with %d robots failed", family, n)
            raise inputs.Refusal(f"The fleet curve stopped at {n} robots: {failure(err)}") from None
        progress = f"{done} of {len(counts)} fleet sizes" + (" done." if done == len(counts) else "; computing…")
        text = "\n".join([f"**{title}.** {progress}", *(f"- {note}" for note in notes)])
        yield Curve(chart=plot_curves(rows, title=short), table=table(rows), notes=text,
                    state=session if done == 1 else gr.skip())
