"""The app in a real browser: Playwright drives Debian's /usr/bin/chromium against the app served in-process.

Prints (run with -s to see them) the frame rates it saw; `python -m benchmarks.browser` measures them. Waits are
generous (they end as soon as the page is ready): a loaded 2-core machine shares its cores with the browser.
"""
import os

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")  # before gradio is imported
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import json
import shutil
import time

import pytest
from conftest import copy_view_models

from agents.policies import display_name
from appkit import settings
from benchmarks.browser import (
    CHROMIUM,
    CHROMIUM_ARGS,
    VIEWPORT,
    WATCH_FRAMES,
    play_fulfilment_floor,
    play_watched,
    rate,
    set_number,
    watch_the_stream,
)


def engine_lines(colours: dict) -> list[str]:
    """The colours of a delivery or cleaning run's lines, sorted: ours, BFS's and PIBT's (an RWARE run's differ)."""
    return sorted(colours[name] for name in ("IPPO", display_name("bfs"), display_name("pibt")))


pytestmark = pytest.mark.slow  # a live server driven through Chromium

sync_api = pytest.importorskip("playwright.sync_api")
if not shutil.which(CHROMIUM):
    pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium; never `playwright install`)",
                allow_module_level=True)


@pytest.fixture(scope="module")
def app_url(tmp_path_factory, free_port):
    from appkit import settings
    from appkit.ui import build_demo, launch_kwargs, warm_up_in_background

    old_dir, old_png = settings.CHECKPOINT_DIR, settings.COORDINATION_PNG
    # only the view models: the app must cope without the 13-number models (and without the coordination figure)
    settings.CHECKPOINT_DIR = copy_view_models(tmp_path_factory.mktemp("only-view"))
    settings.COORDINATION_PNG = settings.CHECKPOINT_DIR / "no-such-figure.png"
    demo = build_demo()
    _, url, _ = demo.launch(prevent_thread_lock=True, **launch_kwargs(server_port=free_port, quiet=True))
    warm_up_in_background().join(timeout=60)  # as `python app.py` does in its first seconds of serving
    yield url.rstrip("/")
    demo.close()
    settings.CHECKPOINT_DIR, settings.COORDINATION_PNG = old_dir, old_png


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


@pytest.fixture
def page(browser, app_url):
    context = browser.new_context(viewport=VIEWPORT)
    watch_the_stream(context)
    page = context.new_page()
    page.requests = []
    page.on("request", lambda request: page.requests.append(request.url))
    page.goto(app_url)
    page.wait_for_selector("#sim-run")
    yield page
    outside = [url for url in page.requests if not url.startswith(app_url)]
    context.close()
    assert not outside, f"the page fetched from outside the app: {outside[:5]}"


def received_order(shown, received) -> list[int]:
    """Where each picture shown stands among the frames received (a ValueError: one was never received)."""
    sources = [src for _, src in received]
    return [sources.index(src) for src in shown]


def test_a_thousand_robots_on_the_fulfilment_floor_stream_every_frame(page):
    # the slider's top follows the layout: 1,000 robots on the fulfilment floor (the frame rate this reaches is a
    # figure of `python -m benchmarks.browser`, not a check: it falls with the machine's load)
    frames, received = play_fulfilment_floor(page, 1000, 60, timeout_ms=180_000)
    print("\nFIGURES " + json.dumps({"robots": 1000, "fps_received_at_30": round(rate([t for t, _ in received]), 1),
                                     "fps_shown_at_30": round(rate([t for t, _ in frames]), 1),
                                     "frames_received": len(received)}))
    assert "1,000" in page.inner_text("#sim-summary")  # thousands separated
    # step 0 and each step, each a new picture (under load, one still of the new fleet may land after the click)
    assert 61 <= len(received) <= 62 and len({src for _, src in received}) == len(received)
    assert frames  # and the page showed them


