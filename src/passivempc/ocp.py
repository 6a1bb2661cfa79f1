"""The optimal control problem P(x, z) of eq. (6), as a pure description.

    V(x, z) = min  int_0^T l(x, u) dt
              s.t. x' = f(x, u), x(0) = x,  y = h(x)
                   z' = u'y + gamma u'u,  z(0) = z
                   u in U, x in X, z <= beta on [0, T]
                   x(T) = x_bar

Nothing here is discretised or solved: see `passivempc.transcription` and
`passivempc.solvers`.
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
    """The protocol of a passivity constraint of P(x, z) (eqs. (4)-(6)): each kind answers for itself.

    No module dispatches on the kind. `rate(u, y, u_bar, y_bar)`: z' (CasADi); `z_bound`: the bound
    on z along the horizon (inf: none); `node_constraint`: a constraint <= 0 at every node, or None;
    `check(ocp)`: the kind's own conditions on the problem; `settings()`: what a report records.
    Implemented by `Passivity`, `PointwisePassivity` and `NoPassivity`.
    """

    beta: float | None = None
    gamma: float = 0.0
    kind: str = ""

    @property
    def z_bound(self) -> float:
        """The bound on z along the horizon: beta, or inf where the kind bounds nothing."""
        return np.inf if self.beta is None else float(self.beta)

    def rate(self, u, y, u_bar=0.0, y_bar=0.0):
        """z' at input u and output y, in deviations from the target pair (u_bar, y_bar) (CasADi expressions)."""
        raise NotImplementedError

    def node_constraint(self, u, y, u_bar, y_bar):
        """A CasADi expression that must be <= 0 at every node, or None (the default: none)."""
        return None

    def check(self, ocp: PassiveOCP) -> None:
        """The kind's own conditions on `ocp`, checked when the problem is built (default: none).

        **Raises**

        - `InvalidArgumentError`: if the problem does not meet them.
        """
        return None

    def settings(self) -> dict:
        """What a report records of the constraint: `{"kind", "beta", "gamma"}` (and the kind's own)."""
        return {"kind": self.kind, "beta": self.beta, "gamma": self.gamma}


@dataclass(frozen=True)
class NoPassivity(PassivityConstraint):
    """The standard MPC without the constraint of eq. (4) (`passivity=None`): z is logged, not bounded.

    z' = du'dy (in deviations from the target pair) is integrated along the horizon, so that runs can
    be compared, but no bound applies (`beta` is None).
    """

    kind = "none"

    def rate(self, u, y, u_bar=0.0, y_bar=0.0):
        return ca.dot(u - u_bar, y - y_bar)


