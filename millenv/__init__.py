"""millenv: robotic-milling simulator and Gymnasium environment for adaptive feed control.

>>> import millenv
>>> r = millenv.simulate_pass("traditional", feed_mm_s=2.0, depth_mm=0.5)   # doctest: +SKIP

Importing the package registers the Gymnasium ids (:mod:`millenv.envs`); a process that has
not imported it (a spawn or forkserver worker) resolves them as ``"millenv:<id>"``.
"""

from . import params
from .sim.simulate import PassResult, PassSimulator, SimulationDivergedError, simulate_pass
from .sim.workpiece import Workpiece
from .envs import register_envs

register_envs()

__all__ = ["params", "simulate_pass", "PassResult", "PassSimulator", "SimulationDivergedError", "Workpiece"]
__version__ = "0.1.0"
