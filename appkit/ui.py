"""The Gradio Blocks of the app: four tabs wired to their handlers, plus how to launch them."""
from __future__ import annotations

import os
import threading
from pathlib import Path

import gradio as gr
import pandas as pd
from starlette.middleware import Middleware

from agents.experiments.coordination import FAMILIES
from appkit import controls, inputs, settings, strategies
from appkit.server.cache import UploadRoom
from appkit.server.connections import headers_in_time
from appkit.server.headers import FramedByOwn, own_origin_only
from appkit.server.limits import SmallBodies, calm_the_queue, guard_the_queue
from appkit.server.quiet import QuietDoors
from appkit.server.session import attach_page, get_session, on_state_deleted, on_unload
from appkit.tables import ResultsTable
from appkit.tabs import arena, benchmark, docs, fleet, simulation, training, upload
from appkit.updates import outputs
from warehouse.render import legend

SYSTEM_FONTS = ["ui-sans-serif", "system-ui", "-apple-system", "Segoe UI", "Roboto", "Helvetica Neue", "Arial",
                "sans-serif"]
MONO_FONTS = ["ui-monospace", "SFMono-Regular", "Menlo", "Consolas", "Liberation Mono", "monospace"]
CSS = """
#sim-image img, #train-frame img { image-rendering: pixelated; object-fit: contain; }
#sim-counters, #train-status { min-height: 2.2em; }
#bench-floors .thumbnail-item { aspect-ratio: 2 / 1; image-rendering: pixelated; }  /* a pair of maps side by side */
.train-chart { min-height: 300px; }
.results-table th *, .results-table td * { word-break: normal !important; overflow-wrap: normal !important;
  font-size: var(--text-sm); }
.picture-key { display: flex; flex-wrap: wrap; gap: 4px 14px; font-size: var(--text-sm); color: var(--body-text-color-subdued); }
.picture-key .key { display: inline-flex; align-items: center; gap: 5px; }
.run-row { flex-wrap: nowrap !important; gap: 8px; }
/* a long strategy name ends in an ellipsis before the dropdown's arrow, not under it */
#sim-strategy input { text-overflow: ellipsis; padding-right: 1.6em; }
/* long content keeps to the screen: a wide table scrolls sideways (and says so on a phone), a formula too */
#how-it-works table { display: block; overflow-x: auto; max-width: 100%; }
#how-it-works th, #how-it-works td { min-width: 6em; }
#how-it-works .katex-display { overflow-x: auto; overflow-y: hidden; padding-bottom: 4px; }
/* a phone: the picture before the settings (Run just under it), every tab's button on the screen, charts that
   keep a readable size (they scroll sideways) */
@media (max-width: 640px) {
  .picture-first { flex-direction: column !important; }
  .picture-first > .column { display: contents !important; }  /* their blocks laid out in the order below */
  .picture-first > .column > * { order: 9; }
  .picture-first .row:has(#sim-image) { order: 1; }
  .picture-first .run-row { order: 2; }
  #sim-counters { order: 3; }
  #sim-note { order: 4; }
  .picture-first .form:has(#sim-strategy) { order: 5; }
  #sim-image, #sim-partner { height: 360px !important; }
  /* the hidden copy is what Gradio measures to decide which tabs fit */
  #tabs .tab-wrapper button { padding: 6px 6px !important; font-size: var(--text-sm) !important; }
  #intro h1 { font-size: 1.4em; margin-bottom: 0.2em; }
  #how-it-works table::before { content: "⇆ scroll sideways"; display: block; position: sticky; left: 0;
    font-size: var(--text-sm); color: var(--body-text-color-subdued); }
  .results-table::after { content: "⇆ the table scrolls sideways"; display: block; padding: 2px 8px;
    font-size: var(--text-sm); color: var(--body-text-color-subdued); }
  #bench-chart, #arena-shipped, #fleet-shipped { overflow-x: auto; }
  #bench-chart > *, #arena-shipped img { min-width: 640px; }
}
.picture-key .swatch { display: inline-block; width: 14px; height: 14px; box-sizing: border-box; font: bold 9px/14px
  monospace; text-align: center; color: rgba(0, 0, 0, 0.55); }
"""
# run on page load: a streamed image shows every frame that arrives, not only those that load before the next
STREAMED_FRAMES = (Path(__file__).parent / "streamed_frames.js").read_text()
PRESS_RUN = "Press **Run** to watch an episode."
# what the Training tab says before a run: what its defaults do, and what to watch
TRAIN_FIRST = ("Press **Start**: the coordinator that sees the map learns through the collision shield for "
               f"{settings.TRAIN_BUDGET_S} s. Watch **deliveries**: the blue line (IPPO) climbs towards the green one "
               "(the PIBT planner). Independent IPPO, one network per robot, is one click away under Architecture; "
               "it learns far slower.")
