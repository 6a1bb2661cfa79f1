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
from .controller import ControlStep, PassiveMPC, Solution
from .model import Model
from .ocp import Box, Equilibrium, PassiveOCP, Passivity, PointwisePassivity, QuadraticCost, TerminalEquality
from .simulate import ClosedLoopResult, Plant, simulate
from .solvers import Ipopt, SolverResult, SolveStatus
from .terminal import TerminalSet, TerminalSetReport, terminal_set
from .transcription import MultipleShooting, Residuals, Trajectory

__version__ = "0.1.0"

__all__ = [
    "Box", "ClosedLoopResult", "CompileOptions", "CompileReport", "ControlStep", "DimensionError", "Equilibrium", "InfeasibleProblemError",
    "InvalidArgumentError", "Ipopt", "Model", "MultipleShooting", "PassiveMPC", "PassiveMPCError", "PassiveOCP",
    "Passivity", "Plant", "PointwisePassivity", "QuadraticCost", "Residuals", "SolveStatus", "Solution", "SolverResult",
    "TerminalEquality", "TerminalSet", "TerminalSetReport", "Trajectory", "UnknownOptionError", "simulate", "terminal_set",
]
