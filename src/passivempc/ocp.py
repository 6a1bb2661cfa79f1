"""The optimal control problem P(x, z) of eq. (6), as a pure description.

    V(x, z) = min  int_0^T l(x, u) dt
              s.t. x' = f(x, u), x(0) = x,  y = h(x)
                   z' = u'y + gamma u'u,  z(0) = z
                   u in U, x in X, z <= beta on [0, T]
                   x(T) = x_bar

Nothing here is discretised or solved: see :mod:`passivempc.transcription` and
:mod:`passivempc.solvers`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ._errors import DimensionError, InvalidArgumentError
from ._validation import positive, positive_int, vector
from .model import Model
from .sets import Box, Equilibrium, SoftBounds
from .terminal import TerminalCondition, TerminalEquality, TerminalSet

__all__ = [
    "Box", "Equilibrium", "NoPassivity", "PassiveOCP", "Passivity", "PassivityConstraint", "PointwisePassivity",
    "QuadraticCost", "SoftBounds", "TerminalEquality", "TerminalSet",
]


class PassivityConstraint:
    """What every kind of passivity constraint answers for itself (no module dispatches on the kind).

    ``rate(u, y, u_bar, y_bar)``: z' (CasADi); ``z_bound``: the bound on z along the horizon (inf:
    none); ``node_constraint``: a constraint <= 0 at every node, or None; ``check(ocp)``: the kind's
    own conditions on the problem; ``settings()``: what a report records.
    """

    beta: float | None = None
    gamma: float = 0.0
    kind: str = ""

    @property
    def z_bound(self) -> float:
        return np.inf if self.beta is None else float(self.beta)

    def rate(self, u, y, u_bar=0.0, y_bar=0.0):
        raise NotImplementedError

    def node_constraint(self, u, y, u_bar, y_bar):
        return None

    def check(self, ocp: PassiveOCP) -> None:
        return None

    def settings(self) -> dict:
        return {"kind": self.kind, "beta": self.beta, "gamma": self.gamma}


@dataclass(frozen=True)
class NoPassivity(PassivityConstraint):
    """The standard MPC (``passivity=None``): z is logged with z' = du'dy but not bounded."""

    kind = "none"

    def rate(self, u, y, u_bar=0.0, y_bar=0.0):
        return ca.dot(u - u_bar, y - y_bar)


@dataclass(frozen=True, eq=False)
class Passivity(PassivityConstraint):
    """The passivity constraint of eqs. (4)-(5): z' = u'y + gamma u'u, z <= beta along the horizon.

    ``beta > 0`` bounds the energy the controller may deliver; ``gamma >= 0`` weights u'u
    (gamma > 0 makes the controller strictly passive). The supply is written in deviations from
    the target pair (Remark 2): with du = u - u_bar, dy = y - y_bar, y_bar = h(x_bar) and the
    controller's output v = -du,

        z' = du'dy + v'psi(v) + dy'phi(dy)

    where psi(v) = gamma v by default and phi = 0 (eq. 3's strict input and output passivity
    terms; user functions of CasADi symbols with v'psi(v) > 0, y'phi(y) > 0, checked by sampling
    when the problem is built). For the paper's arm u_bar = 0, y_bar = 0, so this is eq. (5).
    """

    beta: float = 1000.0
    gamma: float = 0.01
    phi: Callable | None = None
    psi: Callable | None = None
    kind = "integral"

    def __post_init__(self):
        object.__setattr__(self, "beta", positive("beta", self.beta, fix="beta bounds the supplied energy; pick it > 0"))
        object.__setattr__(self, "gamma", positive("gamma", self.gamma, strict=False, fix="use gamma >= 0"))
        for name in ("phi", "psi"):
            f = getattr(self, name)
            if f is not None and not callable(f):
                raise InvalidArgumentError(f"{name}={f!r} must be a function of a CasADi vector (or None)")

    def rate(self, u, y, u_bar=0.0, y_bar=0.0):
        """z' at input u and output y (CasADi expressions)."""
        du = u - u_bar
        dy = y - y_bar
        v = -du
        r = ca.dot(du, dy)
        r = r + (self.gamma * ca.dot(v, v) if self.psi is None else ca.dot(v, self.psi(v)))
        if self.phi is not None:
            r = r + ca.dot(dy, self.phi(dy))
        return r

    def check(self, ocp: PassiveOCP) -> None:
        _check_sign_conditions(ocp)