LATEX = [{"left": "$$", "right": "$$", "display": True}, {"left": "$", "right": "$", "display": False}]
INTRO = """# MARL Warehouse Coordinator
A fleet of robots in a grid warehouse learns to cooperate. **Watch** the learned coordinator (press **Run**),
**compare** it with the planner beside it, then **train your own** in a minute (**Training**)."""
SHIELD_INFO = "applies to learned strategies (the others ignore it)"
FIRST_LAYOUT = "classic"  # the map every tab shows when the page opens
LAYOUT_INFO = {  # the Layout dropdown's help, by the maps it offers (How it works says what each map is)
    "delivery": f"classic, wide, random (the map seed's) or the {settings.FULFILMENT} fulfilment centre",
    "cleaning": "the cleaning maps of Yi et al.",
    "lifelong": "POGEMA's warehouse, with POGEMA's own starts and goals",
    settings.RWARE: "RWARE's warehouses (Papoudakis et al.), by their own rules: a task fixes its robots",
}
LONG_TRIP_INFO = ("set for this floor: its first trips are long, so 100 steps end before the first delivery (PIBT "
                  "with 1,000 robots: none in 100 steps, 533 in 500)")
STEPS_INFO = {"delivery": "", "lifelong": "", settings.RWARE: "",
              "cleaning": "a cleaning episode ends sooner, when every tile is clean or the team's lives run out"}


def theme() -> gr.themes.Base:
    """The default look with system fonts only: the page loads nothing from outside the server."""
    return gr.themes.Default(font=SYSTEM_FONTS, font_mono=MONO_FONTS)


# the tab's token lives in sessionStorage: it survives a reload of the tab, and each tab has its own
TAB_KEY = "warehouse-tab"
READ_TOKEN = f"() => window.sessionStorage.getItem('{TAB_KEY}') || ''"
KEEP_TOKEN = f"(token) => {{ if (token) {{ window.sessionStorage.setItem('{TAB_KEY}', token); }} return []; }}"


def _unload(request: gr.Request):
    on_unload(request)


Attached = outputs("token state strategy tabs")  # a page's load: its tab token, session, strategies, open tab
Preview = outputs("image counters note")  # a changed world: its first picture, the last run's words cleared
MapStrategies = outputs("strategy steps state")  # a changed map: the strategies of its task, its episode length
TaskMaps = outputs("layout max_steps lr entropy_coef")  # the Training tab's changed task: its maps, episode length,
# and the learner's boxes its first map sets (FOLLOW_THE_MAP)
MapLearner = outputs("lr entropy_coef")  # the Training tab's changed map: the learner's boxes it sets
FOLLOW_THE_MAP = MapLearner._fields  # learner boxes whose default is a task's or an RWARE map's own


def _attach(token, request: gr.Request) -> Attached:
    """Page load: join this tab's Session if the tab had one before a reload (its models, its training): the token
    to keep, and the session, its strategy choices and (training again after a reload) the Training tab."""
    session, token, again = attach_page(token, request)
    if session is None:
        return Attached(token=token)
    shown = {"token": token, "state": session}
    session.map_task = settings.layout_task(FIRST_LAYOUT)  # a (re)loaded page shows its first map again
    if session.models or session.upload_path:
        shown["strategy"] = strategies.dropdown(session)
    if again and session.training is not None and session.training.active:
        shown["tabs"] = gr.Tabs(selected="training")
    return Attached(**shown)


def text_box(value="", **kwargs) -> gr.Markdown:
    """A Markdown that renders no formulas: it shows text from outside (a file's name, a model's strings), where
    Gradio's default would typeset a name like '$$\\frac{a}{b}$$.pt' (only How it works typesets its formulas)."""
    return gr.Markdown(value, latex_delimiters=[], **kwargs)


def _preview(robots, layout, map_seed, seed) -> Preview:
    """A changed world: its first picture, and the counters and note of the last run cleared (they were the old
    world's)."""
    try:
        robots = inputs.integer(robots, "robots", settings.FLEET)
        layout = inputs.choice(layout, "layout", settings.ALL_LAYOUTS)
        map_seed = inputs.integer(map_seed, "map seed", settings.SEED)
        robots = min(robots, settings.fleet_limit(settings.layout_name(layout, map_seed)))  # as the slider will be
        picture = simulation.first_frame(robots, layout, map_seed, inputs.integer(seed, "seed", settings.SEED))
    except gr.Error:
        return Preview()  # a half-typed number: keep the picture
    return Preview(image=picture, counters=PRESS_RUN, note="")


