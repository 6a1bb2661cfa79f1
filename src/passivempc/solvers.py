"""Solver strategies for the transcribed NLP of P(x, z) (eq. 6): the protocol, and IPOPT (the paper's solver).

A strategy is a small frozen options object with `build(nlp, layout) -> instance`; the
instance solves the NLP for given parameters and warm start and returns a
`SolverResult`. IPOPT through CasADi is the paper's solver; faster strategies plug in
through the same two methods.
"""

from __future__ import annotations

import contextlib
import enum
import signal
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal, Protocol

import casadi as ca
import numpy as np

from ._codegen import CompileOptions, CompileReport, compile_functions
from ._errors import InvalidArgumentError, UnknownOptionError
from ._validation import positive, positive_int
from .transcription import NLP, Layout

__all__ = ["SolveStatus", "SolverResult", "Solver", "SolverInstance", "Ipopt"]


class SolveStatus(enum.Enum):
    """The outcome of one solve of P(x, z) (eq. (6)); `ok` says whether it converged, `hint` what to try next.

    `SUCCESS`, `ACCEPTABLE` and `TRUNCATED` are `ok` (their plan is applied); `MAX_ITERATIONS` (an
    iteration or time limit), `INFEASIBLE`, `FAILED` and `DEADLINE` (stopped by
    `PassiveMPC(deadline=...)`, the shifted plan applied) are not. `TRUNCATED`: a real-time QP stopped
    by the deadline at a point that satisfies its constraints to `SQP(truncated_tol=...)`, whose
    plan (feasible, not optimal) is applied. The value is the string logged in
    `ClosedLoopResult.status`.
    """

    SUCCESS = "success"
    ACCEPTABLE = "acceptable"
    MAX_ITERATIONS = "max_iterations"
    INFEASIBLE = "infeasible"
    FAILED = "failed"
    DEADLINE = "deadline"
    TRUNCATED = "truncated"

    @property
    def ok(self) -> bool:
        """Whether the solve's plan is applied: it converged (`SUCCESS`, `ACCEPTABLE`) or its QP was
        stopped by the deadline at a feasible point (`TRUNCATED`)."""
        return self in (SolveStatus.SUCCESS, SolveStatus.ACCEPTABLE, SolveStatus.TRUNCATED)

    @property
    def hint(self) -> str:
        """One line saying what the status means and what to try next."""
        return {
            SolveStatus.SUCCESS: "converged to the requested tolerance",
            SolveStatus.ACCEPTABLE: "converged to the acceptable tolerance only; tighten tol or raise max_iter",
            SolveStatus.MAX_ITERATIONS: "iteration or time limit reached; raise max_iter or improve the initial guess",
            SolveStatus.INFEASIBLE: "the problem looks infeasible: check x0 against X, beta, and whether the target is reachable within the horizon",
            SolveStatus.FAILED: "the solver stopped with an error; see the message",
            SolveStatus.DEADLINE: "the step's deadline came before the solver finished; the shifted plan was applied (not a failure of the problem)",
            SolveStatus.TRUNCATED: "the step's deadline stopped the QP at a point feasible to SQP(truncated_tol=...); its plan, not optimal, was applied",
        }[self]


@dataclass(frozen=True)
class SolverResult:
    """What a built solver returns for one solve of the transcribed NLP (the solver protocol's result).

    `OCPSolver` turns it into a `Solution`; users meet it only when writing a solver strategy.

    **Parameters**

    - `w`: the NLP vector found.
    - `cost`: its cost.
    - `status`: the `SolveStatus`.
    - `iterations`: the solver's (outer) iterations.
    - `solve_time`: wall-clock seconds.
    - `message`: the solver's own status text.
    - `lam_g`, `lam_w`: the multipliers of the constraints and of the bounds on w, or None (the
      SQP's real-time steps, whose multipliers are its QP solver's own warm start).
    - `preparation_time`, `feedback_time`: a real-time SQP's seconds before and after the
      measurement (None for other solvers).
    - `qp_iterations`: inner (QP) iterations of an SQP solve, summed (None for other solvers).
    - `qp_iterations_ahead`: of them, those its preparation took before the measurement (at the
      predicted state, `StageIPM(iterate_ahead=True)`); the rest kept the plant waiting.
    - `stage_costs`: the N stage costs of `w` where the solver evaluated them along the way (the
      SQP's step after its last QP), so that decoding the plan need not integrate the horizon
      again; None: `Layout.decode` evaluates them.
    """

    w: np.ndarray
    cost: float
    status: SolveStatus
    iterations: int
    solve_time: float
    message: str
    lam_g: np.ndarray | None = None
    lam_w: np.ndarray | None = None
    preparation_time: float | None = None
    feedback_time: float | None = None
    qp_iterations: int | None = None  # inner (QP) iterations of an SQP solve, summed
    qp_iterations_ahead: int | None = None  # of qp_iterations, those taken before the measurement
    stage_costs: np.ndarray | None = None  # the plan's N stage costs, where the solver evaluated them


