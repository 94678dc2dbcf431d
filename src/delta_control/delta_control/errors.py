"""Exceptions raised by the ROS-free delta robot model and controller core."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Iterable, Sequence


def _fmt_vec(values: Iterable[float]) -> str:
    """Format a short vector for an error message."""
    return '(' + ', '.join(f'{float(v):.6g}' for v in values) + ')'


class DeltaControlError(Exception):
    """Base class of every error raised by delta_control."""


class ParameterError(DeltaControlError, ValueError):
    """A model, controller or gain parameter is invalid (the message names the field)."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        """Record the offending field, its value and the rule it breaks."""
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f'invalid parameter {field}={value!r}: {reason}')


def check_fields(obj: Any, positive: Sequence[str], non_negative: Sequence[str],
                 error: type[ParameterError] = ParameterError, floats_only: bool = False) -> None:
    """Coerce the fields of a frozen parameter dataclass to float and check them.

    Every field (with floats_only, only those annotated float) must be a finite real
    number; those named in positive must be > 0, in non_negative >= 0. A broken rule
    raises ``error(field, value, reason)``.
    """
    for f in dataclasses.fields(obj):
        if floats_only and f.type not in ('float', float):
            continue
        value = getattr(obj, f.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise error(f.name, value, 'must be a real number')
        if not math.isfinite(value):
            raise error(f.name, value, 'must be finite')
        object.__setattr__(obj, f.name, float(value))
    for name in positive:
        if getattr(obj, name) <= 0.0:
            raise error(name, getattr(obj, name), 'must be > 0')
    for name in non_negative:
        if getattr(obj, name) < 0.0:
            raise error(name, getattr(obj, name), 'must be >= 0')


class KinematicsError(DeltaControlError):
    """Base class of kinematic failures."""


class UnreachableError(KinematicsError, ValueError):
    """A task-space point or segment (frame delta_base, z down) is outside the workspace."""

    def __init__(self, point: Iterable[float], condition: str) -> None:
        """Record the point (m, delta_base, z down) and the failed condition."""
        self.point = tuple(float(v) for v in point)
        self.condition = condition
        super().__init__(
            f'point z={_fmt_vec(self.point)} m (delta_base, z down) is unreachable: {condition}')


class SingularityError(KinematicsError):
    """A configuration is (numerically) singular: a Jacobian lost rank."""

    def __init__(self, message: str, rcond: float = float('nan')) -> None:
        """Record the message and the reciprocal condition number found."""
        self.rcond = rcond
        super().__init__(message)


class ForwardKinematicsError(KinematicsError):
    """Newton forward kinematics (paper eq. 7) did not produce a trustworthy pose."""

    def __init__(self, y: Iterable[float], residual: float, reason: str,
                 iterations: int = 0) -> None:
        """Record the servo angles, the final residual |h|_inf (m) and the reason."""
        self.y = tuple(float(v) for v in y)
        self.residual = float(residual)
        self.reason = reason
        self.iterations = iterations
        super().__init__(
            f'forward kinematics failed for y={_fmt_vec(self.y)} rad after {iterations} '
            f'iterations, residual |h|_inf={self.residual:.3e} m: {reason}')


class ForwardKinematicsSingularityError(ForwardKinematicsError, SingularityError):
    """Forward kinematics stopped because dh/dx is ill-conditioned (type-2 singularity)."""

    def __init__(self, y: Iterable[float], residual: float, reason: str,
                 iterations: int = 0, rcond: float = float('nan')) -> None:
        """Record the servo angles, residual, reason and the reciprocal condition of dh/dx."""
        ForwardKinematicsError.__init__(self, y, residual, reason, iterations)
        self.rcond = rcond


class ConstraintViolationError(DeltaControlError):
    """The simulated state drifted off the closure constraint h(q) = 0."""

    def __init__(self, h_norm: float, hdot_norm: float, limit: float) -> None:
        """Record |h|_inf (m), |H v|_inf (m/s) and the limit that was exceeded."""
        self.h_norm = float(h_norm)
        self.hdot_norm = float(hdot_norm)
        self.limit = float(limit)
        super().__init__(
            f'constraint violated: |h|_inf={self.h_norm:.3e} m, |H v|_inf={self.hdot_norm:.3e} '
            f'm/s (limit {self.limit:.3e} m)')
