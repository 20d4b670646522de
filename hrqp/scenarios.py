"""Scenario files: a whole experiment (arm, potentials, obstacles, task, controller) in TOML.

:func:`load_scenario` reads a file into typed, validated objects; unknown keys, wrong types,
missing files and impossible values raise :class:`~hrqp.errors.ScenarioError` naming the key.
:func:`build` turns a scenario into live objects (arm, potential, obstacles, controller,
reference). Scenarios sit on top of the core: nothing in the control path imports this module.

Layout of a file (every table but ``[arm]`` and ``[task]`` is optional)::

    name = "example1_wiggle"
    dt = 0.01                 # s
    duration = 20.0           # s

    [arm]                     # kind = "planar" | "snake" | "urdf"
    kind = "planar"
    links = 20
    link_length = 0.5         # m
    # urdf = "../robots/planar20.urdf"   (kind = "urdf"; relative to this file)  tip = "tip"
    # root = "r_shoulder_pan_link"        (kind = "urdf": the chain's first link)
    # locked = { torso_lift_joint = 0.168 }   (kind = "urdf": joints held at these values)
    lower = -3.14             # rad
    upper = 3.14
    velocity = 2.0            # rad/s
    initial = [0.1, ...]      # rad, or a single number for every joint
    settle = true             # start at rest: the equilibrium (eq. 4) with the obstacles at t = 0
                              # and the tip on the task's first waypoint

    [stiffness]               # V = 1/2 (q - q0)^T K (q - q0), q0 = initial unless given
    K = 1.0

    [electric]
    k = 1.0
    link_charge = 1.0

    [[obstacles]]             # type = "point" | "line" | "wall" | "box" | "polygon"
    type = "point"
    position = [3.0, 2.0]
    charge = 1.0
    radius = 0.05
    path = [[12.0, 3.0], [5.0, 3.0], [12.0, 3.0]]   # optional: moving obstacle ...
    times = [0.0, 5.0, 10.0]                        # ... through these points at these times

    [task]                    # kind = "waypoints" | "hold"
    kind = "waypoints"
    waypoints = [[...], ...]  # m, the first is the start
    times = [0.0, 4.0, ...]   # s
    return_to_start = true

    [controller]              # law = "gradient_projection" | "pseudo_inverse" | "impedance" | "qp"
    law = "gradient_projection"
    task_gain = 10.0
    null_gain = 1.0
    solver = "osqp"           # qp only
    d_safe = 0.05             # qp only: hard clearance (m); omit for none
    d_influence = 0.5
"""

from __future__ import annotations

import importlib.metadata
import importlib.resources
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from hrqp.arm import Arm
from hrqp.electric import ElectricPotential
from hrqp.errors import HrqpError, ScenarioError
from hrqp.laws import GradientProjection, ImpedanceExtrapolation, PseudoInverse
from hrqp.metrics import SceneClearance
from hrqp.obstacles import LineCharge, ObstacleSet, PointCharge, box, polygon, wall
from hrqp.potentials import Field, Potential, StiffnessPotential
from hrqp.self_field import SelfRepulsion
from hrqp.simulation import Sample, run_loop
from hrqp.solids import Box, Capsule, Cylinder, Mesh, Solid, Sphere, pipe

FloatArray = NDArray[np.float64]

__all__ = [
    "ArmSpec",
    "ControllerSpec",
    "ObstacleSpec",
    "Scenario",
    "SelfCollisionSpec",
    "SolidSpec",
    "TaskSpec",
    "build",
    "find_scenario",
    "load_scenario",
    "packaged_scenarios",
]

SCENARIO_PACKAGE = "hrqp.experiments"
"""Where the shipped scenario files live (the repository's ``experiments/``, as package data)."""

LAWS = ("gradient_projection", "pseudo_inverse", "impedance", "qp")


