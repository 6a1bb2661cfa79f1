"""The receding-horizon passive controller of eq. (7), with the passivity state z of eq. (12).

At each sampling instant it solves P(x, z) from the measured plant state, applies the first
delta seconds of the optimal input (every interval inside delta, not just the first) and keeps
the shifted plan of eqs. (9)-(10) as the next warm start. After the period it carries z to the
next instant itself (`PassiveMPC.update_z`): by eq. (12) from the measured output (the
supply u'w + gamma u'u integrated over the period, Theorem 2) or from the plan's prediction
z0(delta). This object is the one place where the loop's mutable state lives: z, the current
plan and the warm-start memory.

A loop on real hardware::

    mpc.start(x0)                      # z = 0
    while running:
        step = mpc.step(read_state())  # solves P(x, z) with the controller's own z (the feedback phase)
        apply(step.inputs)             # one input per interval of the period
        mpc.prepare()                  # linearise for the next step while the plant runs
        mpc.update_z(outputs=read_outputs())  # the d + 1 outputs at the interval boundaries

Failure handling: if a solve fails in the loop, the controller applies the next delta of the
last successful plan, shifted (feasible for the nominal model by Theorem 1), and records it.
Once that plan has run out it applies its last resort, a passive output feedback
(`passivempc.fallback`: the problem's own, such as the damping injection
u = u_bar - K (y - y_bar), or the terminal set's local law; u_bar where the problem names
none), and from then on every step re-tries P(x, z) cold from the measured state (the solver's
warm-start memory forgotten, an SQP iterating to convergence), handing back to the MPC as soon as
that succeeds. The first problem P(x0, z0) has no plan to fall back on: its failure raises
`InfeasibleProblemError`.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from ._errors import DimensionError, InfeasibleProblemError, InvalidArgumentError, PassiveMPCError
from ._timing import RecentTimes
from ._validation import positive, positive_int, vector
from .fallback import LastResort, default_last_resort
from .ocp import PassiveOCP
from .ocp_solver import OCPSolver, Solution
from .solvers import SolveStatus
from .transcription import Layout, MultipleShooting

# deadline="cycle": the share of the period kept back from the step's budget for the errors of the
# time estimates (the post-processing after the QP, whose median the solver reserves, took up to 0.66
# against 0.39 ms on the arm at N = 1750; with it no cycle of the transient passed the period in eight
# 3 s runs, against 15 cycles, up to 11.9 ms, without it: BENCHMARKS.md "The cycle's margin")
CYCLE_MARGIN = 0.03

__all__ = ["PassiveMPC", "Solution", "ControlStep", "ZUpdate"]

ZUpdate = Literal["measured", "predicted"]


@dataclass(frozen=True)
class ControlStep:
    """What the controller applies over one sampling period delta: the inputs of kappa(x, z), eq. (7).

    Returned by `PassiveMPC.step`; built by the controller, not by users.

    **Parameters**

    - `inputs`: shape (d, m): one input per interval inside delta, to apply in order.
    - `solution`: this instant's solve of P(x, z) (also when it failed); None under the local feedback.
    - `fallback`: True if the inputs come from an earlier plan (or the last resort), not this solve.
    - `plan_exhausted`: True if the earlier plan ran out and the last resort was applied.
    - `z_predicted`: z0(delta) of the plan the inputs come from (the next z in "predicted" mode).
    - `x_predicted`: x0(delta) of that plan.
    - `predicted_cost`: the sum of the applied intervals' stage costs in that plan.
    - `local`: True if the local feedback of the terminal set was applied (no solve).
    - `z`: the passivity state the problem was solved with.
    - `recovery`: "" or how this solve re-tried cold: "from the shifted plan" or "from the measured
      state".
    - `last_resort`: the name of the law applied because no plan was left ("" if none).
    - `plan_state_violation`: how far the followed plan leaves X (soft state bounds only; 0 if hard).
    - `latency`: seconds from the call of `PassiveMPC.step` to its return, the solve and the
      controller's own work on its result (decoding the plan, shifting it for the next warm start)
      included: what the plant waits for once its state is measured.
    - `preparation`: seconds of the `PassiveMPC.prepare` call made before this step (0 if none): with
      `latency`, the controller's computing time in one sampling period.
    """

    inputs: np.ndarray  # (d, m): one input per interval inside delta
    solution: Solution | None  # this instant's solve (also when it failed); None under the local feedback
    fallback: bool  # True if the inputs come from an earlier plan, not this solve
    plan_exhausted: bool  # True if the earlier plan ran out and the last resort was applied
    z_predicted: float  # z0(delta) of the plan the inputs come from
    x_predicted: np.ndarray  # x0(delta) of that plan
    predicted_cost: float  # sum of the applied intervals' stage costs in that plan
    local: bool = False  # True if the local feedback of the terminal set was applied (no solve)
    z: float = 0.0  # the passivity state the problem was solved with
    recovery: str = ""  # "" or how this solve re-tried cold: "from the shifted plan" or "from the measured state"
    last_resort: str = ""  # the law applied because no plan was left ("" if none)
    plan_state_violation: float = 0.0  # how far the followed plan leaves X (soft state bounds only; 0 if hard)
    latency: float = 0.0  # seconds from the call of PassiveMPC.step to its return: what the plant waits for
    preparation: float = 0.0  # seconds of the PassiveMPC.prepare call before this step (0 if none)


class PassiveMPC:
    """The receding-horizon passive controller kappa(x, z) of eq. (7), with the passivity state z of eq. (12).

    At each sampling instant `step` solves P(x, z) (eq. (6)) from the measured state, warm-started
    from the shifted plan of eqs. (9)-(10), and returns the inputs of the first delta seconds;
    `update_z` then carries z over the period. The controller owns z, the current plan and the
    warm-start memory; `simulate` drives it against a plant model, or a loop on hardware drives it
    by hand (`start`, `step`, `prepare`, `update_z`). A failed solve in the loop applies the shifted
    last plan (feasible for the nominal model by Theorem 1), then the last resort once that plan has
    run out; only the first problem P(x0, z0) raises.

    **Parameters**

    - `ocp`: the problem P(x, z), a `PassiveOCP`.
    - `sampling_period`: delta in seconds, > 0, a whole number d of intervals T/N with d <= N.
    - `solver`: a solver strategy (`Ipopt()`, `SQP(...)` or `solver_from_name(name)`); None (the
      default): `Ipopt()`.
    - `transcription`: the transcription, None (the default): `MultipleShooting()`.
    - `z_update`: how `update_z` carries z from one solve to the next: `"measured"` (the default;
      eq. (12), Theorem 2: z grows by the integral of u'w + gamma u'u with w the plant's measured
      output) or `"predicted"` (z0(delta) of the plan, as in section 3's text).
    - `local_feedback`: with a terminal set and `local_feedback=True` the controller switches for
      good to the set's local feedback once the measured state is in X_f (dual mode); otherwise (the
      default, False) it keeps the MPC.
    - `last_resort`: the law applied once the last plan has run out (a `LastResort`; None, the
      default: the problem's own, see `passivempc.fallback.default_last_resort`).
    - `deadline`: seconds from the call of `step` by which every in-loop solve returns, > 0
      (`"period"`: the sampling period; `"cycle"`: the sampling period minus the time of the last
      preparation (the `prepare()` call before this step, which stands for the one after it;
      without one since the last step, the median of the last 15) and minus `CYCLE_MARGIN` (3 %)
      of the period for the errors of the time estimates, but at least a quarter of the period, so
      that the step and the preparation after it, the computation of one sampling period, fit in
      the period: that preparation iterates ahead in at most half of the period and at most in
      what the step left of it; None, the default: no deadline,
      so that results do not depend on the machine's speed). A solve stopped by it has status
      `truncated` when its stopped QP left a feasible enough plan (see `SQP(truncated_tol=...)`),
      which is applied, else `deadline`, and the shifted plan is applied, as after a failure (once
      such steps use up the plan, the last resort, with one `RuntimeWarning` per run). The
      solver's deadline is the step's less the median time from the solver's return to the step's
      (decoding the plan, the step's record), so that the call itself ends by it, up to the error of
      the estimates (`SQP.solve`). The first, cold solve has none. Needs a solver that stops on time
      (`SQP(mode="rti", qp=StageIPM())`).
    - `recover_after`: after so many consecutive failed solves (an integer >= 1; default 1), re-try
      cold (the solver's memory forgotten, so a real-time SQP iterates to convergence) from the
      shifted plan; None: only once the last plan has run out, from the measured state.

    **Raises**

    - `InvalidArgumentError`: if `ocp` is not a `PassiveOCP`; `sampling_period` is not a whole
      number of intervals within the horizon; `z_update` is unknown; `local_feedback=True` without a
      terminal set; `last_resort` is not a `LastResort` or cannot be built for the problem (e.g.
      `LocalLaw()` without a terminal set); `solver` is not a solver strategy; `deadline` is not > 0
      or the solver cannot stop on time; `recover_after` is not an integer >= 1.
    - `DimensionError`: if a `DampingInjection` gain does not match the number of inputs.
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
        last_resort: LastResort | None = None,
        deadline: float | str | None = None,
        recover_after: int | None = 1,
    ):
        if not isinstance(ocp, PassiveOCP):
            raise InvalidArgumentError(f"ocp must be a PassiveOCP, got {type(ocp).__name__}")
        if z_update not in ("measured", "predicted"):
            raise InvalidArgumentError(f"z_update={z_update!r}; use 'measured' or 'predicted'")
        self.ocp = ocp
        self.steps_per_sample = ocp.steps_per_sample(sampling_period)  # checks it (a positive number of intervals)
        self.sampling_period = float(sampling_period)
        self.z_update: ZUpdate = z_update
        if local_feedback and ocp.terminal_set is None:
            raise InvalidArgumentError("local_feedback=True needs a terminal set (ocp.terminal = TerminalSet); the problem has x(T) = x_bar")
        self.local_feedback = bool(local_feedback)
        if last_resort is not None and not isinstance(last_resort, LastResort):
            raise InvalidArgumentError(f"last_resort={last_resort!r}; pass a law such as pm.DampingInjection(gain=...) or None")
        self.last_resort: LastResort = default_last_resort(ocp) if last_resort is None else last_resort
        self._resort = self.last_resort.build(ocp)
        self.problem = OCPSolver(ocp, solver=solver, transcription=transcription)
        # "cycle": the feedback gets the period minus the preparation's time (see step)
        self._cycle = deadline == "cycle"
        self._prepare_times = RecentTimes()
        # the work after the solver's call returns (decoding the plan, the step's record), which a
        # deadline reserves like the SQP reserves its post-processing; the last prepare() call's time
        self._after_times = RecentTimes()
        if deadline in ("period", "cycle"):
            deadline = self.sampling_period
        if deadline is not None:
            deadline = positive("deadline", deadline,
                                fix="seconds per step, 'period' for the sampling period or 'cycle' for the period minus the preparation")
            if not self.problem.instance.supports_deadline:
                raise InvalidArgumentError(
                    f"deadline={deadline:g} needs a solver that stops on time, such as SQP(mode='rti', qp=StageIPM()); "
                    f"{self.problem.solver.name} does not (Ipopt(max_wall_time=...) bounds IPOPT's time)"
                )
        self.deadline: float | None = deadline
        self.recover_after = None if recover_after is None else positive_int("recover_after", recover_after)
        self.solver = self.problem.solver
        self.transcription = self.problem.transcription
        layout = self.problem.layout
        self.supply_rate: ca.Function = layout.supply_rate
        u = ca.SX.sym("u", ocp.model.n_inputs)
        y = ca.SX.sym("y", ocp.model.n_inputs)
        self._period_supply = ca.Function("rate", [u, y], [self.supply_rate(u, y)]).map(self.steps_per_sample + 1)
        self.reset()

    @property
    def layout(self) -> Layout:
        """The transcription's layout of the decision vector (for analysis; the loop does not need it)."""
        return self.problem.layout

    @property
    def nlp(self):
        """The transcribed NLP (for analysis; the loop does not need it)."""
        return self.problem.nlp

    # ---------------------------------------------------------------- memory
    def reset(self) -> None:
        """Forget z, the plan and every warm start (the next step is a first solve, with z = 0)."""
        self._plan: Solution | None = None
        self._plan_violation = 0.0  # how far the plan leaves a soft X
        self._offset = 0
        self._guess: np.ndarray | None = None
        self._unshifted: tuple[np.ndarray, int] | None = None  # (plan, d) whose shift _shifted() computes
        self._lam: tuple | None = None
        self._local = False
        self._last: ControlStep | None = None
        self._failures = 0  # consecutive failed in-loop solves
        self._warned_soft = False  # said once per run that a plan left the soft X
        self._deadline_run = 0  # consecutive steps that ended on the deadline (status deadline)
        self._warned_deadline = False  # said once per run that deadlines used up the plan
        self._prepared_for = 0.0  # the prepare() call since the last step (last_preparation)
        self._prepared_whole = True  # whether that call finished its work (with "cycle": not cut at the period's end)
        self.z = 0.0
        self.problem.instance.reset()

    def start(self, x0, z0: float = 0.0) -> None:
        """Begin a new run from (x0, z0): everything of an earlier run is forgotten (`reset`), z = z0.

        **Parameters**

        - `x0`: the initial state, inside X (any finite state if X is soft).
        - `z0`: the initial passivity state, <= beta; default 0 (as in Theorem 1's P(x, 0)).

        **Raises**

        - `InvalidArgumentError`: if `x0` is outside a hard X or not finite, or `z0` is above the
          passivity bound beta (P(x0, z0) would be infeasible for every input).
        - `DimensionError`: if `x0` does not have one entry per state.
        """
        self.reset()
        self.ocp.check_initial_state(x0)
        z0 = float(vector("z0", z0, 1)[0])
        beta = self.ocp.passivity.z_bound
        if z0 > beta:
            raise InvalidArgumentError(f"z0={z0:g} is above beta={beta:g}: P(x0, z0) has no feasible input; start with z0 <= beta")
        self.z = z0

    @property
    def warm_start(self) -> np.ndarray | None:
        """The shifted plan (eqs. 9-10) the next solve starts from: Theorem 1's candidate."""
        return self._shifted()

    def _shifted(self) -> np.ndarray | None:
        """The shifted plan, computed when first needed after a step (by `prepare`, the candidate check or
        the next step): `step` returns the inputs before it, as the tail's rollout is not feedback."""
        if self._unshifted is not None:
            w, d = self._unshifted
            self._unshifted = None
            self._guess = self.problem.layout.shift(w, d)
        return self._guess

    @property
    def plan(self) -> Solution | None:
        """The last successful solution the controller follows."""
        return self._plan

    @property
    def last_preparation(self) -> float:
        """The seconds the `prepare()` call made since the last `step` took (0.0: none since then, or
        one with nothing to prepare). With the step's `ControlStep.latency` it is the computation of
        the sampling period (both must end before the next measurement); the next step records it as
        its `ControlStep.preparation`."""
        return self._prepared_for

    # ---------------------------------------------------------------- solving
    def solve(self, x, z: float = 0.0, *, initial_guess: np.ndarray | None = None) -> Solution:
        """Solve P(x, z) (eq. (6)) once, cold, without touching the controller's plan, z or warm start.

        The same as `OCPSolver.solve` on the controller's problem.

        **Parameters**

        - `x`: the state, one finite number per state.
        - `z`: the passivity state; default 0.
        - `initial_guess`: a raw NLP vector (e.g. a previous `Solution.w`); None (the default): the
          states interpolated from x to x_bar.

        **Returns**

        - The `Solution` (check `Solution.ok`: a failed solve does not raise).

        **Raises**

        - `DimensionError`: if `x` or `initial_guess` has the wrong length (or is not finite).
        - `InvalidArgumentError`: if `x` or `z` is not finite.
        """
        return self.problem.solve(x, z, initial_guess=initial_guess)

    def step(self, x, z: float | None = None) -> ControlStep:
        """Solve P(x, z) warm-started from the shifted plan (eqs. (9)-(10)) and return the inputs of eq. (7).

        The feedback phase of a real-time step. The first step of a run solves cold; a failed solve
        in the loop applies the next delta of the last plan (`ControlStep.fallback`), then the last
        resort once that plan has run out, and re-tries cold as `recover_after` says.

        **Parameters**

        - `x`: the measured plant state, one finite number per state (inside X at the first step,
          unless X is soft).
        - `z`: the passivity state to solve with; None (the default): the controller's own (carried
          by `update_z`); passing it sets that state first.

        **Returns**

        - The `ControlStep` to apply over the sampling period.

        **Raises**

        - `InfeasibleProblemError`: if the first problem P(x0, z0) of a run cannot be solved (the
          message and `residuals` name the worst constraint residuals).
        - `DimensionError`: if `x` does not have one entry per state.
        - `InvalidArgumentError`: if `x` or `z` is not finite, or the first state is outside a hard X.
        """
        t_call = time.perf_counter()
        budget = self.feedback_budget()
        preparation, self._prepared_for = self._prepared_for, 0.0
        step, t_solved = self._step(x, z, t_call, budget)
        self._last = dataclasses.replace(step, latency=time.perf_counter() - t_call, preparation=preparation)
        if t_solved is not None:
            self._after_times.append(t_call + self._last.latency - t_solved)
        return self._last

    def _step(self, x, z, t_call: float, budget: float | None) -> tuple[ControlStep, float | None]:
        """`step` without its timing: the step and when its solve returned (None: no solve). It reads the
        previous step (`self._last`); `step` records the new one."""
        x, z = self.problem.check_point(x, self.z if z is None else z)
        self.z = z
        if self.local_feedback and (self._local or (self._plan is not None and self.ocp.terminal_set.contains(x))):
            self._local = True
            return self._local_step(x, z), None
        d = self.steps_per_sample
        layout = self.problem.layout
        recovery = ""
        if self.deadline is None:
            deadline = None
        else:  # the solver's deadline: the step's, less the controller's own work after the solve
            deadline = t_call + budget - min(self._after_times.median(), 0.5 * budget)
        if self._plan is None:
            x = self.ocp.check_initial_state(x)
            sol, lam = self.problem.iterate(x, z, layout.initial_guess(x, z))  # reset() emptied the solver's memory
            if not sol.ok:
                raise InfeasibleProblemError(
                    f"the first problem P(x0, z0={z}) could not be solved ({sol.message}: {sol.status.hint}); "
                    f"largest constraint residuals: {sol.residuals.describe()}",
                    sol.residuals.worst,
                )
        elif (exhausted := self._last is not None and self._last.plan_exhausted) or (
            self.recover_after is not None and self._failures >= self.recover_after
        ):
            # a cold re-try: the solver's memory forgotten (a real-time SQP then iterates to
            # convergence), from the measured state once no plan is left, else from the shifted plan
            recovery = "from the measured state" if exhausted else "from the shifted plan"
            self.problem.instance.reset()
            guess = layout.initial_guess(x, z) if exhausted else self._shifted()
            sol, lam = self.problem.iterate(x, z, guess, deadline=deadline)
        else:
            lam = self._lam if self.problem.instance.warm_start_multipliers else None
            sol, lam = self.problem.iterate(x, z, self._shifted(), lam, deadline=deadline)
        t_solved = self.problem.solver_returned_at
        # consecutive failures trigger the cold re-try; a step stopped by its deadline is no failure of the
        # problem (and a converging re-try would not fit the next deadline either), so it is not counted
        if sol.ok:
            self._failures = 0
        elif sol.status is not SolveStatus.DEADLINE:
            self._failures += 1
        self._deadline_run = self._deadline_run + 1 if sol.status is SolveStatus.DEADLINE else 0
        if sol.ok:
            self._plan, self._offset = sol, 0
            self._guess, self._unshifted = None, (sol.w, d)  # shifted when first needed (_shifted)
            self._lam = lam
            self._plan_violation = v = layout.soft_violation(sol.w)  # once per plan (0 with hard X)
            if layout.soft and not self._warned_soft and v > self.ocp.soft_state_bounds.tolerance:
                self._warned_soft = True
                warnings.warn(
                    f"soft_state_bounds: a plan leaves X by {v:.3g} (first time in this run, at x = "
                    f"{np.array2string(x, precision=4)}): either P(x, z) with hard X has no solution here or "
                    "SoftBounds.linear is below one of its bound multipliers; ControlStep.plan_state_violation "
                    "and the summary's soft_bound_steps count such steps",
                    RuntimeWarning, stacklevel=2,
                )
            step = self._from_plan(sol, z, fallback=False, recovery=recovery)
        else:
            self._offset += d
            self._guess, self._unshifted = None, (self._shifted(), d)
            if self._offset + d > self.ocp.intervals:
                step = self._last_resort_step(x, z, sol, recovery=recovery)
                if sol.status is SolveStatus.DEADLINE and not self._warned_deadline:
                    self._warned_deadline = True
                    self._warn_deadline_lost_plan(x, deadline, t_call)
            else:
                step = self._from_plan(sol, z, fallback=True, recovery=recovery)
        return step, t_solved

    def _warn_deadline_lost_plan(self, x, deadline: float | None, t_call: float) -> None:
        """Say (once per run) that the deadline stopped steps until the last plan ran out: the loop
        now applies the last resort, and keeps doing so while no step fits its deadline."""
        budget = None if deadline is None else deadline - t_call
        setting = "cycle" if self._cycle else f"{self.deadline:g}"
        warnings.warn(
            f"deadline={setting!r}: {self._deadline_run} steps in a row ended on the deadline (status deadline: "
            f"no QP iterate to apply) and the last plan has run out at x = {np.array2string(np.asarray(x), precision=4)}; "
            f"the last resort ({self.last_resort.name}) is applied until a step fits its deadline again "
            f"(the solver's share of this step: {'none' if budget is None else f'{budget * 1e3:.3g} ms'}). "
            "This machine does not finish a real-time QP in that time: give a longer deadline "
            "(deadline='period' gives the feedback the whole period) or fewer intervals "
            "(ControlStep.plan_exhausted and the summary's deadline_steps count these steps)",
            RuntimeWarning, stacklevel=4,  # the caller of step()
        )

    def _last_resort_step(self, x, z, sol: Solution, *, recovery: str) -> ControlStep:
        """The last resort over one period (no plan left), evaluated along the model's prediction."""
        inputs, s_end, cost = self._rollout(x, z, self._resort)
        return ControlStep(
            inputs=inputs, solution=sol, fallback=True, plan_exhausted=True, z_predicted=float(s_end[-1]),
            x_predicted=s_end[:-1].copy(), predicted_cost=cost, z=z, recovery=recovery, last_resort=self.last_resort.name,
        )

    def _rollout(self, x, z, law) -> tuple[np.ndarray, np.ndarray, float]:
        """Inputs of `law` over one period along the model's prediction, the end state [x; z], the cost."""
        layout = self.problem.layout
        s = np.append(x, z)
        inputs, cost = [], 0.0
        for _ in range(self.steps_per_sample):
            u = law(s[: layout.n])
            s, c = layout.advance(s, u)
            inputs.append(u)
            cost += c
        return np.array(inputs), s, cost

    def prepare(self) -> None:
        """The preparation phase of the next real-time step, at the shifted plan of eqs. (9)-(10).

        Call it after applying a step's inputs, while the plant runs. A real-time SQP linearises at
        the shifted plan now, so that the next `step` (the feedback phase) only solves the QP once
        the measurement arrives. With `StageIPM(iterate_ahead=True)` (the default) the preparation
        also iterates on the QP at the predicted state when the last QPs were hard, so that the
        feedback has less left. With a deadline of d seconds shorter than the period they end by this
        call's start plus the period less d (5 ms of a 10 ms period with `deadline=0.005`); with
        `deadline="period"` none is left; with `"cycle"` they end by this call's start plus half the
        period, or sooner where the step call before it took more than half the period less
        `CYCLE_MARGIN` of it (so that the step and this call, one period's computation, end within
        the period where the set-up does), and the next step gets the rest of the period after this
        call (half the period as a rule: a share that followed the feedback's budget fed back on
        itself, measured on the arm, and without iterations ahead the transient's QPs did not fit
        and the loop was lost in slow sittings; BENCHMARKS.md, "Iterating ahead at the predicted
        state" and "The period's computation"). With `"cycle"` the call also ends by the period less
        `CYCLE_MARGIN` of it and the step call before it: StageIPM then leaves the QP's first
        factorisation, not begun or given up, to the next step, which does it after the measurement
        (the same result, to the bit), and that step's budget counts the recent whole preparations'
        time for the next one. Not twice running, and not after a step call that used up its period
        (then the period is lost already): cut after cut, a slow stretch held the loop in cut
        preparations and long feedbacks (BENCHMARKS.md, "The preparation's end"). The results are the
        same as without it to the QP's tolerances (to the bit where nothing is iterated ahead).
        Solvers with nothing to prepare (IPOPT) ignore it, and so does a controller with no plan to
        follow (before the first step, under the local feedback or the last resort). Takes no
        arguments.
        """
        if self._plan is None or self._local or (self._last is not None and self._last.plan_exhausted):
            return
        t0 = time.perf_counter()
        if self.deadline is None:
            whole = self.problem.instance.prepare(self._shifted())
        elif not self._cycle:  # what it iterates ahead leaves the next step its budget (a solver that stops on time takes it)
            whole = self.problem.instance.prepare(self._shifted(), deadline=t0 + self._ahead_share())
        else:  # and with "cycle" it leaves the next step what it cannot finish within a period still to be
            # kept, but not twice running (cut after cut, a slow stretch held the loop there)
            left = self._period_left()
            cut = left > 0.0 and self._prepared_whole
            whole = self.problem.instance.prepare(self._shifted(), deadline=t0 + self._ahead_share(),
                                                  end=t0 + left if cut else None)
        self._prepared_for = time.perf_counter() - t0
        self._prepared_whole = whole is not False
        if self._prepared_whole:  # a cut preparation is no estimate of the next one's time
            self._prepare_times.append(self._prepared_for)

    def _period_left(self) -> float:
        """With `"cycle"`, the seconds from its call by which a `prepare()` ends: what the step call
        before it left of the period less `CYCLE_MARGIN` of it (0: none left, the period is lost)."""
        spent = self._last.latency if self._last is not None else 0.0
        return max((1.0 - CYCLE_MARGIN) * self.sampling_period - spent, 0.0)

    def _ahead_share(self) -> float:
        """The seconds from its call in which a `prepare()` with a deadline may iterate ahead: the
        period less the deadline, or with `"cycle"` half the period and at most what the step call
        before it left of the period (the period less `CYCLE_MARGIN` of it and that call's latency),
        so that a step and the preparation after it, the computation of one sampling period, end
        within it where the preparation's own set-up does."""
        period = self.sampling_period
        if not self._cycle:
            return max(period - self.deadline, 0.0)
        return min(0.5 * period, self._period_left())

    def feedback_budget(self) -> float | None:
        """The seconds the next `step` may take from its call (None: no deadline): `deadline`, or with
        `deadline="cycle"` the period less `CYCLE_MARGIN` of it and the time of the `prepare()` call
        made since the last step (without one, the lower median of the last whole preparations'
        times; after one cut at the period's end, the larger of the two), at least a quarter of the
        period."""
        if self.deadline is None or not self._cycle:
            return self.deadline
        recent = self._prepare_times.median() if self._prepare_times else None
        if self._prepared_for <= 0.0:
            if recent is None:
                return self.deadline
            prepared = recent
        elif self._prepared_whole or recent is None:
            prepared = self._prepared_for
        else:  # the preparation cut at the period's end: the next one, whole, takes about the recent ones' time
            prepared = max(self._prepared_for, recent)
        return max((1.0 - CYCLE_MARGIN) * self.deadline - prepared, 0.25 * self.deadline)

    def update_z(self, *, supply: float | None = None, outputs=None) -> float:
        """Carry z over the sampling period just applied (eq. (12), Theorem 2) and return the new z.

        In `"measured"` mode give exactly one of `supply` or `outputs`; z grows by the supply. In
        `"predicted"` mode z becomes the plan's z0(delta) and both are ignored.

        **Parameters**

        - `supply`: the integral over the period of the supply rate (u'w + gamma u'u for the paper's
          arm, in deviations from the target pair) as a plant model integrates it (e.g. the sum of
          the last value of `Plant.advance` over the period's intervals); finite.
        - `outputs`: the measured outputs w at the d + 1 boundaries of the period's intervals, shape
          (d + 1, m), finite (integrated by the trapezoidal rule under each interval's constant
          input).

        **Returns**

        - The new z (also stored as `PassiveMPC.z`).

        **Raises**

        - `PassiveMPCError`: if no `step` was taken yet.
        - `InvalidArgumentError`: in "measured" mode, if neither or both of `supply` and `outputs`
          are given, or `supply` is not finite.
        - `DimensionError`: if `outputs` does not have shape (d + 1, m) or is not finite.
        """
        step = self._last
        if step is None:
            raise PassiveMPCError("update_z() before any step(): call step(x) first, then update_z(...) after applying its inputs")
        if self.z_update == "predicted":
            self.z = step.z_predicted
            return self.z
        if (supply is None) == (outputs is None):
            raise InvalidArgumentError(
                "update_z(): give exactly one of supply= (the integrated supply over the period) or outputs= "
                f"(the {self.steps_per_sample + 1} measured outputs at the interval boundaries)"
            )
        if outputs is not None:
            d, m = self.steps_per_sample, self.ocp.model.n_inputs
            w = np.asarray(outputs, dtype=float)
            if w.shape != (d + 1, m) or not np.all(np.isfinite(w)):
                raise DimensionError(f"outputs has shape {w.shape}; expected ({d + 1}, {m}) finite values: the output at each interval boundary")
            u = np.vstack([step.inputs, step.inputs[-1:]])
            left = np.asarray(self._period_supply(u.T, w.T), dtype=float).reshape(-1)
            right = np.asarray(self._period_supply(np.vstack([step.inputs[:1], step.inputs]).T, w.T), dtype=float).reshape(-1)
            # interval j: input u_j, outputs w_j and w_{j+1}
            supply = float(np.sum(0.5 * self.ocp.interval * (left[:-1] + right[1:])))
        supply = float(supply)
        if not np.isfinite(supply):
            raise InvalidArgumentError(f"update_z(supply={supply}) is not finite; pass the integral of the supply rate over the period")
        self.z = self.z + supply
        return self.z

    def candidate_check(self, x, z) -> tuple[float, float, str] | None:
        """Theorem 1's check of the shifted plan (eqs. (9)-(10)) for the new problem P(x, z).

        **Returns**

        - (relative initial mismatch, worst other constraint residual, its name), as
          `ClosedLoopResult.candidate_mismatch`, `candidate_residual` and `candidate_worst` log it;
          None where there is no candidate (before the first step, or under the local feedback).
        """
        if self._shifted() is None or (self._last is not None and self._last.local):
            return None
        return self.problem.layout.candidate_check(self._shifted(), x, z)

    def _local_step(self, x, z) -> ControlStep:
        """The terminal set's feedback over one period, evaluated along the model's prediction."""
        inputs, s, cost = self._rollout(x, z, self.ocp.tail_input)
        return ControlStep(
            inputs=inputs, solution=None, fallback=False, plan_exhausted=False,
            z_predicted=float(s[-1]), x_predicted=s[:-1].copy(), predicted_cost=cost, local=True, z=z,
        )

    def _from_plan(self, sol: Solution, z: float, *, fallback: bool, recovery: str = "") -> ControlStep:
        """The next period of the current plan (its offset + d <= N: a plan that has run out gives way to
        the last resort in `step`)."""
        plan = self._plan
        start, stop = self._offset, self._offset + self.steps_per_sample
        # read from the plan's w: its trajectory is decoded only if someone asks for it
        inputs, x_stop, z_stop = self.problem.layout.period(plan.w, start, stop)
        costs = plan.trajectory.stage_costs if plan.stage_costs is None else plan.stage_costs
        return ControlStep(
            inputs=inputs, solution=sol, fallback=fallback, plan_exhausted=False, z_predicted=z_stop, x_predicted=x_stop,
            predicted_cost=float(np.sum(costs[start:stop])), z=z, recovery=recovery, plan_state_violation=self._plan_violation,
        )
