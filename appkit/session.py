"""Per-browser-session state: one Session object in a gr.State, made lazily by the first handler that needs it.

The Session holds this tab's last simulation (for the GIF), its training run and its trained model.
A registry by Gradio session hash lets `demo.unload` find the Session of a closing tab and stop its
training; the registry holds Sessions weakly, so a Session lives exactly as long as Gradio keeps its
gr.State (the State's delete_callback removes its files).
"""
from __future__ import annotations

import shutil
import tempfile
import threading
import uuid
import weakref
from pathlib import Path

_SESSIONS: "weakref.WeakValueDictionary[str, Session]" = weakref.WeakValueDictionary()
_REGISTRY_LOCK = threading.Lock()


class Session:
    """Everything one browser tab owns; nothing here is shared with another tab."""

    def __init__(self, session_id: str | None = None):
        self.id = session_id or f"local-{uuid.uuid4().hex[:12]}"
        self.lock = threading.Lock()
        self.recording = None  # the last simulation (appkit.simulation.Recording)
        self.training = None  # the current or last run (appkit.training.TrainingRun)
        self.model_path: Path | None = None  # checkpoint of the last model trained here
        self.model_meta: dict | None = None
        self._dir: Path | None = None
        self._gifs = 0
        self.closed = False

    @property
    def dir(self) -> Path:
        """This session's own temp folder (checkpoints, GIFs), made on first use."""
        with self.lock:
            if self._dir is None:
                self._dir = Path(tempfile.mkdtemp(prefix="warehouse-session-"))
            return self._dir

    def next_gif_path(self) -> Path:
        with self.lock:
            self._gifs += 1
            number = self._gifs
        return self.dir / f"episode-{number}.gif"

    def stop(self) -> None:
        """Stop this session's simulation and training (the training keeps its model)."""
        if self.recording is not None:
            self.recording.stop()
        if self.training is not None:
            self.training.stop()

    def close(self) -> None:
        """Stop everything and remove this session's files."""
        self.closed = True
        self.stop()
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)


def get_session(state, request=None) -> Session:
    """The Session in `state`, else the one registered for this browser session, else a new one."""
    if isinstance(state, Session):
        return state
    session_id = getattr(request, "session_hash", None) if request is not None else None
    with _REGISTRY_LOCK:
        if session_id and session_id in _SESSIONS:
            return _SESSIONS[session_id]
        session = Session(session_id)
        if session_id:
            _SESSIONS[session_id] = session
        return session


def find_session(session_id: str | None) -> Session | None:
    """The live Session registered under a Gradio session hash, if any."""
    if not session_id:
        return None
    with _REGISTRY_LOCK:
        return _SESSIONS.get(session_id)


def on_unload(request=None) -> None:
    """demo.unload: the tab closed, so stop its training (the queue also cancels its generators)."""
    session = find_session(getattr(request, "session_hash", None))
    if session is not None:
        session.stop()


def on_state_deleted(value) -> None:
    """gr.State delete_callback: Gradio dropped this session's state."""
    if isinstance(value, Session):
        value.close()
