"""The sets and the target of P(x, z) (eq. 6): boxes X and U, the equilibrium (x_bar, u_bar), and
the exact penalty that softens X (:class:`SoftBounds`, an option; the paper's X is hard).

Shared by :mod:`passivempc.ocp` and :mod:`passivempc.terminal` (neither imports the other's
problem objects through these).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._errors import InvalidArgumentError
from ._validation import vector

__all__ = ["Box", "Equilibrium", "SoftBounds"]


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


@dataclass(frozen=True, eq=False)
class SoftBounds:
    """An exact penalty on leaving the state box X: ``PassiveOCP(soft_state_bounds=SoftBounds(...))``.

    Every finite bound of X at the nodes k = 1..N becomes lb - sigma_l <= x_k <= ub + sigma_u with
    slacks sigma >= 0 that cost

        linear' (sigma_l + sigma_u) + 1/2 quadratic' (sigma_l^2 + sigma_u^2)

    (per state: a scalar applies to every state). The L1 term makes the penalty exact: wherever the
    problem with hard X is feasible and ``linear`` exceeds its largest bound multiplier, the soft
    problem has the same solution. There is no default weight, because the multipliers scale
    with the cost: on the paper's arm from rest the largest is 1.6e4 (q2, N = 175), so 1e5 is
    exact there and 1e4 is not. A controller warns when a plan leaves X. Where X cannot be kept (a mismatched plant pushed against a
    bound), the plan leaves X by as little as the weights make worthwhile instead of the problem
    becoming infeasible. z <= beta, the input bounds U and the terminal condition stay hard.
    ``quadratic`` (>= 0) adds curvature, which makes the violated plan unique and better scaled.
    ``tolerance``: a plan that leaves X by no more than this is within the solvers' accuracy (an
    interior point ends about mu / linear outside); beyond it the step counts as leaving X
    (``soft_bound_steps`` in the summary) and the controller warns once per run.
    """

    linear: np.ndarray | float
    quadratic: np.ndarray | float = 0.0
    tolerance: float = 1e-6

    def __post_init__(self):
        for name in ("linear", "quadratic"):
            arr = np.asarray(getattr(self, name), dtype=float) if _numeric(getattr(self, name)) else None
            if arr is None or arr.ndim > 1 or arr.size == 0 or not np.all(np.isfinite(arr)):
                raise InvalidArgumentError(
                    f"SoftBounds({name}={getattr(self, name)!r}); give a finite weight per state or one for all states"
                )
            if name == "linear" and np.any(arr <= 0):
                raise InvalidArgumentError(
                    f"SoftBounds(linear={getattr(self, name)!r}) must be > 0: the L1 weight makes the penalty exact; "
                    "pick it above the bound multipliers of the hard problem (e.g. 1e4)"
                )
            if np.any(arr < 0):
                raise InvalidArgumentError(f"SoftBounds(quadratic={getattr(self, name)!r}) must be >= 0")
            object.__setattr__(self, name, arr)
        tol = self.tolerance
        if isinstance(tol, bool) or not isinstance(tol, (int, float, np.floating)) or not np.isfinite(tol) or tol < 0:
            raise InvalidArgumentError(f"SoftBounds(tolerance={tol!r}) must be a finite number >= 0, such as 1e-6")

    def weights(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        """(linear, quadratic) as one weight per state of a model with ``size`` states."""
        out = []
        for name in ("linear", "quadratic"):
            arr = getattr(self, name)
            if arr.ndim == 0:
                arr = np.full(size, float(arr))
            elif arr.size != size:
                raise InvalidArgumentError(
                    f"SoftBounds({name}=...) has {arr.size} weights but the model has {size} states; give one per state or a scalar"
                )
            out.append(arr.astype(float))
        return out[0], out[1]


def _numeric(value) -> bool:
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True
