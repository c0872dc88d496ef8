"""Frame-rate figures in a real browser: Chromium (Debian's, driven by Playwright) watches the live app stream an
episode at 30 fps asked, and prints frames received and shown per second and click-to-first-frame.

    python -m benchmarks.browser                    # classic (90 steps) and the 1,000-robot floor (60), 3 rounds
    python -m benchmarks.browser --rounds 5 --json out.json

These are figures, not checks: on a loaded 2-core machine the browser and the server share the cores, and the
rates fall with the load (tests/test_browser.py checks the behaviour, that every frame arrives, paced and in
order). The page helpers below are shared with that test, so both watch frames the same way.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time
from collections import Counter

from benchmarks.server import WARM_UP_S, Server, load_average

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--no-first-run"]
VIEWPORT = {"width": 1280, "height": 900}

SENT_FRAMES = """() => {
    // every picture the server streamed to the page, in order, with the event that sent it: read from a copy of
    // Gradio's event stream, since Gradio's <img> may skip a frame when a newer one lands before it has drawn the
    // last (a busy page)
    window.__sent = [];
    const seen = new Set();
    const fetched = window.fetch;
    const picture = /https?:[^"\\s]+?[.]png/g;  // the frames are PNGs (the pictures an episode ends with are WebP)
    window.fetch = async (...args) => {
        const response = await fetched(...args);
        const url = String((args[0] && args[0].url) || args[0]);
        if (!url.includes('/queue/data') || !response.body) return response;
        const [theirs, ours] = response.body.tee();
        (async () => {
            const reader = ours.getReader(), text = new TextDecoder();
            let held = '';
            for (;;) {
                const {done, value} = await reader.read();
                if (done) break;
                held += text.decode(value, {stream: true});
                const events = held.split('\\n\\n');
                held = events.pop();
                for (const event of events) {
                    if (!event.includes('process_generating') && !event.includes('process_completed')) continue;
                    const now = performance.now();
                    const from = (event.match(/"event_id":"([^"]+)"/) || [])[1];
                    for (const src of event.match(picture) || []) {  // a message may name a frame again
                        if (!seen.has(src)) { seen.add(src); window.__sent.push([now, src, from]); }
                    }
                }
            }
        })().catch(() => {});
        return new Response(theirs, {status: response.status, statusText: response.statusText,
                                     headers: response.headers});
    };
}"""

WATCH_FRAMES = """() => {
    // frames the page showed (on each animation frame, the picture of the <img> on screen, if it changed): what a
    // person watching sees, whichever <img> shows it
    const root = document.querySelector('#sim-image');
    window.__frames = [];
    const watch = () => {
        const img = [...root.querySelectorAll('img')].find((i) => i.checkVisibility() && i.complete && i.naturalWidth);
        const last = window.__frames[window.__frames.length - 1];
        if (img && (!last || last[1] !== img.currentSrc)) window.__frames.push([performance.now(), img.currentSrc]);
        requestAnimationFrame(watch);
    };
    requestAnimationFrame(watch);
    document.querySelector('#sim-run').addEventListener('click', () => { window.__click = performance.now(); }, true);
}"""


SETTLED = """() => {
    // true once the picture has not changed for 1.5 s: the stills the settings asked for have landed
    const img = document.querySelector('#sim-image img');
    const src = img ? img.src : '';
    if (window.__lastSrc !== src) { window.__lastSrc = src; window.__lastChange = performance.now(); }
    return performance.now() - window.__lastChange > 1500;
}"""


def watch_the_stream(context) -> None:
    """Every page of `context` keeps the frames the server streams to it (window.__sent) from its first request."""
    context.add_init_script(script=f"({SENT_FRAMES})()")


def set_number(page, elem_id: str, value) -> None:
    """Type into the number box of a Slider or Number and leave it, as a person would."""
    box = page.locator(f"#{elem_id} input[type=number]")
    box.fill(str(value))
    box.press("Tab")


def rate(times) -> float:
    """Frames a second over a list of millisecond timestamps."""
    return (len(times) - 1) / ((times[-1] - times[0]) / 1000)


def play_watched(page, steps: int, settle_ms: int, timeout_ms: int) -> tuple[list, list, float]:
    """Run a classic episode (seed 7) at 30 fps asked, watching frames: (frames shown, frames received, click time).

    Seed 7 is a world unlike the still shown on load, so frame 0 is a new picture; the still is left out."""
    set_number(page, "sim-fps", 30)
    set_number(page, "sim-steps", steps)
    page.fill("#sim-seed input", "7")
    page.press("#sim-seed input", "Tab")
    page.evaluate(WATCH_FRAMES)
    first_src = page.get_attribute("#sim-image img", "src")
    page.click("#sim-run")
    wait_for_summary(page, f"{steps} / {steps}", timeout_ms)
    page.wait_for_timeout(settle_ms)  # the last frame's picture may land just after the summary
    frames, sent, click = page.evaluate("[window.__frames, window.__sent, window.__click]")
    received = the_runs(sent, click)
    return [(t, src) for t, src in shown_since(frames, received) if src != first_src], received, click


def the_runs(sent: list, click: float) -> list:
    """The pictures (time, address) the run clicked at `click` streamed: those of the event that sent the most
    after the click. Another event of the page (a still asked before the click) may complete after it."""
    after = [(t, src, event) for t, src, event in sent if t > click]
    if not after:
        return []
    run = Counter(event for _, _, event in after).most_common(1)[0][0]
    return [(t, src) for t, src, event in after if event == run]


def shown_since(frames: list, received: list) -> list:
    """The frames shown from the arrival of the run's first picture on (a still that landed before it is not
    the run's)."""
    return [(t, src) for t, src in frames if received and t >= received[0][0]]


def play_fulfilment_floor(page, robots: int, steps: int, timeout_ms: int) -> tuple[list, list]:
    """Run `robots` on the fulfilment floor at 30 fps asked, watching frames: (frames shown, frames received).

    Only frames after the click count: the still redrawn for the new layout and robot count may land later."""
    before = page.input_value("#sim-steps input[type=number]")
    page.click("#sim-layout input")
    page.locator("ul[role=listbox] li", has_text="fulfilment").click()
    page.wait_for_function("document.querySelector('#sim-robots input[type=range]').max === '1000'", timeout=10_000)
    # the floor proposes its own episode length (its first trips are long): set ours once that landed
    page.wait_for_function(f"document.querySelector('#sim-steps input[type=number]').value !== '{before}'",
                           timeout=30_000)
    set_number(page, "sim-robots", robots)
    set_number(page, "sim-fps", 30)
    set_number(page, "sim-steps", steps)
    page.wait_for_function(SETTLED, polling=100, timeout=60_000)  # the stills of the new map and fleet landed
    page.evaluate(WATCH_FRAMES)
    page.click("#sim-run")
    wait_for_summary(page, f"{steps} / {steps}", timeout_ms)
    page.wait_for_timeout(300)
    frames, sent, click = page.evaluate("[window.__frames, window.__sent, window.__click]")
    received = the_runs(sent, click)
    return shown_since(frames, received), received


def wait_for_summary(page, text: str, timeout_ms: int) -> None:
    page.wait_for_function(f"document.querySelector('#sim-summary').innerText.includes('{text}')",
                           timeout=timeout_ms)


def measure_round(browser, url: str) -> dict:
    """One round of both scenarios, each in a fresh page."""
    figures = {}
    for scenario in ("classic", "fulfilment"):
        context = browser.new_context(viewport=VIEWPORT)
        watch_the_stream(context)
        page = context.new_page()
        page.goto(url)
        page.wait_for_selector("#sim-run")
        if scenario == "classic":
            frames, received, click = play_watched(page, 90, settle_ms=200, timeout_ms=120_000)
            figures["classic_click_to_first_frame_s"] = (frames[0][0] - click) / 1000
        else:
            frames, received = play_fulfilment_floor(page, 1000, 60, timeout_ms=240_000)
        figures[f"{scenario}_fps_received"] = rate([t for t, _ in received])
        figures[f"{scenario}_fps_shown"] = rate([t for t, _ in frames])
        context.close()
    return figures


def main(argv=None) -> None:
    from playwright.sync_api import sync_playwright

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3, help="rounds of both scenarios; medians are reported")
    parser.add_argument("--json", help="also write the rounds and medians to this file")
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error(f"--rounds must be 1 or more, got {args.rounds}")
    rounds = []
    with Server() as server, sync_playwright() as playwright:
        time.sleep(WARM_UP_S)
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        for index in range(args.rounds):
            rounds.append(measure_round(browser, server.url))
            print(f"round {index + 1}: " + json.dumps({k: round(v, 2) for k, v in rounds[-1].items()}) +
                  f"  ({load_average()})", flush=True)
        browser.close()
    medians = {key: round(statistics.median(r[key] for r in rounds), 2) for key in rounds[0]}
    print(f"median of {args.rounds}: {json.dumps(medians)}  ({load_average()})")
    if args.json:
        with open(args.json, "w") as out:
            json.dump({"rounds": rounds, "medians": medians}, out, indent=1)


if __name__ == "__main__":
    main()
