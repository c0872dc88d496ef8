"""The warehouse world: layouts, the batched engine, observations, PettingZoo env, renderer (numpy only)."""
from . import pogema  # noqa: F401  (registers its maps: get_layout('pogema-NAME'))
from .engine import Engine, StepResult, WorldConfig
from .layouts import Layout, get_layout, random_layout
from .tasks import Rewards

__all__ = ["Engine", "StepResult", "WorldConfig", "Layout", "get_layout", "random_layout", "Rewards", "parallel_env"]


def parallel_env(*args, **kwargs):
    """The PettingZoo ParallelEnv over one warehouse (see warehouse.env.WarehouseParallelEnv)."""
    from .env import parallel_env as _parallel_env

    return _parallel_env(*args, **kwargs)