@dataclass(frozen=True)
class PointwisePassivity(PassivityConstraint):
    """The pointwise constraint du'dy <= -rho dy'dy at every node (MATLAB nlmpc; Raff et al. 2007).

    Offered for comparison with the integral constraint of the paper; z is still logged
    (z' = du'dy) but not bounded. Imposed at the nodes (y_k at the start of interval k), so energy
    can still flow within an interval whose start has y_k = 0 (e.g. from rest).
    """

    rho: float = 0.0
    kind = "pointwise"

    def __post_init__(self):
        object.__setattr__(self, "rho", positive("rho", self.rho, strict=False, fix="use rho >= 0"))

    def settings(self) -> dict:
        return {**super().settings(), "rho": self.rho}

    def rate(self, u, y, u_bar=0.0, y_bar=0.0):
        return ca.dot(u - u_bar, y - y_bar)

    def node_constraint(self, u, y, u_bar, y_bar):
        """<= 0 at every node."""
        dy = y - y_bar
        return ca.dot(u - u_bar, dy) + self.rho * ca.dot(dy, dy)


@dataclass(frozen=True, eq=False)
class QuadraticCost:
    """l(x, u) = (x - x_ref)'Q(x - x_ref) + (u - u_ref)'R(u - u_ref); Q, R diagonal vectors or matrices."""

    state_weight: np.ndarray
    input_weight: np.ndarray
    state_ref: np.ndarray
    input_ref: np.ndarray

    def __post_init__(self):
        n = np.asarray(self.state_ref).size
        m = np.asarray(self.input_ref).size
        object.__setattr__(self, "state_ref", vector("state_ref", self.state_ref, n))
        object.__setattr__(self, "input_ref", vector("input_ref", self.input_ref, m))
        object.__setattr__(self, "state_weight", _weight("state_weight", self.state_weight, n))
        object.__setattr__(self, "input_weight", _weight("input_weight", self.input_weight, m))

    def __call__(self, x, u):
        dx = x - self.state_ref
        du = u - self.input_ref
        return ca.dot(dx, ca.DM(self.state_weight) @ dx) + ca.dot(du, ca.DM(self.input_weight) @ du)


def _weight(name: str, w, size: int) -> np.ndarray:
    arr = np.asarray(w, dtype=float)
    if arr.ndim <= 1:
        arr = np.diag(vector(name, arr if arr.ndim else np.full(size, float(arr)), size))
    if arr.shape != (size, size) or not np.all(np.isfinite(arr)):
        raise DimensionError(f"{name} has shape {np.shape(w)}; pass {size} diagonal entries or a {size}x{size} matrix")
    if np.any(np.linalg.eigvalsh(0.5 * (arr + arr.T)) < -1e-12):
        raise InvalidArgumentError(f"{name} is not positive semidefinite; the stage cost must be >= 0")
    return arr