def _map_strategies(layout, strategy, state=None, request: gr.Request = None) -> MapStrategies:
    """A changed map: the Strategy list offers what plays on it (the strategy kept where it does, else the task's
    default: the shipped model of that task), a cleaning map's episode may run as long as the slider allows
    (it ends by itself), and a floor of long trips proposes a length that shows deliveries, saying why. The
    session remembers the map's task, so a later refresh of the list keeps to it."""
    try:
        layout = inputs.choice(layout, "layout", settings.ALL_LAYOUTS)
        task = settings.layout_task(layout)
    except gr.Error:
        return MapStrategies()  # the Run handler says what is wrong
    session = get_session(state, request)
    session.map_task = task
    offered = strategies.labels(session, task)
    value = strategy if isinstance(strategy, str) and strategy in offered else settings.DEFAULT_STRATEGIES[task]
    steps = _long_trip_steps(layout)
    if steps is None:
        steps = gr.Slider(value=settings.STEPS[1], info=STEPS_INFO[task]) if settings.ends_itself(task) else \
            gr.Slider(info=STEPS_INFO[task])
    return MapStrategies(strategy=strategies.dropdown(session, value=value, task=task), steps=steps,
                         state=gr.skip() if state is session else session)


def _long_trip_steps(layout) -> gr.Slider | None:
    """The episode length a floor of long trips proposes (LONG_TRIP_STEPS), saying why; None on another map."""
    if not isinstance(layout, str) or layout not in settings.LONG_TRIP_STEPS:
        return None
    return gr.Slider(value=settings.LONG_TRIP_STEPS[layout], info=LONG_TRIP_INFO)


def _bench_steps(layout):
    """The Benchmark tab's layout changed: a floor of long trips proposes its episode length there too."""
    return _long_trip_steps(layout) or gr.skip()


def _legend_html() -> str:
    """A key to the picture: what the cells, the robots and their marks mean (colours from warehouse.render)."""
    def rgb(colour) -> str:
        return "rgb({}, {}, {})".format(*(int(c) for c in colour))

    swatches = []
    for item in legend():
        colour, kind = rgb(item["colour"]), item["mark"]
        if kind == "robot":
            style = f"background:{colour}; border-radius:50%"
        elif kind == "goal":
            style = f"border:2px solid {colour}; background:transparent"
        elif kind == "line":
            style = f"height:2px; margin-bottom:4px; background:{colour}"
        elif kind == "package":
            style = f"background:{colour}; border:1px solid {rgb(item['edge'])}; width:8px; height:8px"
        else:
            style = f"background:{colour}"
        letter = item.get("letter", "")
        swatches.append(f'<span class="key"><span class="swatch" style="{style}">{letter}</span>{item["text"]}</span>')
    return f'<div class="picture-key">{"".join(swatches)}</div>'


def _shield_box(strategy):
    """The shield checkbox follows the strategy: usable for learned ones, greyed out (and ignored) otherwise."""
    try:
        learned = strategies.is_learned(strategy)
    except TypeError:  # an unhashable value from a script: the Run handler says what is wrong
        learned = False
    return gr.Checkbox(interactive=learned, info=SHIELD_INFO if learned else "not for this strategy: only learned "
                       "strategies go through the shield")


def _world_inputs(prefix: str, robots: int = 4, fleet: tuple[int, int] = settings.ROBOTS,
                  layouts: tuple[str, ...] = settings.LAYOUTS, shown: tuple[str, ...] | None = None):
    """Robots, layout (one of `layouts`; the list shows `shown` of them first, by default all) and map seed; the
    robots slider's top follows the layout (its free cells, at most fleet's)."""
    high = settings.fleet_limit(settings.layout_name(FIRST_LAYOUT, 0), fleet[1])
    robots_ = gr.Slider(fleet[0], high, value=robots, step=1, label="Robots", elem_id=f"{prefix}-robots")
    shown = layouts if shown is None else shown
    tasks = [task for task, maps in settings.TASK_LAYOUTS.items() if set(maps) & set(shown)]
    layout = gr.Dropdown(list(shown), value=FIRST_LAYOUT, label="Layout", elem_id=f"{prefix}-layout",
                         info="; ".join(LAYOUT_INFO[task] for task in tasks))
    map_seed = gr.Number(0, precision=0, minimum=settings.SEED[0], maximum=settings.SEED[1],
                         label="Map seed (random layouts)", elem_id=f"{prefix}-map-seed")

    def robots_range(layout_choice, seed, count):
        return _robots_range(layout_choice, seed, count, fleet[1], layouts)

    layout.change(robots_range, [layout, map_seed, robots_], [robots_], api_visibility="private",
                  show_progress="hidden", concurrency_limit=None, queue=False)
    return robots_, layout, map_seed


def _robots_range(layout, map_seed, robots, high: int, layouts: tuple[str, ...] = settings.LAYOUTS):
    """The robots slider for a chosen layout: up to its free cells (at most `high`), the count kept if it fits."""
    try:
        name = settings.layout_name(inputs.choice(layout, "layout", layouts),
                                    inputs.integer(map_seed, "map seed", settings.SEED))
    except gr.Error:
        return gr.skip()
    fixed = settings.rware_robots(name)
    if fixed is not None:  # an RWARE task fixes its fleet: shown, not chosen
        return gr.Slider(value=fixed, interactive=False, info=f"{name} has {fixed} robots")
    top = settings.fleet_limit(name, high)
    count = robots if isinstance(robots, (int, float)) and not isinstance(robots, bool) else settings.FLEET[0]
    return gr.Slider(maximum=top, value=min(int(count), top), interactive=True, info=None)


