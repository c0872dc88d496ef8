"""The first screen, as a visitor sees it: screenshots of every tab at a laptop's 1366x768 and a phone's 390x844
(Chromium, Debian's, driven by Playwright), and where the things a visitor looks for sit on the page.

    python -m benchmarks.screens --out screens/            # PNGs, and one line per screen and element
    python -m benchmarks.screens --out screens/ --json     # the same as one JSON object
    python -m benchmarks.screens --out screens/ --hero assets/screenshot.png   # and the README's picture

For each screen it prints the top and bottom (in CSS pixels, from the page's top) of the picture, the strategy
box and Run (Simulation), Start and the charts (Training), and whether each lies on the first screen (bottom above
the viewport's height), whether every tab's button is visible without an overflow menu, and how far pressing Run
moved the picture. These are facts of the layout measured, not checks: tests/test_browser.py checks the
behaviour.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from benchmarks.browser import CHROMIUM, CHROMIUM_ARGS
from benchmarks.server import WARM_UP_S, Server, load_average

SCREENS = {"desktop": {"width": 1366, "height": 768}, "phone": {"width": 390, "height": 844}}
TABS = {"simulation": ("#sim-image", "#sim-strategy", "#sim-run"),
        "training": ("#train-start", "#train-deliveries", "#train-status"),
        "benchmark": ("#bench-run", "#arena-shipped"),
        "how": ("#how-it-works",)}
TAB_BUTTONS = ("Simulation", "Training", "Benchmark", "How it works")

PLACE = """(selector) => {
    const el = document.querySelector(selector);
    if (!el) return null;
    const box = el.getBoundingClientRect();
    return {top: Math.round(box.top + window.scrollY), bottom: Math.round(box.bottom + window.scrollY),
            height: Math.round(box.height)};
}"""
TABS_SHOWN = """(names) => names.map(name => {
    const button = [...document.querySelectorAll('#tabs button[role="tab"]')].find(b => b.innerText.trim() === name);
    if (!button) return [name, false];
    const box = button.getBoundingClientRect();
    return [name, box.width > 0 && box.height > 0 && getComputedStyle(button).visibility !== 'hidden'];
})"""


def open_tab(page, name: str) -> None:
    """Click the tab's button (its own, or the overflow menu's entry a narrow screen hides it behind)."""
    label = TAB_BUTTONS[list(TABS).index(name)]
    button = page.locator('#tabs button[role="tab"]', has_text=label)
    if button.count() and button.first.is_visible():
        button.first.click()
    else:  # Gradio folds the tabs that do not fit into a menu
        page.locator("#tabs .overflow-menu button, #tabs button.overflow-dropdown").first.click()
        page.get_by_role("button", name=label).last.click()
    page.wait_for_timeout(800)


def measure_screen(browser, url: str, screen: str, out: Path) -> dict:
    """Screenshots (first screen and whole page) of each tab on `screen`, and where its elements are."""
    viewport = SCREENS[screen]
    page = browser.new_page(viewport=viewport)
    page.goto(url)
    page.wait_for_selector("#sim-image img", state="attached", timeout=60_000)
    page.wait_for_timeout(1500)
    result = {"viewport": viewport, "tabs_without_menu": dict(page.evaluate(TABS_SHOWN, list(TAB_BUTTONS))),
              "tabs": {}}
    for tab, selectors in TABS.items():
        if tab != "simulation":
            open_tab(page, tab)
        page.evaluate("window.scrollTo(0, 0)")
        page.screenshot(path=str(out / f"{screen}-{tab}.png"))
        page.screenshot(path=str(out / f"{screen}-{tab}-page.png"), full_page=True)
        places = {}
        for selector in selectors:
            place = page.evaluate(PLACE, selector)
            if place:
                place["on_first_screen"] = place["bottom"] <= viewport["height"]
            places[selector] = place
        places["page_height"] = page.evaluate("document.documentElement.scrollHeight")
        if tab == "simulation":  # pressing Run must move nothing: where the picture is a second after the click
            page.click("#sim-run")
            page.wait_for_timeout(1500)
            after = page.evaluate(PLACE, "#sim-image")
            places["picture_moved_by_run_px"] = abs(after["top"] - places["#sim-image"]["top"])
            page.click("#sim-stop")
        result["tabs"][tab] = places
    page.close()
    return result


def hero(browser, url: str, path: Path) -> None:
    """The README's picture: the laptop's first screen after Compare played 60 steps of the default strategy."""
    page = browser.new_page(viewport=SCREENS["desktop"])
    page.goto(url)
    page.wait_for_selector("#sim-image img", state="attached", timeout=60_000)
    page.locator("#sim-steps input[type=number]").fill("60")
    page.press("#sim-steps input[type=number]", "Tab")
    page.click("#sim-compare")
    page.wait_for_function("document.querySelector('#sim-summary').innerText.includes('60 / 60')", timeout=120_000)
    page.wait_for_timeout(1000)
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(path))
    page.close()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.screens", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="folder for the screenshots (made if missing)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--hero", type=Path, help="also write the README's picture here (a Compare on the laptop)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    from playwright.sync_api import sync_playwright

    with Server() as server, sync_playwright() as pw:
        time.sleep(WARM_UP_S)
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        results = {screen: measure_screen(browser, server.url, screen, args.out) for screen in SCREENS}
        if args.hero:
            hero(browser, server.url, args.hero)
        browser.close()
    results["load"] = load_average()
    if args.json:
        print(json.dumps(results))
        return
    for screen, result in results.items():
        if screen == "load":
            continue
        print(f"{screen} {result['viewport']['width']}x{result['viewport']['height']}: tabs without a menu "
              f"{result['tabs_without_menu']}")
        for tab, places in result["tabs"].items():
            shown = ", ".join(f"{sel} {p['top']}-{p['bottom']}{' (first screen)' if p['on_first_screen'] else ''}"
                              for sel, p in places.items() if isinstance(p, dict))
            moved = (f"; Run moved the picture {places['picture_moved_by_run_px']} px"
                     if "picture_moved_by_run_px" in places else "")
            print(f"  {tab}: page {places['page_height']} px; {shown}{moved}")
    print(results["load"])


if __name__ == "__main__":
    main()
