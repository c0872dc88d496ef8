"""Per-browser-session state: one Session per Gradio session hash, owned by this module's store.

The Session holds this tab's last simulation (for the GIF), its training run, its trained model and
the model it uploaded. The store, not Gradio's gr.State, decides how long a Session lives: Gradio
drops the oldest gr.State values once `state_session_capacity` fresh session hashes have been seen,
and session hashes are chosen by the client, so a flood of fresh hashes once deleted every user's
models. Here a Session that owns files or runs something is never evicted to make room; only idle,
empty ones are, a client may open only so many new sessions a minute, and a Session with files goes
after `SESSION_IDLE_S` unseen (or when Gradio drops the State of a tab closed an hour ago).
Its folder lives under a folder of this server process, and folders of dead processes are cleared.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import threading
import time
import uuid
import weakref
from collections import OrderedDict, deque
from pathlib import Path

import gradio as gr

from . import settings
from .limits import client_address

SESSIONS_ROOT = Path(tempfile.gettempdir()) / f"warehouse-sessions-{os.getuid() if hasattr(os, 'getuid') else 0}"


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
                self._dir = Path(tempfile.mkdtemp(prefix=f"{os.getpid()}-", dir=_process_folder()))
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

    @property
    def owns_files(self) -> bool:
        """True while this session has a model, an upload or a GIF on disk (eviction would lose them)."""
        return any(p is not None for p in (self.model_path, self.upload_path, self.last_gif))

    @property
    def busy(self) -> bool:
        """True while a simulation or training of this session is running."""
        training = self.training is not None and self.training.active
        rec = self.recording  # a playback ends within the server's limit, even one whose stream was cut
        playing = (rec is not None and rec.finished_s is None and
                   time.perf_counter() - rec.started < settings.MAX_SIMULATION_SECONDS + 60)
        return bool(training or playing)

    def disk_bytes(self) -> int:
        """Bytes in this session's folder."""
        return _folder_bytes(self._dir) if self._dir is not None else 0


class SessionStore:
    """The Sessions of this server by Gradio session hash, held strongly, with their own limits."""

    def __init__(self, capacity: int, idle_s: float, new_per_minute: int, clock=time.monotonic):
        self.capacity, self.idle_s, self.new_per_minute, self.clock = capacity, idle_s, new_per_minute, clock
        self._sessions: OrderedDict[str, Session] = OrderedDict()  # least recently seen first
        self._seen: dict[str, float] = {}
        self._new_by_client: dict[str, deque] = {}
        self._lock = threading.Lock()

    def get(self, session_id: str, client: str | None = None) -> Session:
        """The live Session of `session_id`, or a new one (gr.Error if this client opened too many of late,
        or if the server is full of sessions that all own something)."""
        with self._lock:
            known = self._sessions.get(session_id)
            if known is not None and not known.closed:  # a closed one has lost its files: start afresh
                self._touch(session_id)
                return known
            self._expire_idle()
            self._count_new(client or "unknown")
            self._make_room()
            session = Session(session_id)
            self._sessions[session_id] = session
            self._touch(session_id)
            return session

    def find(self, session_id: str | None) -> Session | None:
        """The Session of `session_id` if there is one; never makes one."""
        with self._lock:
            return self._sessions.get(session_id) if session_id else None

    def discard(self, session: Session) -> None:
        """Forget `session` (Gradio dropped its State); a later call of its hash starts afresh."""
        with self._lock:
            if self._sessions.get(session.id) is session:
                del self._sessions[session.id]
                self._seen.pop(session.id, None)

    def disk_bytes(self) -> int:
        """Bytes in all sessions' folders (models, uploads, GIFs)."""
        with self._lock:
            sessions = list(self._sessions.values())
        return sum(s.disk_bytes() for s in sessions)

    def offered_files(self) -> list[Path]:
        """The files live sessions offer for download (trained models, GIFs)."""
        with self._lock:
            sessions = list(self._sessions.values())
        return [p for s in sessions for p in (s.model_path, s.last_gif) if p is not None]

    def __len__(self) -> int:
        with self._lock:
            return len(self._sessions)

    def close_all(self) -> None:
        """The server is stopping: stop every run and remove every session's files."""
        with self._lock:
            sessions, self._sessions = list(self._sessions.values()), OrderedDict()
            self._seen.clear()
        for session in sessions:
            session.close()

    def _touch(self, session_id: str) -> None:
        self._sessions.move_to_end(session_id)
        self._seen[session_id] = self.clock()

    def _drop(self, session_id: str) -> None:
        session = self._sessions.pop(session_id)
        self._seen.pop(session_id, None)
        session.close()

    def _expire_idle(self) -> None:
        """Close sessions unseen for idle_s that run nothing (their files go with them)."""
        now = self.clock()
        for session_id, session in list(self._sessions.items()):
            if now - self._seen[session_id] <= self.idle_s:
                break  # ordered by last seen: the rest are younger
            if not session.busy:
                self._drop(session_id)

    def _count_new(self, client: str) -> None:
        now, recent = self.clock(), self._new_by_client.setdefault(client, deque())
        while recent and now - recent[0] > 60:
            recent.popleft()
        if len(recent) >= self.new_per_minute:
            raise gr.Error(f"too many new sessions from your address ({self.new_per_minute} a minute); wait a "
                           f"minute, or keep using the page you have open")
        recent.append(now)
        if len(self._new_by_client) > 4 * self.capacity:  # forget clients quiet for a minute
            for key in [k for k, q in self._new_by_client.items() if not q or now - q[-1] > 60]:
                del self._new_by_client[key]

    def _make_room(self) -> None:
        """At capacity, drop the least recently seen session that has nothing to lose; never one with files."""
        if len(self._sessions) < self.capacity:
            return
        for session_id, session in self._sessions.items():
            if not session.owns_files and not session.busy:
                self._drop(session_id)
                return
        raise gr.Error(f"this server holds {self.capacity} sessions that all have a model or a run; try again "
                       f"in a few minutes")


