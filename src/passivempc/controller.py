"""The receding-horizon passive controller of eq. (7).

At each sampling instant it solves P(x, z) from the measured plant state, applies the first
delta seconds of the optimal input (every interval inside delta, not just the first) and keeps
the shifted plan of eqs. (9)-(10) as the next warm start. This object is the one place where
mutable state lives: the current plan and the warm-start memory.

Failure handling: if a solve fails in the loop, the controller applies the next delta of the
last successful plan, shifted (feasible for the nominal model by Theorem 1), and records it;
once that plan has run out it applies u_bar and says so. The first problem P(x0, z0) has no
plan to fall back on: its failure raises :class:`InfeasibleProblemError`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np

from ._errors import InfeasibleProblemError, InvalidArgumentError
from ._validation import vector
from .ocp import PassiveOCP
from .solvers import Ipopt, SolverResult, SolveStatus
from .transcription import Layout, MultipleShooting, Residuals, Trajectory

__all__ = ["PassiveMPC", "Solution", "ControlStep", "ZUpdate"]

ZUpdate = Literal["measured", "predicted"]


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


@dataclass(frozen=True)
class ControlStep:
    """What the controller applies over one sampling period."""

    inputs: np.ndarray  # (d, m): one input per interval inside delta
    solution: Solution | None  # this instant's solve (also when it failed); None under the local feedback
    fallback: bool  # True if the inputs come from an earlier plan, not this solve
    plan_exhausted: bool  # True if the earlier plan ran out and u_bar was applied
    z_predicted: float  # z0(delta) of the plan the inputs come from
    x_predicted: np.ndarray  # x0(delta) of that plan
    predicted_cost: float  # sum of the applied intervals' stage costs in that plan
    local: bool = False  # True if the local feedback of the terminal set was applied (no solve)


class PassiveMPC:
    """Passive MPC for ``ocp``, re-solved every ``sampling_period`` seconds.

    ``solver`` is a strategy object (default :class:`~passivempc.solvers.Ipopt`);
    ``z_update`` chooses how z is carried from one solve to the next: ``"measured"``
    (eq. 12, Theorem 2: z grows by the integral of u'w + gamma u'u with w the plant's measured
    output) or ``"predicted"`` (z0(delta) of the plan, as in section 3's text). With a terminal
    set and ``local_feedback=True`` the controller switches for good to the set's local feedback
    once the measured state is in X_f (dual mode); otherwise it keeps the MPC.
    """

    def __init__(
        self,
        ocp: PassiveOCP,
        *,
        sampling_period: float,
        solver=None,
        transcription: MultipleShooting | None = None,
        z_update: ZUpdate = "measured",
        local_feedback: bool = False,
    ):
        if not isinstance(ocp, PassiveOCP):
            raise InvalidArgumentError(f"ocp must be a PassiveOCP, got {type(ocp).__name__}")
        if z_update not in ("measured", "predicted"):
            raise InvalidArgumentError(f"z_update={z_update!r}; use 'measured' or 'predicted'")
        self.ocp = ocp
        self.sampling_period = float(sampling_period)
        self.steps_per_sample = ocp.steps_per_sample(sampling_period)
        self.z_update: ZUpdate = z_update
        if local_feedback and ocp.terminal_set is None:
            raise InvalidArgumentError("local_feedback=True needs a terminal set (ocp.terminal = TerminalSet); the problem has x(T) = x_bar")
        self.local_feedback = bool(local_feedback)
        self.solver = Ipopt() if solver is None else solver
        self.transcription = MultipleShooting() if transcription is None else transcription
        nlp, layout = self.transcription.transcribe(ocp)
        self.nlp: object = nlp
        self.layout: Layout = layout
        self._instance = self.solver.build(nlp, layout)
        self.reset()

    # ---------------------------------------------------------------- memory
    def reset(self) -> None:
        """Forget the plan and warm start (the next step is a first solve)."""
        self._plan: Solution | None = None
        self._offset = 0
        self._guess: np.ndarray | None = None
        self._lam: tuple | None = None
        self._local = False
        self._forget_solver_memory()

    def _forget_solver_memory(self) -> None:
        forget = getattr(self._instance, "reset", None)  # solvers with a memory of their own (SQP)
        if forget is not None:
            forget()

    @property
    def warm_start(self) -> np.ndarray | None:
        """The shifted plan (eqs. 9-10) the next solve starts from: Theorem 1's candidate."""
        return self._guess

    @property
    def plan(self) -> Solution | None:
        """The last successful solution the controller follows."""
        return self._plan

    # ---------------------------------------------------------------- solving
    def _check_point(self, x, z) -> tuple[np.ndarray, float]:
        model = self.ocp.model
        x = vector("x", x, model.n_states, names=model.states)
        z = vector("z", z, 1)[0]
        return x, float(z)

    def _solve(self, x, z, guess, lam=None, *, cold: bool = False) -> tuple[Solution, tuple | None]:
        if cold:
            self._forget_solver_memory()
        p = self.layout.parameters(x, z)
        kw = {} if lam is None else {"lam_g0": lam[0], "lam_w0": lam[1]}
        raw: SolverResult = self._instance.solve(p, guess, **kw)
        traj = self.layout.decode(raw.w)
        sol = Solution(
            x0=x, z0=z, value=raw.cost, trajectory=traj, status=raw.status, iterations=raw.iterations,
            solve_time=raw.solve_time, message=raw.message, w=raw.w, layout=self.layout,
        )
        return sol, (None if raw.lam_g is None else (raw.lam_g, raw.lam_w))

    def solve(self, x, z: float = 0.0, *, initial_guess: np.ndarray | None = None) -> Solution:
        """Solve P(x, z) once, without touching the controller's plan.

        ``initial_guess`` is a raw NLP vector (e.g. ``layout.shift(previous.w, d)``); by
        default states are interpolated from x to x_bar.
        """
        x, z = self._check_point(x, z)
        guess = self.layout.initial_guess(x, z) if initial_guess is None else np.asarray(initial_guess, dtype=float)
        # a solver's own warm-start memory (SQP) is neither used nor changed by a standalone solve
        saved = getattr(self._instance, "memory", None)
        try:
            return self._solve(x, z, guess, cold=True)[0]
        finally:
            if saved is not None:
                self._instance.memory = saved

    def step(self, x, z: float) -> ControlStep:
        """Solve P(x, z) warm-started from the shifted plan and return the inputs to apply."""
        x, z = self._check_point(x, z)
        d = self.steps_per_sample
        ts = self.ocp.terminal_set
        if self.local_feedback and (self._local or (self._plan is not None and ts.contains(x))):
            self._local = True
            return self._local_step(x, z)
        first = self._plan is None
        if first:
            x = self.ocp.check_initial_state(x)
            sol, lam = self._solve(x, z, self.layout.initial_guess(x, z))  # reset() emptied the solver's memory
            if not sol.ok:
                raise InfeasibleProblemError(
                    f"the first problem P(x0, z0={z}) could not be solved ({sol.message}: {sol.status.hint}); "
                    f"largest constraint residuals: {sol.residuals.describe()}",
                    sol.residuals.worst,
                )
        else:
            lam = self._lam if getattr(self.solver, "warm_start_multipliers", False) else None
            sol, lam = self._solve(x, z, self._guess, lam)
        if sol.ok:
            self._plan, self._offset = sol, 0
            self._guess = self.layout.shift(sol.w, d)
            self._lam = lam
            return self._from_plan(sol, fallback=False)
        self._offset += d
        self._guess = self.layout.shift(self._guess, d)
        return self._from_plan(sol, fallback=True)

    def _local_step(self, x, z) -> ControlStep:
        """The terminal set's feedback over one period, evaluated along the model's prediction."""
        layout, d = self.layout, self.steps_per_sample
        s = np.append(x, z)
        inputs, cost = [], 0.0
        for _ in range(d):
            u = self.ocp.tail_input(s[: layout.n])
            s_next, c = layout.step(s, u)
            inputs.append(u)
            cost += float(c)
            s = np.asarray(s_next, dtype=float).reshape(-1)
        return ControlStep(
            inputs=np.array(inputs), solution=None, fallback=False, plan_exhausted=False,
            z_predicted=float(s[-1]), x_predicted=s[: layout.n].copy(), predicted_cost=cost, local=True,
        )

    def _from_plan(self, sol: Solution, *, fallback: bool) -> ControlStep:
        plan, d, N = self._plan.trajectory, self.steps_per_sample, self.ocp.intervals
        start = self._offset
        stop = start + d
        ubar = self.ocp.tail_input(plan.x[N])
        inputs = np.vstack([plan.u[start:min(stop, N)], np.tile(ubar, (max(0, stop - max(start, N)), 1))])
        end = min(stop, N)
        return ControlStep(
            inputs=inputs, solution=sol, fallback=fallback, plan_exhausted=stop > N,
            z_predicted=float(plan.z[end]), x_predicted=plan.x[end].copy(),
            predicted_cost=float(np.sum(plan.stage_costs[start:end])),
        )
