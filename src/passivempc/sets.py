"""The sets and the target of P(x, z) (eq. 6): boxes X and U, and the equilibrium (x_bar, u_bar).

Shared by :mod:`passivempc.ocp` and :mod:`passivempc.terminal` (neither imports the other's
problem objects through these).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._errors import InvalidArgumentError
from ._validation import vector

__all__ = ["Box", "Equilibrium"]


@dataclass(frozen=True, eq=False)
class Box:
    """A box {v : lower <= v <= upper}; entries may be +-inf."""

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self):
        lo = vector("Box.lower", self.lower, allow_inf=True)
        hi = vector("Box.upper", self.upper, lo.shape[0], allow_inf=True)
        empty = np.flatnonzero((lo == np.inf) | (hi == -np.inf))
        if empty.size:
            i = int(empty[0])
            raise InvalidArgumentError(
                f"Box: [{lo[i]}, {hi[i]}] at entry {i} contains no real number; use -inf as a lower and +inf as an upper bound"
            )
        bad = np.flatnonzero(lo > hi)
        if bad.size:
            i = int(bad[0])
            raise InvalidArgumentError(
                f"Box: lower[{i}] = {lo[i]} is above upper[{i}] = {hi[i]}; swap them or fix the bounds"
            )
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    @classmethod
    def symmetric(cls, bound) -> Box:
        b = np.abs(vector("bound", bound, allow_inf=True))
        return cls(-b, b)

    @classmethod
    def unbounded(cls, size: int) -> Box:
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
            raise InvalidArgumentError(f"Box.unbounded(size={size!r}); give the number of entries, an integer >= 1")
        return cls(np.full(size, -np.inf), np.full(size, np.inf))

    @property
    def size(self) -> int:
        return self.lower.shape[0]

    def violation(self, values) -> np.ndarray:
        """Amount by which each row of ``values`` leaves the box (0 inside)."""
        v = np.atleast_2d(np.asarray(values, dtype=float))
        return np.maximum(np.maximum(self.lower - v, v - self.upper), 0.0).max(axis=-1)

    def contains(self, values, tol: float = 0.0) -> bool:
        return bool(np.all(self.violation(values) <= tol))


@dataclass(frozen=True, eq=False)
class Equilibrium:
    """The target pair (x_bar, u_bar) with f(x_bar, u_bar) = 0."""

    state: np.ndarray
    input: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "state", vector("equilibrium.state", self.state))
        object.__setattr__(self, "input", vector("equilibrium.input", self.input))