def _simulation_tab(state):
    # picture-first: on a phone the picture comes before the settings (CSS), and Run sits just under it
    with gr.Row(elem_classes=["picture-first"], elem_id="sim-main"):
        with gr.Column(scale=1, min_width=280):
            strategy = gr.Dropdown(strategies.choices(None), value=settings.DEFAULT_STRATEGY, label="Strategy",
                                   elem_id="sim-strategy", allow_custom_value=True,
                                   info=strategies.strategy_hint())
            with gr.Row(elem_classes=["run-row"]):
                run = gr.Button("Run", variant="primary", elem_id="sim-run", min_width=70)
                stop = gr.Button("Stop", variant="stop", elem_id="sim-stop", min_width=70)
            with gr.Row(elem_classes=["run-row"]):
                compare = gr.Button(f"Compare with {settings.COMPARE_STRATEGY_SHORT}", elem_id="sim-compare",
                                    size="md")
            shield = gr.Checkbox(False, label=settings.SHIELD_LABEL, elem_id="sim-shield", info=SHIELD_INFO,
                                 interactive=strategies.is_learned(settings.DEFAULT_STRATEGY))
            robots, layout, map_seed = _world_inputs("sim", fleet=settings.FLEET, layouts=settings.ALL_LAYOUTS)
            steps = gr.Slider(*settings.STEPS, value=100, step=10, label="Episode length (steps)", elem_id="sim-steps")
            seed = gr.Number(0, precision=0, minimum=settings.SEED[0], maximum=settings.SEED[1], label="Seed",
                             elem_id="sim-seed")
            fps = gr.Slider(*settings.FPS, value=15, step=1, label="Playback speed (frames per second)",
                            elem_id="sim-fps")
            model_file = gr.File(label=f"Upload a model (.pt, at most {settings.MAX_UPLOAD_BYTES // 2**20} MB) to "
                                 f"play as '{settings.UPLOADED_STRATEGY}'", file_types=[".pt"], type="filepath",
                                 elem_id="sim-upload", height=120)
            upload_status = text_box("", elem_id="sim-upload-status")
        with gr.Column(scale=2):
            with gr.Row(equal_height=True):
                image = gr.Image(simulation.first_frame(4, FIRST_LAYOUT, 0, 0), format="png", label="Warehouse",
                                 interactive=False, elem_id="sim-image", buttons=["fullscreen"], height=520,
                                 elem_classes=["streamed-frames"])
                # shown by "Compare": the planner on the same world and seed, step for step beside the strategy
                partner = gr.Image(None, format="png", label=settings.COMPARE_STRATEGY, interactive=False,
                                   elem_id="sim-partner", buttons=["fullscreen"], height=520, visible=False,
                                   elem_classes=["streamed-frames"])
            gr.HTML(_legend_html(), elem_id="sim-legend")
            counters = text_box(PRESS_RUN, label="Counters", elem_id="sim-counters")
            note = text_box("", label="Note", elem_id="sim-note")
    with gr.Row():  # drawn when an episode ends (warehouse.heat): does the fleet spread out, or crowd?
        heat = gr.Image(None, label="Where the robots went (visits)",
                        interactive=False, elem_id="sim-heat", height=260, buttons=["fullscreen"])
        jams = gr.Image(None, label="Where moves were refused", interactive=False,
                        elem_id="sim-jams", height=260, buttons=["fullscreen"])
    summary = _table(f"This session's last runs (newest first; at most {settings.SUMMARY_RUNS})",
                     simulation.SUMMARY_COLUMNS, "sim-summary")
    with gr.Row():
        make_gif = gr.Button("Make a GIF of the last episode", elem_id="sim-make-gif", scale=0, min_width=320)
        # shown, not only a link (the picture's download button saves the file)
        gif = gr.Image(None, type="filepath", label="Episode GIF", elem_id="sim-gif", interactive=False,
                       buttons=["download"], height=380)
    # preprocess=False: the handlers check the raw values themselves, so a bad one gets an error naming
    # its field (Gradio's own checks say "Value 40 is greater than maximum value 8." of no field)
    world = [strategy, robots, layout, map_seed, steps, seed, fps, shield, state]
    shown = simulation.Shown.wired(image=image, counters=counters, note=note, summary=summary, state=state, heat=heat,
                                   jams=jams, partner=partner, gif=gif)
    played = [button.click(handler, world, shown, api_name=name, show_progress="hidden", preprocess=False,
                           concurrency_id="simulate", trigger_mode="multiple",
                           concurrency_limit=settings.MAX_SIMULATIONS + settings.MAX_WAITING_SIMULATIONS)
              for button, handler, name in ((run, simulation.simulate, "simulate"),
                                            (compare, simulation.compare, "compare"))]
    stop.click(simulation.stop, [state], simulation.Stopped.wired(summary=summary, note=note, counters=counters),
               cancels=played, api_name="stop_simulation", show_progress="hidden", concurrency_limit=None)
    make_gif.click(simulation.make_gif, [state], [gif], api_name="make_gif", concurrency_limit=2,
                   concurrency_id="gif")
    # the page's upload says a refusal in its status line (a failed event would badge the dropdown "Error");
    # scripts call upload_model, which fails with the reason (behind a button that is never shown)
    model_file.upload(upload.upload_on_page, [model_file, state],
                      upload.UploadedOnPage.wired(status=upload_status, strategy=strategy, upload=model_file,
                                                  state=state),
                      api_visibility="private", preprocess=False, concurrency_limit=2, concurrency_id="upload",
                      show_progress="hidden")
    gr.Button(visible=False, elem_id="sim-upload-api").click(
        upload.upload_model, [model_file, state],
        upload.Uploaded.wired(status=upload_status, strategy=strategy, state=state), api_name="upload_model",
        preprocess=False, concurrency_limit=2, concurrency_id="upload")
    gr.on([layout.change, robots.release, map_seed.submit, seed.submit], _preview, [robots, layout, map_seed, seed],
          Preview.wired(image=image, counters=counters, note=note), api_visibility="private", show_progress="hidden",
          trigger_mode="always_last", concurrency_limit=None)
    strategy.change(_shield_box, [strategy], [shield], api_visibility="private", show_progress="hidden",
                    concurrency_limit=None, queue=False)
    layout.change(_map_strategies, [layout, strategy, state], MapStrategies.wired(strategy=strategy, steps=steps,
                                                                                   state=state),
                  api_visibility="private", show_progress="hidden", concurrency_limit=None)
    return strategy