def test_run_streams_frames_into_the_image_at_the_asked_fps(page):
    frames, received, click = play_watched(page, 90, settle_ms=200, timeout_ms=120_000)
    times = [t for t, _ in frames]
    sources = [src for _, src in frames]
    latency = (times[0] - click) / 1000
    fps, fps_received = rate(times), rate([t for t, _ in received])
    print("\nFIGURES " + json.dumps({"click_to_first_frame_shown_s": round(latency, 3),
                                     "click_to_first_frame_received_s": round((received[0][0] - click) / 1000, 3),
                                     "fps_received_at_30": round(fps_received, 1), "fps_shown_at_30": round(fps, 1),
                                     "frames_received": len(received), "frames_shown": len(times)}))
    # every frame reached the page as a new picture, streamed as it was made: paced by the server, never faster
    # than asked (a burst at the end would be), and the first one long before the last (the rates and the
    # click-to-first-frame latency are figures of `python -m benchmarks.browser`: they fall with the load)
    assert len(received) == 91 and len({src for _, src in received}) == 91
    assert fps_received < 33
    assert received[0][0] < received[-1][0] - 2_000  # 90 steps at 30 fps take 3 s at the least
    # ... and the page showed them as they came, in order (a frame overtaken by the next within one animation
    # frame is never on screen; test_frames_that_load_slower... checks that none is dropped for a slow load)
    order = received_order(sources, received)
    assert order == sorted(order), order
    assert len(set(sources)) >= 30
    assert "Learned coordinator (sees the map)" in page.inner_text("#sim-summary")  # the default strategy


def test_frames_that_load_slower_than_they_arrive_are_still_shown_in_order(page):
    # every frame's picture takes 150 ms to arrive while frames come every 33-66 ms: Gradio's <img> alone, whose
    # next src cancels the load in flight, showed next to none of them; each frame fetched apart shows most, in order
    cdp = page.context.new_cdp_session(page)
    cdp.send("Network.enable")
    cdp.send("Network.emulateNetworkConditions", {"offline": False, "latency": 150, "downloadThroughput": -1,
                                                  "uploadThroughput": -1})
    frames, received, _ = play_watched(page, 60, settle_ms=1_000, timeout_ms=90_000)  # 1 s: the last lands late
    order = received_order([src for _, src in frames], received)
    print("\nFIGURES " + json.dumps({"frames_received": len(received), "frames_shown": len(order)}))
    assert len(received) == 61 and order == sorted(order) and order[-1] == 60  # the last frame stays on screen
    # 34-56 of 61 at load 0.3-2.5, 30 at load 5, fewer beside three busy processes (the browser starved of animation
    # frames); 1 without streamed_frames.js, which is what this bound tells apart (the rate is benchmarks.browser's)
    assert len(order) >= 5


def test_the_shield_box_follows_the_strategy_and_ends_collisions(page):
    shield = page.locator("#sim-shield input[type=checkbox]")
    assert page.input_value("#sim-strategy input") == "Learned coordinator (sees the map)" and shield.is_enabled()
    page.click("#sim-strategy input")
    page.locator("ul[role=listbox] li", has_text="PIBT planner").click()
    page.wait_for_function("document.querySelector('#sim-shield input[type=checkbox]').disabled", timeout=15_000)
    page.click("#sim-strategy input")
    page.locator("ul[role=listbox] li", has_text="Learned coordinator").click()
    page.wait_for_function("!document.querySelector('#sim-shield input[type=checkbox]').disabled", timeout=15_000)
    shield.check()
    set_number(page, "sim-robots", 16)
    set_number(page, "sim-fps", 30)
    set_number(page, "sim-steps", 30)
    page.click("#sim-run")
    page.wait_for_function("document.querySelector('#sim-summary').innerText.includes('30 / 30')", timeout=60_000)
    summary = page.inner_text("#sim-summary")
    assert "+ shield" in summary and "Collision shield on" in page.inner_text("#sim-note")


def test_benchmark_tab_says_the_figure_is_missing_and_draws_a_live_curve(page):
    page.click("#tab-benchmark-button")
    page.wait_for_function("document.querySelector('#fleet-shipped-note').innerText.includes('not there yet')",
                           timeout=30_000)
    set_number(page, "fleet-episodes", 2)
    page.click("#fleet-run")
    page.wait_for_function("document.querySelector('#fleet-notes').innerText.includes('fleet sizes done')",
                           timeout=120_000)
    assert page.locator("#fleet-chart img").count() == 1
    assert "PIBT planner" in page.inner_text("#fleet-table")
    # the arena's shipped figure (POGEMA's warehouse) is there, with what it shows
    page.wait_for_function("(document.querySelector('#arena-shipped img') || {}).naturalWidth > 100", timeout=30_000)
    assert "Follower" in page.inner_text("#arena-note")


