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

from ._stage_ipm_lib import StageIPMSolver, StageQPResult
from ._validation import positive, positive_int

__all__ = ["StageIPM", "StageIPMSolver", "StageQPResult"]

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
