"""Typed exceptions raised by hrqp.

Every error that hrqp raises for bad input derives from :class:`HrqpError`, so callers can catch
the whole family at once, and from the matching built-in (``ValueError``, ``TypeError``,
``FileNotFoundError``) so generic handlers keep working. Messages name the offending argument.
"""

from __future__ import annotations


class HrqpError(Exception):
    """Base class of every error raised by hrqp."""


class ModelError(HrqpError, ValueError):
    """A robot description that hrqp cannot turn into a serial chain."""


class URDFError(ModelError):
    """Unreadable, malformed or unsupported URDF text."""


class UnknownFrameError(ModelError, KeyError):
    """A tip link or frame name that the model does not contain."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class InputTypeError(HrqpError, TypeError):
    """An input of the wrong kind: text, a complex number or an object where reals are needed."""


class ShapeError(HrqpError, ValueError):
    """An array with the wrong shape for the model it is used with."""


class NonFiniteError(HrqpError, ValueError):
    """An input, or a result computed from the inputs, that holds NaN or inf."""


class ParameterError(HrqpError, ValueError):
    """A parameter outside its valid range (a non-SPD stiffness, a negative gain, ...)."""


class ContactError(HrqpError, ValueError):
    """A link touches a point charge, where the Coulomb potential is infinite."""


class SolverError(HrqpError, RuntimeError):
    """A QP backend that is unknown, not installed, unusable, or given settings it rejects."""


class ScenarioError(HrqpError, ValueError):
    """An invalid scenario file: unknown keys, wrong types, missing files, impossible values."""