def test_empty_tables_show_their_columns_and_the_benchmark_chart_its_own_title(page):
    assert page.inner_text("#sim-summary thead").split()[:3] == ["run", "strategy", "robots"]  # not "1 2 3"
    page.click("#tab-benchmark-button")
    assert "deliveries mean" in page.inner_text("#bench-table thead")
    assert page.inner_text("#fleet-table thead").split()[:2] == ["robots", "strategy"]
    set_number(page, "bench-episodes", 1)
    set_number(page, "bench-steps", 10)
    page.click("#bench-run")
    page.wait_for_selector("#bench-chart img", timeout=120_000)
    # no label over the figure (it covered the left panel's title); the figure has its title and legend
    assert not page.locator("#bench-chart label").first.is_visible()
    assert "PIBT planner" in page.inner_text("#bench-table")


def test_the_gif_of_the_last_episode_is_shown_on_the_page(page):
    set_number(page, "sim-fps", 30)
    set_number(page, "sim-steps", 20)
    page.click("#sim-run")
    page.wait_for_function("document.querySelector('#sim-summary').innerText.includes('20 / 20')", timeout=60_000)
    page.click("#sim-make-gif")
    page.wait_for_function("(document.querySelector('#sim-gif img') || {}).src && "
                           "document.querySelector('#sim-gif img').src.includes('.gif')", timeout=60_000)
    # the picture itself, loaded and drawn, not a link to a file
    page.wait_for_function("document.querySelector('#sim-gif img').naturalWidth > 100", timeout=30_000)


def test_stop_halts_the_stream(page):
    set_number(page, "sim-fps", 10)
    page.evaluate(WATCH_FRAMES)
    page.click("#sim-run")
    page.wait_for_function("window.__frames.length >= 3", timeout=30_000)
    page.click("#sim-stop")
    page.wait_for_function("document.querySelector('#sim-note').innerText.includes('Stopped at step')", timeout=15_000)
    count = page.evaluate("window.__frames.length")
    page.wait_for_timeout(1000)
    # at 10 fps another second would add 10; a frame or two sent before the Stop may still land on a busy machine
    assert page.evaluate("window.__frames.length") <= count + 3


LINE_POINTS = """(id) => {
    const paths = Array.from(document.querySelectorAll(`#${id} g.mark-line path`));
    return paths.map((p) => (p.getAttribute('d') || '').split('L').length - ((p.getAttribute('d') || '') ? 0 : 1));
}"""


LINE_COLOURS = """(id) => Array.from(document.querySelectorAll(`#${id} g.mark-line path`))
    .map((p) => p.getAttribute('stroke'))"""


CHART_TEXT = """(id) => {
    const root = document.querySelector(`#${id}`), box = root.getBoundingClientRect();
    const legend = Array.from(root.querySelectorAll('g.role-legend text'));
    return {titles: (root.textContent.match(/Deliveries per episode/g) || []).length,
            legend: legend.map((t) => t.textContent),
            legend_inside: legend.every((t) => { const b = t.getBoundingClientRect();
                return b.height > 0 && b.top >= box.top && b.bottom <= box.bottom; })};
}"""


def test_training_draws_points_on_the_charts_and_offers_the_model(page):
    from appkit.tabs.training import SERIES_COLOURS

    page.click("#tab-training-button")
    page.wait_for_selector("#train-collisions svg", state="visible")
    assert sum(page.evaluate(LINE_POINTS, "train-collisions")) == 0  # empty before Start
    # a budget in timesteps: the same updates (25) whatever the load (a budget in seconds gives fewer on a busy one)
    page.check("#train-budget-kind input[value='timesteps']")
    set_number(page, "train-budget", 20_000)
    page.click("#train-start")
    page.wait_for_function(f"({LINE_POINTS})('train-collisions').reduce((a, b) => a + b, 0) >= 3", timeout=90_000)
    page.wait_for_function("document.querySelector('#train-status').innerText.startsWith('Done')", timeout=90_000)
    # drawn in their colours (a line without a stroke has points but shows nothing)
    assert page.evaluate(LINE_COLOURS, "train-collisions") == [SERIES_COLOURS["IPPO"]]
    assert sorted(page.evaluate(LINE_COLOURS, "train-deliveries")) == engine_lines(SERIES_COLOURS)  # + bfs, pibt
    # each chart says its title once, and its legend names every line inside the chart's box (not cut off)
    chart = page.evaluate(CHART_TEXT, "train-deliveries")
    assert chart["titles"] == 1
    assert sorted(chart["legend"]) == ["BFS solver", "IPPO", "PIBT planner", "line"] and chart["legend_inside"]
    assert "Collisions per delivery" in page.inner_text("#train-per-delivery")  # beside the raw count
    assert page.is_enabled("#train-download")
    # the model is now a strategy of the Simulation tab
    page.click("#tab-simulation-button")
    page.click("#sim-strategy input")
    assert page.locator("ul[role=listbox] li", has_text="IPPO (this session)").count() == 1


