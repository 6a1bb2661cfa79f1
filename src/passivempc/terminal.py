"""Terminal sets (Remark 1): X_f = {x : W(x) <= c}, positively invariant under a local feedback.

Instead of x(T) = x_bar, P(x, z) may end in a set X_f in which a passivity-based feedback
u = u_bar - g(y) (for the arm a motor-side PD law) keeps the state, with its input in U. X_f is a
sublevel set of a Lyapunov (storage-like) function W with W(x_bar) = 0. `terminal_set`
computes the level c and checks, numerically, what the remark needs:

- the level: the largest c such that every sampled x with W(x) <= c lies in X and has its
  feedback input in U (so c is set by the nearest sampled violation, times `1 - margin`);
- invariance: dW/dt <= 0 under the feedback at sampled points of X_f, and short CVODES
  simulations from sampled boundary points {W = c} stay in X_f (W <= c + tolerance).

Sampling can find counter-examples but does not prove; the report says what was checked.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ._errors import InvalidArgumentError
from ._validation import positive, positive_int, vector
from .model import Model
from .sets import Box

__all__ = ["TerminalCondition", "TerminalEquality", "TerminalSet", "TerminalSetReport", "terminal_set"]


class TerminalCondition:
    """The protocol of the terminal condition of P(x, z) (eq. (6), Remark 1): each kind answers for itself.

    No module dispatches on the kind. `constraint(x_N, x_bar) -> (g, lower, upper)`: the NLP rows
    (CasADi) and their bounds; `tail_input(x, u_bar)`: the input the shift of eqs. (9)-(10) appends
    at state x; `fixed_states`: whether the condition fixes the states at x_bar by an equality (for
    solvers that take only that form); `local_set`: the terminal set whose local law a dual-mode
    controller may switch to, or None; `label(i, states)`: the name of the i-th row. Implemented by
    `TerminalEquality` and `TerminalSet`.
    """

    fixed_states: bool = False
    local_set = None

    def constraint(self, x_N, x_bar):
        raise NotImplementedError

    def tail_input(self, x, u_bar) -> np.ndarray:
        raise NotImplementedError

    def label(self, i: int, states) -> str:
        raise NotImplementedError


@dataclass(frozen=True)
class TerminalEquality(TerminalCondition):
    """The terminal constraint x(T) = x_bar of eq. (6) (the paper's x(T) = 0, about the target).

    The default `PassiveOCP(terminal=...)`; takes no arguments. The shift of eqs. (9)-(10) appends
    u_bar, which keeps the state at x_bar.
    """

    fixed_states = True

    def constraint(self, x_N, x_bar):
        n = int(x_N.numel())
        return x_N - ca.DM(x_bar), np.zeros(n), np.zeros(n)

    def tail_input(self, x, u_bar) -> np.ndarray:
        return u_bar

    def label(self, i: int, states) -> str:
        return f"terminal equality {states[i]}"


@dataclass(frozen=True)
class TerminalSetReport:
    """What `terminal_set` checked for a terminal set X_f of Remark 1 (sampling finds counter-examples, not proofs).

    **Parameters**

    - `level`: the level c of X_f = {W(x) <= c}.
    - `samples`: the number of points sampled.
    - `limiting`: what set the level (the nearest violated state or input bound, with its W).
    - `max_lyapunov_rate`: the largest dW/dt under the feedback at the samples inside X_f.
    - `boundary_simulations`: the number of simulations from {W = c}.
    - `simulation_time`: the length in seconds of each simulation.
    - `max_level_reached`: the largest W along them.
    - `invariant`: whether dW/dt <= tolerance inside and the simulations stayed in X_f.
    - `inputs_within_bounds`: whether the feedback's inputs at the samples inside X_f were in U.
    - `message`: one line saying all of the above.
    """

    level: float
    samples: int
    limiting: str
    max_lyapunov_rate: float
    boundary_simulations: int
    simulation_time: float
    max_level_reached: float
    invariant: bool
    inputs_within_bounds: bool
    message: str


@dataclass(frozen=True, eq=False)
class TerminalSet(TerminalCondition):
    """The terminal set X_f = {x : W(x) <= level} of Remark 1, with its local law u = feedback(x).

    P(x, z) then ends with W(x_N) <= level instead of x(T) = x_bar, and the shift of eqs. (9)-(10)
    appends the local feedback. Build one with `terminal_set`, which computes and checks the level.

    **Parameters**

    - `lyapunov`: W, a CasADi function of x with W(x_bar) = 0.
    - `feedback`: the local law, a CasADi function x -> u (e.g. u = u_bar - g(y)).
    - `level`: the level c, finite and > 0.
    - `report`: what `terminal_set` checked, or None (the default: unchecked).

    **Raises**

    - `InvalidArgumentError`: if `level` is not finite and > 0.
    """

    lyapunov: ca.Function
    feedback: ca.Function
    level: float
    report: TerminalSetReport | None = field(default=None)

    def __post_init__(self):
        positive("level", self.level, fix="the sublevel of W that defines X_f")

    def contains(self, x) -> bool:
        """Whether W(x) <= level."""
        return float(self.lyapunov(np.asarray(x, dtype=float))) <= self.level

    @property
    def local_set(self) -> TerminalSet:
        """The set itself (a dual-mode controller may switch to its local law)."""
        return self

    def constraint(self, x_N, x_bar=None):
        """W(x_N) - level <= 0 on X_f (CasADi), with its bounds."""
        return self.lyapunov(x_N) - self.level, np.array([-np.inf]), np.zeros(1)

    def tail_input(self, x, u_bar=None) -> np.ndarray:
        """The local feedback at x, which the shift of eqs. (9)-(10) appends (`u_bar` is ignored)."""
        return np.asarray(self.feedback(x), dtype=float).reshape(-1)

    def label(self, i: int, states) -> str:
        return "terminal set W(x_N) <= level"


def terminal_set(
    model: Model,
    *,
    feedback: Callable,
    lyapunov: Callable,
    state_bounds: Box,
    input_bounds: Box,
    target,
    samples: int = 20000,
    spread: float = 1.0,
    margin: float = 0.05,
    boundary_simulations: int = 20,
    simulation_time: float = 2.0,
    tolerance: float = 1e-6,
    seed: int = 0,
    require_invariance: bool = True,
) -> TerminalSet:
    """Compute and check a terminal set X_f = {W(x) <= c} of Remark 1 for a local feedback and a W.

    Points are sampled uniformly in the box target +- `spread` (clipped to X's finite bounds, widened
    by 10 % of `spread`). The level c is (1 - `margin`) times the smallest W of a sample whose state
    leaves X or whose feedback input leaves U (without such a sample: of the largest sampled W).
    Invariance is checked as in the module docstring: dW/dt <= `tolerance` at the samples inside
    X_f, and `boundary_simulations` CVODES runs of `simulation_time` seconds from points on {W = c}
    stay below c (1 + 1e-6) + `tolerance`.

    **Parameters**

    - `model`: the model the feedback is checked on.
    - `feedback`: the local law u = kappa(x), a function of a CasADi symbol x; it must hold the model
      at the target (f(x_bar, kappa(x_bar)) = 0).
    - `lyapunov`: W(x), a function of a CasADi symbol x, with W(target) = 0.
    - `state_bounds`, `input_bounds`: X and U (`Box`).
    - `target`: x_bar, one number per state.
    - `samples`: the number of sampled points, an integer >= 1; default 20000.
    - `spread`: the half-width of the sampled box around the target, > 0; default 1.0.
    - `margin`: the fraction the level keeps below the nearest violation, in [0, 1); default 0.05.
    - `boundary_simulations`: the number of simulations from the boundary, an integer >= 0;
      default 20.
    - `simulation_time`: the length of each simulation in seconds, > 0; default 2.0.
    - `tolerance`: the slack allowed on dW/dt and on W along the simulations, >= 0; default 1e-6.
    - `seed`: the seed of every random draw; default 0.
    - `require_invariance`: raise when invariance fails (default True); False returns the set with
      `report.invariant = False`.

    **Returns**

    - A `TerminalSet` with its `TerminalSetReport`.

    **Raises**

    - `InvalidArgumentError`: if an option is out of range; W(target) != 0 (beyond 1e-9); the
      feedback does not hold the model at the target (|f| > 1e-8); no positive level keeps X_f in X
      with the feedback in U; or invariance fails and `require_invariance`.
    - `DimensionError`: if `target` does not have one entry per state.
    """
    n = model.n_states
    xbar = vector("target", target, n, names=model.states)
    samples = positive_int("samples", samples)
    spread = positive("spread", spread, fix="the half-width of the sampled box around the target, such as 1.0")
    if not 0.0 <= margin < 1.0:
        raise InvalidArgumentError(f"terminal_set(margin={margin!r}); use a fraction in [0, 1) such as 0.05")
    positive_int("boundary_simulations", boundary_simulations, minimum=0)
    positive("simulation_time", simulation_time)
    positive("tolerance", tolerance, strict=False)
    x = ca.SX.sym("x", n)
    W = ca.Function("W", [x], [lyapunov(x)])
    k = ca.Function("kappa", [x], [ca.vertcat(feedback(x))])
    if abs(float(W(xbar))) > 1e-9:
        raise InvalidArgumentError(f"lyapunov(target) = {float(W(xbar)):.3g}; W must vanish at the target")
    if np.abs(model.rhs(xbar, np.asarray(k(xbar)).reshape(-1))).max() > 1e-8:
        raise InvalidArgumentError("feedback(target) does not hold the model at the target: f(x_bar, kappa(x_bar)) != 0")
    closed = model.dynamics(x, k(x))
    Wdot = ca.Function("Wdot", [x], [ca.jtimes(W(x), x, closed)])
    rng = np.random.default_rng(seed)
    lo = np.maximum(xbar - spread, np.where(np.isfinite(state_bounds.lower), state_bounds.lower - 1e-9, -np.inf))
    hi = np.minimum(xbar + spread, np.where(np.isfinite(state_bounds.upper), state_bounds.upper + 1e-9, np.inf))
    X = rng.uniform(lo - 0.1 * spread, hi + 0.1 * spread, size=(samples, n))
    Wv = np.asarray(W.map(samples)(X.T), dtype=float).reshape(-1)
    Uv = np.asarray(k.map(samples)(X.T), dtype=float).T
    x_bad = state_bounds.violation(X) > 0
    u_bad = input_bounds.violation(Uv) > 0
    bad = x_bad | u_bad
    if bad.any():
        i = int(np.flatnonzero(bad)[np.argmin(Wv[bad])])
        level = (1 - margin) * float(Wv[i])
        limiting = ("state bound" if x_bad[i] else "input bound") + f" at W = {Wv[i]:.4g}"
    else:
        level = (1 - margin) * float(Wv.max())
        limiting = "the sampled region (no bound reached): widen spread for a larger set"
    if not level > 0:
        raise InvalidArgumentError("no positive level keeps X_f inside X with the feedback in U; change the gains or W")
    inside = Wv <= level
    rates = np.asarray(Wdot.map(int(inside.sum()))(X[inside].T), dtype=float).reshape(-1)
    max_rate = float(rates.max()) if rates.size else 0.0
    inputs_ok = bool(not u_bad[inside].any())
    # Simulations from boundary points: scale sampled directions onto {W = level} by bisection.
    sim = ca.integrator("local", "cvodes", {"x": x, "ode": closed}, 0.0, simulation_time / 20, {"reltol": 1e-9, "abstol": 1e-9})
    worst_level = 0.0
    dirs = rng.normal(size=(boundary_simulations, n))
    for d in dirs:
        a, b = 0.0, 1.0
        while float(W(xbar + b * d)) < level and b < 1e6:
            b *= 2
        for _ in range(50):
            mid = 0.5 * (a + b)
            a, b = (mid, b) if float(W(xbar + mid * d)) < level else (a, mid)
        xs = xbar + a * d
        for _ in range(20):
            xs = np.asarray(sim(x0=xs)["xf"], dtype=float).reshape(-1)
            worst_level = max(worst_level, float(W(xs)))
    invariant = max_rate <= tolerance and worst_level <= level * (1 + 1e-6) + tolerance
    msg = (
        f"X_f = {{W <= {level:.6g}}} limited by {limiting}; {int(inside.sum())} of {samples} samples inside; "
        f"max dW/dt inside {max_rate:.3g}; {boundary_simulations} simulations of {simulation_time} s from the boundary "
        f"reached W = {worst_level:.6g}; feedback inputs {'within' if inputs_ok else 'OUTSIDE'} U"
    )
    report = TerminalSetReport(
        level=level, samples=samples, limiting=limiting, max_lyapunov_rate=max_rate,
        boundary_simulations=boundary_simulations, simulation_time=simulation_time, max_level_reached=worst_level,
        invariant=bool(invariant), inputs_within_bounds=inputs_ok, message=msg,
    )
    if require_invariance and not invariant:
        raise InvalidArgumentError(f"the candidate terminal set is not invariant under the feedback: {msg}")
    return TerminalSet(lyapunov=W, feedback=k, level=level, report=report)
