"""The project's exceptions: one base class, specific subclasses.

Messages say what was expected and what arrived; where a name was wrong they list the valid names.
Modules may define further subclasses of these next to the code that raises them.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "HandoverSimError",
    "InvalidInputError",
    "ShapeError",
    "UnknownNameError",
    "NotFittedError",
    "NumericalError",
    "NotPositiveDefiniteError",
    "FileFormatError",
    "RenderError",
    "GLUnavailableError",
    "FrameSizeError",
    "PhysicsError",
    "UnreachableError",
    "PhaseModelError",
    "ModelElementError",
]


class HandoverSimError(Exception):
    """Base class of every error raised by handover_sim."""


class InvalidInputError(HandoverSimError, ValueError):
    """An argument has a bad value (NaN/inf where not allowed, dt <= 0, too few demos, ...)."""


class ShapeError(InvalidInputError):
    """An array has the wrong shape or number of dimensions."""


class UnknownNameError(HandoverSimError, KeyError):
    """A name (joint, site, camera, method, ...) is not one of the valid names."""

    def __init__(self, kind: str, name: object, valid: Iterable[str]):
        self.kind, self.name, self.valid = kind, name, sorted(str(v) for v in valid)
        super().__init__(f"unknown {kind} {name!r}; valid names: {', '.join(self.valid)}")

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class NotFittedError(HandoverSimError, RuntimeError):
    """A model was used before `fit` (or `load`)."""


class NumericalError(HandoverSimError, ArithmeticError):
    """A numerical procedure failed (non-finite values, no convergence)."""


class NotPositiveDefiniteError(NumericalError):
    """A covariance stayed non positive definite after the largest jitter."""


class FileFormatError(HandoverSimError, OSError):
    """A file is corrupt, foreign, or of an unsupported schema version."""


class RenderError(HandoverSimError, RuntimeError):
    """Offscreen rendering failed."""


class GLUnavailableError(RenderError):
    """No OpenGL context could be made (MUJOCO_GL unset or its library missing)."""


class FrameSizeError(RenderError, ValueError):
    """A requested frame is larger than the model's offscreen buffer."""


class PhysicsError(HandoverSimError, RuntimeError):
    """The simulation raised a MuJoCo warning or diverged."""


class UnreachableError(HandoverSimError, ValueError):
    """A target (handover place) cannot be reached by the arm."""


class PhaseModelError(InvalidInputError):
    """A phase model cannot be integrated (non-finite or unusable phase parameters)."""


class ModelElementError(HandoverSimError, KeyError):
    """The MJCF lacks an element the scene needs (or has it in an unusable form); raised by `handover_sim.sim`.

    Attributes
    ----------
    kind : str
        The element's kind ("joint", "body", "frame", ...).
    name : str
        The element's name.
    """

    def __init__(self, kind: str, name: str, problem: str = "is missing"):
        super().__init__(kind, name, problem)
        self.kind, self.name, self.problem = kind, name, problem

    def __str__(self) -> str:  # KeyError would quote the message
        return f"MJCF {self.kind} {self.name!r} {self.problem}"