def _task_maps(task, max_steps, lr, entropy) -> TaskMaps:
    """The Training tab's task changed: its Layout offers that task's maps (the first picked), and the episode
    length suits it: a cleaning episode ends by itself (on these maps, (lives + tiles) / robots <= 436 steps, so the
    longest allowed never cuts one short), a delivery episode at the declared default, an RWARE one at RWARE's
    500 steps; the learning rate and entropy bonus go to the first map's own (_followed)."""
    try:
        task = inputs.choice(task, "task", settings.TRAIN_TASKS)
    except gr.Error:
        return TaskMaps()  # the Start handler names the bad value
    from agents.learners.rware_ppo import RwareTrainConfig

    maps = settings.TASK_LAYOUTS[task]
    learner = RwareTrainConfig if task == settings.RWARE else controls.config_class()
    steps = settings.STEPS[1] if settings.ends_itself(task) else learner.max_steps
    return TaskMaps(layout=gr.Dropdown(choices=list(maps), value=maps[0], info=LAYOUT_INFO[task]),
                    **({} if max_steps == steps else {"max_steps": gr.Number(value=steps)}),
                    **_followed(task, maps[0], {"lr": lr, "entropy_coef": entropy}))


def _map_learner(task, layout, lr, entropy) -> MapLearner:
    """The Training tab's map changed: the learning rate and entropy bonus go to its own (an RWARE task's own
    settings: tiny-2ag's entropy bonus starts at 0.03)."""
    try:
        task = inputs.choice(task, "task", settings.TRAIN_TASKS)
        layout = inputs.choice(layout, "layout", settings.TASK_LAYOUTS[task])
    except gr.Error:
        return MapLearner()  # a map of another task: the task's change comes with its own maps
    return MapLearner(**_followed(task, layout, {"lr": lr, "entropy_coef": entropy}))


def _followed(task: str, layout: str, shown: dict) -> dict:
    """The learner boxes (FOLLOW_THE_MAP) that change for `layout` of `task`: a box showing another task's or map's
    default takes this one's; a value of the user's own is kept."""
    from appkit.tabs.rware_training import page_value

    declared = controls.config_class()
    changed = {}
    for name in FOLLOW_THE_MAP:
        defaults = {getattr(declared, name), *(page_value(m, name) for m in settings.RWARE_LAYOUTS)}
        own = page_value(layout, name) if task == settings.RWARE else getattr(declared, name)
        if shown[name] in defaults and shown[name] != own:
            changed[name] = gr.Number(value=own)
    return changed


