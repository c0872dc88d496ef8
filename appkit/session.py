"""Per-browser-session state: one Session object in a gr.State, made lazily by the first handler that needs it.

The Session holds this tab's last simulation (for the GIF), its training run, its trained model and
the model it uploaded. A registry by Gradio session hash lets `demo.unload` find the Session of a
closing tab, stop its runs and drop what it holds in memory; the registry holds Sessions weakly, so a
Session lives exactly as long as Gradio keeps its gr.State. Its files go when Gradio deletes the State
(delete_callback), and also when the Session is garbage-collected without that (Gradio drops the
oldest sessions past `state_session_capacity` without calling back).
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
        self.upload_path: Path | None = None  # this session's copy of the model it uploaded
        self.upload_meta: dict | None = None
        self.upload_name: str | None = None  # the file name the user gave it
        self.last_gif: Path | None = None  # the one GIF kept on disk (Gradio serves its own copy)
        self._dir: Path | None = None
        self._files = 0
        self._cleanup = None
        self.closed = False

    @property
    def dir(self) -> Path:
        """This session's own temp folder (checkpoints, GIFs, uploads), made on first use."""
        with self.lock:
            if self._dir is None:
                self._dir = Path(tempfile.mkdtemp(prefix="warehouse-session-"))
                # the folder goes with the Session even if nobody calls close()
                self._cleanup = weakref.finalize(self, shutil.rmtree, str(self._dir), True)
            return self._dir

    def next_file(self, stem: str, suffix: str) -> Path:
        """A new file name in this session's folder: `stem-N.suffix`."""
        with self.lock:
            self._files += 1
            number = self._files
        return self.dir / f"{stem}-{number}{suffix}"

    def next_gif_path(self) -> Path:
        return self.next_file("episode", ".gif")

    def stop(self) -> None:
        """Stop this session's simulation and training (the training keeps its model)."""
        if self.recording is not None:
            self.recording.stop()
        if self.training is not None:
            self.training.stop()

    def release(self) -> None:
        """The tab closed: stop its runs and drop what they hold in memory; its model files stay (until
        Gradio deletes the State) in case the same session reconnects."""
        self.stop()
        if self.training is not None and not self.training.active:
            self.training.release()

    def close(self) -> None:
        """Stop everything and remove this session's files."""
        self.closed = True
        self.stop()
        if self.training is not None and not self.training.active:
            self.training.release()
        self.recording = None
        if self._cleanup is not None:
            self._cleanup()  # removes the folder (once)


def get_session(state, request=None) -> Session:
    """The Session in `state`, else the one registered for this browser session, else a new one."""
    if isinstance(state, Session):
        return state
    session_id = getattr(request, "session_hash", None) if request is not None else None
    with _REGISTRY_LOCK:
        known = _SESSIONS.get(session_id) if session_id else None
        if known is not None and not known.closed:  # a closed one has lost its files: start afresh
            return known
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


def live_sessions() -> int:
    """How many Sessions with a Gradio session hash are alive in this process."""
    with _REGISTRY_LOCK:
        return len(_SESSIONS)


def on_unload(request=None) -> None:
    """demo.unload: the tab closed, so stop its runs (the queue also cancels its generators)."""
    session = find_session(getattr(request, "session_hash", None))
    if session is not None:
        session.release()


def on_state_deleted(value) -> None:
    """gr.State delete_callback: Gradio dropped this session's state."""
    if isinstance(value, Session):
        value.close()
