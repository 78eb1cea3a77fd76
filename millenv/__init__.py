"""millenv: robotic-milling simulator and Gymnasium environment for adaptive feed control.

>>> import millenv
>>> r = millenv.simulate_pass("traditional", feed_mm_s=2.0, depth_mm=0.5)   # doctest: +SKIP

Importing the package registers the Gymnasium ids (:mod:`millenv.envs`); a process that has
not imported it (a spawn or forkserver worker) resolves them as ``"millenv:<id>"``.
:data:`millenv.TASKS` is the catalogue of those ids (``python -m millenv.tasks`` prints it).
"""

from . import params
from .sim.simulate import PassResult, PassSimulator, SimulationDivergedError, simulate_pass
from .sim.workpiece import Workpiece
from .envs import register_envs

register_envs()

__all__ = ["params", "simulate_pass", "PassResult", "PassSimulator", "SimulationDivergedError", "Workpiece", "TASKS"]


def __getattr__(name: str):
    # the catalogue loads on first use, so that ``python -m millenv.tasks`` runs its module once
    if name == "TASKS":
        from .tasks import TASKS
        return TASKS
    raise AttributeError(f"module 'millenv' has no attribute {name!r}")
__version__ = "0.4.0"