def test_closing_the_tab_stops_its_training(browser, app_url, monkeypatch):
    from appkit import settings
    from appkit.tabs import training

    monkeypatch.setattr(settings, "RELOAD_GRACE_S", 2.0)  # the time a page has to come back (30 s served)
    context = browser.new_context()
    page = context.new_page()
    page.goto(app_url)
    page.click("#tab-training-button")
    set_number(page, "train-budget", 120)
    page.click("#train-start")
    page.wait_for_function("document.querySelector('#train-status').innerText.startsWith('Training')", timeout=90_000)
    assert training.SLOTS.running == 1
    context.close()
    deadline = time.time() + 60  # generous: the update in flight ends first, on a loaded machine
    while training.SLOTS.running and time.time() < deadline:
        time.sleep(0.1)
    assert training.SLOTS.running == 0  # the run ended with the tab (after the grace time), well before its 120 s


UPDATE = r"""() => { const m = document.querySelector('#train-status').innerText.match(/update (\d+)/);
    return m ? Number(m[1]) : 0; }"""


def test_reloading_during_a_training_reattaches_to_the_run(page):
    from appkit.tabs import training

    page.click("#tab-training-button")
    set_number(page, "train-budget", 120)
    page.click("#train-start")
    page.wait_for_function(f"({LINE_POINTS})('train-collisions').reduce((a, b) => a + b, 0) >= 3", timeout=90_000)
    run_text = page.inner_text("#train-status").split(" · ")[0]  # "Training run N"
    before = page.evaluate(UPDATE)
    page.reload()
    # the reloaded page opens on the Training tab (so the Simulation tab's buttons stay hidden: wait for the
    # Training tab's status, not for #sim-run to show), showing the same run, which went on meanwhile
    page.wait_for_function(f"document.querySelector('#train-status') && "
                           f"document.querySelector('#train-status').innerText.startsWith('{run_text} ')",
                           timeout=60_000)
    page.wait_for_function(f"({UPDATE})() > {before} + 2", timeout=60_000)  # and streams on
    page.wait_for_function(f"({LINE_POINTS})('train-collisions').reduce((a, b) => a + b, 0) >= {before}",
                           timeout=30_000)  # the charts came back with the points from before the reload
    assert training.SLOTS.running == 1
    page.click("#train-stop")
    page.wait_for_function("document.querySelector('#train-status').innerText.startsWith('Stopped by you')",
                           timeout=60_000)
    assert page.is_enabled("#train-download") and training.SLOTS.running == 0


def test_run_while_playing_restarts_and_start_while_training_says_so(page):
    set_number(page, "sim-fps", 5)
    page.evaluate(WATCH_FRAMES)
    page.click("#sim-run")
    page.wait_for_function("window.__frames.length >= 3", timeout=30_000)
    page.click("#sim-run")  # while the first episode plays
    page.wait_for_function("document.querySelector('#sim-note').innerText.includes('stopped at step')"
                           " && document.querySelector('#sim-note').innerText.includes('for this one')", timeout=30_000)
    page.click("#sim-stop")
    page.wait_for_function("document.querySelector('#sim-note').innerText.includes('Stopped at step')", timeout=15_000)
    page.click("#tab-training-button")
    set_number(page, "train-budget", 60)
    page.click("#train-start")
    page.wait_for_function("document.querySelector('#train-status').innerText.startsWith('Training run')",
                           timeout=90_000)
    run_text = page.inner_text("#train-status").split(" · ")[0]
    page.click("#train-start")  # while it trains
    page.wait_for_selector(".toast-body:has-text('already training')", timeout=30_000)
    page.wait_for_timeout(1500)
    assert page.inner_text("#train-status").startswith(run_text + " · ")  # the same run goes on, shown as before
    page.click("#train-stop")
    page.wait_for_function("document.querySelector('#train-status').innerText.startsWith('Stopped by you')",
                           timeout=60_000)