@dataclass(frozen=True, eq=False)
class PassiveOCP:
    """P(x, z) of eq. (6).

    ``terminal`` is :class:`TerminalEquality` (x(T) = x_bar) or a
    :class:`~passivempc.terminal.TerminalSet` (Remark 1). ``passivity`` is the paper's integral
    constraint (:class:`Passivity`), the pointwise form (:class:`PointwisePassivity`) or None for
    the standard MPC, stored as :class:`NoPassivity` (z is then still logged, with z' = du'dy,
    but not bounded). ``last_resort``: the passive output feedback (e.g.
    :class:`~passivempc.fallback.DampingInjection`) a controller applies once P(x, z) has failed
    for longer than its last plan lasts (None: the terminal set's local law if there is one,
    else u_bar). ``soft_state_bounds``: a :class:`~passivempc.sets.SoftBounds` exact penalty that
    softens X (None, the default: X is hard, as in the paper); z <= beta, U and the terminal
    condition stay hard.
    """

    model: Model
    stage_cost: Callable
    horizon: float
    intervals: int
    state_bounds: Box
    input_bounds: Box
    equilibrium: Equilibrium
    passivity: PassivityConstraint | None = field(default_factory=Passivity)
    terminal: TerminalCondition = field(default_factory=TerminalEquality)
    equilibrium_tol: float = 1e-8
    last_resort: object | None = None  # a passivempc.fallback.LastResort the controller applies once no plan is left
    soft_state_bounds: SoftBounds | None = None

    def __post_init__(self):
        model = self.model
        if not isinstance(model, Model):
            raise InvalidArgumentError(f"model={model!r} is not a Model; build one with pm.Model.from_functions(...)")
        object.__setattr__(self, "equilibrium_tol", positive("equilibrium_tol", self.equilibrium_tol, fix="a small tolerance on |f(x_bar, u_bar)| such as 1e-8"))
        n, m = model.n_states, model.n_inputs
        object.__setattr__(self, "horizon", positive("horizon", self.horizon, fix="the prediction horizon T in seconds"))
        object.__setattr__(self, "intervals", positive_int("intervals", self.intervals))
        if not isinstance(self.state_bounds, Box) or self.state_bounds.size != n:
            raise DimensionError(f"state_bounds must be a Box of size {n} ({', '.join(model.states)}); got {self.state_bounds!r}")
        if not isinstance(self.input_bounds, Box) or self.input_bounds.size != m:
            raise DimensionError(f"input_bounds must be a Box of size {m} ({', '.join(model.inputs)}); got {self.input_bounds!r}")
        eq = self.equilibrium
        vector("equilibrium.state", eq.state, n, names=model.states)
        vector("equilibrium.input", eq.input, m, names=model.inputs)
        if not self.state_bounds.contains(eq.state):
            raise InvalidArgumentError(f"equilibrium.state = {eq.state} is outside state_bounds; the target must lie in X")
        if not self.input_bounds.contains(eq.input):
            raise InvalidArgumentError(f"equilibrium.input = {eq.input} is outside input_bounds; the target must lie in U")
        res = np.max(np.abs(model.rhs(eq.state, eq.input)))
        if not res <= self.equilibrium_tol:
            raise InvalidArgumentError(
                f"equilibrium (x_bar, u_bar) is not an equilibrium of {model.name!r}: |f(x_bar, u_bar)| = {res:.3g}; "
                "pick u_bar with f(x_bar, u_bar) = 0"
            )
        try:
            cost = self.stage_cost(ca.SX.sym("x", n), ca.SX.sym("u", m))
        except Exception as exc:
            raise InvalidArgumentError(f"stage_cost(x, u) failed on CasADi symbols: {exc}") from exc
        if not hasattr(cost, "numel") or cost.numel() != 1:
            raise DimensionError("stage_cost(x, u) must return a scalar CasADi expression")
        if not isinstance(self.terminal, TerminalCondition):
            raise InvalidArgumentError(f"terminal={self.terminal!r}; pass TerminalEquality() or a TerminalSet")
        if self.passivity is None:
            object.__setattr__(self, "passivity", NoPassivity())
        if not isinstance(self.passivity, PassivityConstraint):
            raise InvalidArgumentError(f"passivity={self.passivity!r}; pass Passivity(...), PointwisePassivity(...) or None")
        self.passivity.check(self)
        if self.last_resort is not None:
            from .fallback import LastResort

            if not isinstance(self.last_resort, LastResort):
                raise InvalidArgumentError(
                    f"last_resort={self.last_resort!r}; pass a law such as passivempc.DampingInjection(gain=...) or None"
                )
        if self.soft_state_bounds is not None:
            if not isinstance(self.soft_state_bounds, SoftBounds):
                raise InvalidArgumentError(
                    f"soft_state_bounds={self.soft_state_bounds!r}; pass pm.SoftBounds(linear=..., quadratic=...) or None"
                )
            self.soft_state_bounds.weights(n)  # one weight per state or a scalar
        l_bar = float(ca.Function("l", [], [self.stage_cost(ca.DM(eq.state), ca.DM(eq.input))])()["o0"])
        if abs(l_bar) > 1e-9:
            raise InvalidArgumentError(f"stage_cost(x_bar, u_bar) = {l_bar:.3g}; the stage cost must vanish at the target")

    @property
    def output_target(self) -> np.ndarray:
        """y_bar = h(x_bar)."""
        return self.model.output(self.equilibrium.state)

    def supply_rate(self) -> ca.Function:
        """z' as a CasADi function of (u, y), in deviations from (u_bar, y_bar)."""
        m = self.model.n_inputs
        u, y = ca.SX.sym("u", m), ca.SX.sym("y", m)
        rate = self.passivity.rate(u, y, ca.DM(self.equilibrium.input), ca.DM(self.output_target))
        return ca.Function("supply_rate", [u, y], [rate], ["u", "y"], ["zdot"])

    @property
    def stage_cost_function(self) -> ca.Function:
        """l(x, u) as a CasADi function (the transcription, the SQP and the simulation build it here)."""
        xs, us = ca.SX.sym("x", self.model.n_states), ca.SX.sym("u", self.model.n_inputs)
        return ca.Function("l", [xs, us], [self.stage_cost(xs, us)])

    @property
    def terminal_set(self) -> TerminalSet | None:
        """The terminal set with its local feedback (Remark 1), or None for the terminal equality."""
        return self.terminal.local_set

    def tail_input(self, x) -> np.ndarray:
        """The input appended by the shift (eqs. 9-10): u_bar, or the local feedback with a terminal set."""
        return self.terminal.tail_input(x, self.equilibrium.input)

    @property
    def interval(self) -> float:
        """Length T/N of one shooting interval."""
        return self.horizon / self.intervals

    def steps_per_sample(self, sampling_period: float) -> int:
        """How many intervals one sampling period delta spans; raise if not a whole number."""
        delta = positive("sampling_period", sampling_period, fix="delta in seconds")
        ratio = delta / self.interval
        d = round(ratio)
        if d < 1 or abs(ratio - d) > 1e-9 * max(1.0, ratio):
            raise InvalidArgumentError(
                f"sampling_period={sampling_period} is {ratio:.6g} intervals of T/N = {self.interval:.6g} s; "
                "it must be a whole number of intervals (change intervals or sampling_period)"
            )
        if d > self.intervals:
            raise InvalidArgumentError(f"sampling_period={sampling_period} is longer than the horizon {self.horizon}")
        return d

    def check_initial_state(self, x0, name: str = "x0") -> np.ndarray:
        """x0 as a vector; raise if it is outside X (unless X is soft: then any finite x0 is allowed)."""
        x0 = vector(name, x0, self.model.n_states, names=self.model.states)
        if self.soft_state_bounds is not None:
            return x0
        viol = self.state_bounds.violation(x0)[0]
        if viol > 0:
            i = int(np.argmax(np.maximum(self.state_bounds.lower - x0, x0 - self.state_bounds.upper)))
            raise InvalidArgumentError(
                f"{name}[{self.model.states[i]}] = {x0[i]} is outside X = [{self.state_bounds.lower[i]}, "
                f"{self.state_bounds.upper[i]}]; start inside the state bounds"
            )
        return x0


