"""ctypes binding of ``_stage_ipm.c``: the compiled stage-structured interior point for one problem shape.

:mod:`passivempc.stage_ipm` is the QP-solver strategy users configure; this module only loads the
library and calls it.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from ._codegen import CompileOptions, CompileReport, compile_library
from ._errors import InvalidArgumentError, PassiveMPCError

__all__ = ["StageIPMSolver", "StageQPResult"]

_STATUS = {
    0: "converged",
    1: "iteration limit",
    2: "Riccati factorisation failed (input Hessian not positive definite)",
    3: "terminal equality not reachable (Schur complement not positive definite)",
    4: "not finite",
    5: "the QP looks infeasible (bound multipliers diverge while the residuals stay)",
    6: "stalled: five primal steps below 1e-3 in a row with the residuals above the tolerance (infeasible or nearly so)",
}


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