# ---------------------------------------------------------------------- reading helpers
class _Table:
    """A TOML table that checks keys and types and remembers where it is."""

    def __init__(self, data: Mapping[str, Any], where: str) -> None:
        if not isinstance(data, Mapping):
            raise ScenarioError(f"{where} must be a table")
        self.data, self.where, self.used = data, where, set()

    def _get(self, key: str, default: Any) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is _REQUIRED:
                raise ScenarioError(f"{self.where}: missing key {key!r}")
            return default
        return self.data[key]

    def number(
        self, key: str, default: Any = None, *, low: float = -math.inf, strict_low: bool = False
    ) -> float:
        value = self._get(key, default)
        if value is None:
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{self.where}.{key} must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value) or value < low or (strict_low and value == low):
            bound = ">" if strict_low else ">="
            raise ScenarioError(f"{self.where}.{key} must be finite and {bound} {low}, got {value}")
        return value

    def integer(self, key: str, default: Any = None, *, low: int = 1) -> int:
        value = self._get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ScenarioError(f"{self.where}.{key} must be an integer >= {low}, got {value!r}")
        return value

    def text(self, key: str, default: Any = None, choices: tuple[str, ...] | None = None) -> str:
        value = self._get(key, default)
        if value is None:
            return value
        if not isinstance(value, str):
            raise ScenarioError(f"{self.where}.{key} must be a string, got {value!r}")
        if choices is not None and value not in choices:
            raise ScenarioError(f"{self.where}.{key} must be one of {choices}, got {value!r}")
        return value

    def boolean(self, key: str, default: bool) -> bool:
        value = self._get(key, default)
        if not isinstance(value, bool):
            raise ScenarioError(f"{self.where}.{key} must be true or false, got {value!r}")
        return value

    def array(
        self, key: str, default: Any = None, *, ndim: int = 1, width: int | None = None
    ) -> FloatArray | None:
        value = self._get(key, default)
        if value is None:
            return None
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ScenarioError(f"{self.where}.{key} must be numbers, got {value!r}") from exc
        if arr.ndim != ndim or (width is not None and arr.shape[-1] != width) or arr.size == 0:
            raise ScenarioError(f"{self.where}.{key} has shape {arr.shape}, expected {ndim}-D")
        if not np.isfinite(arr).all():
            raise ScenarioError(f"{self.where}.{key} holds NaN or inf")
        return arr

    def scalar_or_array(self, key: str, default: Any = None) -> float | FloatArray | None:
        value = self._get(key, default)
        if value is None:
            return None
        if isinstance(value, int | float) and not isinstance(value, bool):
            return self.number(key, default)
        return self.array(key, default)

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise ScenarioError(f"{self.where}: unknown key(s) {unknown}")


_REQUIRED = object()


# ---------------------------------------------------------------------- typed scenario
@dataclass(frozen=True)
class ArmSpec:
    """The arm: generated (``planar``/``snake``) or from a URDF file."""

    kind: str
    links: int | None = None
    link_length: float = 0.5
    urdf: Path | None = None
    tip: str | None = None
    root: str | None = None
    locked: Mapping[str, float] | None = None
    lower: float | None = None
    upper: float | None = None
    velocity: float | None = None
    initial: float | FloatArray = 0.0
    settle: bool = False
    radius: float = 0.0
    """The links' half thickness (m): every clearance is to the links' surfaces."""


@dataclass(frozen=True)
class ObstacleSpec:
    """One obstacle entry (a point, a line/wall, a box or a polygon), static or moving."""

    type: str
    params: dict[str, Any]
    path: FloatArray | None = None
    times: FloatArray | None = None


@dataclass(frozen=True)
class SolidSpec:
    """One solid obstacle (:mod:`hrqp.solids`) and the surface charge density of its field."""

    type: str
    params: dict[str, Any]
    density: float = 1.0


@dataclass(frozen=True)
class SelfCollisionSpec:
    """The chain against itself: the repulsion that joins ``V`` and the QP's rows."""

    min_gap: int = 2
    repulsion: bool = True
    k: float = 1.0
    link_charge: float = 1.0
    cutoff: float = 0.3
    rows: bool = True
    d_safe: float = 0.02
    d_influence: float = 0.15


@dataclass(frozen=True)
class LevelSpec:
    """A task of a level below the main task (``[[task.levels]]``)."""

    kind: str
    frame: str | int
    target: FloatArray
    weight: float = 1.0
    gain: float = 1.0


@dataclass(frozen=True)
class TaskSpec:
    """The main task and the levels below it.

    ``waypoints``: the tip position through piecewise-smooth waypoints; ``hold``: the tip where
    it starts; ``pose``: a frame's pose through waypoints (:mod:`hrqp.tasking`'s vectors);
    ``follow``: the body follows the leader along ``path`` at ``speed``.
    """

    kind: str
    waypoints: FloatArray | None = None
    times: FloatArray | None = None
    return_to_start: bool = False
    frame: str | int = "tip"
    position_weight: float = 1.0
    orientation_weight: float = 1.0
    path: FloatArray | None = None
    spline: bool = True
    speed: float = 0.1
    levels: tuple[LevelSpec, ...] = ()


@dataclass(frozen=True)
class ControllerSpec:
    """Which law or QP runs the arm, with its gains and (QP) solver and constraints."""

    law: str = "gradient_projection"
    task_gain: float = 10.0
    null_gain: float = 1.0
    solver: str = "osqp"
    d_safe: float | None = None
    d_influence: float = 0.5
    xi: float = 1.0
    clearance_fraction: float | None = 0.5


