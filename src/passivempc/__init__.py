"""passivempc: nonlinear model predictive control with a passivity constraint.

The scheme of "Model predictive control: a passive scheme": at every sampling instant solve
P(x, z) (eq. 6) with the passivity state z' = u'y + gamma u'u, z <= beta, apply the first
delta seconds, carry z to the next solve.
"""

from ._errors import (
    DimensionError,
    InfeasibleProblemError,
    InvalidArgumentError,
    PassiveMPCError,
    UnknownOptionError,
)
from ._codegen import CompileOptions, CompileReport
from .controller import ControlStep, PassiveMPC
from .fallback import DampingInjection, HoldInput, LastResort, LocalLaw
from .hpipm import Hpipm
from .model import Model
from .ocp import NoPassivity, PassiveOCP, Passivity, PassivityConstraint, PointwisePassivity, QuadraticCost
from .ocp_solver import OCPSolver, Solution
from .registry import SOLVER_NAMES, solver_from_name
from .sets import Box, Equilibrium, SoftBounds
from .simulate import ClosedLoopResult, Plant, simulate
from .solvers import Ipopt, SolverResult, SolveStatus
from .sqp import SQP
from .stage_ipm import QPStatus, StageIPM
from .terminal import TerminalCondition, TerminalEquality, TerminalSet, TerminalSetReport, terminal_set
from .transcription import MultipleShooting, Residuals, Trajectory

__version__ = "0.1.0"

__all__ = [
    "Box", "ClosedLoopResult", "CompileOptions", "CompileReport", "ControlStep", "DampingInjection", "DimensionError",
    "Equilibrium", "HoldInput", "Hpipm", "LastResort", "LocalLaw",
    "InfeasibleProblemError", "InvalidArgumentError", "Ipopt", "Model", "MultipleShooting", "NoPassivity", "OCPSolver",
    "PassiveMPC", "PassiveMPCError", "PassiveOCP", "Passivity", "PassivityConstraint", "Plant", "PointwisePassivity",
    "QPStatus", "QuadraticCost", "Residuals", "SOLVER_NAMES", "SQP", "SoftBounds", "SolveStatus", "Solution", "SolverResult",
    "StageIPM", "TerminalCondition", "TerminalEquality", "TerminalSet", "TerminalSetReport", "Trajectory",
    "UnknownOptionError", "simulate", "solver_from_name", "terminal_set",
]
