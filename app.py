"""MARL Warehouse Coordinator: the Gradio app (Simulation, Training, Benchmark, How it works).

`python app.py` serves on GRADIO_SERVER_NAME:GRADIO_SERVER_PORT (default 127.0.0.1:7860), with
analytics off and nothing fetched from outside. The pieces live in `appkit/`.
"""
import os

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")  # before gradio is imported

from appkit.ui import build_demo, launch_kwargs, warm_up_in_background  # noqa: E402

demo = build_demo()


def main() -> None:
    demo.launch(prevent_thread_lock=True, **launch_kwargs())
    warm_up_in_background()  # torch and the models load while the page is already served
    demo.block_thread()


if __name__ == "__main__":
    main()
