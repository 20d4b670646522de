"""QP control of hyper-redundant arms: formulation, limits, backends and the controller."""

from hrqp.qp.active_set import ActiveSetSolver
from hrqp.qp.backends import (
    CLARABEL_SETTINGS,
    OSQP_SETTINGS,
    BackendResult,
    ClarabelBackend,
    OSQPBackend,
    QPBackend,
    QpsolversBackend,
    SolveStatus,
    make_backend,
)
from hrqp.qp.clearance import ClearanceLimit
from hrqp.qp.controller import QPController, QPStatus, QPStatusCode
from hrqp.qp.formulation import QPProblem, SparseFormulation, dense_problem
from hrqp.qp.hierarchy import HierarchicalQP, HierarchyStatus, LevelOutcome
from hrqp.qp.limits import (
    AccelerationLimit,
    BoxLimit,
    PositionLimit,
    RowLimit,
    StepCheck,
    VelocityLimit,
    combine_bounds,
)
from hrqp.qp.self_clearance import SelfClearanceLimit
from hrqp.qp.solid_clearance import SolidClearanceLimit

__all__ = [
    "CLARABEL_SETTINGS",
    "OSQP_SETTINGS",
    "AccelerationLimit",
    "ActiveSetSolver",
    "BackendResult",
    "BoxLimit",
    "ClarabelBackend",
    "ClearanceLimit",
    "HierarchicalQP",
    "HierarchyStatus",
    "LevelOutcome",
    "OSQPBackend",
    "PositionLimit",
    "QPBackend",
    "QPController",
    "QPProblem",
    "QPStatus",
    "QPStatusCode",
    "QpsolversBackend",
    "RowLimit",
    "SelfClearanceLimit",
    "SolidClearanceLimit",
    "SolveStatus",
    "SparseFormulation",
    "StepCheck",
    "VelocityLimit",
    "combine_bounds",
    "dense_problem",
    "make_backend",
]
