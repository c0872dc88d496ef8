"""The server's resident memory around one big simulation (issue 11): `python app.py` started on a free
127.0.0.1 port, warmed up, then one client plays a 1,000-robot episode on the fulfilment floor through
gradio_client and makes (and downloads) its GIF, as a user would; the server's RSS is sampled from a thread every
0.2 s all along. The issue's bar: under 1 GiB while it plays, and back within 50 MiB of the start once it is over.

    python -m benchmarks.app_memory                          # PIBT, then the shipped view model, 500 steps at 30 fps
    python -m benchmarks.app_memory --strategy "PIBT planner" --steps 300 --json

Each strategy is played by a fresh client (session) on the same server, one after the other; "after" is read
once the server has been idle IDLE_S seconds, and is compared with the start read before the first run. The
client does not download the streamed frames (a browser would; the server writes each to its cache either way).
"""
from __future__ import annotations

import argparse
import io
import json
import os
import threading
import time

from benchmarks.server import WARM_UP_S, Server, load_average

PEAK_LIMIT_MB = 1024  # the issue: under 1 GiB with one 1,000-robot simulation playing
RETURN_LIMIT_MB = 50  # ... and back within 50 MiB of the start after the run
IDLE_S = 5  # the server sits idle this long before "after" is read
SAMPLE_S = 0.2
STRATEGIES = ("PIBT planner", "Learned coordinator (sees the map)")


class Sampler(threading.Thread):
    """The server's RSS every SAMPLE_S seconds, each sample tagged with the phase said last (`phase = ...`)."""

    def __init__(self, server: Server):
        super().__init__(daemon=True)
        self.server, self.phase, self.samples = server, "idle", []
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.wait(SAMPLE_S):
            try:
                self.samples.append((self.phase, self.server.rss_mb()))
            except OSError:  # the server went away
                return

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=5)

    def peak(self, phase: str) -> float:
        return max((mb for p, mb in self.samples if p == phase), default=float("nan"))


