"""One solve of P(x, z) (eq. 6): the problem transcribed and its solver built once, no sampling period.

`OCPSolver` is what P0 (eq. 8, `passivempc.tuning`), the analysis and the receding-
horizon controller (`passivempc.controller`, which composes one) call. A standalone
`solve` is cold and leaves the solver's warm-start memory as it was; `iterate` is the
controller's warm-started solve inside the loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import time

import numpy as np

from ._codegen import compile_summary
from ._errors import DimensionError, InvalidArgumentError
from ._validation import vector
from .ocp import PassiveOCP
from .solvers import Ipopt, SolverInstance, SolverResult, SolveStatus
from .transcription import Layout, MultipleShooting, Residuals, Trajectory

__all__ = ["OCPSolver", "Solution"]


@dataclass(frozen=True)
class Solution:
    """One solve of P(x, z) (eq. (6)): the value V(x, z), the trajectories and the solver's report.

    Returned by `OCPSolver.solve`, `PassiveMPC.solve` and in `ControlStep.solution`. `residuals`
    (constraint residuals by name) is computed when first asked for, so that the receding-horizon
    step does not pay for it.

    **Parameters**

    - `x0`, `z0`: the point (x, z) the problem was solved for.
    - `value`: V(x, z), the NLP's cost (the discretised integral of l; with soft X, the penalty
      included). Meaningful only where `ok`.
    - `status`: the `SolveStatus`.
    - `iterations`: the solver's iterations.
    - `solve_time`: wall-clock seconds of the solve.
    - `message`: the solver's own status text.
    - `w`: the raw NLP vector (a warm start for another solve).
    - `layout`: the transcription's layout that decodes `w`.
    - `stage_costs`: the N stage costs of `w` where the solver evaluated them (the SQP's step after a
      QP); None (the default): evaluated when `trajectory` is first asked for.

    `trajectory`, the optimal plan x0(.), u0(.), z0(.), y0(.) on the shooting grid (`Trajectory`),
    is decoded from `w` when first asked for: the receding-horizon step reads the period it applies
    from `w` (`Layout.period`), and decoding the whole plan took 0.14 ms of a step at N = 1750
    (BENCHMARKS.md, "The Python around the solver").
    """

    x0: np.ndarray
    z0: float
    value: float
    status: SolveStatus
    iterations: int
    solve_time: float
    message: str
    w: np.ndarray
    layout: Layout = field(repr=False, compare=False)
    stage_costs: np.ndarray | None = field(default=None, repr=False, compare=False)

    @cached_property
    def trajectory(self) -> Trajectory:
        """The plan x0(.), u0(.), z0(.), y0(.) on the shooting grid, decoded from `w` when first asked for."""
        return self.layout.decode(self.w, self.stage_costs)

    @property
    def ok(self) -> bool:
        """Whether the plan is used: the solve converged (`SolveStatus.SUCCESS` or `ACCEPTABLE`), or the
        deadline stopped its QP at a feasible point (`TRUNCATED`; `SolveStatus`)."""
        return self.status.ok

    @cached_property
    def residuals(self) -> Residuals:
        """The constraint residuals of `w` for P(x0, z0), worst entries named (`Residuals`)."""
        return self.layout.residuals(self.w, self.layout.parameters(self.x0, self.z0))


class OCPSolver:
    """P(x, z) of eq. (6) transcribed and its solver built once: one-shot solves without a sampling period.

    What P0 (eq. (8), `passivempc.tuning.tune_passivity`), the analysis and the receding-horizon
    controller (`PassiveMPC`, which composes one) call. `solve` is cold and leaves the solver's
    warm-start memory as it was; `iterate` is the controller's warm-started solve inside the loop.

    **Parameters**

    - `ocp`: the problem, a `PassiveOCP`.
    - `solver`: a solver strategy (`Ipopt()`, `SQP(...)`, `solver_from_name(name)`); None (the
      default): `Ipopt()`.
    - `transcription`: None (the default): `MultipleShooting()`.

    **Raises**

    - `InvalidArgumentError`: if `ocp` is not a `PassiveOCP`, `solver` is not a strategy (an object
      whose type has `build`; a name such as "ipopt" is not), or the solver cannot take the problem
      (e.g. `Hpipm` with soft state bounds).
    """

    def __init__(self, ocp: PassiveOCP, *, solver=None, transcription: MultipleShooting | None = None):
        if not isinstance(ocp, PassiveOCP):
            raise InvalidArgumentError(f"ocp must be a PassiveOCP, got {type(ocp).__name__}; build one with pm.PassiveOCP(...)")
        solver = Ipopt() if solver is None else solver
        if not callable(getattr(type(solver), "build", None)):
            raise InvalidArgumentError(
                f"solver={solver!r} is not a solver strategy; pass pm.Ipopt(), pm.SQP(...) or "
                "pm.solver_from_name('sqp-ipm-rti')"
            )
        self.ocp = ocp
        self.solver = solver
        self.transcription = MultipleShooting() if transcription is None else transcription
        nlp, layout = self.transcription.transcribe(ocp)
        self.nlp = nlp
        self.layout: Layout = layout
        self.instance: SolverInstance = solver.build(nlp, layout)
        # when the last `iterate`'s solver call returned (time.perf_counter()): a deadline reserves
        # what the caller does after it (the controller's bookkeeping and the period it reads from the plan)
        self.solver_returned_at = 0.0

    @property
    def compile_reports(self) -> list:
        """What was compiled for this problem: the transcription's functions and the solver's."""
        return [r for r in (self.layout.compile_report, self.instance.compile_report) if r is not None]

    @property
    def compile_summary(self) -> dict:
        """`compile_summary` of the reports: whether compiled code is in use and, if not, why and what it
        costs; with an SQP also `linearisation_lanes`, the intervals per call of its compiled
        linearisation (8 with the SIMD form, 1 with the scalar code, None uncompiled)."""
        out = compile_summary(self.compile_reports)
        linearization = getattr(self.instance, "linearization", None)
        if linearization is not None:
            out["linearisation_lanes"] = linearization.lanes
        return out

    def check_point(self, x, z) -> tuple[np.ndarray, float]:
        """(x, z) as a state vector and a float.

        **Raises**

        - `DimensionError`: if `x` does not have one entry per state.
        - `InvalidArgumentError`: if an entry is not finite.
        """
        model = self.ocp.model
        x = vector("x", x, model.n_states, names=model.states)
        z = vector("z", z, 1)[0]
        return x, float(z)

    def iterate(self, x, z, guess, multipliers: tuple | None = None, *, deadline: float | None = None) -> tuple[Solution, tuple | None]:
        """A solve warm-started from `guess` (and the solver's own memory): the controller's step.

        `deadline`: an absolute `time.perf_counter()` time the solver must return by (solvers
        with `supports_deadline`). Returns the solution and the NLP multipliers (lam_g, lam_w)
        for the next warm start."""
        p = self.layout.parameters(x, z)
        kw = {} if multipliers is None else {"lam_g0": multipliers[0], "lam_w0": multipliers[1]}
        if deadline is not None:
            kw["deadline"] = deadline
        raw: SolverResult = self.instance.solve(p, guess, **kw)
        self.solver_returned_at = time.perf_counter()
        sol = Solution(
            x0=x, z0=z, value=raw.cost, status=raw.status, iterations=raw.iterations, solve_time=raw.solve_time,
            message=raw.message, w=raw.w, layout=self.layout, stage_costs=raw.stage_costs,
        )
        return sol, (None if raw.lam_g is None else (raw.lam_g, raw.lam_w))

    def solve(self, x, z: float = 0.0, *, initial_guess: np.ndarray | None = None) -> Solution:
        """Solve P(x, z) once, cold; the solver's warm-start memory is neither used nor changed.

        **Parameters**

        - `x`: the state, one finite number per state (not checked against X).
        - `z`: the passivity state; default 0.
        - `initial_guess`: a raw NLP vector of `layout.size` finite entries (e.g. a previous
          `Solution.w`, or `layout.shift(previous.w, d)`); None (the default): the states
          interpolated from x to x_bar, z constant, u = u_bar.

        **Returns**

        - The `Solution`; a failed solve does not raise (check `Solution.ok`).

        **Raises**

        - `DimensionError`: if `x` or `initial_guess` has the wrong length, or `initial_guess` is not
          finite.
        - `InvalidArgumentError`: if `x` or `z` is not finite.
        """
        x, z = self.check_point(x, z)
        if initial_guess is None:
            guess = self.layout.initial_guess(x, z)
        else:
            guess = np.asarray(initial_guess, dtype=float).reshape(-1)
            if guess.size != self.layout.size or not np.all(np.isfinite(guess)):
                raise DimensionError(
                    f"initial_guess has {guess.size} entries{'' if np.all(np.isfinite(guess)) else ' (not all finite)'}; "
                    f"P(x, z) has {self.layout.size} finite decision variables (layout.size); "
                    "pass a previous Solution.w or layout.initial_guess(x, z)"
                )
        saved = self.instance.memory
        self.instance.reset()
        try:
            return self.iterate(x, z, guess)[0]
        finally:
            self.instance.memory = saved