def test_a_refused_upload_leaves_the_strategy_dropdown_usable(page, tmp_path):
    from conftest import tiny_checkpoint

    errors = []
    page.on("pageerror", lambda error: errors.append(str(error)))  # e.g. "IndexError: pop from empty list"
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"hello, not a model")
    page.set_input_files("#sim-upload input[type=file]", str(junk))
    page.wait_for_function("document.querySelector('#sim-upload-status').innerText.includes('Not loaded')",
                           timeout=60_000)
    status = page.inner_text("#sim-upload-status")
    assert "junk.pt: not a readable torch checkpoint" in status and "nothing changed" in status
    page.wait_for_timeout(500)
    assert page.locator(".toast-body").count() == 1  # one toast, a warning
    assert page.locator("#sim-strategy .error").count() == 0 and "Error" not in page.inner_text("#sim-strategy")
    page.click("#sim-strategy input")  # the dropdown still works
    page.locator("ul[role=listbox] li", has_text="PIBT planner").click()
    assert page.input_value("#sim-strategy input") == "PIBT planner"
    # the upload box is empty again, so a good file can follow (and becomes the strategy)
    page.set_input_files("#sim-upload input[type=file]", str(tiny_checkpoint(tmp_path / "good.pt")))
    page.wait_for_function("document.querySelector('#sim-upload-status').innerText.startsWith('Uploaded')",
                           timeout=60_000)
    assert page.input_value("#sim-strategy input") == "IPPO (uploaded)"
    assert not errors, errors


def test_how_it_works_renders_its_formulas_locally(page):
    page.click("#tab-how-button")
    page.wait_for_selector("#how-it-works .katex", timeout=30_000)
    text = page.inner_text("#how-it-works")
    assert "collision" in text and "13 numbers" in text


def test_a_cleaning_map_offers_its_strategies_and_pibt_cleans_it(page):
    page.click("#sim-layout input")
    page.locator("ul[role=listbox] li", has_text="paper12").click()
    # the Strategy list follows the map: the shipped cleaner first (this server has none: said at Run), no view model
    page.wait_for_function("document.querySelector('#sim-strategy input').value === 'Learned cleaner (IPPO)'",
                           timeout=30_000)
    page.click("#sim-strategy input")
    offered = page.locator("ul[role=listbox] li").all_inner_texts()
    assert "PIBT planner" in offered and not any("Learned coordinator" in text for text in offered)
    page.locator("ul[role=listbox] li", has_text="PIBT planner").click()
    set_number(page, "sim-fps", 30)
    page.click("#sim-run")
    page.wait_for_function("document.querySelector('#sim-note').innerText.includes('The map is clean')",
                           timeout=90_000)
    assert "tiles cleaned 72 / 72" in page.inner_text("#sim-counters")
    assert "lives left" in page.inner_text("#sim-counters") and "map cleaned" in page.inner_text("#sim-summary")


def test_the_arena_map_offers_its_planners_and_plays_pogemas_warehouse(page):
    page.click("#sim-layout input")
    page.locator("ul[role=listbox] li", has_text="pogema-warehouse").click()
    # the Strategy list follows the map: the learned guide first, the planners beside it, no model of another task
    page.wait_for_function(f"document.querySelector('#sim-strategy input').value === '{settings.GUIDE_STRATEGY}'",
                           timeout=30_000)
    page.click("#sim-strategy input")
    offered = [text.removeprefix("✓").strip() for text in page.locator("ul[role=listbox] li").all_inner_texts()]
    assert {settings.FLOW_STRATEGY, settings.WINDOWED_STRATEGY} <= set(offered)
    assert [text for text in offered if "Learned" in text] == [settings.GUIDE_STRATEGY]  # (ticked: the one chosen)
    page.keyboard.press("Escape")
    set_number(page, "sim-robots", 64)
    set_number(page, "sim-steps", 20)
    set_number(page, "sim-fps", 30)
    page.click("#sim-run")
    page.wait_for_function("document.querySelector('#sim-summary').innerText.includes('20 / 20')", timeout=90_000)
    assert "PIBT resolves them" in page.inner_text("#sim-note")  # the guide played, behind the shield
    assert "**collisions** 0" in page.inner_text("#sim-counters") or "collisions 0" in page.inner_text("#sim-counters")