@dataclass(frozen=True)
class Scenario:
    """A validated scenario."""

    name: str
    dt: float
    duration: float
    arm: ArmSpec
    task: TaskSpec
    controller: ControllerSpec
    stiffness: float | FloatArray | None = 1.0
    relaxation: FloatArray | None = None
    electric_k: float = 1.0
    link_charge: float | FloatArray = 1.0
    obstacles: tuple[ObstacleSpec, ...] = ()
    solids: tuple[SolidSpec, ...] = ()
    self_collision: SelfCollisionSpec | None = None
    description: str = ""
    source: Path | None = field(default=None, compare=False)

    @property
    def steps(self) -> int:
        """Number of control ticks."""
        return max(1, round(self.duration / self.dt))

    def with_controller(self, law: str | None = None, solver: str | None = None) -> Scenario:
        """A copy with another law and/or solver."""
        spec = self.controller
        if law is not None:
            if law not in LAWS:
                raise ScenarioError(f"controller must be one of {LAWS}, got {law!r}")
            spec = replace(spec, law=law)
        if solver is not None:
            spec = replace(spec, solver=solver)
        return replace(self, controller=spec)

    def without_self_collision(self) -> Scenario:
        """A copy without the self-repulsion and self-clearance rows.

        The chain is still measured against itself: the comparison run of a self-collision
        scenario.
        """
        own = self.self_collision or SelfCollisionSpec()
        off = replace(own, repulsion=False, rows=False)
        return replace(self, name=f"{self.name}_no_self_collision", self_collision=off)

    def shortened(self, factor: float) -> Scenario:
        """A copy that runs ``factor`` of the duration with the task's times scaled alike."""
        task = self.task
        if task.times is not None:
            task = replace(task, times=task.times * factor)
        obstacles = tuple(
            replace(o, times=o.times * factor) if o.times is not None else o for o in self.obstacles
        )
        return replace(self, duration=self.duration * factor, task=task, obstacles=obstacles)


ROBOT_DATA = "example-robot-data:"
"""``[arm].urdf`` prefix naming a URDF of the ``example-robot-data`` package (its ``robots/``)."""


def _urdf_path(text: str, base: Path) -> Path:
    """``[arm].urdf``: relative to the scenario file, or ``example-robot-data:<robots path>``."""
    if not text.startswith(ROBOT_DATA):
        return (base / text).resolve()
    try:
        package = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:
        raise ScenarioError(
            f"[arm].urdf {text!r} needs the example-robot-data package "
            "(pip install example-robot-data)"
        ) from exc
    robots = Path(str(package.locate_file("cmeel.prefix/share/example-robot-data/robots")))
    return robots / text[len(ROBOT_DATA) :]


def _read_locked(table: _Table) -> dict[str, float] | None:
    """``[arm].locked``: a table of joint names and the values they are held at."""
    raw = table._get("locked", None)
    if raw is None:
        return None
    locked = _Table(raw, f"{table.where}.locked")
    values = {str(name): locked.number(name, _REQUIRED) for name in raw}
    locked.done()
    return values


def _read_arm(table: _Table, base: Path) -> ArmSpec:
    kind = table.text("kind", _REQUIRED, ("planar", "snake", "urdf"))
    urdf = None
    links = None
    if kind == "urdf":
        urdf = _urdf_path(table.text("urdf", _REQUIRED), base)
        if not urdf.is_file():
            raise ScenarioError(f"[arm].urdf: file not found: {urdf}")
    else:
        links = table.integer("links", _REQUIRED)
    spec = ArmSpec(
        kind=kind,
        links=links,
        link_length=table.number("link_length", 0.5, low=0.0, strict_low=True),
        urdf=urdf,
        tip=table.text("tip"),
        root=table.text("root"),
        locked=_read_locked(table),
        lower=table.number("lower"),
        upper=table.number("upper"),
        velocity=table.number("velocity", None, low=0.0, strict_low=True),
        initial=table.scalar_or_array("initial", 0.0),
        settle=table.boolean("settle", False),
        radius=table.number("radius", 0.0, low=0.0),
    )
    if kind != "urdf" and (spec.root is not None or spec.locked is not None):
        raise ScenarioError("[arm]: root and locked apply to kind = 'urdf' only")
    if spec.lower is not None and spec.upper is not None and spec.lower >= spec.upper:
        raise ScenarioError("[arm]: lower must be < upper")
    table.done()
    return spec


_OBSTACLE_KEYS = {
    "point": ("position", "charge", "radius"),
    "line": ("start", "end", "charge", "radius"),
    "wall": ("start", "end", "density", "radius"),
    "box": ("center", "size", "density", "radius"),
    "polygon": ("vertices", "density", "radius", "closed"),
}


def _read_obstacle(table: _Table) -> ObstacleSpec:
    kind = table.text("type", _REQUIRED, tuple(_OBSTACLE_KEYS))
    params: dict[str, Any] = {}
    for key in _OBSTACLE_KEYS[kind]:
        if key in ("charge", "density"):
            params[key] = table.number(key, 1.0, low=0.0)
        elif key == "radius":
            params[key] = table.number(key, 0.0, low=0.0)
        elif key == "closed":
            params[key] = table.boolean(key, True)
        elif key == "vertices":
            params[key] = table.array(key, _REQUIRED, ndim=2)
        else:
            params[key] = table.array(key, _REQUIRED)
    path = table.array("path", None, ndim=2)
    times = table.array("times", None)
    if (path is None) != (times is None):
        raise ScenarioError(f"{table.where}: a moving obstacle needs both path and times")
    if path is not None and (len(path) != len(times) or np.any(np.diff(times) <= 0)):
        raise ScenarioError(f"{table.where}: path and times must match, times increasing")
    if path is not None and kind != "point":
        raise ScenarioError(f"{table.where}: only point obstacles take a path")
    table.done()
    return ObstacleSpec(kind, params, path, times)


