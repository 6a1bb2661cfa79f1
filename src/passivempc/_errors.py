"""Exceptions raised by passivempc.

They subclass the built-in exceptions callers already catch (`ValueError`,
`TypeError`, `RuntimeError`), so code can catch broadly or narrowly.
"""

from __future__ import annotations


class PassiveMPCError(Exception):
    """The base class of every exception raised by passivempc (catch it to catch them all)."""


class InvalidArgumentError(PassiveMPCError, ValueError):
    """An argument has a value the library cannot use (NaN, wrong sign, bad bounds...); a `ValueError`.

    The message names the argument and says what to pass instead.
    """


class DimensionError(InvalidArgumentError):
    """An array or model has the wrong shape or the wrong number of signals; an `InvalidArgumentError`."""


class UnknownOptionError(PassiveMPCError, TypeError):
    """An option name that the receiving object does not know (e.g. a raw IPOPT or HPIPM option); a `TypeError`."""


class InfeasibleProblemError(PassiveMPCError, RuntimeError):
    """The first problem P(x0, z0) of eq. (6) could not be solved; a `RuntimeError`.

    Raised by `PassiveMPC.step` (hence `simulate`) for the first solve of a run, which has no plan
    to fall back on, and by `passivempc.tuning.tune_passivity`. The message lists the worst
    residuals.

    **Parameters**

    - `message`: the text of the error.
    - `residuals`: the worst constraint residuals as (name, violation) pairs, kept as
      `exc.residuals`; None (the default): [].
    """

    def __init__(self, message: str, residuals: list[tuple[str, float]] | None = None):
        super().__init__(message)
        self.residuals = residuals or []
