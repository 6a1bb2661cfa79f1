"""One solve of P(x, z) (eq. 6): the problem transcribed and its solver built once, no sampling period.

:class:`OCPSolver` is what P0 (eq. 8, :mod:`passivempc.tuning`), the analysis and the receding-
horizon controller (:mod:`passivempc.controller`, which composes one) call. A standalone
``solve`` is cold and leaves the solver's warm-start memory as it was; ``iterate`` is the
controller's warm-started solve inside the loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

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
    """One solve of P(x, z): the value V(x, z), the trajectories and the solver's report.

    ``residuals`` (constraint residuals by name) is computed when first asked for, so that the
    receding-horizon step does not pay for it.
    """

    x0: np.ndarray
    z0: float
    value: float
    trajectory: Trajectory
    status: SolveStatus
    iterations: int
    solve_time: float
    message: str
    w: np.ndarray
    layout: Layout = field(repr=False, compare=False)

    @property
    def ok(self) -> bool:
        return self.status.ok

    @cached_property
    def residuals(self) -> Residuals:
        return self.layout.residuals(self.w, self.layout.parameters(self.x0, self.z0))


class OCPSolver:
    """P(x, z) for ``ocp``, transcribed by ``transcription`` and solved by ``solver`` (default IPOPT)."""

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

    @property
    def compile_reports(self) -> list:
        """What was compiled for this problem: the transcription's functions and the solver's."""
        return [r for r in (self.layout.compile_report, self.instance.compile_report) if r is not None]

    @property
    def compile_summary(self) -> dict:
        """``compile_summary`` of the reports: whether compiled code is in use and, if not, why and what it costs."""
        return compile_summary(self.compile_reports)

    def check_point(self, x, z) -> tuple[np.ndarray, float]:
        model = self.ocp.model
        x = vector("x", x, model.n_states, names=model.states)
        z = vector("z", z, 1)[0]
        return x, float(z)

    def iterate(self, x, z, guess, multipliers: tuple | None = None, *, deadline: float | None = None) -> tuple[Solution, tuple | None]:
        """A solve warm-started from ``guess`` (and the solver's own memory): the controller's step.

        ``deadline``: an absolute ``time.perf_counter()`` time the solver must return by (solvers
        with ``supports_deadline``). Returns the solution and the NLP multipliers (lam_g, lam_w)
        for the next warm start."""
        p = self.layout.parameters(x, z)
        kw = {} if multipliers is None else {"lam_g0": multipliers[0], "lam_w0": multipliers[1]}
        if deadline is not None:
            kw["deadline"] = deadline
        raw: SolverResult = self.instance.solve(p, guess, **kw)
        sol = Solution(
            x0=x, z0=z, value=raw.cost, trajectory=self.layout.decode(raw.w), status=raw.status,
            iterations=raw.iterations, solve_time=raw.solve_time, message=raw.message, w=raw.w, layout=self.layout,
        )
        return sol, (None if raw.lam_g is None else (raw.lam_g, raw.lam_w))

    def solve(self, x, z: float = 0.0, *, initial_guess: np.ndarray | None = None) -> Solution:
        """Solve P(x, z) once, cold; the solver's warm-start memory is neither used nor changed.

        ``initial_guess`` is a raw NLP vector (e.g. ``layout.shift(previous.w, d)``); by default
        the states are interpolated from x to x_bar.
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