class SolverInstance(Protocol):
    """A built solver. Its state is declared, never probed for:

    `solve(p, w0, lam_g0=, lam_w0=)`: one solve for parameters p = (x, z) from the guess w0;
    `reset()`: forget the solver's own warm-start memory (the next solve is a first one);
    `memory`: that memory, to save and restore around a standalone solve (None if it keeps none);
    `warm_start_multipliers`: whether the controller should pass the previous NLP multipliers;
    `compile_report`: what was compiled (None: nothing); `supports_deadline`: whether
    `solve(..., deadline=t)` (an absolute `time.perf_counter()` time) is honoured.
    """

    warm_start_multipliers: bool
    compile_report: CompileReport | None
    supports_deadline: bool

    def solve(self, p: np.ndarray, w0: np.ndarray, *, lam_g0=None, lam_w0=None, deadline: float | None = None) -> SolverResult: ...

    def reset(self) -> None: ...

    def prepare(self, w0: np.ndarray, *, deadline: float | None = None, end: float | None = None) -> bool | None:
        """Work for the next solve from w0 that needs no measurement (a real-time SQP's linearisation),
        ending by `deadline` (an absolute `time.perf_counter()` time; None: none) where its length is
        its own choice, and leaving to the solve what it cannot finish by `end` (absolute; None: none)
        where it can. Returns False where `end` left work to the solve (True or None: it did not)."""
        ...

    @property
    def memory(self) -> object | None: ...

    @memory.setter
    def memory(self, value: object | None) -> None: ...


class Solver(Protocol):
    name: str

    def build(self, nlp: NLP, layout: Layout) -> SolverInstance: ...


_IPOPT_STATUS = {
    "Solve_Succeeded": SolveStatus.SUCCESS,
    "Solved_To_Acceptable_Level": SolveStatus.ACCEPTABLE,
    "Maximum_Iterations_Exceeded": SolveStatus.MAX_ITERATIONS,
    "Maximum_CpuTime_Exceeded": SolveStatus.MAX_ITERATIONS,
    "Maximum_WallTime_Exceeded": SolveStatus.MAX_ITERATIONS,
    "Infeasible_Problem_Detected": SolveStatus.INFEASIBLE,
    "Restoration_Failed": SolveStatus.INFEASIBLE,
}

# IPOPT options that this wrapper sets itself from typed fields.
_OWN = {"bound_relax_factor", "tol", "acceptable_tol", "max_iter", "max_wall_time", "linear_solver", "print_level", "warm_start_init_point", "mu_init"}