def _training_tab(state, strategy):
    with gr.Row():
        with gr.Column(scale=1, min_width=280):
            with gr.Row(elem_classes=["run-row"]):  # first: beside the charts, on the first screen
                start = gr.Button("Start", variant="primary", elem_id="train-start", min_width=80)
                stop = gr.Button("Stop", variant="stop", elem_id="train-stop", min_width=80)
                download = gr.DownloadButton("Download model", interactive=False, elem_id="train-download",
                                             min_width=120)
            beside = controls.beside_the_map(training.RUN_DEFAULTS)  # the task, as TrainConfig declares it
            robots, layout, map_seed = _world_inputs("train", layouts=settings.ALL_LAYOUTS, shown=settings.LAYOUTS)
            arch = gr.Radio(list(settings.ARCHS), value=settings.TRAIN_ARCH, label="Architecture",
                            elem_id="train-arch", info="one network per robot, one shared by all, one shared "
                            "network that sees a window of the map around each robot (it drives any map and fleet), "
                            "one per robot that also sees the others, or one joint network for the team")
            solver = gr.Checkbox(False, label="Solver features (4 'this move gets closer' bits)",
                                 elem_id="train-solver")
            train_shield = gr.Checkbox(settings.TRAIN_SHIELD, label="Train through the collision shield (PIBT "
                                       "resolves the sampled moves, so the robots learn in a world without "
                                       "collisions)", elem_id="train-shield")
            with gr.Row():
                budget_kind = gr.Radio(list(settings.BUDGET_KINDS), value="seconds", label="Budget in",
                                       elem_id="train-budget-kind")
                budget = gr.Number(settings.TRAIN_BUDGET_S, minimum=1, label=f"Budget (at most "
                                   f"{settings.MAX_TRAIN_SECONDS} s or {settings.MAX_TRAIN_TIMESTEPS:,} timesteps)",
                                   elem_id="train-budget")
            with gr.Row():  # the learner settings, made from TrainConfig's declarations
                learner = controls.controls(shown_first=True, defaults=training.RUN_DEFAULTS)
            seed = gr.Number(0, precision=0, minimum=settings.SEED[0], maximum=settings.SEED[1], label="Seed",
                             elem_id="train-seed")
            with gr.Accordion("More settings (each one agents.experiments.train takes, at its default)", open=False,
                              elem_id="train-more"):
                learner.update(controls.controls(shown_first=False, defaults=training.RUN_DEFAULTS))
        with gr.Column(scale=2):
            status = text_box(TRAIN_FIRST, label="Status", elem_id="train-status")
            plots = {}
            with gr.Row():  # what to watch first: the learned line reaching the planner's
                plots["deliveries"] = _chart("deliveries")  # cleaning: the tiles cleaned
                plots["collisions"] = _chart("collisions")
            with gr.Row():  # the raw count beside the measure that tells the story (a random fleet moves little)
                plots["per_delivery"] = _chart("per_delivery")  # cleaning: the lives left
                plots["team_reward"] = _chart("team_reward")
            with gr.Row():
                with gr.Column():
                    # the label said above the picture: Gradio's label box would hide the frame's step banner
                    text_box("**The current policy acting** (every few seconds)", elem_id="train-frame-title")
                    frame = gr.Image(None, format="png", label="The current policy acting", show_label=False,
                                     interactive=False, elem_id="train-frame", height=300)
                with gr.Column():
                    with gr.Accordion("Latest update, raw metrics", open=False):
                        metrics = gr.JSON(label="Latest update", elem_id="train-metrics")
    fields = [robots, layout, map_seed, arch, solver, budget_kind, budget, learner["lr"], learner["entropy_coef"], seed,
              train_shield, state]
    learner.update(beside)
    more = {name: learner[name] for name in controls.the_others()}  # by name: a script sets only what it wants
    beside["task"].change(_task_maps, [beside["task"], learner["max_steps"], learner["lr"], learner["entropy_coef"]],
                          TaskMaps.wired(layout=layout, max_steps=learner["max_steps"], lr=learner["lr"],
                                         entropy_coef=learner["entropy_coef"]),
                          api_visibility="private", show_progress="hidden", concurrency_limit=None, queue=False)
    layout.change(_map_learner, [beside["task"], layout, learner["lr"], learner["entropy_coef"]],
                  MapLearner.wired(lr=learner["lr"], entropy_coef=learner["entropy_coef"]),
                  api_visibility="private", show_progress="hidden", concurrency_limit=None, queue=False)
    outputs = training.Shown.wired(status=status, **plots, frame=frame, metrics=metrics, strategy=strategy,
                                   download=download, state=state)
    # trigger_mode="multiple": a click while a run plays reaches the handler (Gradio's default drops it silently);
    # Run restarts the episode, Start says the session is training already
    start.click(training.train, fields, outputs, inputs_kwargs=more, api_name="train", trigger_mode="multiple",
                show_progress="hidden", concurrency_limit=settings.MAX_TRAININGS + settings.MAX_WAITING_TRAININGS,
                concurrency_id="train", preprocess=False)
    stop.click(training.stop, [state], [status], api_name="stop_training", show_progress="hidden",
               concurrency_limit=None)
    return outputs


def _chart(key: str) -> gr.LinePlot:
    """A training chart, its title said once (by its label, shown before the first points too) and no fixed
    height: a fixed one pushed the legend out of the box (only its heading showed). A cleaning run sets its own
    column and title when it starts (training.CLEANING_CHARTS)."""
    column = training.CHARTS[key]
    return gr.LinePlot(None, x="seconds", y=column, color="series", color_map=training.SERIES_COLOURS,
                       x_title="training time (s)", y_title=column, label=training.CHART_TITLES[key], color_title="line",
                       elem_id=f"train-{key.replace('_', '-')}", elem_classes=["train-chart"])


