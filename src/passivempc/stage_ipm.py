"""The stage QP of P(x, z)'s SQP (eq. 6 linearised) by the project's own compiled Riccati interior point.

The QP of one SQP iteration on the multiple-shooting NLP has stage structure (dynamics
couple neighbouring stages only), box bounds on every variable, a fixed initial state and a
terminal equality on some states. `_stage_ipm.c` solves it with Mehrotra's predictor-
corrector interior point; each iteration is four sweeps over the stages (the backward Riccati
factorisation, with the terminal equality through its Schur complement, fused with the
predictor's backward substitution; the forward substitutions with the step lengths; the
corrector's backward substitution) and one update pass, so the cost is linear in N (after a
one-iteration real-time QP the next one's first iteration is a centred step of two sweeps and the
update, `StageIPM(rti_centred_step=True)`): at N = 1750
an iteration takes 0.54-0.56 of the time it took at commit 7e64aea (1.6-1.75 ms in the
development machine's faster hours), with the small products on explicit vectors and each stage
prefetching the next (BENCHMARKS.md, "A cheaper iteration"). Its sizes are compile-time
constants, so the library is compiled per problem shape with the system C compiler and cached
like the generated CasADi code.

Against HPIPM through CasADi it saves the interface's set-up (quadratic in N: 7-8 s per
instance at N = 1750) and per-call copies, and it takes a warm start of the bound multipliers
(the previous QP's, shifted), which CasADi 3.8.2's HPIPM interface does not pass on.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields
from typing import ClassVar

import numpy as np

from ._codegen import CompileOptions, CompileReport
from ._errors import InvalidArgumentError
from ._stage_ipm_lib import IPMSettings, PreparedQP, QPStatus, StageIPMSolver, StageQPResult
from ._timing import RecentTimes
from ._validation import positive, positive_int
from .qp import QPResult, QPStructure, QPWarmStart, StageQP

__all__ = ["StageIPM", "StageIPMInstance", "AheadPolicy", "Backoff", "QPStatus"]


@dataclass(frozen=True)
class StageIPM:
    """Options of the project's stage-structured interior-point QP solver for the SQP on P(x, z): `SQP(qp=StageIPM())`.

    The QP of one SQP iteration (eq. (6) linearised) solved by Mehrotra's predictor-corrector with
    Riccati sweeps (a real-time QP after a one-iteration one starting with a centred step), linear
    in N (see the module docstring for the time per iteration); the
    only QP solver here that takes soft state bounds (`SoftBounds`, slacks eliminated in the sweep)
    and stops on a step deadline. Compiled per problem shape with the system C compiler.

    **Parameters**

    - `tol`: stopping tolerance on complementarity (mean t*lambda), the equality and bound
      residuals (absolute) and stationarity (relative to the largest gradient entry) of QPs in a
      converging SQP (and of the first, cold solve), > 0; default 1e-6.
    - `rti_tol`: the same for the real-time steps, > 0 (None: `tol`); 1e-4 by default, measured on
      the arm at N = 1750 over 3 s of closed loop: 2 interior-point iterations per step instead of
      3, closed-loop cost changed by -3e-5 (relative), same fallbacks.
    - `max_iter`: interior-point iterations per QP, an integer >= 1; default 100.
    - `warm_start`: start the bound multipliers from the previous QP's, shifted like the plan, the
      intervals appended at the end taking those of the previous QP's last ones (the primal start
      is always the zero step at the shifted plan); default True.
    - `slack_min`, `multiplier_min`: floors (> 0; default 1e-2 each) for the starting slacks
      (relative to the width of the box) and multipliers of a cold QP or one inside a converging
      SQP (an interior point must start inside; too small a floor stalls it at the boundary: on the
      arm's first problem 1e-5 and below fail, 1e-2 converges).
    - `flags`: compiler flags for the solver's C code (it is compiled for this CPU); default
      ("-O3", "-march=native").
    - `rti_slack_min`, `rti_multiplier_min`: the same floors (> 0; default 1e-4 each) for a
      real-time step warm-started from the previous step's multipliers (measured at N = 1750 once
      the transient is over: 4 iterations per QP with 1e-2, 3 with 1e-4).
    - `verbose`: print one line per iteration (complementarity, residuals) to stderr; default False.
    - `split_steps`: separate primal and dual step lengths (measured: the transient's hard QPs take
      8 instead of 12 iterations, median); default True.
    - `rti_optimality_tol`: the real-time steps' tolerance on complementarity and stationarity alone
      (> 0; None: `rti_tol`), while the equality and bound residuals (the plan's gaps) keep
      `rti_tol`; 0.3 by default. A real-time QP stops once its mean complementarity is below 0.3
      (its centring never aims below 0.03), on the central path rather than at the QP's solution
      on the bounds: its plan keeps a margin from the bounds that the next linearisation's error uses
      up, instead of violating z <= beta with the nonlinear z-dynamics or X on the real plant.
      Measured on the arm at N = 1750 over the 25 s scenario, one run each in one sitting, with the
      steps capped at the fraction to the boundary (commit d68291b; BENCHMARKS.md "The real-time QP's
      optimality tolerance"), for 1e-3, 1e-2, 0.1, 0.3 and 1:
      closed-loop cost above IPOPT's +0.578, +0.555, +0.443, +0.195 and -0.374 %; fallbacks 9, 8,
      0, 0, 0; the real plant's largest excursion from X 1.6e-3, 1.3e-3, 0, 0, 0; the
      controller's cycle (prepare and step) median 8.0, 6.7, 6.4, 7.1, 7.5 ms; final error
      5.32e-3 to 5.82e-3, growing with the tolerance (IPOPT's: 5.41e-3).
    - `infinity`: bounds at or beyond it are absent, > 0; default 1e20.
    - `divergence_factor`: a QP whose barrier parameter grows by this factor over its start while
      the equality residual stays above the tolerance is declared infeasible, > 0; default 1e12.
    - `stall_step`, `stall_iterations`: a QP whose primal step length stays below `stall_step`
      (> 0; default 1e-3) `stall_iterations` (an integer >= 1; default 5) iterations in a row
      (residuals above the tolerance) is declared stalled.
    - `boundary_fraction_min`: the fraction to the boundary is tau = max(boundary_fraction_min,
      1 - mu), in (0, 1); default 0.9. A step's lengths are min(1, tau alpha_max), alpha_max the
      longest step that keeps slacks and multipliers >= 0: a step far inside is taken in full.
    - `iterate_ahead`: a real-time step's preparation (`PassiveMPC.prepare`, before the
      measurement) iterates on its QP at the predicted state, the shifted plan's first state
      (d0 = 0), when the last real-time QPs needed more than one iteration: as many iterations as
      the last one needed less one (stopping early below the tolerances; within a time limit when
      the controller has a deadline). The feedback, after the measurement, then starts from that
      iterate and takes what the measured state changes, about one iteration, so that the
      transient's hard QPs no longer keep the plant waiting. The QP's solution is the same to the
      real-time tolerances (not to the bit); where the last QP needed one iteration (after the
      transient) nothing changes. Whether the transient is over only a QP with none ahead tells:
      after one iteration ahead and one after, the next QP is such a probe, and one that needs
      more makes the next probe wait (`AheadPolicy`). Default True.
    - `threads`: 1 (the default), or 2: every sweep and pass of the interior point is split near
      the middle of the horizon (at 0.44 N), a helper thread taking the first part as a QP of its
      own whose end state is fixed by a multiplier, the caller the rest; the two meet in a small
      dense system at the split. On the arm at N = 1750 a QP then takes about 0.61 of the time in
      the transient and 0.63 after it (one-iteration QPs), more where the machine is slow; the
      Newton steps are the same computed in another order, so the results equal one thread's to the
      QP's tolerances, not to the bit (1.3e-12 on the arm's real-time QPs). Converged solves at
      tolerances near their rounding floor can take more iterations (a transient QP at 1e-8: 12-15
      against 10). The SQP lends the helper to its compiled linearisation and its step after the
      QP too (`chunk_runner`: their loops over the intervals in chunks from either end, results
      the same to the bit; at N = 1750 about 0.6 of their one-thread time). The helper spins while a
      solve runs and about 50 us after it, then sleeps; it needs a core of its own: leave it at 1
      where the cores are busy (a campaign's workers).
    - `rti_centred_step`: after a real-time QP that converged in one interior-point iteration, the
      next real-time QP's first iteration is a centred Newton step (`IPMSettings.centred_first`):
      one backward and one forward sweep towards the centring target max(0.1 mu, min(mu, 0.1
      `rti_optimality_tol`)), without Mehrotra's affine predictor and its corrector, so a
      one-iteration QP's feedback is two sweeps shorter; after a QP that needed more (the transient)
      every iteration is Mehrotra's, which takes fewer of them there. A centred step that needed
      more than one iteration makes the next ones wait 2, 4, 8, then 16 such QPs (a `Backoff`: at
      the transient's end on the arm every third QP was a centred one that needed two). Measured
      on the arm at N = 1750 against False, the two loops in lockstep (`benchmarks/lockstep.py`;
      BENCHMARKS.md "A centred first step after one-iteration QPs"): the controller's step call
      0.79-0.83 of the time, the cycle 0.93-0.95; over the 25 s scenario the cost +0.199 % over
      IPOPT's against +0.196 %, and 1.0936 QP iterations per step against 1.0912 ("Probing for
      the end of the transient"). Default True.

    **Raises**

    - `InvalidArgumentError`: if a tolerance, floor, `infinity`, `divergence_factor` or
      `stall_step` is not > 0, `max_iter` or `stall_iterations` is not an integer >= 1,
      `boundary_fraction_min` is not in (0, 1), or `threads` is not 1 or 2.
    """

    tol: float = 1e-6
    rti_tol: float | None = 1e-4
    max_iter: int = 100
    warm_start: bool = True
    slack_min: float = 1e-2
    multiplier_min: float = 1e-2
    flags: tuple[str, ...] = ("-O3", "-march=native")
    rti_slack_min: float = 1e-4
    rti_multiplier_min: float = 1e-4
    verbose: bool = False
    split_steps: bool = True
    rti_optimality_tol: float | None = 0.3
    infinity: float = 1e20
    divergence_factor: float = 1e12
    stall_step: float = 1e-3
    stall_iterations: int = 5
    boundary_fraction_min: float = 0.9
    iterate_ahead: bool = True
    threads: int = 1
    rti_centred_step: bool = True
    name: str = field(default="stage-ipm", init=False)
    label: ClassVar[str] = "StageIPM"
    supports_soft_bounds: ClassVar[bool] = True  # the slacks are eliminated inside the solver

    def __post_init__(self):
        positive("tol", self.tol)
        for name in ("rti_tol", "rti_optimality_tol"):
            if getattr(self, name) is not None:
                positive(name, getattr(self, name))
        positive_int("max_iter", self.max_iter)
        positive_int("stall_iterations", self.stall_iterations)
        for name in ("slack_min", "multiplier_min", "rti_slack_min", "rti_multiplier_min", "infinity", "divergence_factor", "stall_step"):
            positive(name, getattr(self, name))
        if not 0.0 < self.boundary_fraction_min < 1.0:
            raise InvalidArgumentError(
                f"StageIPM(boundary_fraction_min={self.boundary_fraction_min!r}); use a fraction in (0, 1) such as 0.9"
            )
        for name in ("iterate_ahead", "rti_centred_step"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidArgumentError(f"StageIPM({name}={getattr(self, name)!r}); use True or False")
        if self.threads not in (1, 2) or isinstance(self.threads, bool):
            raise InvalidArgumentError(f"StageIPM(threads={self.threads!r}); use 1, or 2 to split the horizon between two threads")
        if not isinstance(self.flags, tuple):
            object.__setattr__(self, "flags", tuple(self.flags))

    @property
    def uses_warm_start(self) -> bool:
        """Whether the SQP should pass the previous QP's multipliers (`warm_start`)."""
        return self.warm_start

    def settings(self, *, converge: bool, warm: bool, centred_first: bool = False) -> IPMSettings:
        """The C solver's settings for one QP: a converging SQP's QP or a real-time step's, warm or cold;
        `centred_first`: its first iteration a centred step (see `rti_centred_step`)."""
        tol = self.tol if converge or self.rti_tol is None else self.rti_tol
        opt_tol = tol if converge or self.rti_optimality_tol is None else self.rti_optimality_tol
        real_time_warm = not converge and warm
        shared = {f.name: getattr(self, f.name) for f in fields(IPMSettings) if f.name in _PASSED}
        return IPMSettings(
            **shared, tol=tol, optimality_tol=opt_tol,
            slack_min=self.rti_slack_min if real_time_warm else self.slack_min,
            multiplier_min=self.rti_multiplier_min if real_time_warm else self.multiplier_min,
            centred_first=centred_first,
        )

    def build(self, structure: QPStructure, compile: CompileOptions | None = None) -> StageIPMInstance:
        """The compiled solver for one stage-QP shape (the SQP calls it), compiled with `compile`."""
        return StageIPMInstance(self, structure, compile)


# the StageIPM fields passed unchanged to the C solver's settings
_PASSED = {"max_iter", "verbose", "split_steps", "infinity", "divergence_factor", "stall_step", "stall_iterations",
           "boundary_fraction_min", "threads"}


class Backoff:
    """When to try again a choice that can fail (a probe for one-iteration QPs, a centred first step):
    after a failure the next try waits 2, 4, 8, then 16 chances; a success ends the waiting."""

    MAX_WAIT: ClassVar[int] = 16

    def __init__(self):
        self.wait = 0  # chances to let pass before the next try
        self.gap = 0   # the wait after the next failure (doubling, reset by a success)

    def ready(self) -> bool:
        """One chance: whether to try now (else the chance is counted off the wait)."""
        if self.wait > 0:
            self.wait -= 1
            return False
        return True

    def failed(self) -> None:
        self.gap = min(max(2 * self.gap, 2), self.MAX_WAIT)
        self.wait = self.gap

    def succeeded(self) -> None:
        self.gap = self.wait = 0


class AheadPolicy:
    """How many iterations a real-time preparation takes ahead (`StageIPM(iterate_ahead=True)`), from
    the last real-time QPs: `next(...)` after each one. Its state is whether the last QP was a probe
    and how long the next probe waits (a `Backoff`).

    - The feedback stopped on its time limit: the QP needed more than it got, so the next
      preparation takes all of them ahead (it stops on its own time limit).
    - It iterated ahead to convergence in `ahead` >= 2: the same again (fewer if the next converges
      sooner). With `ahead` = 1 and more than one feedback iteration: 1 again.
    - With `ahead` = 1 to convergence and one feedback iteration the QP may need a single iteration
      in all (once the transient is over one iteration takes both the plan's gaps and the measured
      state), which only a QP without an iteration ahead tells: that QP is a probe, none ahead. A
      probe that needs more than one iteration makes the next one wait 2, 4, 8, then 16 such QPs
      (a probe that converges in one ends the waiting): in the transient on the arm at N = 1750 with
      `deadline="cycle"`, where the preparation's budget leaves room for one iteration ahead, every
      other QP was such a probe, and took three iterations after the measurement where one ahead
      and one after did (BENCHMARKS.md, "Probing for the end of the transient").
    - Otherwise (none ahead, or not enough): all the iterations but the feedback's one.
    """

    def __init__(self):
        self.ahead = 0        # the iterations the next preparation takes ahead (the last `next`)
        self.probing = False  # the last QP was prepared with none ahead to probe for one-iteration QPs
        self.probes = Backoff()

    def next(self, total: int, ahead: int, converged: bool, timed_out: bool = False) -> int:
        """The next preparation's iterations ahead (also kept as `self.ahead`) after a real-time QP of
        `total` iterations, `ahead` of them before the measurement, which `converged` (reached the
        tolerances at the predicted state) or not; `timed_out`: the feedback stopped on its time limit."""
        self.ahead = self._next(total, ahead, converged, timed_out)
        return self.ahead

    def _next(self, total: int, ahead: int, converged: bool, timed_out: bool) -> int:
        if self.probing and ahead == 0:
            (self.probes.succeeded if total <= 1 and not timed_out else self.probes.failed)()
        self.probing = False
        if timed_out:
            return max(total, 1)
        if ahead > 0 and converged:
            if ahead >= 2:
                return ahead
            if total - ahead > 1 or not self.probes.ready():
                return 1
            self.probing = True
            return 0
        return max(total - 1, 0)


class StageIPMInstance:
    """The compiled solver for one QP shape, behind the QP-solver protocol of `passivempc.qp`."""

    def __init__(self, options: StageIPM, structure: QPStructure, compile: CompileOptions | None):
        self.options = options
        self.structure = structure
        self._solver = StageIPMSolver(structure.N, structure.nx, structure.nu, structure.terminal_index,
                                      flags=options.flags, compile=compile)
        self.compile_report: CompileReport = self._solver.compile_report
        # the settings a QP can need, built once (not per QP on the real-time path): converging or
        # real-time, warm or cold, and a real-time QP's with its first step centred
        self._settings = {(c, w, m): options.settings(converge=c, warm=w, centred_first=m)
                          for c in (False, True) for w in (False, True) for m in (False, True) if not (c and m)}
        # what a call spends after its last iteration (the convergence check, the costates, the copies
        # here and the call's overhead), measured per call: a time limit keeps the median of the last
        # 15 for it, at most half the limit. Without it a 5 ms deadline's QPs ended 0.7-0.9 ms late.
        self._tails = RecentTimes()
        # the iterations the next real-time preparation takes ahead (see ahead_iterations)
        self._ahead_policy = AheadPolicy()
        # whether the next real-time QP's first step is centred (see rti_centred_step), and when after
        # a centred first step that needed more than one iteration
        self._centred = False
        self._centred_tries = Backoff()

    supports_time_limit = True

    @property
    def chunk_runner(self) -> int | None:
        """With `threads=2`, the C address of the compiled solver's `pmpc_ipm_run_chunks`, through which
        the SQP's linearisation and its step after the QP share their loops over the intervals with the
        solver's helper thread (results the same to the bit); None with one thread."""
        return self._solver.chunk_runner if self.options.threads == 2 else None

    def detached_solver(self) -> StageIPMSolver:
        """A `StageIPMSolver` on this instance's compiled library and QP shape with a work array of its
        own: its solves leave this instance's state alone (the preparation it holds, the iterations it
        takes ahead, its time estimates). `passivempc.bench.SpeedProbe` times the machine on one."""
        s = self._solver
        return StageIPMSolver.from_library(s.compile_report.library, s.N, s.nx, s.nu, s.eidx)

    def prepare(self, qp: StageQP, warm: QPWarmStart | None = None, *, converge: bool,
                time_limit: float | None = None, prepare_limit: float | None = None,
                ahead_iterations: int | None = None) -> PreparedQP:
        """The part of `solve(qp, warm, converge=...)` that does not depend on `qp.d0` (the measured
        state): the set-up and the first interior-point iteration's Riccati factorisation, about two
        thirds of an iteration, and for a real-time QP with `iterate_ahead` the iterations at the
        predicted state d0 = 0 that the last QPs suggest (see `StageIPM`), within `time_limit`
        seconds (None: no limit); `ahead_iterations` (an integer >= 0) sets their number instead.
        `prepare_limit` (seconds, None: none) bounds the call's end: the factorisation is not begun
        where the clock has passed it and is given up where it passes it, and the solve then does it
        (`PreparedQP.factorisation_left`; the result the same to the bit).
        `solve(..., prepared=...)` with a QP that differs in `d0` alone finishes it; without
        iterations ahead the result is identical to a solve in one call."""
        lam0 = None if warm is None else np.concatenate([warm.lower, warm.upper])
        ahead = self.ahead_iterations(converge=converge) if ahead_iterations is None else ahead_iterations
        return self._solver.prepare(qp.H, qp.g, qp.A, qp.B, qp.c, qp.lb, qp.ub, qp.e, multipliers0=lam0, d0=qp.d0,
                                    copy_multipliers0=False,  # lam0 is this call's own
                                    settings=self._settings_for(converge, lam0 is not None),
                                    soft_linear=qp.soft_linear, soft_quadratic=qp.soft_quadratic,
                                    time_limit=0.0 if time_limit is None else max(float(time_limit), 1e-9),
                                    # the solver counts it from its own call, its checks inside it
                                    prepare_limit=0.0 if prepare_limit is None else max(float(prepare_limit), 1e-9),
                                    ahead_iterations=ahead)

    def _settings_for(self, converge: bool, warm: bool) -> IPMSettings:
        """The settings of the next QP: a real-time one's first step centred after a one-iteration QP
        (`rti_centred_step`)."""
        return self._settings[(converge, warm, not converge and self._centred)]

    @property
    def centred_next(self) -> bool:
        """Whether the next real-time QP's first iteration is a centred step: with `rti_centred_step`, after
        a real-time QP that converged in one iteration, unless a centred step that needed more makes it
        wait (each QP sets it for the next). Writable, so that a replay of captured QPs solves each with
        the loop's choice."""
        return self._centred

    @centred_next.setter
    def centred_next(self, value: bool) -> None:
        if not isinstance(value, (bool, np.bool_)):
            raise InvalidArgumentError(f"StageIPMInstance.centred_next = {value!r}; use True or False")
        self._centred = bool(value)

    def ahead_iterations(self, *, converge: bool) -> int:
        """The iterations the next preparation may take ahead at the predicted state: 0 for a converging
        SQP's QP or without `iterate_ahead`; else from the last real-time QPs (`AheadPolicy`)."""
        if converge or not self.options.iterate_ahead:
            return 0
        return min(self._ahead_policy.ahead, self.options.max_iter)

    def solve(self, qp: StageQP, warm: QPWarmStart | None = None, *, converge: bool, time_limit: float | None = None,
              prepared: PreparedQP | None = None) -> QPResult:
        t_enter = time.perf_counter()
        if prepared is None:
            lam0 = None if warm is None else np.concatenate([warm.lower, warm.upper])
            settings = self._settings_for(converge, lam0 is not None)
        else:  # the preparation holds the warm start and the settings already
            lam0, settings = None, prepared.settings
        limit = None
        if time_limit is not None:
            # a limit already reached still lets the solver check once, then stop
            reserve = min(self._tails.median(), 0.5 * max(float(time_limit), 0.0))
            limit = max(float(time_limit) - reserve, 1e-9)
        res = self._solver.solve(qp.H, qp.g, qp.A, qp.B, qp.c, qp.lb, qp.ub, qp.d0, qp.e, multipliers0=lam0, settings=settings,
                                 copy_multipliers0=False,  # lam0 is this call's own (or None)
                                 soft_linear=qp.soft_linear, soft_quadratic=qp.soft_quadratic, prepared=prepared,
                                 time_limit=limit)
        if not converge:
            self._ahead_policy.next(res.iterations, res.ahead_iterations, prepared is not None and prepared.ahead_converged,
                                    res.status == QPStatus.TIME_LIMIT)
        # a converging QP (a run's first, cold solve) makes the next real-time QP a Mehrotra one; a
        # centred first step that did not converge in one iteration waits before the next (a Backoff)
        one = not converge and res.status == QPStatus.CONVERGED and res.iterations == 1
        if not converge and settings.centred_first:
            (self._centred_tries.succeeded if one else self._centred_tries.failed)()
        self._centred = one and self.options.rti_centred_step and self._centred_tries.ready()
        nv = self.structure.nv
        out = QPResult(
            ok=res.ok, message=res.message, iterations=res.iterations, step=res.step,
            costates=res.costates.reshape(-1), terminal=res.terminal,
            # the multiplier of s_0 for a converging SQP's multipliers only (0.05 ms of a real-time step at N = 1750)
            initial=self._initial_multiplier(qp, res) if converge else None,
            lower=res.multipliers[:nv], upper=res.multipliers[nv:], timed_out=res.status == QPStatus.TIME_LIMIT,
            residual=res.residual, initial_residual=res.initial_residual, ahead_iterations=res.ahead_iterations,
        )
        # the feedback's own iterations: what followed the last one's end (not after an iteration given up
        # at the limit, whose part-iteration lies between that end and the return)
        if res.iterations > res.ahead_iterations and res.abandoned_at == 0.0:
            self._tails.append(time.perf_counter() - t_enter - res.last_iteration_end)
        return out

    @property
    def time_reserve(self) -> float:
        """The seconds a time-limited solve keeps after its last iteration (before halving): the median
        of the last 15 calls' time from the end of their last iteration to their return."""
        return self._tails.median()

    def _initial_multiplier(self, qp: StageQP, res: StageQPResult) -> np.ndarray:
        """The multiplier of s_0 = d0 from the stationarity of the QP in s_0 (StageIPM eliminates s_0)."""
        nx, ns = self.structure.nx, self.structure.nx + self.structure.nu
        H0 = np.asarray(qp.H).reshape(-1)[: ns * ns].reshape(ns, ns, order="F")
        A0 = np.asarray(qp.A).reshape(-1)[: nx * nx].reshape(nx, nx, order="F")
        r = np.asarray(qp.g).reshape(-1)[:nx] + H0[:nx] @ res.step[:ns] + A0.T @ res.costates[0]
        return -r