def play(server: Server, sampler: Sampler, strategy: str, robots: int, layout: str, steps: int, fps: float,
         timeout_s: float) -> dict:
    """One user's run: the episode streamed to the end, then its GIF made and downloaded; what it measured."""
    import httpx
    from gradio_client import Client
    from PIL import Image

    client = Client(server.url, verbose=False, download_files=False)
    start_mb = server.rss_mb()
    sampler.phase = f"{strategy} playing"
    started = time.perf_counter()
    job = client.submit(strategy, robots, layout, 0, steps, 0, fps, False, api_name="/simulate")
    deadline = started + timeout_s
    while not job.done() and time.perf_counter() < deadline:
        time.sleep(0.1)
    if not job.done():
        job.cancel()
        raise SystemExit(f"{strategy}: the simulation did not end within {timeout_s:.0f} s")
    played_s = time.perf_counter() - started
    outputs = job.outputs()
    last = outputs[-1]
    summary = dict(zip(last[3]["headers"], last[3]["data"][0])) if isinstance(last[3], dict) else {}
    frames = sum(1 for o in outputs if isinstance(o[0], dict) and "path" in o[0])  # a frame's file, not a skip
    sampler.phase = f"{strategy} gif"
    gif_started = time.perf_counter()
    served = client.predict(api_name="/make_gif")
    gif_bytes = httpx.get(served["url"], timeout=120).content  # fetched as the page does
    gif_s = time.perf_counter() - gif_started
    with Image.open(io.BytesIO(gif_bytes)) as gif:
        gif_frames, gif_size = gif.n_frames, gif.size
        gif_ms = 0
        for i in range(gif.n_frames):
            gif.seek(i)
            gif_ms += gif.info.get("duration", 0)
    sampler.phase = f"{strategy} idle"
    time.sleep(IDLE_S)
    return {"strategy": strategy, "start_mb": start_mb, "peak_playing_mb": sampler.peak(f"{strategy} playing"),
            "peak_gif_mb": sampler.peak(f"{strategy} gif"), "after_mb": server.rss_mb(), "played_s": played_s,
            "frames_received": frames, "counters": last[1], "fps_played": summary.get("fps played"),
            "gif_s": gif_s, "gif_mb": len(gif_bytes) / 2**20, "gif_frames": gif_frames, "gif_size": list(gif_size),
            "gif_seconds": gif_ms / 1000, "gif_note": served.get("caption") if isinstance(served, dict) else None}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.app_memory", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--strategy", nargs="+", default=list(STRATEGIES), help="strategies, played one after another")
    parser.add_argument("--robots", type=int, default=1000)
    parser.add_argument("--layout", default="fulfilment")
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--fps", type=float, default=30)
    parser.add_argument("--timeout", type=float, default=300, help="seconds one simulation may take (then it fails)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    say = (lambda *a, **k: None) if args.json else print
    with Server() as server:
        time.sleep(WARM_UP_S)  # the server loads torch and the models after it starts serving
        sampler = Sampler(server)
        start_mb = server.rss_mb()
        sampler.start()
        say(f"{args.robots} robots on {args.layout}, {args.steps} steps at {args.fps:g} fps, seed 0, then the GIF; "
            f"server RSS every {SAMPLE_S} s; after = {IDLE_S} s idle; start {start_mb:.0f} MB ({load_average()})",
            flush=True)
        runs = []
        for strategy in args.strategy:
            run = play(server, sampler, strategy, args.robots, args.layout, args.steps, args.fps, args.timeout)
            runs.append(run)
            say(f"  {strategy}: start {run['start_mb']:.0f} MB, peak playing {run['peak_playing_mb']:.0f} MB "
                f"(+{run['peak_playing_mb'] - run['start_mb']:.0f}), peak making the GIF {run['peak_gif_mb']:.0f} MB "
                f"(+{run['peak_gif_mb'] - run['start_mb']:.0f}), after {run['after_mb']:.0f} MB "
                f"({run['after_mb'] - run['start_mb']:+.0f}); played in {run['played_s']:.1f} s "
                f"({run['fps_played']} fps), {run['frames_received']} frames; GIF {run['gif_mb']:.1f} MB, "
                f"{run['gif_frames']} frames of {run['gif_size'][0]}x{run['gif_size'][1]}, "
                f"{run['gif_seconds']:.1f} s long, made and fetched in {run['gif_s']:.1f} s; {load_average()}",
                flush=True)
        sampler.stop()
        after_mb = server.rss_mb()
    peak_mb = max(max(r["peak_playing_mb"], r["peak_gif_mb"]) for r in runs)
    kept_mb = max(r["after_mb"] - r["start_mb"] for r in runs)  # the most one run left behind
    result = {"robots": args.robots, "layout": args.layout, "steps": args.steps, "fps": args.fps,
              "start_mb": start_mb, "peak_mb": peak_mb, "after_mb": after_mb, "runs": runs,
              "peak_ok": peak_mb < PEAK_LIMIT_MB, "returned_ok": kept_mb <= RETURN_LIMIT_MB,
              "load_average": list(os.getloadavg())}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"server: start {start_mb:.0f} MB, peak {peak_mb:.0f} MB (+{peak_mb - start_mb:.0f}), after all "
              f"{len(runs)} runs {after_mb:.0f} MB ({after_mb - start_mb:+.0f}: each session keeps its last episode "
              f"for its GIF)")
        print(f"peak under {PEAK_LIMIT_MB} MB (1 GiB): {'yes' if result['peak_ok'] else 'NO'}; each run back within "
              f"{RETURN_LIMIT_MB} MB of its start: {'yes' if result['returned_ok'] else 'NO'} (at most "
              f"{kept_mb:+.0f} MB); {load_average()}")
    return 0 if result["peak_ok"] and result["returned_ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
