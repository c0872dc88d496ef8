"""IPPOPolicy: a trained actor-critic checkpoint behind the common `policy.act(engine)` interface."""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from agents.learners.checkpoint import check_fits_world, load_checkpoint
from agents.learners.networks import preference_order, sample_actions


class IPPOPolicy:
    """Acts with a learned actor: samples from its softmax by default, argmax if `deterministic`.

    Sampling is the default on purpose: with argmax, two robots facing each other in a corridor
    both keep choosing the move into the other and lock head-on forever, so deterministic play
    is usually the weaker option. Sampling uses the policy's own seeded generator, so two
    policies with the same seed act the same and the global torch RNG is never touched.
    """

    name = "ippo"
    observes = True  # act and preferences take the observation a caller holds (agents.policies.act)

    def __init__(self, model: nn.Module, metadata: dict, seed: int | None = 0, deterministic: bool = False):
        self.model = model
        self.metadata = dict(metadata)
        self.solver_features = bool(metadata["solver_features"])
        self.view = int(metadata.get("view", 0))
        self.view_channels = metadata.get("view_channels")
        self.image = metadata.get("image")  # [planes, H, W] of the paper's image, or None
        self.deterministic = bool(deterministic)
        self.device = next(model.parameters()).device
        self.generator = torch.Generator(device=self.device)
        if seed is None:
            self.generator.seed()  # fresh nondeterministic seed, as the baselines do with seed=None
        else:
            self.generator.manual_seed(int(seed))

    def act(self, engine, obs: np.ndarray | None = None) -> np.ndarray:
        """(n_envs, n_robots) int64 actions for the engine's current observations: `obs` if given (it must be
        engine.observe() as it is now: the step's StepResult.obs), else built here."""
        with torch.inference_mode():
            logits = self._logits(engine, obs)
            actions, _ = sample_actions(logits, self.deterministic, self.generator)
            moves = self.model.robot_actions(actions)
        return moves.cpu().numpy().astype(np.int64, copy=False)

    def preferences(self, engine, obs: np.ndarray | None = None) -> np.ndarray:
        """(n_envs, n_robots, 5) each robot's moves best first, drawn from its softmax without
        replacement (by probability if deterministic): what the collision shield orders by; `obs` as in act."""
        if not getattr(self.model, "per_robot", False):
            raise ValueError(f"the collision shield needs a per-robot policy; a {self.model.arch!r} model "
                             "picks one joint move for the team")
        with torch.inference_mode():
            order = preference_order(self._logits(engine, obs), self.deterministic, self.generator)
        return order.cpu().numpy().astype(np.int64, copy=False)

    def _logits(self, engine, obs: np.ndarray | None = None) -> torch.Tensor:
        meta = {**self.metadata, "obs_size": self.model.obs_size, "n_robots": getattr(self.model, "n_robots", None)}
        check_fits_world(meta, engine.n_robots, engine.obs_size, source="ippo policy", image=engine.image_shape)
        obs = engine.observe() if obs is None else obs
        return self.model(torch.as_tensor(obs, dtype=torch.float32, device=self.device))[0]


def load_ippo_policy(path, seed: int | None = 0, deterministic: bool = False) -> IPPOPolicy:
    """An IPPOPolicy from the checkpoint at `path` (CheckpointError if the file is unusable)."""
    model, metadata = load_checkpoint(path)
    return IPPOPolicy(model, metadata, seed=seed, deterministic=deterministic)

