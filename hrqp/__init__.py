"""hrqp: motion control and obstacle avoidance for hyper-redundant manipulators.

Data flows one way: the arm model (:mod:`hrqp.arm`, :mod:`hrqp.kinematics`) feeds the potentials
(:mod:`hrqp.potentials`), which feed the control laws (:mod:`hrqp.laws`) and the QP controller,
which produce the joint-velocity command. Tasks on any frame (:mod:`hrqp.tasks`) with strict
priorities (:mod:`hrqp.priorities`, :mod:`hrqp.qp.hierarchy`) extend the tip-position task.
"""

import importlib.metadata as _metadata

from hrqp import _numba, errors
from hrqp.arm import Arm
from hrqp.electric import ClearanceReport, ElectricPotential
from hrqp.equilibrium import EquilibriumResult, equilibrium
from hrqp.kinematics import ChainState
from hrqp.laws import GradientProjection, ImpedanceExtrapolation, PseudoInverse, ResolutionLaw
from hrqp.obstacles import LineCharge, ObstacleSet, PointCharge, box, polygon, wall
from hrqp.potentials import Field, Potential, StiffnessPotential
from hrqp.priorities import PriorityProjection
from hrqp.qp import HierarchicalQP, QPController, QPStatus, QPStatusCode
from hrqp.simulation import Rollout, rollout
from hrqp.tasks import PoseTask, PositionTask, Task

# On a cold cache the kernels were shared out to helper processes: wait for them here, so that
# every kernel is compiled when the import ends (hrqp._numba).
_numba.finish_cold_compile()

try:
    __version__ = _metadata.version("hrqp")
except _metadata.PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0"

__all__ = [
    "Arm",
    "ChainState",
    "ClearanceReport",
    "ElectricPotential",
    "EquilibriumResult",
    "Field",
    "GradientProjection",
    "HierarchicalQP",
    "ImpedanceExtrapolation",
    "LineCharge",
    "ObstacleSet",
    "PointCharge",
    "PoseTask",
    "PositionTask",
    "Potential",
    "PriorityProjection",
    "PseudoInverse",
    "QPController",
    "QPStatus",
    "QPStatusCode",
    "ResolutionLaw",
    "Rollout",
    "StiffnessPotential",
    "Task",
    "__version__",
    "box",
    "equilibrium",
    "errors",
    "polygon",
    "rollout",
    "wall",
]
