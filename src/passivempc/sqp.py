"""SQP with a structure-exploiting QP solver for the multiple-shooting NLP of P(x, z) (eq. 6).

Each iteration linearises the dynamics s_{k+1} = F(s_k, u_k) of every interval and solves the
stage-structured QP in the step dw

    min  1/2 dw'H dw + grad f'dw
    s.t. A_k ds_k + B_k du_k - ds_{k+1} = -(F(s_k, u_k) - s_{k+1})
         lbw - w <= dw <= ubw - w,   ds_0 = p - s_0,   dx_N = x_bar - x_N

with a QP-solver strategy (`passivempc.qp`: HPIPM, or the project's StageIPM), the
linearisation being one object (`passivempc.linearization`). H is a
Gauss-Newton Hessian of the RK4 cost quadrature: sum_i c_i J_i' (d^2 l) J_i over the RK4
evaluation points (a convex stage cost is assumed, as QuadraticCost checks), exact for a
quadratic stage cost up to the dynamics' curvature (the
constraint curvature is dropped, so the fixed point is IPOPT's KKT point and only the rate of
convergence is affected). The bilinear passivity dynamics z' = u'y + gamma u'u (eq. 6) have an
indefinite Hessian [[0, dy/dx'], [dy/dx, 2 gamma I]] that would make the QP non-convex; only its
convex part, the input block lambda_z d^2(dz)/du^2 (about 2 gamma dt lambda_z I, PSD because the
z-multiplier of an upper bound is >= 0), is added, with the previous QP's z-multipliers
(`passivity_curvature`). On the arm it changed neither the optimum nor the iteration count.

The bilinear dynamics also make a single linearisation unreliable for z <= beta: a QP step can
satisfy the linearised bound while the plan's true z overshoots beta (by 94 % of beta from the
interpolated guess on the arm). Every step therefore replaces the plan's z by the z it really
accumulates, z~ = z0 + cumsum dz(x_k, u_k) (z enters neither the cost nor the x-dynamics, so
this is exact and leaves zero z-gaps), and z~ <= beta (1 + z_tol) is required of the returned
plan; where it fails, up to `max_corrections` further SQP iterations are taken, and then the
status is FAILED so that the controller's fallback takes over.

Modes: `"rti"` (real-time iteration: `rti_iterations` QPs per call, linearised at the warm
start; the linearisation is the *preparation*, independent of the measured state, and the QP
with the step the *feedback*, both timed in the result; the first call, with no previous plan,
iterates to convergence) and `"converged"` (iterate to tolerance).

Adaptive real-time iteration (`rti_gap_tol`): a call stops after the first QP whose plan has
its largest nonlinear dynamics gap, max_k |F(s_k, u_k) - s_{k+1}| over the intervals (with the
initial and terminal rows), below `rti_gap_tol`, and after `rti_iterations` QPs at most. A
QP step satisfies the *linearised* dynamics (to the QP's tolerance), so the gap it leaves is the
linearisation's error along the step: small where one Gauss-Newton step from the shifted plan
is as good as two (the plan is near the new problem's solution), large in the transient, where
the next QP still changes the applied input. On the arm at N = 1750 (the first 500 steps of two
QPs each) the gap after the first QP ranks the second QP's change of the applied input with
Spearman correlation 0.81; the relative step max|dw|/(1 + max|w|) ranks it with 0.38 (it is
dominated by the terminal tail's inputs and z: above 0.9 on 70 % of those steps), the first
input's step |du_0| with 0.51. BENCHMARKS.md ("Accuracy at real-time cost") has the closed loop.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ._codegen import CompileOptions, CompileReport
from ._errors import InvalidArgumentError
from ._timing import RecentTimes
from ._validation import positive, positive_int
from .hpipm import Hpipm
from .linearization import SQPLinearization
from .qp import QPResult, QPSolver, QPWarmStart
from .solvers import SolverResult, SolveStatus
from .transcription import NLP, Layout

__all__ = ["SQP", "SQPInstance", "SQPMemory"]

SQPMode = Literal["rti", "converged"]


@dataclass(frozen=True)
class SQP:
    """The SQP solver strategy for the NLP of P(x, z) (eq. 6): Gauss-Newton SQP on a stage QP solver, real-time or converged.

    Every iteration linearises the multiple-shooting NLP at the plan into a stage QP (the
    dynamics by the transcription's RK4) and solves it with `qp`; the plan's z is recomputed from
    its inputs after every QP and z <= beta is required of it (see the module docstring).

    **Parameters**

    - `mode`: "rti" (real-time iteration: `rti_iterations` QPs per call, linearised at the warm
      start; the first call, with no previous plan, iterates to convergence) or "converged"
      (iterate to `tol`).
    - `max_iter`, `tol`: converged mode stops when the step (relative to 1 + |w|) and the
      constraint residual are below `tol` (default 1e-8), or after `max_iter` (100) iterations.
    - `rti_iterations`: QPs per call in rti mode (1, the default: classic real-time iteration; 2 holds
      the closed-loop cost within 0.4 % of IPOPT's on the arm, BENCHMARKS.md); with `rti_gap_tol`, the
      most QPs per call.
    - `max_corrections`: extra SQP iterations in rti mode when the plan violates z <= beta with the
      nonlinear dynamics (default 2); then the call fails and the controller's fallback applies.
    - `z_tol`: how far above beta (relative to beta) the plan's nonlinear z may go and still count
      as held (default 1e-6).
    - `passivity_curvature`: add the convex part of the z-dynamics' curvature with the previous QP's
      z-multipliers (default True).
    - `regularization`: added to H's diagonal (z and unweighted states have no curvature); default 1e-9.
    - `compile`: C code generation of the linearisation (a `CompileOptions`; None: CasADi's virtual
      machine); the QP solver's own code uses it too.
    - `qp`: the QP solver, `Hpipm()` (HPIPM through CasADi, the default) or `StageIPM()` (the
      project's compiled Riccati interior point: no set-up cost, 0.4 s instead of 15 s at N = 1750, and
      a real-time step 7x faster, 6.5 ms against 49 ms median on the arm at N = 1750, BENCHMARKS.md;
      it needs a C compiler and is the one that takes soft state bounds and deadlines).
    - `rti_gap_tol`: adaptive real-time iteration (None, the default: off, every call takes
      `rti_iterations` QPs). A call stops after the first QP that leaves the plan's largest
      nonlinear dynamics gap (absolute, in the states' units) below it, once z <= beta holds; 0 gives
      the fixed `rti_iterations`, inf one QP per call. `sqp-ipm-rti-adaptive` is
      `rti_iterations=2, rti_gap_tol=5e-6` with `StageIPM(rti_optimality_tol=1e-3)`: two QPs in the
      transient, one after it. Measured on the arm's 25 s scenario at N = 1750 (commit 5367263): the
      cost is 0.18 % above IPOPT's, the final error 5.34e-3 (IPOPT's 5.41e-3), the median step 3.9 ms
      (that of one QP), no fallbacks; with the earlier step rule 13 % of the steps took the second
      QP. With StageIPM's default 0.3 the first QP stops on the central path, its gap exceeds 5e-6 on
      most transient steps, and the median step was that of two QPs (10 ms, commit 6584f29). The gap
      is per interval, so the tolerance depends on the grid: at N = 175 (delta = 0.02 s) the same
      5e-6 took the second QP on 28 % of the steps.
    - `truncated_tol`, `truncated_ratio`: what a real-time QP stopped by the step's deadline
      (`PassiveMPC(deadline=...)`) leaves. Its iterate is an interior point's: inside the bounds, with
      the equalities' residual shrunk by each iteration; if that residual is at most `truncated_tol`
      (absolute, default 1e-3) or at most `truncated_ratio` (default 0.5) times the residual of the
      QP's start (the shifted plan, off the measured state), and the plan holds z <= beta with the
      nonlinear z, the plan is applied (status `TRUNCATED`: feasible, not optimal, as in suboptimal
      MPC). Otherwise the step's status is `DEADLINE` and the controller applies the shifted plan (a
      later QP of the call falls back to the plan of the QPs before it). None turns a test off. On
      the arm at N = 1750 with a 10 ms deadline over 25 s (BENCHMARKS.md "Deadlines"): 32-59 steps
      truncated, 5 on the shifted plan (the infeasible QPs near t = 2 s), the cost 0.68 % above
      IPOPT's (0.58 % without a deadline); with neither test the loop is lost (2487 steps on the
      shifted plan, 11x the cost); a ratio of 0.1 cost 0.1 % less but left the adaptive mode's
      transient open loop for 79 steps in 2 of 4 runs.

    **Raises**

    - `InvalidArgumentError`: if an option is out of its range, `qp` is not a QP solver, or (at
      `build`) the problem has a terminal set, the pointwise passivity constraint or, with `Hpipm`,
      soft state bounds.
    """

    mode: SQPMode = "rti"
    max_iter: int = 100
    tol: float = 1e-8
    rti_iterations: int = 1
    max_corrections: int = 2
    z_tol: float = 1e-6
    passivity_curvature: bool = True
    regularization: float = 1e-9
    compile: CompileOptions | None = field(default_factory=CompileOptions)
    qp: QPSolver = field(default_factory=Hpipm)
    rti_gap_tol: float | None = None
    truncated_tol: float | None = 1e-3
    truncated_ratio: float | None = 0.5

    def __post_init__(self):
        if not (hasattr(self.qp, "build") and hasattr(self.qp, "uses_warm_start")):
            raise InvalidArgumentError(f"SQP(qp={self.qp!r}); use a QP solver such as Hpipm() or StageIPM()")
        if self.mode not in ("rti", "converged"):
            raise InvalidArgumentError(f"SQP(mode={self.mode!r}); use 'rti' (one QP per call) or 'converged'")
        positive_int("max_iter", self.max_iter)
        positive_int("rti_iterations", self.rti_iterations)
        positive_int("max_corrections", self.max_corrections, minimum=0)
        positive("tol", self.tol)
        positive("z_tol", self.z_tol, strict=False)
        positive("regularization", self.regularization, strict=False)
        if self.rti_gap_tol is not None:
            if isinstance(self.rti_gap_tol, bool) or not isinstance(self.rti_gap_tol, (int, float, np.integer, np.floating)) \
                    or not self.rti_gap_tol >= 0:
                raise InvalidArgumentError(
                    f"SQP(rti_gap_tol={self.rti_gap_tol!r}) must be a number >= 0 (the largest dynamics gap after which a "
                    "real-time call stops; inf: one QP per call) or None (off: rti_iterations QPs per call)"
                )
            object.__setattr__(self, "rti_gap_tol", float(self.rti_gap_tol))
        for name, what in (("truncated_tol", "the largest QP residual"), ("truncated_ratio", "the largest ratio of the QP's residual to its start's")):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not value >= 0:
                raise InvalidArgumentError(
                    f"SQP({name}={value!r}) must be a number >= 0 ({what} at which a QP stopped by the deadline still has "
                    "its plan applied) or None (that test off)"
                )
            object.__setattr__(self, name, float(value))

    def accepts_truncated(self, res: QPResult) -> bool:
        """Whether a real-time QP stopped by the deadline left an iterate feasible enough to apply (see
        `truncated_tol`, `truncated_ratio`); z <= beta is checked after it, on the nonlinear plan."""
        return (self.truncated_tol is not None and res.residual <= self.truncated_tol) or (
            self.truncated_ratio is not None and res.residual <= self.truncated_ratio * res.initial_residual)

    @property
    def name(self) -> str:
        from .registry import name_of

        return name_of(self)

    def build(self, nlp: NLP, layout: Layout) -> SQPInstance:
        ocp = layout.ocp
        if not ocp.terminal.fixed_states:
            raise InvalidArgumentError(
                "SQP handles the terminal equality x(T) = x_bar only, not terminal_set=...; use Ipopt() for a terminal set"
            )
        if layout.n_node:
            raise InvalidArgumentError(
                f"SQP handles the integral passivity constraint (Passivity) only, not {type(ocp.passivity).__name__}; use Ipopt()"
            )
        if len(nlp.lbg) != layout.nx * (layout.N + 1) + layout.n:
            raise InvalidArgumentError(f"SQP expects the multiple-shooting NLP of {layout.N} intervals; got {len(nlp.lbg)} constraints")
        return SQPInstance(self, nlp, layout)


def _rti_message(qps: int, note: str = "") -> str:
    """The message of a real-time iteration whose plan comes from its first `qps` QPs."""
    return f"real-time iteration ({qps} QP{'s' if qps > 1 else ''}{'; ' + note if note else ''})"


@dataclass(frozen=True)
class SQPMemory:
    """What a real-time SQP carries from one call to the next: the last plan, its z-multipliers
    (for the passivity curvature), the last QP's bound multipliers (for a warm start) and, after a
    real-time call, its first QP's initial step d0, the measured state less the predicted one (the
    preparation's guess of the next one's, see `StageIPM(iterate_ahead=...)`). After a real-time
    call whose QP the deadline stopped with a residual too large for its plan to be applied (status
    DEADLINE; not one whose applicable plan broke z <= beta), `w` is that QP's linearisation point
    (the shifted plan it started from) and the multipliers are where it stopped."""

    w: np.ndarray
    lz: np.ndarray
    lower: np.ndarray | None
    upper: np.ndarray | None
    offset: np.ndarray | None = None


class SQPInstance:
    """The built solver: the linearisation, the QP solver and the warm-start memory.

    The memory is explicit: `memory` reads or replaces it (an `SQPMemory` or None),
    `reset()` empties it (the next solve is a first, converging one).
    """

    warm_start_multipliers = False  # the controller's NLP multipliers are not used: the memory is the SQP's own

    def __init__(self, options: SQP, nlp: NLP, layout: Layout):
        self.options = options
        self.nlp = nlp
        self.layout = layout
        self._lbw, self._ubw = nlp.lbw.copy(), nlp.ubw.copy()
        self.linearization = SQPLinearization(layout, regularization=options.regularization, compile=options.compile)
        self.qp_solver = options.qp.build(self.linearization.structure, options.compile)
        self._qp_label = options.qp.label
        # a QP solver with a helper thread (StageIPM(threads=2)) lends it to the linearisation and the step
        self.linearization.share_threads(getattr(self.qp_solver, "chunk_runner", None))
        reports = [r for r in (self.linearization.compile_report, self.qp_solver.compile_report) if r is not None]
        # one report for the instance: the first one that did not compile, else the linearisation's
        self.compile_report: CompileReport | None = next((r for r in reports if not r.compiled), reports[0] if reports else None)
        self._memory: SQPMemory | None = None
        self.supports_deadline = bool(self.qp_solver.supports_time_limit)
        # the last measured times of the QPs' post-processing, whose median the deadline reserves: one
        # pause of the machine inside a post-processing (measured: 60 ms) must not leave every later QP
        # without time (the post-processing of a QP stopped before its first iteration is not run, so a
        # single last value was never replaced: the loop stayed on the shifted plan for 790 steps); the
        # reserve is also at most half the time left
        self._post_times = RecentTimes()
        self._prepared: tuple | None = None  # the preparation of the next real-time step (see prepare)

    def reset(self) -> None:
        """Forget the previous plan and multipliers: the next solve is a first (converging) one."""
        self._memory = None

    @property
    def memory(self) -> SQPMemory | None:
        return self._memory

    @memory.setter
    def memory(self, value: SQPMemory | None) -> None:
        self._memory = value

    def prepare(self, w0, *, deadline: float | None = None, end: float | None = None) -> bool:
        """The preparation phase of a real-time step, before the measurement arrives: the linearisation
        at the warm start w0 and the QP solver's `prepare` (StageIPM: the set-up and the first
        interior-point iteration's factorisation, and the iterations at the predicted state of
        `StageIPM(iterate_ahead=True)`, which end by `deadline`, an absolute `time.perf_counter()`
        time), none of which depends on the measured state. By `end` (absolute, None: none) the QP
        solver's preparation leaves to the solve what it cannot finish (StageIPM: the
        factorisation). The next `solve` from the same w0 and memory then only finishes the QP (its
        feedback phase); any other call discards it. Returns False where `end` left part of the
        QP's preparation to the solve, else True."""
        self._prepared = None
        if self._memory is None or self.options.mode == "converged":
            return True  # the next solve converges from scratch: nothing to prepare
        t0 = time.perf_counter()
        mem, lay = self._memory, self.layout
        w = self.project(w0)
        shift = lay.nearest_shift(mem.w, w)
        lz = self._curvature_multipliers(mem, shift)
        qp = self.linearization.qp(w, lz, None)
        if mem.offset is not None:  # the predicted initial step: the last call's prediction error
            qp = dataclasses.replace(qp, d0=mem.offset)
        warm = self._warm_start(mem, shift)
        prepare_qp = getattr(self.qp_solver, "prepare", None)  # optional in the QP-solver protocol
        now = time.perf_counter()
        limit = None if deadline is None else deadline - now
        if prepare_qp is None:
            token = None
        elif end is None:
            token = prepare_qp(qp, warm, converge=False, time_limit=limit)
        else:
            token = prepare_qp(qp, warm, converge=False, time_limit=limit, prepare_limit=end - now)
        self._prepared = (np.array(w0, dtype=float, copy=True), mem, w, shift, lz, qp, warm, token, time.perf_counter() - t0)
        return not getattr(token, "factorisation_left", False)

    def _nlp_multipliers(self, res: QPResult | None, converge: bool) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(lam_g, lam_w) of a converging solve's last QP: the multipliers in the order of nlp.g
        (initial condition, gaps, terminal) and of the bounds on w without the entries of s_0 and
        x_N (fixed by those rows). (None, None) for a real-time step: the controller does not
        warm-start an SQP from them (`warm_start_multipliers` is False); building them took 0.01-0.05 ms
        of a real-time step's 1.9-2.2 ms at N = 1750 (BENCHMARKS.md, "A benchmark that keeps no plans")."""
        if res is None or not converge:
            return None, None
        lay = self.layout
        lam_w = res.bound_multipliers
        lam_w[lay.initial_index] = 0.0
        lam_w[lay.terminal_index] = 0.0
        return np.concatenate([res.initial, res.costates, res.terminal]), lam_w

    def project(self, w0) -> np.ndarray:
        """A new array: w0 projected onto the bounds of w, as every QP's linearisation point is (np.clip's
        result; minimum of maximum takes 0.4 of its time)."""
        w = np.maximum(np.asarray(w0, dtype=float).reshape(-1), self._lbw)
        return np.minimum(w, self._ubw, out=w)

    def measure(self, w, p):
        """(w with z replaced by the nonlinear z~, [max gap, max bound violation, (max z~ - beta)/beta, cost, step])."""
        return self.linearization.measure(np.asarray(w, dtype=float), np.asarray(p, dtype=float))

    def _curvature_multipliers(self, mem: SQPMemory | None, d: int | None) -> np.ndarray:
        """The z-multipliers for the passivity curvature: the last QP's, shifted by d intervals like the plan."""
        if not self.options.passivity_curvature or mem is None or d is None:
            return np.zeros((1, self.layout.N))
        return self.layout.shift_intervals(mem.lz, d)[None, :]

    def _warm_start(self, mem: SQPMemory | None, d: int | None) -> QPWarmStart | None:
        """The last QP's bound multipliers, shifted by d intervals like the plan (None: a cold QP).

        The d intervals appended at the end take the multipliers of the last QP's last d intervals:
        the shifted plan's new tail (the tail input from x_bar) has the old tail's place before the
        terminal constraint, where a QP's inputs steer onto x_bar. On the arm at N = 1750 the
        transient's QPs drive those inputs to their bounds (-997 of -1000); started from zero
        multipliers there, the interior point took two or three steps of primal length 0.2-0.5
        blocked by them, and the first second's QPs 398 iterations instead of 320 (BENCHMARKS.md,
        "The tail's multipliers")."""
        if d is None or mem is None or mem.lower is None or not self.options.qp.uses_warm_start:
            return None
        lay = self.layout
        return QPWarmStart(lay.shift_variables(mem.lower, d, repeat_tail=True), lay.shift_variables(mem.upper, d, repeat_tail=True))

    def solve(self, p, w0, *, lam_g0=None, lam_w0=None, deadline: float | None = None) -> SolverResult:
        """One call: a real-time step (or, with no memory, a converging first solve).

        `deadline`: an absolute `time.perf_counter()` time by which the call must return. No
        SQP iteration is begun that the last one's duration says would end after it, and the QP
        gets the time left minus the post-processing's (the median of the last 15, at most half the
        time left). A call stopped that way has status TRUNCATED if the stopped QP's iterate passes
        `SQP.accepts_truncated` and its plan holds z <= beta (the plan is applied), else DEADLINE
        (the controller applies the shifted plan, and the stopped QP's linearisation point and
        multipliers are the memory the next call starts from); a later QP of the call that is
        stopped leaves the plan of the QPs before it. StageIPM keeps back from its limit what follows its last iteration
        (its convergence check and its own return, the median of its last 15 calls), and gives up an
        iteration still running at its limit (not a call's first, which takes the measurement in).
        The call returns after the deadline only by the error of these estimates (a first iteration
        that does not fit, a convergence check or post-processing longer than its median) or by a
        pause of the machine. Measured on the arm at
        N = 1750 (BENCHMARKS.md "Deadline accuracy"), the solver's feedback used at most 9.6 ms of
        CPU for a 10 ms step deadline and at most 6.4 ms for a 5 ms one."""
        opts, lay = self.options, self.layout
        if deadline is not None and not self.supports_deadline:
            raise InvalidArgumentError(
                f"SQP(qp={type(opts.qp).__name__}(...)) cannot stop a QP on a deadline; use SQP(qp=StageIPM()) or no deadline"
            )
        p = np.asarray(p, dtype=float).reshape(-1)
        w0 = np.asarray(w0, dtype=float).reshape(-1)
        t_start = time.perf_counter()
        mem = self._memory
        prepared, self._prepared = self._prepared, None
        if prepared is not None and not (prepared[1] is mem and np.array_equal(prepared[0], w0)):
            prepared = None  # prepared for another warm start or memory
        if prepared is not None:  # its w is the warm start projected already
            _, _, w, shift, lz, prepared_qp, warm, token, prepared_time = prepared
        else:
            # the warm start is projected onto the bounds (a QP step from outside may not exist)
            w = self.project(w0)
            shift = None if mem is None else lay.nearest_shift(mem.w, w)
            lz = self._curvature_multipliers(mem, shift)
            prepared_qp, token, prepared_time = None, None, 0.0
            warm = self._warm_start(mem, shift)
        res: QPResult | None = None
        stopped: SQPMemory | None = None  # the memory a real-time QP stopped by the deadline leaves (see below)
        prep = feedback = 0.0
        qp_iters = ahead_iters = 0
        first_prep = None
        # A first solve has no previous plan to be near: real-time iteration converges it fully.
        converge = opts.mode == "converged" or mem is None
        max_sqp = opts.max_iter if converge else opts.rti_iterations + opts.max_corrections
        status, message = SolveStatus.MAX_ITERATIONS, "iteration limit reached"
        stats = None
        k = 0
        last_iteration = 0.0
        costs = None  # the stage costs of plan w (None until a QP step: decoding evaluates them)
        previous = None  # (w, lz, stats, costs, res) after the last QP of this call, for a later QP the deadline stops
        offset = None  # the first QP's d0 (a real-time call's)
        for k in range(1, max_sqp + 1):
            t0 = time.perf_counter()
            if deadline is not None and k > 1 and t0 + last_iteration > deadline:
                if not converge and stats is not None and stats[2] <= opts.z_tol:
                    # the real-time plan of the QPs so far holds z <= beta: better than the shifted plan
                    status, message = SolveStatus.SUCCESS, _rti_message(k - 1, f"the deadline left no time for QP {k}")
                    break
                status, message = SolveStatus.DEADLINE, f"deadline: no time for SQP iteration {k} (the last took {last_iteration * 1e3:.2f} ms)"
                res = None
                break
            qp_token = None
            if k == 1 and prepared_qp is not None:
                qp = dataclasses.replace(prepared_qp, d0=p - w[lay.initial_index])
                qp_token = token
            else:
                qp = self.linearization.qp(w, lz, p)
            if k == 1 and not converge:
                offset = np.array(qp.d0, dtype=float, copy=True)
            t1 = time.perf_counter()
            # the QP gets the time left minus the post-processing's, and at least half the time left
            limit = None if deadline is None else deadline - t1 - min(self._post_times.median(), 0.5 * (deadline - t1))
            if qp_token is None:
                res = self.qp_solver.solve(qp, warm, converge=converge, time_limit=limit)
            else:
                res = self.qp_solver.solve(qp, warm, converge=converge, time_limit=limit, prepared=qp_token)
            qp_iters += res.iterations
            ahead_iters += res.ahead_iterations
            # a real-time QP stopped by the deadline at a point feasible to truncated_tol: its plan may be used
            truncated = res.timed_out and not converge and res.iterations > 0 and opts.accepts_truncated(res)
            # a later QP the deadline stops leaves the plan of the QPs before it, if that holds z <= beta
            earlier = previous if not converge and previous is not None and previous[2][2] <= opts.z_tol else None
            if not res.ok and not truncated:
                feedback += time.perf_counter() - t1
                prep += t1 - t0
                first_prep = t1 - t0 if first_prep is None else first_prep
                if res.timed_out and earlier is not None:
                    w, lz, stats, costs, res = earlier
                    status, message = SolveStatus.SUCCESS, _rti_message(k - 1, f"the deadline stopped QP {k}")
                    break
                if res.timed_out:
                    status, message = SolveStatus.DEADLINE, f"deadline: the QP of SQP iteration {k} stopped after {res.iterations} iterations"
                    if not converge and res.iterations > 0 and mem is not None:
                        stopped = SQPMemory(w=w.copy(), lz=np.asarray(lz).reshape(-1).copy(), lower=res.lower,
                                            upper=res.upper, offset=offset)
                else:
                    status, message = SolveStatus.FAILED, f"QP failed in SQP iteration {k} ({self._qp_label} status {res.message})"
                res = None
                break
            warm = QPWarmStart(res.lower, res.upper)
            t_post = time.perf_counter()
            w, lz, stats, costs = self.linearization.post(w, res.step, res.costates, p)
            t2 = time.perf_counter()
            self._post_times.append(t2 - t_post)
            last_iteration = t2 - t0
            prep += t1 - t0
            feedback += t2 - t1
            first_prep = t1 - t0 if first_prep is None else first_prep
            gap, _, z_excess, _, step = stats
            if not all(map(math.isfinite, stats.tolist())):  # five numbers: 0.6 against 3.4 us with np.isfinite
                status, message = SolveStatus.FAILED, f"SQP iteration {k} produced NaN"
                break
            if truncated:
                if z_excess <= opts.z_tol:
                    share = f", {res.residual / res.initial_residual:.2g} of the shifted plan's" if res.initial_residual > 0 else ""
                    status, message = SolveStatus.TRUNCATED, (
                        f"deadline: the QP of SQP iteration {k} stopped after {res.iterations} iterations at a feasible point "
                        f"(residual {res.residual:.2g}{share}); its plan applied")
                elif earlier is not None:
                    w, lz, stats, costs, res = earlier
                    status, message = SolveStatus.SUCCESS, _rti_message(k - 1, f"the deadline stopped QP {k}, whose plan violates z <= beta")
                else:
                    status, message = SolveStatus.DEADLINE, (
                        f"deadline: the QP of SQP iteration {k} stopped after {res.iterations} iterations; its plan violates "
                        f"z <= beta by {z_excess:.3g} beta with the nonlinear z-dynamics")
                    res = None
                break
            previous = (w, lz, stats, costs, res)
            if not converge:
                # enough QPs: rti_iterations of them, or (adaptive) a plan whose linearisation error is small
                enough = k >= opts.rti_iterations or (opts.rti_gap_tol is not None and gap < opts.rti_gap_tol)
                if enough and z_excess <= opts.z_tol:
                    status, message = SolveStatus.SUCCESS, _rti_message(k)
                    break
                message = f"plan violates z <= beta by {z_excess:.3g} beta with the nonlinear z-dynamics after {k} QPs"
                status = SolveStatus.FAILED
            elif step <= opts.tol and gap <= opts.tol and z_excess <= opts.z_tol:
                status, message = SolveStatus.SUCCESS, f"converged in {k} SQP iterations"
                break
        if stats is None:  # no QP step was taken: report on the (projected) warm start
            w, stats = self.measure(w, p)
        gap, bound, z_excess, cost, _ = stats
        elapsed = time.perf_counter() - t_start
        if prepared_qp is not None:  # the linearisation was done by prepare(): it counts as preparation
            first_prep, elapsed = prepared_time, elapsed + prepared_time
        if stopped is not None:  # set only on the way to status DEADLINE
            # The shifted plan is applied (the controller's fallback), but the next QP starts from the
            # multipliers where this one stopped, at this one's linearisation point (the memory's w,
            # from which the next shift is found), not from those of the last applied plan's QP, a
            # period older with every such step: on the arm at N = 2100 with one thread (about 1.2
            # times the work of N = 1750), 12 two-second runs of the transient with deadline="cycle"
            # had 16 steps on the deadline against 455, where four runs had lost the loop for
            # 108-109 steps in a row (BENCHMARKS.md, "Deadline steps that keep their QP's multipliers").
            self._memory = stopped
        if status.ok:
            self._memory = SQPMemory(
                w=w.copy(), lz=np.asarray(lz).reshape(-1).copy(),
                # the QP result's multipliers are the caller's (QPResult): kept without a copy
                lower=None if res is None else res.lower, upper=None if res is None else res.upper,
                offset=offset,
            )
        message += f"; {qp_iters} {self._qp_label} iterations, max gap {gap:.2g}, max (z~ - beta)/beta {z_excess:.3g}"
        lam_g, lam_w = self._nlp_multipliers(res, converge)
        return SolverResult(
            w=w, cost=float(cost), status=status, iterations=k, solve_time=elapsed, message=message,
            lam_g=lam_g, lam_w=lam_w, preparation_time=first_prep if not converge else prep,
            feedback_time=(elapsed - first_prep) if not converge and first_prep is not None else feedback,
            qp_iterations=qp_iters, qp_iterations_ahead=ahead_iters, stage_costs=costs,
        )
