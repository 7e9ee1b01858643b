"""roboart.sim: a PyBullet robot cell standing in for the paper's hardware trials (see sim/README.md).

Public API (pybullet is imported only when a cell is created)::

    from roboart.sim import Cell, CellConfig, load_realisations, run_episode, rollout, load_controller
"""
from .config import CellConfig, SimError
from .factors import RealisationError, RealisationLibrary, load_realisations

__all__ = ["Cell", "CellConfig", "SimError", "RealisationError", "RealisationLibrary", "load_realisations",
           "run_episode", "rollout", "load_controller", "EpisodeResult", "ScriptedController", "collect"]


def __getattr__(name):  # lazy: importing roboart.sim must not import pybullet
    if name == "Cell":
        from .scene import Cell

        return Cell
    if name in ("run_episode", "rollout", "load_controller", "EpisodeResult"):
        from . import rollout as _r

        return getattr(_r, name)
    if name == "ScriptedController":
        from .demonstrator import ScriptedController

        return ScriptedController
    if name == "collect":
        from .collect import collect

        return collect
    raise AttributeError(name)