def _table(label: str, columns, elem_id: str) -> gr.Dataframe:
    """A results table that shows its column names before the first result (not Gradio's '1 | 2 | 3')."""
    # wrap: long strategy names and headers wrap in their cells, so the table fits a 1366 px screen unscrolled
    return ResultsTable(pd.DataFrame(columns=list(columns)), label=label, interactive=False, elem_id=elem_id,
                        wrap=True, elem_classes=["results-table"])


def _benchmark_tab(state):
    with gr.Row():
        with gr.Column(scale=1, min_width=280):
            robots, layout, map_seed = _world_inputs("bench", fleet=settings.FLEET)
            episodes = gr.Slider(*settings.BENCH_EPISODES, value=20, step=1, label="Episodes per strategy",
                                 elem_id="bench-episodes")
            steps = gr.Slider(*settings.STEPS, value=100, step=10, label="Episode length (steps)",
                              elem_id="bench-steps")
            seed = gr.Number(0, precision=0, minimum=settings.SEED[0], maximum=settings.SEED[1], label="Seed",
                             elem_id="bench-seed")
            run = gr.Button("Run benchmark", variant="primary", elem_id="bench-run")
        with gr.Column(scale=2):
            # no shown label: it covered the figure's own titles
            chart = gr.Plot(label="Deliveries and collisions per episode", show_label=False, elem_id="bench-chart",
                            format="png")
            notes = text_box("Every strategy plays the same episodes (same seeds).", label="Notes",
                                elem_id="bench-notes")
    table = _table("Mean and spread per strategy", benchmark.COLUMNS, "bench-table")
    # does each strategy spread its robots over the floor, or crowd one part of it? (warehouse.heat); four a
    # row, two rows in view (330 px): the eight shipped strategies, each picture wide enough for its caption
    floors = gr.Gallery(None, label="Where each strategy's robots went (left) and where their moves were refused "
                                    "(right)", columns=4, height=330, object_fit="contain", format="png",
                        elem_id="bench-floors", interactive=False)
    layout.change(_bench_steps, [layout], [steps], api_visibility="private", show_progress="hidden",
                  concurrency_limit=None, queue=False)
    run.click(benchmark.benchmark, [robots, layout, map_seed, episodes, steps, seed, state],
              benchmark.Results.wired(chart=chart, table=table, notes=notes, state=state, floors=floors),
              api_name="benchmark",
              concurrency_limit=1, concurrency_id="benchmark", preprocess=False)
    return _coordination_section(state)


def _coordination_section(state):
    """The Benchmark tab's coordination over fleet sizes: the shipped figure and a live quick curve."""
    text_box("## Coordination over fleet sizes\nDeliveries per episode as the fleet grows: where a strategy "
                "stops coordinating, its curve bends down.", elem_id="fleet-intro")
    picture = gr.Image(None, format="png", label="Shipped figure (benchmarks.coordination)", show_label=False,
                       interactive=False, elem_id="fleet-shipped", buttons=["fullscreen"])
    picture_note = text_box("", elem_id="fleet-shipped-note")
    first = next(iter(FAMILIES))
    with gr.Row():
        with gr.Column(scale=1, min_width=280):
            family = gr.Dropdown(list(FAMILIES), value=first, label="Map family", elem_id="fleet-family",
                                 info="classic, wide, or unseen: random maps no shipped model trained on")
            counts = gr.CheckboxGroup(list(FAMILIES[first].robots), value=list(FAMILIES[first].robots),
                                      label="Robot counts", elem_id="fleet-robots")
            episodes = gr.Slider(fleet.episodes_low(first), settings.FLEET_EPISODES[1], value=10, step=1,
                                 label="Episodes per point", elem_id="fleet-episodes")
            seed = gr.Number(0, precision=0, minimum=settings.SEED[0], maximum=settings.SEED[1], label="Seed",
                             elem_id="fleet-seed")
            run = gr.Button("Compute a quick fleet curve", variant="primary", elem_id="fleet-run")
        with gr.Column(scale=2):
            curve = gr.Plot(label="Deliveries per episode against robots (live)", elem_id="fleet-chart",
                            format="png")
            notes = text_box("", elem_id="fleet-notes")
    table = _table("The live curve's points", fleet.COLUMNS, "fleet-table")
    family.change(fleet.family_controls, [family, episodes],
                  fleet.FamilyControls.wired(robots=counts, episodes=episodes), api_visibility="private",
                  show_progress="hidden", concurrency_limit=None, queue=False)
    run.click(fleet.fleet_curve, [family, counts, episodes, seed, state],
              fleet.Curve.wired(chart=curve, table=table, notes=notes, state=state),
              api_name="fleet_curve", concurrency_limit=1, concurrency_id="benchmark", preprocess=False)
    return picture, picture_note


