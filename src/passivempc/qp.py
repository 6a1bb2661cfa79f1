"""The QP-solver strategy of the SQP: the stage QP of P(x, z) (eq. 6) linearised at a plan, and its solution.

Every SQP iteration (`passivempc.sqp`) linearises P(x, z) at the current plan into

    min  sum_k 1/2 v_k'H_k v_k + g_k'v_k + 1/2 s_N'H_N s_N + g_N's_N,   v_k = (s_k, u_k)
    s.t. s_{k+1} = A_k s_k + B_k u_k + c_k   (k = 0..N-1),   s_0 = d0,
         s_N[i] = e_i for the terminal indices i,   lb <= v <= ub,

in the step from the plan (s = [x; z] the augmented state of eq. 6). Entries with a soft bound
(soft X, `SoftBounds`) have lb - sl <= v <= ub + su instead, the slacks
sl, su >= 0 costing soft_linear (sl + su) + 1/2 soft_quadratic (sl^2 + su^2). A QP solver is a frozen
options object with `build(structure, compile) -> instance`; the instance solves a
`StageQP` (`solve(qp, warm, converge=...) -> QPResult`). The two implementations are
`Hpipm` (HPIPM through CasADi) and
`StageIPM` (the project's compiled Riccati interior point).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ._codegen import CompileOptions, CompileReport

__all__ = ["QPStructure", "StageQP", "QPWarmStart", "QPResult", "QPSolver", "QPSolverInstance"]


@dataclass(frozen=True)
class QPStructure:
    """The shape of the stage QP: N stages, nx states (z included), nu inputs, the terminal indices,
    and whether some bounds are soft (a QP solver that cannot solve such QPs refuses to build)."""

    N: int
    nx: int
    nu: int
    terminal_index: np.ndarray
    soft: bool = False

    @property
    def nv(self) -> int:
        return self.N * (self.nx + self.nu) + self.nx


@dataclass(frozen=True)
class StageQP:
    """One QP's data: dense blocks, column-major, stacked stage after stage.

    `H`: N blocks (nx+nu)^2 then the terminal nx^2 block; `g`: nv; `A`: N blocks nx^2;
    `B`: N blocks nx*nu; `c`: N*nx; `lb`/`ub`: nv (the entries of s_0 and of the fixed
    terminal states are not used); `d0`: s_0; `e`: the fixed terminal values;
    `soft_linear`/`soft_quadratic`: nv weights of the soft bounds (entries with linear > 0;
    None: every bound is hard).
    """

    H: np.ndarray
    g: np.ndarray
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    d0: np.ndarray
    e: np.ndarray
    soft_linear: np.ndarray | None = None
    soft_quadratic: np.ndarray | None = None


@dataclass(frozen=True)
class QPWarmStart:
    """Bound multipliers (lower, upper; one per variable) to start a QP from, already shifted like the plan."""

    lower: np.ndarray
    upper: np.ndarray


@dataclass(frozen=True)
class QPResult:
    """A QP's solution: the step, the multipliers of every constraint, and how it ended.

    `costates`: the N*nx multipliers of the dynamics rows; `initial`: of s_0 = d0 (None where the
    solver leaves it out: StageIPM's real-time QPs, `converge=False`, whose NLP multipliers the SQP
    does not build); `terminal`: of the fixed terminal states; `lower`/`upper`: of the bounds (>= 0).
    Its arrays are the caller's: a solver does not write into them after it returns them (the SQP
    keeps `lower` and `upper` as the next QP's warm start without a copy).
    """

    ok: bool
    message: str
    iterations: int
    step: np.ndarray
    costates: np.ndarray
    initial: np.ndarray | None
    terminal: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    timed_out: bool = False  # stopped on its time limit (not a failure of the QP)
    residual: float = float("nan")  # max residual of the equalities and bounds at `step` (nan: not reported)
    initial_residual: float = float("nan")  # the same at the zero step (the QP's linearisation point)
    ahead_iterations: int = 0  # of `iterations`, those taken ahead by `prepare` (before the measurement)

    @property
    def bound_multipliers(self) -> np.ndarray:
        """Signed bound multipliers, upper minus lower (CasADi's `lam_x` convention)."""
        return self.upper - self.lower


class QPSolverInstance(Protocol):
    compile_report: CompileReport | None
    supports_time_limit: bool
    # optional: the C address of a `pmpc_ipm_run_chunks` (`_stage_ipm.h`) that runs a loop over the
    # horizon on the solver's threads, lent to the SQP's linearisation and step (StageIPM(threads=2)); None or absent: one thread

    def solve(self, qp: StageQP, warm: QPWarmStart | None, *, converge: bool, time_limit: float | None = None,
              prepared: object | None = None) -> QPResult:
        """Solve `qp`; `converge`: the QP of a converging SQP (tight tolerances) rather than a
        real-time step; `warm`: the previous QP's multipliers, shifted (solvers may ignore it);
        `time_limit`: seconds the QP may take (`QPResult.timed_out` if it stopped on it; a
        solver that cannot stop on time says so with `supports_time_limit = False`); `prepared`:
        what `prepare` returned for this QP (the same data; only `d0` is new)."""
        ...

    def prepare(self, qp: StageQP, warm: QPWarmStart | None, *, converge: bool,
                time_limit: float | None = None, prepare_limit: float | None = None) -> object | None:
        """Do ahead the part of `solve(qp, warm, converge=...)` that does not depend on `qp.d0` (the
        measured state), for the preparation phase of a real-time step, within `time_limit` seconds
        where it has work whose length it chooses (None: no limit); by `prepare_limit` seconds
        (None: none) it leaves to the solve what it has not begun or cannot finish of the rest (a
        solver that cannot ignores it). The returned token goes to `solve(..., prepared=token)`;
        where `prepare_limit` left work to the solve it has `factorisation_left = True` (the SQP's
        `prepare` reports that; a token without the attribute left nothing). None: nothing was
        prepared (the solve does it all)."""
        ...


class QPSolver(Protocol):
    name: str  # for reports and registry names
    label: str  # for messages ("HPIPM", "StageIPM")
    uses_warm_start: bool  # whether it starts from the previous QP's multipliers
    supports_soft_bounds: bool  # whether it solves QPs with soft_linear/soft_quadratic

    def build(self, structure: QPStructure, compile: CompileOptions | None) -> QPSolverInstance: ...
