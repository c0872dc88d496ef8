"""RWARE (the multi-robot warehouse of Papoudakis et al., 2021) played by its own rules, batched: its warehouses
and task names (layout), the world that steps them (world), and its observation vector (observe)."""
from .layout import DIFFICULTIES, SIZES, RwareLayout, RwareTask, make_layout, parse_task
from .observe import observation_size
from .world import ACTIONS, TIE_RULE, RwareWorld, resolve

__all__ = ["ACTIONS", "DIFFICULTIES", "SIZES", "TIE_RULE", "RwareLayout", "RwareTask", "RwareWorld", "make_layout",
           "observation_size", "parse_task", "resolve"]
