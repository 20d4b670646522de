"""hrqp: motion control and obstacle avoidance for hyper-redundant manipulators.

Data flows one way: the arm model (:mod:`hrqp.arm`, :mod:`hrqp.kinematics`) feeds the potentials
(:mod:`hrqp.potentials`), which feed the control laws (:mod:`hrqp.laws`) and the QP controller,
which produce the joint-velocity command.
"""

from importlib.metadata import PackageNotFoundError, version

from hrqp import errors
from hrqp.arm import Arm
from hrqp.equilibrium import EquilibriumResult, equilibrium
from hrqp.kinematics import ChainState
from hrqp.laws import GradientProjection, ImpedanceExtrapolation, PseudoInverse, ResolutionLaw
from hrqp.potentials import Field, Potential, StiffnessPotential
from hrqp.simulation import Rollout, rollout

try:
    __version__ = version("hrqp")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0"

__all__ = [
    "Arm",
    "ChainState",
    "EquilibriumResult",
    "Field",
    "GradientProjection",
    "ImpedanceExtrapolation",
    "Potential",
    "PseudoInverse",
    "ResolutionLaw",
    "Rollout",
    "StiffnessPotential",
    "__version__",
    "equilibrium",
    "errors",
    "rollout",
]