_SOLID_KEYS = {
    "sphere": ("center", "radius"),
    "box": ("center", "size", "rpy"),
    "capsule": ("start", "end", "radius"),
    "cylinder": ("start", "end", "radius"),
    "pipe": ("axis", "radius", "sides"),
    "mesh": ("file", "scale"),
}


def _read_solid(table: _Table, base: Path) -> SolidSpec:
    kind = table.text("type", _REQUIRED, tuple(_SOLID_KEYS))
    params: dict[str, Any] = {}
    for key in _SOLID_KEYS[kind]:
        if key == "radius":
            params[key] = table.number(key, _REQUIRED, low=0.0, strict_low=True)
        elif key == "scale":
            params[key] = table.number(key, 1.0, low=0.0, strict_low=True)
        elif key == "sides":
            params[key] = table.integer(key, 16, low=3)
        elif key == "file":
            params[key] = (base / table.text(key, _REQUIRED)).resolve()
            if not params[key].is_file():
                raise ScenarioError(f"{table.where}.file: file not found: {params[key]}")
        elif key == "rpy":
            params[key] = table.array(key, [0.0, 0.0, 0.0], width=3)
        else:
            params[key] = table.array(key, _REQUIRED, ndim=2 if key == "axis" else 1, width=3)
    density = table.number("density", 1.0, low=0.0)
    table.done()
    return SolidSpec(kind, params, density)


def _read_self_collision(table: _Table) -> SelfCollisionSpec:
    spec = SelfCollisionSpec(
        min_gap=table.integer("min_gap", 2, low=2),
        repulsion=table.boolean("repulsion", True),
        k=table.number("k", 1.0, low=0.0, strict_low=True),
        link_charge=table.number("link_charge", 1.0, low=0.0),
        cutoff=table.number("cutoff", 0.3, low=0.0, strict_low=True),
        rows=table.boolean("rows", True),
        d_safe=table.number("d_safe", 0.02, low=0.0),
        d_influence=table.number("d_influence", 0.15, low=0.0, strict_low=True),
    )
    if spec.d_safe >= spec.d_influence:
        raise ScenarioError("[self_collision]: d_safe must be < d_influence")
    table.done()
    return spec


def _frame(table: _Table, key: str) -> str | int:
    value = table._get(key, "tip")
    if isinstance(value, bool) or not isinstance(value, str | int):
        raise ScenarioError(f"{table.where}.{key} must be a frame name or a chain point index")
    return value


def _read_level(table: _Table) -> LevelSpec:
    spec = LevelSpec(
        kind=table.text("kind", "position", ("position",)),
        frame=_frame(table, "frame"),
        target=table.array("target", _REQUIRED),
        weight=table.number("weight", 1.0, low=0.0, strict_low=True),
        gain=table.number("gain", 1.0, low=0.0, strict_low=True),
    )
    table.done()
    return spec


def _read_task(table: _Table) -> TaskSpec:
    kind = table.text("kind", _REQUIRED, ("waypoints", "hold", "pose", "follow"))
    waypoints = times = path = None
    if kind in ("waypoints", "pose"):
        waypoints = table.array("waypoints", _REQUIRED, ndim=2)
        times = table.array("times", _REQUIRED)
        if len(times) != len(waypoints) or np.any(np.diff(times) <= 0) or times[0] != 0:
            raise ScenarioError("[task]: times must match waypoints, start at 0 and increase")
    if kind == "follow":
        path = table.array("path", _REQUIRED, ndim=2)
    raw_levels = table._get("levels", [])
    if not isinstance(raw_levels, list):
        raise ScenarioError("[task].levels must be an array of tables ([[task.levels]])")
    spec = TaskSpec(
        kind,
        waypoints,
        times,
        table.boolean("return_to_start", False),
        frame=_frame(table, "frame"),
        position_weight=table.number("position_weight", 1.0, low=0.0, strict_low=True),
        orientation_weight=table.number("orientation_weight", 1.0, low=0.0, strict_low=True),
        path=path,
        spline=table.boolean("spline", True),
        speed=table.number("speed", 0.1, low=0.0, strict_low=True),
        levels=tuple(
            _read_level(_Table(level, f"[[task.levels]] #{i + 1}"))
            for i, level in enumerate(raw_levels)
        ),
    )
    table.done()
    return spec


