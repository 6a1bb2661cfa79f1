"""The one registry of solver names: what `--solver NAME` (the command line, the benchmark, a
campaign) stands for, and the name a solver strategy reports.

Every name builds a public strategy object that can also be written out in Python:

==========================  ===================================================================================
`ipopt`                   `Ipopt()`: IPOPT, exact Hessian (the paper's solver)
`sqp-rti`                 `SQP(mode="rti", qp=Hpipm())`: one SQP iteration per step, HPIPM
`sqp-rti2`                `SQP(mode="rti", rti_iterations=2, qp=Hpipm())`
`sqp`                     `SQP(mode="converged", qp=Hpipm())`: SQP to convergence
`sqp-ipm-rti`             `SQP(mode="rti", qp=StageIPM())`: one iteration, the compiled Riccati IPM
`sqp-ipm-rti-threads`     `SQP(mode="rti", qp=StageIPM(threads=2))`: the same with the horizon split between
                            two threads (needs a second core; not for a campaign's busy workers)
`sqp-ipm-rti2`            `SQP(mode="rti", rti_iterations=2, qp=StageIPM())`
`sqp-ipm-rti-adaptive`    `SQP(mode="rti", rti_iterations=2, rti_gap_tol=5e-6, qp=StageIPM(rti_optimality_tol=1e-3))`:
                            a second QP only where the first leaves a dynamics gap >= 5e-6 (in the
                            transient); its QPs solved to 1e-3, as the gap test was tuned with (with
                            the default 0.3 most transient steps take the second QP: median step 10 ms)
`sqp-ipm`                 `SQP(mode="converged", qp=StageIPM())`
==========================  ===================================================================================
"""

from __future__ import annotations

from collections.abc import Callable

from ._errors import InvalidArgumentError

__all__ = ["SOLVER_NAMES", "solver_from_name", "name_of", "describe"]

#: name -> one-line description (no heavy imports: the command line's choices)
SOLVER_NAMES: dict[str, str] = {
    "ipopt": "IPOPT through CasADi, exact Hessian (the paper's solver)",
    "sqp-rti": "real-time SQP, one QP per step, HPIPM",
    "sqp-rti2": "real-time SQP, two QPs per step, HPIPM",
    "sqp": "SQP iterated to convergence, HPIPM",
    "sqp-ipm-rti": "real-time SQP, one QP per step, the compiled Riccati interior point (StageIPM)",
    "sqp-ipm-rti-threads": "real-time SQP, one QP per step, StageIPM with its horizon split between two threads (a second core)",
    "sqp-ipm-rti2": "real-time SQP, two QPs per step, StageIPM",
    "sqp-ipm-rti-adaptive": "real-time SQP, a second QP only where the first leaves a dynamics gap >= 5e-6, StageIPM",
    "sqp-ipm": "SQP iterated to convergence, StageIPM",
}


def _factories() -> dict[str, Callable[[], object]]:
    from .hpipm import Hpipm
    from .solvers import Ipopt
    from .sqp import SQP
    from .stage_ipm import StageIPM

    return {
        "ipopt": Ipopt,
        "sqp-rti": lambda: SQP(mode="rti", qp=Hpipm()),
        "sqp-rti2": lambda: SQP(mode="rti", rti_iterations=2, qp=Hpipm()),
        "sqp": lambda: SQP(mode="converged", qp=Hpipm()),
        "sqp-ipm-rti": lambda: SQP(mode="rti", qp=StageIPM()),
        "sqp-ipm-rti-threads": lambda: SQP(mode="rti", qp=StageIPM(threads=2)),
        "sqp-ipm-rti2": lambda: SQP(mode="rti", rti_iterations=2, qp=StageIPM()),
        "sqp-ipm-rti-adaptive": lambda: SQP(mode="rti", rti_iterations=2, rti_gap_tol=5e-6, qp=StageIPM(rti_optimality_tol=1e-3)),
        "sqp-ipm": lambda: SQP(mode="converged", qp=StageIPM()),
    }


def solver_from_name(name: str):
    """The solver strategy a registered name stands for (a new object each call).

    **Parameters**

    - `name`: one of `SOLVER_NAMES` (`ipopt`, `sqp-ipm-rti`, `sqp-ipm-rti-adaptive`, ...), as given to
      `--solver`.

    **Returns**

    - A frozen strategy object (`Ipopt(...)` or `SQP(...)`) for `PassiveMPC(solver=...)` or `OCPSolver`.

    **Raises**

    - `InvalidArgumentError`: if `name` is not registered (the message lists the names).
    """
    if name not in SOLVER_NAMES:
        raise InvalidArgumentError(f"solver {name!r} is not known; use one of {', '.join(SOLVER_NAMES)}")
    return _factories()[name]()


def name_of(solver) -> str:
    """The registered name of a strategy equal to `solver`, else a name that says what it is."""
    for name, make in _factories().items():
        candidate = make()
        if type(candidate) is type(solver) and candidate == solver:
            return name
    mode = getattr(solver, "mode", None)
    qp = getattr(getattr(solver, "qp", None), "name", None)
    if mode is not None and qp is not None:
        tail = "converged" if mode == "converged" else f"rti{solver.rti_iterations}"
        if mode != "converged" and getattr(solver, "rti_gap_tol", None) is not None:
            tail += f"-gap{solver.rti_gap_tol:g}"  # adaptive: at most rti_iterations QPs
        return f"sqp[{qp}]-{tail}"
    return type(solver).__name__.lower()


def describe() -> str:
    """The names and what they stand for, one per line (for --help)."""
    return "\n".join(f"{n}: {d}" for n, d in SOLVER_NAMES.items())
