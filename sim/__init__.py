"""roboart.sim: a PyBullet robot cell standing in for the paper's hardware trials (see sim/README.md).

Public API (pybullet is imported only when a ``Cell`` is created)::

    from roboart.sim import Cell, CellConfig, load_realisations, run_episode, rollout, load_controller
"""
from .config import CellConfig, SimError
from .factors import load_realisations
from .realisation import RealisationError, RealisationLibrary
from .demonstrator import ScriptedController
from .rollout import EpisodeResult, load_controller, rollout, run_episode, wilson_interval
from .collect import collect, load_episode

__all__ = ["Cell", "CellConfig", "SimError", "RealisationError", "RealisationLibrary", "load_realisations",
           "run_episode", "rollout", "load_controller", "EpisodeResult", "ScriptedController", "collect",
           "load_episode", "wilson_interval"]


def __getattr__(name):  # lazy: importing roboart.sim must not import pybullet
    if name == "Cell":
        from .scene import Cell

        return Cell
    raise AttributeError(f"module 'roboart.sim' has no attribute {name!r}")