@dataclass(frozen=True)
class Ipopt:
    """IPOPT (interior point, exact Hessian) through CasADi's `nlpsol`: the paper's solver for P(x, z) of eq. (6).

    A solver strategy: pass it as `PassiveMPC(solver=Ipopt(...))` or `OCPSolver(solver=...)`.
    Warm starts take the primal guess (the shifted plan of eqs. (9)-(10)). It cannot stop on a step
    deadline (bound its time with `max_wall_time`).

    **Parameters**

    - `tol`: IPOPT's convergence tolerance, > 0; default 1e-8.
    - `acceptable_tol`: IPOPT's acceptable tolerance, > 0; default 1e-6 (a solve that reaches only
      this is `SolveStatus.ACCEPTABLE`, still `ok`).
    - `max_iter`: iterations per solve, an integer >= 1; default 500.
    - `max_wall_time`: seconds per solve, > 0; None (the default): no limit. A solve that reaches it
      is `SolveStatus.MAX_ITERATIONS`.
    - `bound_relax_factor`: IPOPT's bound relaxation, >= 0; 0 here (IPOPT's default 1e-8 lets
      inputs leave U by 1e-5 at |u| = 1000, which the plant would then receive).
    - `linear_solver`: "mumps" (the default, bundled) or an HSL solver ("ma27", "ma57", "ma86",
      "ma97").
    - `expand`: CasADi's `expand` (SX instead of MX graphs); default False.
    - `warm_start_multipliers`: also pass the previous multipliers, with `mu_init` (measured to be
      slower on the arm, so off by default).
    - `mu_init`: IPOPT's initial barrier parameter; None (the default): IPOPT's, or 1e-4 with
      `warm_start_multipliers`.
    - `print_level`: IPOPT's output, an integer from 0 (silent, the default) to 12.
    - `compile`: `CompileOptions` to generate C for the derivative functions IPOPT calls (gradient,
      constraint Jacobian, Lagrangian Hessian), compile them once and cache them on disk (`None`:
      CasADi's virtual machine; about 3x slower per iteration on the arm). Default
      `CompileOptions()`.
    - `options`: further raw IPOPT options by name (checked against IPOPT's list); not those set by
      the fields above.

    **Raises**

    - `InvalidArgumentError`: if `tol`, `acceptable_tol` or `max_wall_time` is not > 0,
      `bound_relax_factor` is negative, `max_iter` is not an integer >= 1, `print_level` is not an
      integer in 0..12, or `linear_solver` is unknown.
    - `UnknownOptionError`: if `options` sets an option of the fields above, or IPOPT refuses a name
      or value in it.
    """

    tol: float = 1e-8
    acceptable_tol: float = 1e-6
    max_iter: int = 500
    max_wall_time: float | None = None
    bound_relax_factor: float = 0.0
    linear_solver: Literal["mumps", "ma27", "ma57", "ma86", "ma97"] = "mumps"
    expand: bool = False
    warm_start_multipliers: bool = False
    mu_init: float | None = None
    print_level: int = 0
    compile: CompileOptions | None = field(default_factory=CompileOptions)
    options: Mapping[str, object] = field(default_factory=dict)
    name: str = field(default="ipopt", init=False)

    def __post_init__(self):
        positive("tol", self.tol)
        positive("acceptable_tol", self.acceptable_tol)
        positive("bound_relax_factor", self.bound_relax_factor, strict=False)
        positive_int("max_iter", self.max_iter)
        if isinstance(self.print_level, bool) or not isinstance(self.print_level, int) or not 0 <= self.print_level <= 12:
            raise InvalidArgumentError(f"Ipopt(print_level={self.print_level!r}); use an integer from 0 (silent) to 12")
        if self.max_wall_time is not None:
            positive("max_wall_time", self.max_wall_time)
        if self.mu_init is not None:
            positive("mu_init", self.mu_init, fix="IPOPT's initial barrier parameter, such as 1e-4")
        if self.linear_solver not in ("mumps", "ma27", "ma57", "ma86", "ma97"):
            raise InvalidArgumentError(f"linear_solver={self.linear_solver!r}; use 'mumps' (bundled) or an HSL solver name")
        clash = sorted(set(self.options) & _OWN)
        if clash:
            raise UnknownOptionError(f"options={dict(self.options)!r} sets {clash}; pass these as Ipopt(...) fields instead")
        if self.options:
            _check_ipopt_options(self.options)
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))

    def ipopt_options(self) -> dict:
        """The options passed to IPOPT: the fields above, then `options`."""
        opts = {
            "tol": self.tol, "bound_relax_factor": self.bound_relax_factor, "acceptable_tol": self.acceptable_tol, "max_iter": self.max_iter,
            "linear_solver": self.linear_solver, "print_level": self.print_level, "sb": "yes",
        }
        if self.max_wall_time is not None:
            opts["max_wall_time"] = self.max_wall_time
        if self.warm_start_multipliers:
            opts["warm_start_init_point"] = "yes"
            opts["mu_init"] = 1e-4 if self.mu_init is None else self.mu_init
        elif self.mu_init is not None:
            opts["mu_init"] = self.mu_init
        opts.update(self.options)
        return opts

    def build(self, nlp: NLP, layout: Layout) -> IpoptInstance:
        """The solver for one transcribed NLP (the strategy protocol; `OCPSolver` calls it)."""
        return IpoptInstance(self, nlp)


_DERIVATIVES = {"grad_f": "nlp_grad_f", "jac_g": "nlp_jac_g", "hess_lag": "nlp_hess_l"}


