"""The project's own QP solver for SQP: a Riccati-based primal-dual interior point, compiled.

The QP of one SQP iteration on the multiple-shooting NLP has stage structure (dynamics
couple neighbouring stages only), box bounds on every variable, a fixed initial state and a
terminal equality on some states. ``_stage_ipm.c`` solves it with Mehrotra's predictor-
corrector interior point; each iteration is four sweeps over the stages (the backward Riccati
factorisation, with the terminal equality through its Schur complement, fused with the
predictor's backward substitution; the forward substitutions with the step lengths; the
corrector's backward substitution) and one update pass, so the cost is linear in N: 1.6 ms per
iteration at N = 1750 on the development machine (BENCHMARKS.md). Its sizes are compile-time
constants, so the library is compiled per problem shape with the system C compiler and cached
like the generated CasADi code.

Against HPIPM through CasADi it saves the interface's set-up (quadratic in N: 7-8 s per
instance at N = 1750) and per-call copies, and it takes a warm start of the bound multipliers
(the previous QP's, shifted), which CasADi 3.8.2's HPIPM interface does not pass on.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from ._codegen import CompileOptions, CompileReport, compile_library
from ._errors import InvalidArgumentError, PassiveMPCError
from ._validation import positive, positive_int

__all__ = ["StageIPM", "StageIPMSolver", "StageQPResult"]

_STATUS = {
    0: "converged",
    1: "iteration limit",
    2: "Riccati factorisation failed (input Hessian not positive definite)",
    3: "terminal equality not reachable (Schur complement not positive definite)",
    4: "not finite",
    5: "the QP looks infeasible (bound multipliers diverge while the residuals stay)",
    6: "stalled: five primal steps below 1e-3 in a row with the residuals above the tolerance (infeasible or nearly so)",
}


@dataclass(frozen=True)
class StageIPM:
    """Options of the stage-structured interior-point QP solver (``SQP(qp=StageIPM())``).

    ``tol``: stopping tolerance on complementarity (mean t*lambda), the equality and bound
    residuals (absolute) and stationarity (relative to the largest gradient entry) of QPs in a
    converging SQP (None: the SQP's ``qp_tol``). ``rti_tol``: the same for the real-time steps
    (None: ``tol``); 1e-4 by default, measured on the arm at N = 1750 over 3 s of closed loop:
    2 interior-point iterations per step instead of 3, closed-loop cost changed by -3e-5
    (relative), same fallbacks. ``rti_optimality_tol``: the real-time steps' tolerance on
    complementarity and stationarity alone (None: ``rti_tol``), while the equality and bound
    residuals (the plan's gaps) keep ``rti_tol``; 1e-3 by default, measured on the arm at
    N = 1750 over the 25 s scenario against 1e-4: the transient's QPs about one iteration shorter
    (p99 step 14.5-14.7 instead of 16.1-16.8 ms), closed-loop cost -7e-5 (relative), the same
    fallbacks, final error and largest plan gap.
    ``split_steps``: separate primal and dual step lengths
    (measured: the transient's hard QPs take 8 instead of 12 iterations, median). ``max_iter``:
    interior-point iterations per QP (None: the SQP's ``qp_max_iter``). ``warm_start``: start
    the bound multipliers from the previous QP's, shifted like the plan (the primal start is
    always the zero step at the shifted plan). ``slack_min``/``multiplier_min``: floors for the
    starting slacks (relative to the width of the box) and multipliers of a cold QP or one inside
    a converging SQP (an interior point must start inside; too small a floor stalls it at the
    boundary: on the arm's first problem 1e-5 and below fail, 1e-2 converges).
    ``rti_slack_min``/``rti_multiplier_min``: the same for a real-time step warm-started from the
    previous step's multipliers (measured at N = 1750 once the transient is over: 4 iterations per
    QP with 1e-2, 3 with 1e-4). ``flags``: compiler flags for the solver's C code (it is compiled for this CPU).
    ``verbose``: print one line per iteration (complementarity, residuals) to stderr.
    """

    tol: float | None = None
    rti_tol: float | None = 1e-4
    max_iter: int | None = None
    warm_start: bool = True
    slack_min: float = 1e-2
    multiplier_min: float = 1e-2
    flags: tuple[str, ...] = ("-O3", "-march=native")
    rti_slack_min: float = 1e-4
    rti_multiplier_min: float = 1e-4
    verbose: bool = False
    split_steps: bool = True
    rti_optimality_tol: float | None = 1e-3

    def __post_init__(self):
        for name in ("tol", "rti_tol", "rti_optimality_tol"):
            if getattr(self, name) is not None:
                positive(name, getattr(self, name))
        if self.max_iter is not None:
            positive_int("max_iter", self.max_iter)
        for name in ("slack_min", "multiplier_min", "rti_slack_min", "rti_multiplier_min"):
            positive(name, getattr(self, name))
        if not isinstance(self.flags, tuple):
            object.__setattr__(self, "flags", tuple(self.flags))


@dataclass
class StageQPResult:
    status: int
    iterations: int
    step: np.ndarray
    multipliers: np.ndarray  # lower then upper bound multipliers, 2 * nv
    costates: np.ndarray  # multipliers of the N dynamics constraints, N x nx
    terminal: np.ndarray  # multipliers of the terminal equality
    mu: float
    stationarity: float
    residual: float
    message: str = field(default="")

    @property
    def ok(self) -> bool:
        return self.status == 0


class StageIPMSolver:
    """The compiled solver for one problem shape: N intervals, nx states (with z), nu inputs, terminal indices."""

    def __init__(self, N: int, nx: int, nu: int, terminal_index, options: StageIPM, compile: CompileOptions | None):
        self.N, self.nx, self.nu = int(N), int(nx), int(nu)
        self.eidx = np.ascontiguousarray(terminal_index, dtype=np.int32)
        self.ne = len(self.eidx)
        self.nv = self.N * (self.nx + self.nu) + self.nx
        self.options = options
        compile = CompileOptions() if compile is None else compile
        source = resources.files("passivempc").joinpath("_stage_ipm.c").read_text()
        dims = (f"-DNX={self.nx}", f"-DNU={self.nu}", f"-DNE={self.ne}")
        opts = CompileOptions(compiler=compile.compiler, flags=options.flags, cache_dir=compile.cache_dir)
        self.compile_report: CompileReport = compile_library(source, opts, prefix="pmpc_ipm", extra_flags=dims)
        if not self.compile_report.compiled:
            raise PassiveMPCError(
                f"StageIPM needs a C compiler: {self.compile_report.message}. Use SQP() with HPIPM (qp=None) instead"
            )
        lib = ctypes.CDLL(str(self.compile_report.library))
        lib.pmpc_ipm_work_size.restype = ctypes.c_long
        lib.pmpc_ipm_work_size.argtypes = [ctypes.c_long]
        lib.pmpc_ipm_solve.restype = ctypes.c_int
        lib.pmpc_ipm_solve.argtypes = [ctypes.c_long] + [ctypes.c_void_p] * 17
        self._lib = lib
        self._work = np.zeros(lib.pmpc_ipm_work_size(self.N))
        self._pi = np.zeros(self.N * self.nx)
        self._nu = np.zeros(max(self.ne, 1))
        self._stats = np.zeros(8)

    def solve(self, H, g, A, B, c, lb, ub, d0, e, *, multipliers0=None, tol: float, max_iter: int,
              real_time: bool = False, optimality_tol: float | None = None) -> StageQPResult:
        """Solve the QP (data as described in _stage_ipm.c, column-major blocks stacked).

        ``tol`` stops on the residuals of the equalities and bounds and, unless
        ``optimality_tol`` is given, on complementarity and stationarity too."""
        nv = self.nv
        arrays = [np.ascontiguousarray(a, dtype=float).reshape(-1) for a in (H, g, A, B, c, lb, ub, d0, e)]
        expected = [
            self.N * (self.nx + self.nu) ** 2 + self.nx * self.nx, nv, self.N * self.nx**2, self.N * self.nx * self.nu,
            self.N * self.nx, nv, nv, self.nx, self.ne,
        ]
        for name, a, size in zip(("H", "g", "A", "B", "c", "lb", "ub", "d0", "e"), arrays, expected):
            if a.size != size:
                raise InvalidArgumentError(f"StageIPMSolver.solve({name}=...) has {a.size} entries; expected {size}")
        v = np.zeros(nv)  # the primal start: the zero step
        lam = np.zeros(2 * nv) if multipliers0 is None else np.array(multipliers0, dtype=float).reshape(-1)
        o = self.options
        floors = (o.rti_slack_min, o.rti_multiplier_min) if real_time and multipliers0 is not None else (o.slack_min, o.multiplier_min)
        opt = np.array([tol, max_iter, *floors, float(o.verbose), float(o.split_steps), tol if optimality_tol is None else optimality_tol])
        status = self._lib.pmpc_ipm_solve(
            self.N, *(a.ctypes.data for a in arrays[:8]), self.eidx.ctypes.data, arrays[8].ctypes.data,
            v.ctypes.data, lam.ctypes.data, self._pi.ctypes.data, self._nu.ctypes.data, opt.ctypes.data,
            self._stats.ctypes.data, self._work.ctypes.data,
        )
        it, mu, stat, res = self._stats[:4]
        return StageQPResult(
            status=int(status), iterations=int(it), step=v, multipliers=lam, costates=self._pi.reshape(self.N, self.nx).copy(),
            terminal=self._nu[: self.ne].copy(), mu=float(mu), stationarity=float(stat), residual=float(res),
            message=_STATUS.get(int(status), f"status {status}"),
        )
