"""P0 (eq. 8): beta (and gamma) chosen by optimisation at the first sampling instant.

As printed, P0's cost does not depend on beta or gamma, so any large beta is optimal and the
problem is not well posed. Here it is made well posed this way:

1. V* = the optimal cost without the passivity bound: the infimum of eq. (8) over beta, reached
   by any beta above the unconstrained plan's largest z.
2. For the given gamma (default: the problem's), the smallest beta for which P(x0, z0) still
   reaches a cost within `cost_tolerance` of V*: V(x0, z0; beta) <= (1 + cost_tolerance) V*.
   V is nonincreasing in beta, so beta is found by bisection (to `beta_rtol` relative) between
   max(z0, 0) and the unconstrained plan's largest z, each trial an ordinary solve of P.
   (A direct "minimise beta subject to cost <= bound" NLP stalled in IPOPT on small examples.)

A user reads the result as "the least energy budget that costs at most 1 % performance". The
returned beta is checked by solving P with it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ._errors import InfeasibleProblemError
from ._validation import positive, positive_int, vector
from .ocp_solver import OCPSolver, Solution
from .ocp import PassiveOCP, Passivity
from .solvers import Ipopt

__all__ = ["PassivityTuning", "tune_passivity"]

_UNBOUNDED = 1e30  # above IPOPT's infinity (1e19): no bound


@dataclass(frozen=True)
class PassivityTuning:
    """The result of P0 (eq. (8)) by `tune_passivity`: the chosen beta and gamma, what they cost, and the check solve.

    **Parameters**

    - `beta`: the smallest beta found within `cost_tolerance` of V* (to the bisection's accuracy).
    - `gamma`: the gamma it was found for.
    - `cost`: V(x0, z0) with that beta (the check solve's value).
    - `best_cost`: V*, the optimal cost without the passivity bound.
    - `cost_tolerance`: the relative cost increase allowed.
    - `unconstrained_max_z`: the largest z of the plan without the bound (the bisection's upper end).
    - `solution`: the check solve of P(x0, z0) with the chosen beta.
    - `trials`: the number of bisection solves.
    """

    beta: float
    gamma: float
    cost: float
    best_cost: float
    cost_tolerance: float
    unconstrained_max_z: float
    solution: Solution
    trials: int

    @property
    def passivity(self) -> Passivity:
        """`Passivity(beta=beta, gamma=gamma)`, to put into the problem (`dataclasses.replace(ocp, passivity=...)`)."""
        return Passivity(beta=self.beta, gamma=self.gamma)

    @property
    def relative_cost(self) -> float:
        """cost / best_cost - 1, the performance given up for the energy budget (<= `cost_tolerance`)."""
        return self.cost / self.best_cost - 1.0


def tune_passivity(
    ocp: PassiveOCP,
    x0,
    z0: float = 0.0,
    *,
    cost_tolerance: float = 0.01,
    gamma: float | None = None,
    solver: Ipopt | None = None,
    beta_rtol: float = 1e-3,
    max_trials: int = 40,
) -> PassivityTuning:
    """Solve P0 (eq. (8)) for `ocp` from (x0, z0): the smallest beta within `cost_tolerance` of V*.

    Made well posed as the module docstring says: V* without the bound, then a bisection on beta
    (each trial an ordinary solve of P, warm-started from the last accepted plan) between
    max(z0, 0) and the unconstrained plan's largest z; the returned beta is checked by a solve.
    Only the integral constraint is tuned: a problem with `PointwisePassivity` or no passivity
    constraint is tuned as with `Passivity()` (its gamma unless `gamma` is given).

    **Parameters**

    - `ocp`: the problem, a `PassiveOCP`.
    - `x0`: the initial state, inside X unless X is soft.
    - `z0`: the initial passivity state; default 0.
    - `cost_tolerance`: the relative cost increase allowed, > 0; default 0.01 (1 %).
    - `gamma`: the gamma to tune beta for, >= 0; None (the default): the problem's.
    - `solver`: the solver strategy of every solve; None (the default): `Ipopt()`.
    - `beta_rtol`: the relative accuracy of the bisection on beta, > 0; default 1e-3.
    - `max_trials`: the most bisection solves, an integer >= 1; default 40.

    **Returns**

    - A `PassivityTuning`.

    **Raises**

    - `InfeasibleProblemError`: if P(x0, z0) cannot be solved even without the bound, or with the
      chosen beta.
    - `InvalidArgumentError`: if an option is out of range, or `x0` is outside a hard X.
    - `DimensionError`: if `x0` does not have one entry per state.
    """
    cost_tolerance = positive("cost_tolerance", cost_tolerance, fix="a relative cost increase such as 0.01")
    beta_rtol = positive("beta_rtol", beta_rtol, fix="the relative accuracy of the bisection on beta, such as 1e-3")
    max_trials = positive_int("max_trials", max_trials)
    base = ocp.passivity if isinstance(ocp.passivity, Passivity) else Passivity()
    gamma = base.gamma if gamma is None else positive("gamma", gamma, strict=False, fix="use gamma >= 0")
    x0 = ocp.check_initial_state(x0)
    z0 = float(vector("z0", z0, 1)[0])
    solver = Ipopt() if solver is None else solver
    free_ocp = dataclasses.replace(ocp, passivity=dataclasses.replace(base, beta=_UNBOUNDED, gamma=gamma))
    free = OCPSolver(free_ocp, solver=solver)
    best = free.solve(x0, z0)
    if not best.ok:
        raise InfeasibleProblemError(
            f"P0: even without the passivity bound P(x0, z0) could not be solved ({best.message}); "
            f"largest residuals: {best.residuals.describe()}",
            best.residuals.worst,
        )
    z_top = float(best.trajectory.z.max())
    threshold = (1 + cost_tolerance) * best.value
    # Bisection on beta in (max(z0, 0), z_top]: V(beta) is nonincreasing in beta (a larger beta
    # loosens the constraint) and V(z_top) = V*. Each trial is an ordinary solve of P, warm-started.
    lo, hi = max(z0, 0.0), z_top
    accepted: Solution = best
    trials = 0
    if hi <= max(lo, 0.0):
        hi = max(lo, 0.0) + 1e-9
    while hi - lo > beta_rtol * max(hi, 1e-12) and trials < max_trials:
        mid = 0.5 * (lo + hi)
        trial = dataclasses.replace(ocp, passivity=dataclasses.replace(base, beta=max(mid, 1e-12), gamma=gamma))
        sol = OCPSolver(trial, solver=solver).solve(x0, z0, initial_guess=accepted.w)
        trials += 1
        if sol.ok and sol.value <= threshold:
            hi, accepted = mid, sol
        else:
            lo = mid
    beta = max(hi, 1e-12)
    check_ocp = dataclasses.replace(ocp, passivity=dataclasses.replace(base, beta=beta, gamma=gamma))
    check = OCPSolver(check_ocp, solver=solver).solve(x0, z0, initial_guess=accepted.w)
    if not check.ok:
        raise InfeasibleProblemError(f"P0: P(x0, z0) with the chosen beta={beta:.6g} could not be solved ({check.message})")
    return PassivityTuning(
        beta=beta, gamma=gamma, cost=check.value, best_cost=best.value, cost_tolerance=cost_tolerance,
        unconstrained_max_z=z_top, solution=check, trials=trials,
    )