class IpoptInstance:
    """IPOPT for one NLP; it keeps no memory between solves (the controller passes the warm start)."""

    memory = None  # no warm-start memory of its own: reset() and memory = ... change nothing
    supports_deadline = False  # bound IPOPT's time with Ipopt(max_wall_time=...) instead

    def __init__(self, options: Ipopt, nlp: NLP):
        self.options = options
        self.nlp = nlp
        self.warm_start_multipliers = options.warm_start_multipliers
        soft = nlp.soft
        if soft is None:
            prob = {"x": nlp.w, "p": nlp.p, "f": nlp.f, "g": nlp.g}
            self._bounds = dict(lbx=nlp.lbw, ubx=nlp.ubw, lbg=nlp.lbg, ubg=nlp.ubg)
        else:
            # soft X: the slacks are ordinary variables after w, their rows after g
            prob = {"x": ca.vertcat(nlp.w, soft.sigma), "p": nlp.p, "f": nlp.f + soft.penalty, "g": ca.vertcat(nlp.g, soft.g)}
            self._bounds = dict(
                lbx=np.concatenate([nlp.lbw, np.zeros(soft.size)]), ubx=np.concatenate([nlp.ubw, np.full(soft.size, np.inf)]),
                lbg=np.concatenate([nlp.lbg, soft.lbg]), ubg=np.concatenate([nlp.ubg, soft.ubg]),
            )
        base = {"ipopt": options.ipopt_options(), "print_time": False, "expand": options.expand, "error_on_fail": False}
        self._solver = ca.nlpsol("passive_mpc", "ipopt", prob, base)
        self.compile_report: CompileReport | None = None
        if options.compile is not None:
            # IPOPT's hot functions, as CasADi derived them, compiled to C and handed back to it.
            funcs = [self._solver.get_function(name) for name in _DERIVATIVES.values()]
            compiled, self.compile_report = compile_functions(funcs, options.compile)
            if self.compile_report.compiled:
                extra = dict(zip(_DERIVATIVES, compiled))
                self._solver = ca.nlpsol("passive_mpc", "ipopt", prob, {**base, **extra, "calc_lam_p": False})

    def reset(self) -> None:
        return None

    def prepare(self, w0, *, deadline: float | None = None, end: float | None = None) -> None:
        return None  # IPOPT has no measurement-independent phase

    def solve(self, p, w0, *, lam_g0=None, lam_w0=None, deadline: float | None = None) -> SolverResult:
        if deadline is not None:
            raise InvalidArgumentError("Ipopt cannot stop on a step deadline; use Ipopt(max_wall_time=...) or a real-time SQP")
        nlp, soft = self.nlp, self.nlp.soft
        args = dict(x0=w0 if soft is None else np.concatenate([np.asarray(w0, dtype=float).reshape(-1), soft.guess(w0)]), p=p, **self._bounds)
        if self.options.warm_start_multipliers and lam_g0 is not None:
            if soft is None:
                args.update(lam_g0=lam_g0, lam_x0=lam_w0)
            else:  # the soft rows and slacks start at zero multipliers
                args.update(lam_g0=np.concatenate([lam_g0, np.zeros(soft.size)]), lam_x0=np.concatenate([lam_w0, np.zeros(soft.size)]))
        t0 = time.perf_counter()
        with _interrupts_raise() as interrupted:
            sol = self._solver(**args)
        if interrupted:  # IPOPT stopped because of Ctrl-C: that is never a "failed solve"
            raise KeyboardInterrupt("interrupted during an IPOPT solve")
        elapsed = time.perf_counter() - t0
        stats = self._solver.stats()
        msg = str(stats.get("return_status", "unknown"))
        status = _IPOPT_STATUS.get(msg, SolveStatus.FAILED)
        x = np.asarray(sol["x"], dtype=float).reshape(-1)
        lam_g = np.asarray(sol["lam_g"], dtype=float).reshape(-1)
        lam_x = np.asarray(sol["lam_x"], dtype=float).reshape(-1)
        cost = float(sol["f"])
        if soft is not None:
            # back to w: the soft rows' multipliers become those of their entries' bounds, and the cost
            # prices w's own violations (the slacks an interior point ends with are mu / weight above them)
            size, ng = nlp.lbw.size, nlp.lbg.size
            cost += soft.penalty_of(soft.guess(x[:size])) - soft.penalty_of(x[size:])
            x, lam_x, lam_g = x[:size], soft.bound_multipliers(lam_x[:size], lam_g[ng:]), lam_g[:ng]
        return SolverResult(
            w=x, cost=cost, status=status,
            iterations=int(stats.get("iter_count", 0)), solve_time=elapsed, message=msg,
            lam_g=lam_g, lam_w=lam_x,
        )


@contextlib.contextmanager
def _interrupts_raise():
    """Record a SIGINT that arrives during the block (CasADi turns the KeyboardInterrupt into a
    failed solve, "NonIpopt_Exception_Thrown"); the caller re-raises it. Main thread only."""
    seen: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield seen
        return
    previous = signal.getsignal(signal.SIGINT)

    def _on_interrupt(signum, frame):
        seen.append(signum)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, _on_interrupt)
    try:
        yield seen
    finally:
        signal.signal(signal.SIGINT, previous if previous is not None else signal.default_int_handler)


def _check_ipopt_options(options: Mapping[str, object]) -> None:
    """Let IPOPT itself reject unknown names or bad values, on a one-variable probe problem."""
    x = ca.SX.sym("x")
    try:
        ca.nlpsol("probe", "ipopt", {"x": x, "f": x**2}, {"ipopt": {"print_level": 0, "sb": "yes", **options}, "print_time": False})
    except RuntimeError as exc:
        reason = str(exc).strip().splitlines()[-1]
        raise UnknownOptionError(
            f"Ipopt(options={dict(options)!r}) was refused by IPOPT ({reason}); check the name and type against IPOPT's option list"
        ) from None
