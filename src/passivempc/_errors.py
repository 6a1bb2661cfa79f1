"""Exceptions raised by passivempc.

They subclass the built-in exceptions callers already catch (``ValueError``,
``TypeError``, ``RuntimeError``), so code can catch broadly or narrowly.
"""

from __future__ import annotations


class PassiveMPCError(Exception):
    """Base class of every exception raised by passivempc."""


class InvalidArgumentError(PassiveMPCError, ValueError):
    """An argument has a value the library cannot use (NaN, wrong sign, bad bounds...)."""


class DimensionError(InvalidArgumentError):
    """An array or model has the wrong shape or the wrong number of signals."""


class UnknownOptionError(PassiveMPCError, TypeError):
    """An option name that the receiving object does not know."""


class InfeasibleProblemError(PassiveMPCError, RuntimeError):
    """The first problem P(x0, z0) could not be solved; the message lists the worst residuals."""

    def __init__(self, message: str, residuals: list[tuple[str, float]] | None = None):
        super().__init__(message)
        self.residuals = residuals or []