def test_training_on_cleaning_charts_tiles_cleaned_and_lives_left(page):
    from appkit.tabs.training import CLEANING_CHART_TITLES, SERIES_COLOURS

    page.click("#tab-training-button")
    page.click("#train-task input")
    page.locator("ul[role=listbox] li", has_text="cleaning").click()
    page.wait_for_function("document.querySelector('#train-layout input').value === 'paper12'", timeout=30_000)
    page.check("#train-arch input[value='independent IPPO']")  # not the tab's default: the quickest to train
    page.check("#train-budget-kind input[value='timesteps']")  # updates, not seconds: as many on a busy machine
    set_number(page, "train-budget", 20_000)
    page.click("#train-start")
    page.wait_for_function("document.querySelector('#train-status').innerText.startsWith('Done')", timeout=120_000)
    page.wait_for_function(f"({LINE_POINTS})('train-deliveries').reduce((a, b) => a + b, 0) >= 3", timeout=30_000)
    assert "Tiles cleaned per episode" in page.inner_text("#train-deliveries")
    assert CLEANING_CHART_TITLES["per_delivery"].split(" (")[0] in page.inner_text("#train-per-delivery")
    for chart in ("train-deliveries", "train-per-delivery", "train-team-reward"):  # each against bfs and pibt
        assert sorted(page.evaluate(LINE_COLOURS, chart)) == engine_lines(SERIES_COLOURS), chart
    assert "tiles cleaned" in page.inner_text("#train-status")


def test_an_rware_map_plays_its_own_fleet_with_the_rotation_aware_planner(page):
    page.click("#sim-layout input")
    page.locator("ul[role=listbox] li", has_text="rware-tiny-2ag-v2").click()
    # the Strategy list follows the map: RWARE's planner first; the Robots slider shows the task's fleet, fixed
    page.wait_for_function(f"document.querySelector('#sim-strategy input').value === '{settings.PIBT_STRATEGY}'",
                           timeout=30_000)
    page.wait_for_function("document.querySelector('#sim-robots input[type=number]').disabled", timeout=30_000)
    assert page.input_value("#sim-robots input[type=number]") == "2"
    page.click("#sim-strategy input")
    offered = [text.removeprefix("✓").strip() for text in page.locator("ul[role=listbox] li").all_inner_texts()]
    assert offered == ["Random", settings.PIBT_STRATEGY, settings.RWARE_MODEL_STRATEGY]
    page.keyboard.press("Escape")
    first = page.get_attribute("#sim-image img", "src")
    set_number(page, "sim-steps", 40)
    set_number(page, "sim-fps", 30)
    page.click("#sim-run")
    page.wait_for_function("document.querySelector('#sim-summary').innerText.includes('40 / 40')", timeout=90_000)
    assert "an RWARE task fixes its fleet" in page.inner_text("#sim-note")
    assert "step 40 / 40" in page.inner_text("#sim-counters").replace("*", "")
    assert page.get_attribute("#sim-image img", "src") != first  # the picture moved on


def test_training_on_an_rware_map_charts_mappo_against_pibt_and_the_paper(page):
    from appkit.tabs.training import SERIES_COLOURS

    page.click("#tab-training-button")
    page.click("#train-task input")
    page.locator("ul[role=listbox] li", has_text="rware").click()
    page.wait_for_function("document.querySelector('#train-layout input').value === 'rware-tiny-2ag-v2'",
                           timeout=30_000)
    assert page.input_value("#train-lr input") == "0.0005"  # (the episode length went to 500: the paper's line below)
    # the entropy box follows the map: tiny-2ag's own start (its schedule falls from there), tiny-4ag's the default
    entropy_is = "document.querySelector('#train-entropy-coef input').value === '{}'"
    page.wait_for_function(entropy_is.format("0.03"), timeout=30_000)
    for layout, entropy in (("rware-tiny-4ag-v2", "0.01"), ("rware-tiny-2ag-v2", "0.03")):
        page.click("#train-layout input")
        page.locator("ul[role=listbox] li", has_text=layout).click()
        page.wait_for_function(entropy_is.format(entropy), timeout=30_000)
    page.check("#train-budget-kind input[value='timesteps']")
    set_number(page, "train-budget", 98_304)  # three sets of 64 episodes of 500 steps: three points
    page.click("#train-start")
    page.wait_for_function("document.querySelector('#train-status').innerText.startsWith('Done')", timeout=120_000)
    page.wait_for_function(f"({LINE_POINTS})('train-deliveries').reduce((a, b) => a + b, 0) >= 3", timeout=30_000)
    lines = {SERIES_COLOURS[name] for name in ("IPPO", settings.PIBT_STRATEGY, settings.PUBLISHED_SERIES)}
    assert set(page.evaluate(LINE_COLOURS, "train-deliveries")) == lines
    assert "published best 21.16" in page.inner_text("#train-status")
