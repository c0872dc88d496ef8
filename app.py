"""MARL Warehouse Coordinator: the Gradio app (Simulation, Training, Benchmark, How it works).

`python app.py` serves on GRADIO_SERVER_NAME:GRADIO_SERVER_PORT (default 127.0.0.1:7860), with
analytics off and nothing fetched from outside. The pieces live in `appkit/`.
"""
import os
import signal
import tempfile

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")  # before gradio is imported
# a cache folder of the app's own (not the /tmp/gradio every Gradio app shares): the sweep empties it
os.environ.setdefault("GRADIO_TEMP_DIR", os.path.join(tempfile.gettempdir(), "warehouse-app-cache"))

from appkit import settings  # noqa: E402
from appkit.server.cache import sweep_in_background  # noqa: E402
from appkit.server.session import STORE, clear_stale_session_folders  # noqa: E402
from appkit.tabs.training import stop_all  # noqa: E402
from appkit.ui import build_demo, launch_kwargs, warm_up_in_background  # noqa: E402

demo = build_demo()


def _interrupt(signum, frame):
    # SIGTERM (docker, systemd, Spaces) ends the server as Ctrl-C does; a second one (a supervisor that
    # signals the whole process group) must not break the shutdown it started
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise KeyboardInterrupt


def main() -> None:
    """Serve the app until interrupted (SIGINT or SIGTERM); the sessions' files go with it."""
    clear_stale_session_folders()  # left by a server that was killed outright
    signal.signal(signal.SIGTERM, _interrupt)
    warming = None
    try:
        demo.launch(prevent_thread_lock=True, **launch_kwargs())
        warming = warm_up_in_background()  # torch and the models load while the page is already served
        sweep_in_background(demo, settings.CACHE_SWEEP_S, settings.CACHE_MAX_AGE_S, settings.MAX_CACHE_BYTES)
        demo.block_thread()  # returns (after closing the server) on KeyboardInterrupt
    except KeyboardInterrupt:  # the signal came before block_thread was waiting for it
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        demo.close()
    finally:
        stop_all()  # the runs end and save first: a save after close_all left its checkpoint behind
        STORE.close_all()
        if warming is not None:  # exiting while it still imports torch can abort the interpreter (rc -6)
            warming.join(timeout=60)


if __name__ == "__main__":
    main()