def _arena_section():
    """The Benchmark tab's arena: the shipped POGEMA warehouse figure and the note under it."""
    text_box("## The field's arena: POGEMA's lifelong warehouse", elem_id="arena-intro")
    picture = gr.Image(None, format="png", label="Shipped figure (benchmarks.pogema)", show_label=False,
                       interactive=False, elem_id="arena-shipped", buttons=["fullscreen"])
    return picture, text_box("", elem_id="arena-note")


def build_demo() -> gr.Blocks:
    """The whole app (not launched)."""
    # every streamed frame is a small PNG in Gradio's cache (so are GIFs, downloads and uploads): every
    # CACHE_SWEEP_S, files older than CACHE_MAX_AGE_S go
    with gr.Blocks(title="MARL Warehouse Coordinator",
                   delete_cache=(settings.CACHE_SWEEP_S, settings.CACHE_MAX_AGE_S)) as demo:
        state = gr.State(None, delete_callback=on_state_deleted)
        text_box(INTRO, elem_id="intro")
        tab_token = gr.Textbox("", visible=False, elem_id="tab-token")
        with gr.Tabs(elem_id="tabs") as tabs:
            with gr.Tab("Simulation", id="simulation", elem_id="tab-simulation"):
                strategy = _simulation_tab(state)
            with gr.Tab("Training", id="training", elem_id="tab-training"):
                train_outputs = _training_tab(state, strategy)
            with gr.Tab("Benchmark", id="benchmark", elem_id="tab-benchmark"):
                picture, picture_note = _benchmark_tab(state)
                arena_picture, arena_note = _arena_section()
            with gr.Tab("How it works", id="how", elem_id="tab-how"):
                gr.Markdown(docs.how_it_works_markdown(), latex_delimiters=LATEX, elem_id="how-it-works")
        demo.unload(_unload)
        # a reload finds the tab's Session again (by the token in sessionStorage) and shows its training, which
        # went on meanwhile; a new tab gets a token to keep
        demo.load(_attach, [tab_token], Attached.wired(token=tab_token, state=state, strategy=strategy, tabs=tabs),
                  js=READ_TOKEN, api_visibility="private",
                  show_progress="hidden", concurrency_limit=None, queue=False) \
            .then(None, [tab_token], None, js=KEEP_TOKEN, api_visibility="private") \
            .then(training.reattach, [state], train_outputs, api_visibility="private", show_progress="hidden",
                  concurrency_id="train-watch", concurrency_limit=settings.MAX_TRAININGS + settings.MAX_WAITING_TRAININGS)
        # the shipped coordination figure is read on every page load: it may be replaced while the server runs
        demo.load(fleet.shipped_picture, None, fleet.Shipped.wired(shipped=picture, note=picture_note),
                  api_visibility="private", show_progress="hidden", concurrency_limit=None)
        demo.load(arena.arena_picture, None, arena.Arena.wired(shipped=arena_picture, note=arena_note),
                  api_visibility="private", show_progress="hidden", concurrency_limit=None)
    # api_open=False: /gradio_api/run/<name> would run an event beside the queue, past every concurrency limit
    demo.queue(default_concurrency_limit=2, max_size=settings.MAX_QUEUE, api_open=False)
    guard_the_queue(demo, settings.MAX_QUEUED_PER_SESSION, settings.MAX_QUEUED_PER_CLIENT, settings.QUEUE_KEPT_FOR_NEW)
    calm_the_queue(demo)
    return demo


def middleware(**room) -> list[Middleware]:
    """The server's own doors: no other origin reads it, only its own pages frame it, request bodies are bounded,
    malformed streams and uploads are answered without a logged traceback, uploads are counted against the cache's
    cap (`room`: UploadRoom's arguments, by default MAX_CACHE_BYTES)."""
    return [Middleware(FramedByOwn), Middleware(SmallBodies, max_bytes=settings.MAX_REQUEST_BYTES),
            Middleware(QuietDoors), Middleware(UploadRoom, **{"max_bytes": settings.MAX_CACHE_BYTES, **room})]


def launch_kwargs(**overrides) -> dict:
    """Arguments of demo.launch: address from GRADIO_SERVER_NAME / _PORT, the theme, nothing external."""
    own_origin_only()  # for every launch: no other origin reads the app
    headers_in_time()  # and no connection holds a socket without asking (uvicorn has no header timeout)
    kwargs = dict(server_name=os.environ.get("GRADIO_SERVER_NAME", "127.0.0.1"),
                  server_port=settings.SERVER_PORT,
                  theme=theme(), css=CSS, js=STREAMED_FRAMES, footer_links=["api", "settings"], run_history=False,
                  show_error=True,
                  max_file_size=settings.MAX_UPLOAD_BYTES, state_session_capacity=settings.MAX_SESSIONS,
                  app_kwargs={"middleware": middleware()})
    kwargs.update(overrides)
    return kwargs


def warm_up_in_background() -> threading.Thread:
    """Load torch, the shipped models and the chart library after the page is being served."""
    thread = threading.Thread(target=strategies.warm_up, name="warm-up", daemon=True)
    thread.start()
    return thread
