"""URDF generators for the hyper-redundant arms of the paper and their spatial cousins.

The generated files are ordinary URDF: every link is a rigid rod of length ``L`` along its local
x axis, every joint sits at the end of the previous rod, and a fixed joint carries a frame named
``tip`` at the end of the last rod. Pinocchio (or any URDF consumer) reads them as they are.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

import numpy as np

from hrqp._validation import per_joint, real_number
from hrqp.errors import ParameterError

__all__ = ["ChainSpec", "planar_urdf", "snake_urdf"]


@dataclass(frozen=True)
class ChainSpec:
    """Geometry and limits of a generated chain.

    Parameters
    ----------
    link_lengths
        Length of each link in metres, one per joint.
    axes
        Joint axis of each joint in its own frame, one of ``"x"``, ``"y"``, ``"z"``.
    lower, upper
        Joint position limits in radians.
    velocity
        Joint velocity limit in rad/s.
    effort
        Joint effort limit in N m (URDF requires one; hrqp does not use it).
    link_mass
        Mass of each rod in kg, for tools that need inertias.
    """

    link_lengths: tuple[float, ...]
    axes: tuple[str, ...]
    lower: float
    upper: float
    velocity: float
    effort: float = 10.0
    link_mass: float = 0.1

    def __post_init__(self) -> None:
        for name in ("lower", "upper", "velocity", "effort", "link_mass"):
            object.__setattr__(self, name, real_number(getattr(self, name), name))
        if len(self.link_lengths) == 0:
            raise ParameterError("a chain needs at least one link")
        if len(self.axes) != len(self.link_lengths):
            raise ParameterError("one axis per link is needed")
        if not all(np.isfinite(v) and v > 0 for v in self.link_lengths):
            raise ParameterError(f"link lengths must be finite and > 0, got {self.link_lengths}")
        if not (np.isfinite(self.lower) and np.isfinite(self.upper) and self.lower < self.upper):
            raise ParameterError(f"need finite lower < upper, got {self.lower}, {self.upper}")
        if not (np.isfinite(self.velocity) and self.velocity > 0):
            raise ParameterError(f"velocity limit must be finite and > 0, got {self.velocity}")
        if any(a not in ("x", "y", "z") for a in self.axes):
            raise ParameterError(f"axes must be 'x', 'y' or 'z', got {self.axes}")


_AXIS_XYZ = {"x": "1 0 0", "y": "0 1 0", "z": "0 0 1"}


def _fmt(value: float) -> str:
    # repr() round-trips floats exactly, so regenerated files are byte-identical.
    return repr(float(value))


def _link_xml(name: str, length: float, mass: float) -> str:
    # Uniform rod along x: I_yy = I_zz = m L^2 / 12 about its centre.
    inertia = mass * length * length / 12.0
    return (
        f"  <link name={quoteattr(name)}>\n"
        f"    <inertial>\n"
        f'      <origin xyz="{_fmt(length / 2)} 0 0" rpy="0 0 0"/>\n'
        f'      <mass value="{_fmt(mass)}"/>\n'
        f'      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="{_fmt(inertia)}" iyz="0"'
        f' izz="{_fmt(inertia)}"/>\n'
        f"    </inertial>\n"
        f"  </link>\n"
    )


def chain_urdf(spec: ChainSpec, name: str) -> str:
    """Return the URDF text of a serial chain described by ``spec``.

    Joint ``j{i}`` (revolute) connects link ``link{i-1}`` (or ``base``) to ``link{i}``; its origin
    is at the end of the previous link. A fixed joint ``tip_joint`` places link ``tip`` at the end
    of the last link.
    """
    parts = [f'<?xml version="1.0"?>\n<robot name={quoteattr(name)}>\n', '  <link name="base"/>\n']
    parent = "base"
    offset = 0.0
    for i, (length, axis) in enumerate(zip(spec.link_lengths, spec.axes, strict=True)):
        child = f"link{i}"
        parts.append(_link_xml(child, length, spec.link_mass))
        parts.append(
            f'  <joint name="j{i}" type="revolute">\n'
            f'    <parent link="{parent}"/>\n'
            f'    <child link="{child}"/>\n'
            f'    <origin xyz="{_fmt(offset)} 0 0" rpy="0 0 0"/>\n'
            f'    <axis xyz="{_AXIS_XYZ[axis]}"/>\n'
            f'    <limit lower="{_fmt(spec.lower)}" upper="{_fmt(spec.upper)}"'
            f' velocity="{_fmt(spec.velocity)}" effort="{_fmt(spec.effort)}"/>\n'
            f"  </joint>\n"
        )
        parent, offset = child, length
    parts.append('  <link name="tip"/>\n')
    parts.append(
        f'  <joint name="tip_joint" type="fixed">\n'
        f'    <parent link="{parent}"/>\n'
        f'    <child link="tip"/>\n'
        f'    <origin xyz="{_fmt(offset)} 0 0" rpy="0 0 0"/>\n'
        f"  </joint>\n"
    )
    parts.append("</robot>\n")
    return "".join(parts)


def _lengths(n_links: int, link_length: float | Sequence[float]) -> tuple[float, ...]:
    if isinstance(n_links, bool) or not isinstance(n_links, numbers.Integral) or n_links < 1:
        raise ParameterError(f"n_links must be a positive integer, got {n_links!r}")
    lengths = per_joint(link_length, int(n_links), "link_length")
    return tuple(lengths.tolist())


def planar_urdf(
    n_links: int,
    link_length: float | Sequence[float] = 0.5,
    *,
    lower: float = -np.pi,
    upper: float = np.pi,
    velocity: float = 2.0,
    name: str | None = None,
) -> str:
    """URDF of a planar chain of ``n_links`` revolute joints about z (the paper's arms).

    Parameters
    ----------
    n_links
        Number of links (= joints).
    link_length
        Link length in metres, one value or one per link.
    lower, upper
        Joint position limits in radians.
    velocity
        Joint velocity limit in rad/s.
    name
        Robot name; ``planar{n_links}`` by default.
    """
    lengths = _lengths(n_links, link_length)
    spec = ChainSpec(lengths, ("z",) * len(lengths), lower, upper, velocity)
    return chain_urdf(spec, name or f"planar{len(lengths)}")


def snake_urdf(
    n_links: int,
    link_length: float | Sequence[float] = 0.5,
    *,
    lower: float = -np.pi / 2,
    upper: float = np.pi / 2,
    velocity: float = 2.0,
    name: str | None = None,
) -> str:
    """URDF of a spatial snake: joints alternate yaw (z) and pitch (y) axes.

    Parameters are those of :func:`planar_urdf`; the name defaults to ``snake{n_links}``.
    """
    lengths = _lengths(n_links, link_length)
    axes = tuple("z" if i % 2 == 0 else "y" for i in range(len(lengths)))
    spec = ChainSpec(lengths, axes, lower, upper, velocity)
    return chain_urdf(spec, name or f"snake{len(lengths)}")