def _check_sign_conditions(ocp: PassiveOCP, samples: int = 500) -> None:
    """v'psi(v) > 0 and y'phi(y) > 0 at sampled nonzero v (from U - u_bar) and y (from h(X) - y_bar)."""
    pas = ocp.passivity
    rng = np.random.default_rng(0)
    m = ocp.model.n_inputs
    checks = []
    if pas.psi is not None:
        lo = np.where(np.isfinite(ocp.input_bounds.lower), ocp.input_bounds.lower, -10.0) - ocp.equilibrium.input
        hi = np.where(np.isfinite(ocp.input_bounds.upper), ocp.input_bounds.upper, 10.0) - ocp.equilibrium.input
        checks.append(("psi", "v", pas.psi, rng.uniform(-np.maximum(np.abs(lo), np.abs(hi)), np.maximum(np.abs(lo), np.abs(hi)), (samples, m))))
    if pas.phi is not None:
        X = ocp.state_bounds
        xs = rng.uniform(np.where(np.isfinite(X.lower), X.lower, -10.0), np.where(np.isfinite(X.upper), X.upper, 10.0), (samples, X.size))
        ys = np.array([ocp.model.output(x) for x in xs]) - ocp.output_target
        checks.append(("phi", "y", pas.phi, ys))
    for name, var, fun, pts in checks:
        a = ca.SX.sym(var, m)
        try:
            f = ca.Function(name, [a], [ca.dot(a, fun(a))])
        except Exception as exc:
            raise InvalidArgumentError(f"Passivity.{name} failed on a CasADi vector: {exc}") from exc
        vals = np.asarray(f.map(len(pts))(pts.T), dtype=float).reshape(-1)
        nonzero = np.linalg.norm(pts, axis=1) > 1e-12
        bad = np.flatnonzero(nonzero & ~(vals > 0))
        if bad.size:
            i = int(bad[0])
            raise InvalidArgumentError(
                f"Passivity.{name} violates {var}'{name}({var}) > 0 at {var}={np.array2string(pts[i], precision=4)} "
                f"(value {vals[i]:.3g}); it must be positive for every nonzero {var}"
            )