def _read_controller(table: _Table) -> ControllerSpec:
    spec = ControllerSpec(
        law=table.text("law", "gradient_projection", LAWS),
        task_gain=table.number("task_gain", 10.0, low=0.0),
        null_gain=table.number("null_gain", 1.0, low=0.0),
        solver=table.text("solver", "osqp"),
        d_safe=table.number("d_safe", None, low=0.0),
        d_influence=table.number("d_influence", 0.5, low=0.0, strict_low=True),
        xi=table.number("xi", 1.0, low=0.0, strict_low=True),
        clearance_fraction=table.number("clearance_fraction", 0.5, low=0.0, strict_low=True),
    )
    if spec.d_safe is not None and spec.d_safe >= spec.d_influence:
        raise ScenarioError("[controller]: d_safe must be < d_influence")
    table.done()
    return spec


def packaged_scenarios() -> dict[str, Path]:
    """The scenario files shipped with hrqp, by name (file stem)."""
    folder = Path(str(importlib.resources.files(SCENARIO_PACKAGE)))
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}


def find_scenario(scenario: str | Path) -> Path:
    """The file ``scenario`` names: a path, else a shipped scenario by name.

    ``"limits10"``, ``"limits10.toml"`` and ``"experiments/limits10.toml"`` name the shipped
    file when no such path exists from the working directory, so that every command of the
    README works from any directory.

    Raises
    ------
    ScenarioError
        Neither a file nor a shipped scenario; the message lists the shipped ones.
    """
    path = Path(scenario)
    if path.is_file():
        return path
    shipped = packaged_scenarios()
    name = path.stem if path.suffix == ".toml" else path.name
    if name in shipped:
        return shipped[name]
    raise ScenarioError(
        f"scenario {str(scenario)!r} is neither a file nor a shipped scenario "
        f"({', '.join(shipped)})"
    )


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (a path, or a shipped scenario's name).

    Raises
    ------
    ScenarioError
        Missing file, TOML syntax error, unknown key, wrong type or impossible value.
    """
    path = find_scenario(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario {str(path)!r}: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: invalid TOML: {exc}") from exc
    top = _Table(data, path.name)
    base = path.resolve().parent
    arm = _read_arm(_Table(top._get("arm", _REQUIRED), "[arm]"), base)
    task = _read_task(_Table(top._get("task", _REQUIRED), "[task]"))
    controller = _read_controller(_Table(top._get("controller", {}), "[controller]"))
    stiffness_table = _Table(top._get("stiffness", {}), "[stiffness]")
    stiffness = stiffness_table.scalar_or_array("K", 1.0)
    relaxation = stiffness_table.array("q0")
    stiffness_table.done()
    electric = _Table(top._get("electric", {}), "[electric]")
    electric_k = electric.number("k", 1.0, low=0.0, strict_low=True)
    link_charge = electric.scalar_or_array("link_charge", 1.0)
    electric.done()
    raw_obstacles = top._get("obstacles", [])
    if not isinstance(raw_obstacles, list):
        raise ScenarioError("obstacles must be an array of tables ([[obstacles]])")
    obstacles = tuple(
        _read_obstacle(_Table(o, f"[[obstacles]] #{i + 1}")) for i, o in enumerate(raw_obstacles)
    )
    raw_solids = top._get("solids", [])
    if not isinstance(raw_solids, list):
        raise ScenarioError("solids must be an array of tables ([[solids]])")
    solids = tuple(
        _read_solid(_Table(s, f"[[solids]] #{i + 1}"), base) for i, s in enumerate(raw_solids)
    )
    raw_self = top._get("self_collision", None)
    self_collision = None
    if raw_self is not None:
        self_collision = _read_self_collision(_Table(raw_self, "[self_collision]"))
    scenario = Scenario(
        name=top.text("name", path.stem),
        description=top.text("description", ""),
        dt=top.number("dt", _REQUIRED, low=0.0, strict_low=True),
        duration=top.number("duration", _REQUIRED, low=0.0, strict_low=True),
        arm=arm,
        task=task,
        controller=controller,
        stiffness=stiffness,
        relaxation=relaxation,
        electric_k=electric_k,
        link_charge=link_charge,
        obstacles=obstacles,
        solids=solids,
        self_collision=self_collision,
        source=path,
    )
    top.done()
    return scenario


# ---------------------------------------------------------------------- building
@dataclass
class Built:
    """Live objects of a scenario."""

    arm: Arm
    q_init: FloatArray
    potential: Potential
    obstacles: ObstacleSet
    controller: Any
    reference: Callable[[float], tuple[FloatArray, FloatArray | None]]
    measures: Any = None
    """A task scenario's controller, which measures its tasks (``None`` otherwise)."""
    solids: tuple[Solid, ...] = ()
    """The solid obstacles (static)."""
    link_radius: float = 0.0
    """The links' half thickness (m)."""
    self_collision: SelfCollisionSpec | None = None
    """The chain against itself, if the scenario asks for it."""

    @property
    def scene(self) -> SceneClearance:
        """What the run's clearances are measured to."""
        gap = None if self.self_collision is None else self.self_collision.min_gap
        return SceneClearance(self.arm, self.obstacles, self.solids, self.link_radius, gap)


def _make_arm(spec: ArmSpec) -> Arm:
    limits = {
        k: v
        for k, v in (("lower", spec.lower), ("upper", spec.upper), ("velocity", spec.velocity))
        if v is not None
    }
    if spec.kind == "planar":
        return Arm.planar(spec.links, spec.link_length, **limits)
    if spec.kind == "snake":
        return Arm.snake(spec.links, spec.link_length, **limits)
    if limits:
        raise ScenarioError("[arm]: limits come from the URDF for kind = 'urdf'")
    return Arm.from_urdf(spec.urdf, tip=spec.tip, root=spec.root, locked=spec.locked)


def _interpolator(times: FloatArray, points: FloatArray) -> Callable[[float], tuple]:
    """Piecewise minimum-jerk interpolation through ``points``: smooth, zero speed at each."""

    def at(t: float) -> tuple[FloatArray, FloatArray]:
        if t >= times[-1]:
            return points[-1].copy(), np.zeros(points.shape[1])
        i = int(np.searchsorted(times, t, side="right")) - 1
        span = times[i + 1] - times[i]
        s = (t - times[i]) / span
        blend = 10 * s**3 - 15 * s**4 + 6 * s**5
        rate = (30 * s**2 - 60 * s**3 + 30 * s**4) / span
        delta = points[i + 1] - points[i]
        return points[i] + blend * delta, rate * delta

    return at


def _make_obstacles(specs: tuple[ObstacleSpec, ...]) -> ObstacleSet:
    items: list[PointCharge | LineCharge] = []
    for spec in specs:
        p = spec.params
        if spec.type == "point":
            trajectory = None
            if spec.path is not None:
                move = _interpolator(spec.times, spec.path)
                trajectory = lambda t, move=move: move(t)[0]  # noqa: E731
            items.append(PointCharge(p["position"], p["charge"], p["radius"], trajectory))
        elif spec.type == "line":
            items.append(LineCharge(p["start"], p["end"], p["charge"], p["radius"]))
        elif spec.type == "wall":
            items.append(wall(p["start"], p["end"], p["density"], p["radius"]))
        elif spec.type == "box":
            items.extend(box(p["center"], p["size"], p["density"], radius=p["radius"]))
        else:
            items.extend(
                polygon(p["vertices"], p["density"], closed=p["closed"], radius=p["radius"])
            )
    return ObstacleSet(items)


def _make_solids(specs: tuple[SolidSpec, ...]) -> list[Solid]:
    """The solids, each with its spec (a pipe is several sections)."""
    made: list[Solid] = []
    for spec in specs:
        p = spec.params
        if spec.type == "sphere":
            made.append(Sphere(p["center"], p["radius"]))
        elif spec.type == "box":
            made.append(Box(p["center"], p["size"], pin.rpy.rpyToMatrix(p["rpy"])))
        elif spec.type in ("capsule", "cylinder"):
            kind = Capsule if spec.type == "capsule" else Cylinder
            made.append(kind(p["start"], p["end"], p["radius"]))
        elif spec.type == "pipe":
            made.extend(pipe(p["axis"], p["radius"], sides=p["sides"]))
        else:
            made.append(Mesh.load(p["file"], p["scale"]))
    return made


def _solid_charges(solids: list[Solid], specs: tuple[SolidSpec, ...]) -> ObstacleSet:
    """The solids' charges (:meth:`hrqp.solids.Solid.charges`) at each spec's density."""
    made = iter(solids)
    charges: list[PointCharge | LineCharge] = []
    for spec in specs:
        count = 1
        if spec.type == "pipe":
            count = len(spec.params["axis"]) - 1
        for _ in range(count):
            solid = next(made)
            if spec.density > 0.0:
                charges.extend(solid.charges(spec.density))
    return ObstacleSet(charges)


def build(scenario: Scenario) -> Built:
    """Instantiate a scenario's arm, potentials, obstacles, controller and reference.

    Raises
    ------
    ScenarioError
        When the pieces do not fit together (sizes, dimensions, unknown solver, ...).
    """
    try:
        return _build(scenario)
    except ScenarioError:
        raise
    except HrqpError as exc:
        raise ScenarioError(f"{scenario.name}: {exc}") from exc


def _build(scenario: Scenario) -> Built:
    arm = _make_arm(scenario.arm)
    theta = np.broadcast_to(np.asarray(scenario.arm.initial, dtype=float), (arm.nv,))
    if np.asarray(scenario.arm.initial).ndim and np.asarray(scenario.arm.initial).size != arm.nv:
        raise ScenarioError(f"[arm].initial needs {arm.nv} values")
    q_init = arm.configuration(theta)
    relaxation = q_init if scenario.relaxation is None else arm.configuration(scenario.relaxation)
    terms: list[Potential] = []
    if scenario.stiffness is not None:
        terms.append(StiffnessPotential(scenario.stiffness, relaxation, arm))
    obstacles = _make_obstacles(scenario.obstacles)
    if len(obstacles):
        terms.append(ElectricPotential(arm, obstacles, scenario.link_charge, scenario.electric_k))
    solids = _make_solids(scenario.solids)
    if solids and arm.task_dim != 3:
        raise ScenarioError("[[solids]] need a spatial arm (kind = 'snake' or a spatial URDF)")
    charges = _solid_charges(solids, scenario.solids)
    if len(charges):
        terms.append(ElectricPotential(arm, charges, scenario.link_charge, scenario.electric_k))
    own = scenario.self_collision
    if own is not None and own.repulsion:
        terms.append(
            SelfRepulsion(arm, own.k, own.link_charge, cutoff=own.cutoff, min_gap=own.min_gap)
        )
    potential = Field(terms) if len(terms) > 1 else terms[0]
    extra = {"solids": tuple(solids), "link_radius": scenario.arm.radius, "self_collision": own}
    task = scenario.task
    spec = scenario.controller
    if task.kind in ("pose", "follow") or task.levels:
        if scenario.arm.settle:
            raise ScenarioError("[arm].settle applies to tip-position tasks only")
        controller, reference = _task_controller(arm, potential, obstacles, scenario, q_init, extra)
        return Built(arm, q_init, potential, obstacles, controller, reference, controller, **extra)
    start = arm.tip_position(q_init)
    if task.kind == "hold":
        reference = lambda t: (start, None)  # noqa: E731
    else:
        waypoints = task.waypoints
        if waypoints.shape[1] != arm.task_dim:
            raise ScenarioError(f"[task].waypoints must be {arm.task_dim}-D for this arm")
        reference = _interpolator(task.times, waypoints)
    if scenario.arm.settle:
        obstacles.update(0.0)
        q_init = _settle(arm, potential, reference(0.0)[0], q_init, scenario.dt, spec)

    controller = make_controller(arm, potential, obstacles, spec, **extra)
    return Built(arm, q_init, potential, obstacles, controller, reference, **extra)


def _main_task(arm: Arm, task: TaskSpec, gain: float) -> Any:
    """The main task of a task scenario, and how its reference vectors are sized."""
    from hrqp.follow import FollowTheLeader, GuidePath
    from hrqp.tasks import PoseTask, PositionTask

    if task.kind == "follow":
        if task.path.shape[1] != arm.task_dim:
            raise ScenarioError(f"[task].path must be {arm.task_dim}-D for this arm")
        path = GuidePath(task.path, "spline" if task.spline else "polyline")
        return FollowTheLeader(arm, path, gain=gain)
    if task.kind == "pose":
        size = 3 if arm.is_planar else 6
        if task.waypoints.shape[1] != size:
            raise ScenarioError(f"[task].waypoints must have {size} columns for a pose task")
        return PoseTask(
            arm,
            task.frame,
            gain=gain,
            position_weight=task.position_weight,
            orientation_weight=task.orientation_weight,
        )
    return PositionTask(arm, task.frame, gain=gain)


def _task_controller(
    arm: Arm,
    potential: Potential,
    obstacles: ObstacleSet,
    scenario: Scenario,
    q: FloatArray,
    extra: Mapping[str, Any],
) -> tuple[Any, Callable[[float], tuple]]:
    """The hierarchical controller of a task scenario and its reference."""
    from hrqp.priorities import PriorityProjection
    from hrqp.qp.hierarchy import HierarchicalQP
    from hrqp.tasking import TaskController
    from hrqp.tasks import PositionTask

    task, spec = scenario.task, scenario.controller
    main = _main_task(arm, task, spec.task_gain)
    levels: list[list[Any]] = [[main]]
    for level in task.levels:
        if level.target.shape != (arm.task_dim,):
            raise ScenarioError(f"[[task.levels]].target must be {arm.task_dim}-D for this arm")
        below = PositionTask(arm, level.frame, level.target, gain=level.gain, weight=level.weight)
        levels.append([below])
    if spec.law == "gradient_projection":
        law: Any = PriorityProjection(arm, levels, potential, alpha=spec.null_gain)
    elif spec.law == "qp":
        if spec.solver not in ("clarabel", "osqp"):
            raise ScenarioError("[controller].solver must be clarabel or osqp for task levels")
        limits = _make_limits(arm, obstacles, spec, **extra)
        law = HierarchicalQP(
            arm, levels, potential, limits, alpha=spec.null_gain, solver=spec.solver
        )
    else:
        raise ScenarioError("task levels run with law = 'gradient_projection' or 'qp'")
    if task.kind == "follow":
        path = main.path
        reference = lambda t: (path.point(task.speed * t), None)  # noqa: E731
        return TaskController(arm, law, main, speed=task.speed), reference
    if task.kind == "pose":
        return TaskController(arm, law, main), _interpolator(task.times, task.waypoints)
    raise ScenarioError("[[task.levels]] need a pose or follow main task")


def _settle(
    arm: Arm,
    potential: Potential,
    target: FloatArray,
    q: FloatArray,
    dt: float,
    spec: ControllerSpec,
    *,
    max_seconds: float = 200.0,
    rate_tol: float = 1e-7,
    max_ticks: int | None = None,
) -> FloatArray:
    """Let the arm come to rest (eq. 11 held on ``target``): the equilibrium of eq. 4.

    Integrating the law itself, with its step control, is what a real start would do and is
    robust where the field's curvature makes a large-step search stall. The law runs with its
    null-space step control (:class:`~hrqp.laws.GradientProjection`): where the field's
    null-space curvature ``kappa`` makes the fixed step unstable (``null_gain dt kappa > 2``,
    long arms in a strong field) each tick takes the null-space gain ``alpha null_gain`` that
    keeps the flow stable and monotone, so the arm still comes to rest, at the same equilibrium.

    Rest: the rate eq. 11 itself commands (before any step control) is below ``rate_tol``
    (rad/s). Budget: ``max_seconds`` of null-space flow, each tick counting ``alpha dt`` (a
    shortened tick advances the flow by less), but no more than ``max_ticks`` ticks (default:
    ten times ``max_seconds / dt``). Running out of either raises :class:`ScenarioError`.
    """
    law = GradientProjection(
        arm,
        potential,
        null_gain=spec.null_gain,
        task_gain=spec.task_gain,
        clearance_fraction=spec.clearance_fraction,
    )
    ticks = 10 * round(max_seconds / dt) if max_ticks is None else max_ticks
    flow = 0.0

    def rested(sample: Sample) -> bool:
        nonlocal flow
        if law.rate < rate_tol:
            return True
        flow += law.null_scale * dt
        return flow >= max_seconds  # out of flow budget: stopped, not at rest

    end = run_loop(law, q, lambda t: (target, None), dt, ticks, until=rested)
    rate = law.rate
    if end.stopped and rate < rate_tol:
        return end.q
    raise ScenarioError(
        f"the arm did not come to rest within {max_seconds} s (|qdot| = "
        f"{rate:.2e} rad/s); check the initial configuration"
    )


def make_controller(
    arm: Arm,
    potential: Potential,
    obstacles: ObstacleSet,
    spec: ControllerSpec,
    *,
    fallback: str | None = "clarabel",
    solids: tuple[Solid, ...] = (),
    link_radius: float = 0.0,
    self_collision: SelfCollisionSpec | None = None,
) -> Any:
    """The law or QP controller that ``spec`` names (``fallback``: the QP's second backend).

    A QP's rows: the charged obstacles' and the solids' clearance (with ``spec.d_safe``) and
    the chain's own (``self_collision.rows``), all to links ``link_radius`` thick.
    """
    common = {"task_gain": spec.task_gain, "clearance_fraction": spec.clearance_fraction}
    if spec.law == "pseudo_inverse":
        return PseudoInverse(arm, task_gain=spec.task_gain)
    if spec.law == "gradient_projection":
        return GradientProjection(arm, potential, null_gain=spec.null_gain, **common)
    if spec.law == "impedance":
        return ImpedanceExtrapolation(arm, potential, task_gain=spec.task_gain)
    from hrqp.qp import QPController

    limits = _make_limits(arm, obstacles, spec, solids, link_radius, self_collision)
    return QPController(
        arm, potential, spec.solver, limits, null_gain=spec.null_gain, fallback=fallback, **common
    )


def _make_limits(
    arm: Arm,
    obstacles: ObstacleSet,
    spec: ControllerSpec,
    solids: tuple[Solid, ...] = (),
    link_radius: float = 0.0,
    self_collision: SelfCollisionSpec | None = None,
) -> list[Any]:
    """The QP's limits: the URDF's speed and position limits, the clearance rows if asked."""
    from hrqp.qp import (
        ClearanceLimit,
        PositionLimit,
        SelfClearanceLimit,
        SolidClearanceLimit,
        VelocityLimit,
    )

    limits: list[Any] = [VelocityLimit(arm), PositionLimit(arm)]
    damper = {
        "safety_distance": spec.d_safe,
        "influence_distance": spec.d_influence,
        "gain": spec.xi,
        "link_radius": link_radius,
    }
    if spec.d_safe is not None and len(obstacles):
        limits.append(ClearanceLimit(arm, obstacles, **damper))
    if spec.d_safe is not None and solids:
        limits.append(SolidClearanceLimit(arm, solids, **damper))
    if self_collision is not None and self_collision.rows:
        own = self_collision
        limits.append(
            SelfClearanceLimit(
                arm,
                safety_distance=own.d_safe,
                influence_distance=own.d_influence,
                gain=spec.xi,
                link_radius=link_radius,
                min_gap=own.min_gap,
            )
        )
    return limits
