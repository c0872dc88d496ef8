"""The learned guide: a small network that orders each robot's five moves from what it sees of the traffic around
it (agents.learners.guide_features), behind the collision shield (PIBT resolves the order it gives, so no two
robots ever collide). It learns from a planner that plans ahead (agents.experiments.train_guide): where the
windowed planner would wait at an aisle's mouth for a robot coming the other way, the guide learns to, from the
traffic it sees, without planning a single path itself.

One network for every robot; it scores a robot's five moves together (their features side by side), so it can
compare them. A file holds its weights and how it was made (`save_guide`, `load_guide`).
"""
from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import torch
from torch import nn

from agents.learners.guide_features import GUIDE_FEATURES, N_GUIDE_FEATURES, guide_features
from warehouse.engine import Engine

HIDDEN = 128  # units in each of the network's two hidden layers
FORMAT = "warehouse-guide-1"  # a guide file's kind, so no other file is read as one


class GuideNet(nn.Module):
    """(..., 5, N_GUIDE_FEATURES) features -> (..., 5) scores of a robot's moves, higher better."""

    def __init__(self, hidden: int = HIDDEN):
        super().__init__()
        self.hidden = int(hidden)
        self.body = nn.Sequential(nn.Linear(5 * N_GUIDE_FEATURES, hidden), nn.ReLU(), nn.Linear(hidden, hidden),
                                  nn.ReLU(), nn.Linear(hidden, 5))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.body(features.flatten(-2))


class GuidePolicy:
    """The guide's order of each robot's moves, best first (`preferences`), for the shield to resolve; `act` alone
    takes each robot's best move unresolved (robots may then collide: the unshielded figures)."""

    name = "guide"

    def __init__(self, net: GuideNet, metadata: dict | None = None):
        self.net = net.eval()
        self.metadata = dict(metadata or {})
        self._memory = None  # (engine key, step numbers, cells then, the cells a step before them)

    @torch.no_grad()
    def scores(self, engine: Engine) -> np.ndarray:
        """(E, N, 5) float32 score of each robot's moves."""
        return self.net(torch.from_numpy(guide_features(engine, self.previous_cells(engine)))).numpy()

    def previous_cells(self, engine: Engine) -> np.ndarray:
        """(E, N) each robot's cell a step ago, remembered from the calls before (its own cell where an episode
        has just begun or the guide was not asked last step); asking twice at one step gives the same answer."""
        key = (id(engine), engine.n_envs, engine.n_robots)
        t, cells = engine.t.copy(), engine.cells.copy()
        if self._memory is None or self._memory[0] != key:
            self._memory = (key, t - 1, cells, cells)
        _, seen_t, seen_cells, before = self._memory
        same, next_step = (t == seen_t)[:, None], (t == seen_t + 1)[:, None]
        previous = np.where(same, before, np.where(next_step, seen_cells, cells))
        self._memory = (key, t, cells, previous)
        return previous

    def preferences(self, engine: Engine) -> np.ndarray:
        """(E, N, 5) actions best first (ties in action order)."""
        return np.argsort(-self.scores(engine), axis=-1, kind="stable")

    def act(self, engine: Engine) -> np.ndarray:
        return self.scores(engine).argmax(axis=-1).astype(np.int64)


def save_guide(net: GuideNet, path: str | Path, metadata: dict) -> Path:
    """Write the guide's weights and `metadata` (how it was trained) to `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": FORMAT, "features": list(GUIDE_FEATURES), "hidden": net.hidden,
                "state_dict": net.state_dict(), "metadata": metadata}, path)
    return path


def load_guide(path: str | Path) -> GuidePolicy:
    """The guide in `path`; ValueError naming the file if it is not a guide of these features."""
    try:
        saved = torch.load(Path(path), map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError, ValueError, pickle.UnpicklingError) as err:
        raise ValueError(f"{path}: not a readable guide file ({err})") from err
    if not isinstance(saved, dict) or saved.get("format") != FORMAT:
        raise ValueError(f"{path}: not a guide file (format {FORMAT!r} expected)")
    if saved.get("features") != list(GUIDE_FEATURES):
        raise ValueError(f"{path}: the guide was trained on other features ({saved.get('features')}); "
                         f"this version reads {list(GUIDE_FEATURES)}")
    hidden = saved.get("hidden")
    if not isinstance(hidden, int) or not 1 <= hidden <= 4096:
        raise ValueError(f"{path}: hidden must be an int in [1, 4096], got {hidden!r}")
    net = GuideNet(hidden)
    try:
        net.load_state_dict(saved["state_dict"])
    except (KeyError, RuntimeError, TypeError) as err:
        raise ValueError(f"{path}: the weights do not fit a guide of {hidden} hidden units ({err})") from err
    metadata = saved.get("metadata")
    return GuidePolicy(net, metadata if isinstance(metadata, dict) else {})  # how it was made: only ever shown