STORE = SessionStore(settings.MAX_SESSIONS, settings.SESSION_IDLE_S, settings.MAX_NEW_SESSIONS_PER_MINUTE)


def get_session(state, request=None) -> Session:
    """The Session stored for this browser session (seen now, so it does not expire while in use), else the
    one in `state`, else a new one."""
    session_id = getattr(request, "session_hash", None) if request is not None else None
    if session_id:
        return STORE.get(session_id, client_address(request))
    if isinstance(state, Session) and not state.closed:
        return state
    return Session()  # a direct call with no browser session: its own, unregistered


def known_session(state, request=None) -> Session | None:
    """The Session of this call if it has one; None otherwise (Stop and GIF need no new state)."""
    if isinstance(state, Session) and not state.closed:
        return state
    return find_session(getattr(request, "session_hash", None) if request is not None else None)


def find_session(session_id: str | None) -> Session | None:
    """The live Session stored under a Gradio session hash, if any."""
    return STORE.find(session_id)


def live_sessions() -> int:
    """How many Sessions with a Gradio session hash this process holds."""
    return len(STORE)


def on_unload(request=None) -> None:
    """demo.unload: the tab closed, so stop its runs (the queue also cancels its generators)."""
    session = find_session(getattr(request, "session_hash", None))
    if session is not None:
        session.release()


def on_state_deleted(value) -> None:
    """gr.State delete_callback: Gradio dropped the State of a tab closed an hour ago (or expired)."""
    if isinstance(value, Session):
        STORE.discard(value)
        value.close()


def _process_folder() -> Path:
    """This process's folder of session folders (named by its pid, so a later start can clear it)."""
    folder = SESSIONS_ROOT / str(os.getpid())
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def clear_stale_session_folders() -> int:
    """Remove the session folders of server processes that are gone (a SIGKILL, a crash); returns how many."""
    if not SESSIONS_ROOT.is_dir():
        return 0
    removed = 0
    for folder in SESSIONS_ROOT.iterdir():
        if folder.name.isdigit() and int(folder.name) != os.getpid() and not _alive(int(folder.name)):
            shutil.rmtree(folder, ignore_errors=True)
            removed += 1
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # someone else's process: leave its files
    return True


def _folder_bytes(folder: Path) -> int:
    total = 0
    for root, _, files in os.walk(folder):
        for name in files:
            try:
                total += os.lstat(os.path.join(root, name)).st_size
            except OSError:
                continue
    return total