@dataclass(frozen=True, eq=False)
class Passivity(PassivityConstraint):
    """The passivity constraint of eqs. (4)-(5): z' = u'y + gamma u'u, z <= beta along the horizon.

    `beta > 0` bounds the energy the controller may deliver; `gamma >= 0` weights u'u
    (gamma > 0 makes the controller strictly passive). The supply is written in deviations from
    the target pair (Remark 2): with du = u - u_bar, dy = y - y_bar, y_bar = h(x_bar) and the
    controller's output v = -du,

        z' = du'dy + v'psi(v) + dy'phi(dy)

    where psi(v) = gamma v by default and phi = 0 (eq. (3)'s strict input and output passivity
    terms; user functions of CasADi symbols with v'psi(v) > 0, y'phi(y) > 0, checked by sampling
    when the problem is built). For the paper's arm u_bar = 0, y_bar = 0, so this is eq. (5).

    **Parameters**

    - `beta`: the bound on z, the energy budget of eq. (4), finite and > 0; default 1000 (the paper's
      arm, section 5).
    - `gamma`: the weight of u'u (of v'v in deviations), finite and >= 0; default 0.01 (the paper's).
      Ignored where `psi` is given.
    - `phi`: the output term phi(dy) of eq. (3), a function of a CasADi vector with y'phi(y) > 0 for
      y != 0; None (the default): 0.
    - `psi`: the input term psi(v), a function of a CasADi vector with v'psi(v) > 0 for v != 0;
      None (the default): gamma v.

    **Raises**

    - `InvalidArgumentError`: if `beta` is not > 0, `gamma` is negative, either is not finite, or
      `phi`/`psi` is neither None nor callable; when a `PassiveOCP` is built with it, if `phi` or
      `psi` fails on a CasADi vector or violates its sign condition at a sampled point (of U - u_bar
      for psi, of h(X) - y_bar for phi; 500 samples, infinite bounds sampled within +-10).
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

    Offered for comparison with the integral constraint of the paper (eq. (4)); z is still logged
    (z' = du'dy) but not bounded. Imposed at the nodes (y_k at the start of interval k), so energy
    can still flow within an interval whose start has y_k = 0 (e.g. from rest).

    **Parameters**

    - `rho`: the output-passivity index demanded at every node (as in eq. (2)), finite and >= 0;
      default 0 (du'dy <= 0).

    **Raises**

    - `InvalidArgumentError`: if `rho` is negative or not finite.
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
        """du'dy + rho dy'dy, a CasADi expression required <= 0 at every node."""
        dy = y - y_bar
        return ca.dot(u - u_bar, dy) + self.rho * ca.dot(dy, dy)


@dataclass(frozen=True, eq=False)
class QuadraticCost:
    """The quadratic stage cost l(x, u) = (x - x_ref)'Q(x - x_ref) + (u - u_ref)'R(u - u_ref) of eq. (6).

    Called with CasADi symbols `(x, u)` it returns l(x, u); pass it as `PassiveOCP(stage_cost=...)`.
    A `PassiveOCP` needs l(x_bar, u_bar) = 0, so the references are normally the target pair.

    **Parameters**

    - `state_weight`: Q, positive semidefinite: n diagonal entries, one number for every state, or an
      n x n matrix.
    - `input_weight`: R, positive semidefinite: m diagonal entries, one number, or an m x m matrix.
    - `state_ref`: x_ref, n finite numbers (n is taken from its length).
    - `input_ref`: u_ref, m finite numbers (m is taken from its length).

    **Raises**

    - `DimensionError`: if a weight has the wrong shape, or a weight matrix is not finite.
    - `InvalidArgumentError`: if a weight is not positive semidefinite, or a reference or diagonal
      weight is not finite.
    """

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
    """P(x, z) of eq. (6): the optimal control problem solved at every sampling instant, as a description.

    Nothing is discretised or solved here (`MultipleShooting` transcribes it, `OCPSolver` solves
    it, `PassiveMPC` solves it in closed loop). The paper's x(T) = 0 and l(0, 0) = 0 are written
    about a target pair: x(T) = x_bar and l(x_bar, u_bar) = 0. The constructor checks the problem and
    stores `passivity=None` as `NoPassivity`.

    **Parameters**

    - `model`: the plant model of eq. (1), a `Model`.
    - `stage_cost`: l(x, u), a function of CasADi symbols `(x, u)` returning a scalar expression
      that is >= 0 and 0 at (x_bar, u_bar) (e.g. `QuadraticCost`).
    - `horizon`: the prediction horizon T in seconds, finite and > 0.
    - `intervals`: the number N of shooting intervals (each T/N long), an integer >= 1.
    - `state_bounds`: X, a `Box` with one entry per state (hard, unless `soft_state_bounds`).
    - `input_bounds`: U, a `Box` with one entry per input.
    - `equilibrium`: the target pair (x_bar, u_bar), an `Equilibrium` in X x U with
      f(x_bar, u_bar) = 0 (to `equilibrium_tol`).
    - `passivity`: the paper's integral constraint (`Passivity`, the default `Passivity()`: beta =
      1000, gamma = 0.01), the pointwise form (`PointwisePassivity`) or None for the standard MPC,
      stored as `NoPassivity` (z is then still logged, with z' = du'dy, but not bounded).
    - `terminal`: `TerminalEquality()` (x(T) = x_bar, the default) or a `TerminalSet` (Remark 1).
    - `equilibrium_tol`: the tolerance on max |f(x_bar, u_bar)|, > 0; default 1e-8.
    - `last_resort`: the passive output feedback (a `LastResort`, e.g. `DampingInjection`) a
      controller applies once P(x, z) has failed for longer than its last plan lasts (None: the
      terminal set's local law if there is one, else u_bar).
    - `soft_state_bounds`: a `SoftBounds` exact penalty that softens X (None, the default: X is
      hard, as in the paper); z <= beta, U and the terminal condition stay hard.

    **Raises**

    - `InvalidArgumentError`: if `model` is not a `Model`; `horizon` or `equilibrium_tol` is not a
      finite number > 0; `intervals` is not an integer >= 1; x_bar is outside X or u_bar outside U;
      |f(x_bar, u_bar)| > `equilibrium_tol`; `stage_cost` fails on CasADi symbols or
      l(x_bar, u_bar) != 0 (beyond 1e-9); `terminal`, `passivity`, `last_resort` or
      `soft_state_bounds` has the wrong type; the passivity constraint's own check fails (see
      `Passivity`); `soft_state_bounds` has neither one weight nor one per state.
    - `DimensionError`: if `state_bounds`/`input_bounds` is not a `Box` of the model's size, the
      equilibrium has the wrong length, or `stage_cost` does not return a scalar.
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
        """y_bar = h(x_bar), the output at the target (Remark 2's equilibrium output)."""
        return self.model.output(self.equilibrium.state)

    def supply_rate(self) -> ca.Function:
        """The supply rate z' of eq. (5) as a CasADi function of (u, y), in deviations from (u_bar, y_bar).

        **Returns**

        - A `casadi.Function` `supply_rate(u, y) -> zdot` of the passivity constraint in use.
        """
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
        """The input appended by the shift of eqs. (9)-(10) at state x: u_bar, or the local feedback with a
        terminal set (Remark 1)."""
        return self.terminal.tail_input(x, self.equilibrium.input)

    @property
    def interval(self) -> float:
        """Length T/N of one shooting interval."""
        return self.horizon / self.intervals

    def steps_per_sample(self, sampling_period: float) -> int:
        """How many intervals d one sampling period delta of eq. (7) spans.

        **Parameters**

        - `sampling_period`: delta in seconds, > 0, a whole number d of intervals T/N with d <= N.

        **Returns**

        - d, an integer in 1..N.

        **Raises**

        - `InvalidArgumentError`: if `sampling_period` is not > 0, not a whole number of intervals
          (to 1e-9 relative), or longer than the horizon.
        """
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
        """x0 as a state vector, checked against X (unless X is soft: then any finite x0 is allowed).

        **Parameters**

        - `x0`: the initial state, one finite number per state.
        - `name`: the argument's name in error messages; default "x0".

        **Returns**

        - x0 as a 1-D float array.

        **Raises**

        - `DimensionError`: if `x0` does not have one entry per state.
        - `InvalidArgumentError`: if `x0` is not finite, or lies outside a hard X.
        """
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
