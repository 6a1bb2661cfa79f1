"""The sets and the target of P(x, z) (eq. 6): boxes X and U, the equilibrium (x_bar, u_bar), and
the exact penalty that softens X (`SoftBounds`, an option; the paper's X is hard).

Shared by `passivempc.ocp` and `passivempc.terminal` (neither imports the other's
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
    """A box {v : lower <= v <= upper}, the form of the sets X and U of eq. (6); entries may be +-inf.

    **Parameters**

    - `lower`: the lower bounds, one per entry; -inf: none.
    - `upper`: the upper bounds, as many as `lower`; +inf: none. lower <= upper entrywise (equal:
      the entry is fixed).

    **Raises**

    - `DimensionError`: if `lower` and `upper` differ in length or are not 1-D.
    - `InvalidArgumentError`: if a bound is NaN or not numeric, lower > upper somewhere, or an
      entry holds no real number (lower = +inf or upper = -inf).
    """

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
        """The box [-|bound|, |bound|] entrywise.

        **Parameters**

        - `bound`: the half-widths, one per entry (their signs are ignored; inf: unbounded).

        **Raises**

        - `InvalidArgumentError`: if an entry is NaN or not numeric.
        """
        b = np.abs(vector("bound", bound, allow_inf=True))
        return cls(-b, b)

    @classmethod
    def unbounded(cls, size: int) -> Box:
        """The box (-inf, inf)^size (no bounds).

        **Raises**

        - `InvalidArgumentError`: if `size` is not an integer >= 1.
        """
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
            raise InvalidArgumentError(f"Box.unbounded(size={size!r}); give the number of entries, an integer >= 1")
        return cls(np.full(size, -np.inf), np.full(size, np.inf))

    @property
    def size(self) -> int:
        """The number of entries."""
        return self.lower.shape[0]

    def violation(self, values) -> np.ndarray:
        """The amount by which each row of `values` leaves the box (max over entries; 0 inside).

        **Parameters**

        - `values`: one point (a vector of `size` entries) or a 2-D array with one point per row.

        **Returns**

        - A 1-D array with one violation >= 0 per row.
        """
        v = np.atleast_2d(np.asarray(values, dtype=float))
        return np.maximum(np.maximum(self.lower - v, v - self.upper), 0.0).max(axis=-1)

    def contains(self, values, tol: float = 0.0) -> bool:
        """Whether every row of `values` lies in the box, each entry to within `tol` (default 0)."""
        return bool(np.all(self.violation(values) <= tol))


@dataclass(frozen=True, eq=False)
class Equilibrium:
    """The target pair (x_bar, u_bar) with f(x_bar, u_bar) = 0: the paper's zero equilibrium of eq. (6), moved.

    The paper's x(T) = 0 becomes x(T) = x_bar and its supply is written in deviations from
    (u_bar, y_bar = h(x_bar)) (Remark 2). `PassiveOCP` checks that the pair lies in X x U and is an
    equilibrium of the model.

    **Parameters**

    - `state`: x_bar, one finite number per state.
    - `input`: u_bar, one finite number per input.

    **Raises**

    - `InvalidArgumentError`: if an entry is NaN, inf or not numeric.
    - `DimensionError`: if `state` or `input` is not a vector.
    """

    state: np.ndarray
    input: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "state", vector("equilibrium.state", self.state))
        object.__setattr__(self, "input", vector("equilibrium.input", self.input))


@dataclass(frozen=True, eq=False)
class SoftBounds:
    """An exact penalty on leaving the state box X of eq. (6): `PassiveOCP(soft_state_bounds=SoftBounds(...))`.

    Every finite bound of X at the nodes k = 1..N becomes lb - sigma_l <= x_k <= ub + sigma_u with
    slacks sigma >= 0 that cost

        linear' (sigma_l + sigma_u) + 1/2 quadratic' (sigma_l^2 + sigma_u^2)

    (per state: a scalar applies to every state). The L1 term makes the penalty exact: wherever the
    problem with hard X is feasible and `linear` exceeds its largest bound multiplier, the soft
    problem has the same solution. There is no default weight, because the multipliers scale
    with the cost: on the paper's arm from rest the largest is 1.6e4 (q2, N = 175), so 1e5 is
    exact there and 1e4 is not. A controller warns when a plan leaves X. Where X cannot be kept (a
    mismatched plant pushed against a bound), the plan leaves X by as little as the weights make
    worthwhile instead of the problem becoming infeasible. z <= beta, the input bounds U and the
    terminal condition stay hard. Solved by `Ipopt` (slacks appended to w) and `SQP(qp=StageIPM())`
    (slacks eliminated); `Hpipm` takes no soft bounds.

    **Parameters**

    - `linear`: the L1 weight, > 0: one per state or a scalar for every state; no default (pick it
      above the hard problem's largest bound multiplier).
    - `quadratic`: the weight of 1/2 sigma^2, >= 0, one per state or a scalar; default 0. It adds
      curvature, which makes the violated plan unique and better scaled.
    - `tolerance`: a plan that leaves X by no more than this is within the solvers' accuracy (an
      interior point ends about mu / linear outside); beyond it the step counts as leaving X
      (`soft_bound_steps` in the summary) and the controller warns once per run. Finite, >= 0;
      default 1e-6.

    **Raises**

    - `InvalidArgumentError`: if a weight is not numeric, not finite, empty or more than 1-D,
      `linear` is not > 0, `quadratic` is negative, or `tolerance` is not a finite number >= 0;
      when a `PassiveOCP` is built with it, if a weight vector's length is not the number of states.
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
        """(linear, quadratic) as one weight per state of a model with `size` states.

        **Returns**

        - Two float arrays of length `size`.

        **Raises**

        - `InvalidArgumentError`: if a weight vector does not have `size` entries.
        """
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
