"""Direct multiple shooting of P(x, z) (eq. 6) and the shift of eqs. (9)-(10): `transcribe(ocp) -> (NLP, Layout)`.

Each of the N intervals of length dt = T/N carries a piecewise-constant input u_k and is integrated
by RK4 with `substeps` sub-steps on the augmented state s = [x; z] with z' the supply rate of
`PassiveOCP.supply_rate` (u'h(x) + gamma u'u for the paper's arm). The stage cost integral
over an interval is integrated by the same RK4 steps (as a quadrature state), so the discrete cost
is sum_k L_k(x_k, u_k) with L_k ~= int_{t_k}^{t_k+dt} l(x(t), u_k) dt to RK4 accuracy. Because L_k
depends only on (x_k, u_k), the cost of a shifted plan is exactly the old cost minus the first
intervals' (Theorem 1 holds for the discrete problem, not only in the limit).

Decision vector, stage-wise: w = [s_0, u_0, s_1, u_1, ..., s_{N-1}, u_{N-1}, s_N].
Constraints g = [s_0 - (x, z);  F(s_k, u_k) - s_{k+1} for k < N;  x_N - x_bar].
Bounds: x_k in X and z_k <= beta for k >= 1, u_k in U. Nobody outside this module indexes w.

Soft X (`PassiveOCP(soft_state_bounds=SoftBounds(...))`): the states' bounds leave lbw/ubw (the
hard bounds) and become `SoftRows`, lb - sigma_l <= x_k <= ub + sigma_u with slacks
sigma >= 0 costing linear'sigma + 1/2 quadratic'sigma^2 (k = 1..N). A solver with ordinary
variables (IPOPT) appends the slacks to w; the SQP's QP solvers eliminate them. The penalty of
node k+1, min over sigma = linear'v + 1/2 quadratic'v^2 with v the violation, is part of
interval k's stage cost, so the shift keeps Theorem 1's cost bookkeeping.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np

from ._codegen import CompileOptions, compile_functions, direct_callables
from ._errors import DimensionError, InvalidArgumentError
from ._validation import positive_int
from .ocp import PassiveOCP

__all__ = ["MultipleShooting", "NLP", "Layout", "Trajectory", "Residuals", "SoftRows", "rk4_substeps"]


def rk4_substeps(deriv, s, h: float, substeps: int):
    """The classic RK4 scheme on s' = deriv(s) with `substeps` steps of length h (CasADi).

    Returns the end state and, per step, its four evaluation points (s_j, s_j + h/2 k1,
    s_j + h/2 k2, s_j + h k3), whose Simpson weights h/6 (1, 2, 2, 1) give the quadrature of a
    running cost. The one RK4 of the library: the NLP's dynamics and cost, the SQP's
    linearisation and the shift all come from it.
    """
    sk, points = s, []
    for _ in range(substeps):
        k1 = deriv(sk)
        p2 = sk + h / 2 * k1
        k2 = deriv(p2)
        p3 = sk + h / 2 * k2
        k3 = deriv(p3)
        p4 = sk + h * k3
        k4 = deriv(p4)
        points.append((sk, p2, p3, p4))
        sk = sk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return sk, points


@dataclass(frozen=True)
class MultipleShooting:
    """Direct multiple shooting of P(x, z) (eq. (6)) with RK4, and the shift of eqs. (9)-(10).

    Each of the N intervals carries a constant input and is integrated by RK4 on s = [x; z]; the
    stage cost is integrated by the same steps, so the cost of a shifted plan is exactly the old
    cost minus the first intervals' (Theorem 1 holds for the discrete problem).

    **Parameters**

    - `substeps`: RK4 steps per interval, an integer >= 1; default 1.
    - `compile`: `CompileOptions` for the functions the layout evaluates after every solve
      (constraint residuals, stage costs, outputs); None keeps them in CasADi's virtual machine.
      Default `CompileOptions()`.

    **Raises**

    - `InvalidArgumentError`: if `substeps` is not an integer >= 1.
    """

    substeps: int = 1
    compile: CompileOptions | None = field(default_factory=CompileOptions)

    def __post_init__(self):
        positive_int("substeps", self.substeps)

    def transcribe(self, ocp: PassiveOCP) -> tuple[NLP, Layout]:
        """The NLP of `ocp` and the `Layout` that encodes and decodes its decision vector."""
        layout = Layout(ocp, self)
        return layout.nlp, layout


@dataclass(frozen=True)
class Trajectory:
    """A plan of P(x, z) (eq. (6)) on the shooting grid: x, y, z at N+1 nodes, u on N intervals.

    The `trajectory` of a `Solution` (x0(.; x, z), u0(.; x, z), z0(.; x, z), y0(.; x, z) of section 3).

    **Parameters**

    - `t`: the N+1 node times, 0 to T (relative to the solve).
    - `x`: shape (N+1, n); `u`: shape (N, m), piecewise constant; `y`: shape (N+1, m), y = h(x);
      `z`: shape (N+1,), the passivity state of eq. (5).
    - `stage_costs`: the N intervals' integrated stage costs (their sum is the plan's cost).
    - `state_names`, `input_names`: the model's signal names.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    z: np.ndarray
    stage_costs: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]

    @property
    def cost(self) -> float:
        """The sum of the stage costs."""
        return float(np.sum(self.stage_costs))

    def state(self, name: str) -> np.ndarray:
        """The state `name` at the N+1 nodes (raises `InvalidArgumentError` for an unknown name)."""
        return self.x[:, _index_of("state", name, self.state_names)]

    def input(self, name: str) -> np.ndarray:
        """The input `name` on the N intervals (raises `InvalidArgumentError` for an unknown name)."""
        return self.u[:, _index_of("input", name, self.input_names)]


@dataclass(frozen=True)
class SoftRows:
    """The soft state bounds as rows on slack variables: for the entries `lower_index` of w,
    w_i + sigma_l >= lower; for `upper_index`, w_i - sigma_u <= upper; sigma = [sigma_l; sigma_u] >= 0
    costs `penalty`. A solver appends `sigma` to w and `g` to the constraints.

    The variables are the slacks in units of cost, `sigma` = linear * (the violation): IPOPT
    starts every slack a bound-push away from zero, which at a weight of 1e5 priced the arm's
    interpolated start at 2.8e6 and took 54 iterations from rest (N = 175) against 27 scaled
    (the hard problem: 23)."""

    sigma: ca.MX
    g: ca.MX
    lbg: np.ndarray
    ubg: np.ndarray
    penalty: ca.MX
    lower_index: np.ndarray
    upper_index: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    linear: np.ndarray  # the weights of sigma = [sigma_l; sigma_u]
    quadratic: np.ndarray

    @property
    def size(self) -> int:
        return self.lower_index.size + self.upper_index.size

    def violations(self, w) -> np.ndarray:
        """How far w's soft entries leave their bounds (0 inside), in the order of sigma."""
        w = np.asarray(w, dtype=float).reshape(-1)
        return np.concatenate([np.maximum(self.lower - w[self.lower_index], 0.0), np.maximum(w[self.upper_index] - self.upper, 0.0)])

    def guess(self, w) -> np.ndarray:
        """The slacks that make w's soft rows hold with the least penalty: the violations."""
        return self.linear * self.violations(w)

    def penalty_of(self, sigma) -> float:
        """The penalty of slacks sigma (numbers, in units of cost)."""
        v = np.asarray(sigma, dtype=float).reshape(-1) / self.linear
        return float(self.linear @ v + 0.5 * self.quadratic @ (v * v))

    def bound_multipliers(self, lam_w, lam_rows) -> np.ndarray:
        """The multipliers of the soft rows added onto w's entries (CasADi's sign: negative at a lower bound)."""
        out = np.array(lam_w, dtype=float, copy=True).reshape(-1)
        nl = self.lower_index.size
        np.add.at(out, self.lower_index, lam_rows[:nl])
        np.add.at(out, self.upper_index, lam_rows[nl:])
        return out


@dataclass(frozen=True)
class NLP:
    """min f(w, p) s.t. lbg <= g(w, p) <= ubg, lbw <= w <= ubw; p = [x0; z0].

    `soft`: the soft state bounds as rows on slack variables (None: X is hard); f then excludes
    their penalty, which `SoftRows` carries."""

    w: ca.MX
    p: ca.MX
    f: ca.MX
    g: ca.MX
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    soft: SoftRows | None = None


@dataclass(frozen=True)
class Residuals:
    """The constraint residuals of a point of P(x, z)'s NLP: the worst value and the worst entries by name.

    `Solution.residuals`; also in the message of `InfeasibleProblemError`.

    **Parameters**

    - `max_violation`: the largest violation of any constraint row or bound (0: feasible).
    - `worst`: (name, violation) of the worst entries, largest first (at most 5 by default).
    - `max_gap`: the largest violation of a constraint row (initial state, shooting gaps, terminal
      condition, node constraints).
    - `max_bound`: the largest violation of a bound on w (X, U, z <= beta).
    """

    max_violation: float
    worst: list[tuple[str, float]]
    max_gap: float
    max_bound: float

    def describe(self, k: int = 5) -> str:
        """The `k` worst entries as one line, "name: value; ..." ("none" if feasible)."""
        return "; ".join(f"{name}: {val:.3g}" for name, val in self.worst[:k]) or "none"


class Layout:
    """Encodes and decodes the NLP vector of one transcription (cvxpy's apply/invert)."""

    def __init__(self, ocp: PassiveOCP, method: MultipleShooting):
        self.ocp = ocp
        self.method = method
        model = ocp.model
        self.n, self.m, self.N = model.n_states, model.n_inputs, ocp.intervals
        self.nx = self.n + 1  # augmented state [x; z]
        self.stage = self.nx + self.m
        self.size = self.stage * self.N + self.nx
        self.dt = ocp.interval
        self.gamma = float(ocp.passivity.gamma)
        self.beta = ocp.passivity.z_bound  # inf without an integral bound
        self.supply_rate = ocp.supply_rate()
        self.step = self._rk4_step(ocp, method.substeps)
        self._build()

    # ---------------------------------------------------------------- construction
    def rk4(self, s, u):
        """One interval of the augmented dynamics [x' ; z'] by RK4 (CasADi): (s_next, evaluation points)."""
        f, h, rate, n = self.ocp.model.dynamics, self.ocp.model.output_map, self.supply_rate, self.n

        def aug(sv):
            xv = sv[:n]
            return ca.vertcat(f(xv, u), rate(u, h(xv)))

        return rk4_substeps(aug, s, self.dt / self.method.substeps, self.method.substeps)

    def _rk4_step(self, ocp: PassiveOCP, substeps: int) -> ca.Function:
        s = ca.SX.sym("s", self.nx)
        u = ca.SX.sym("u", self.m)
        cost = ocp.stage_cost_function
        h_sub = self.dt / substeps
        sk, points = self.rk4(s, u)
        q = 0
        for p1, p2, p3, p4 in points:
            l1, l2, l3, l4 = (cost(p[: self.n], u) for p in (p1, p2, p3, p4))
            q = q + h_sub / 6 * (l1 + 2 * l2 + 2 * l3 + l4)
        return ca.Function("rk4", [s, u], [sk, q], ["s", "u"], ["s_next", "cost"])

    def _build(self):
        ocp, n, m, N, nx = self.ocp, self.n, self.m, self.N, self.nx
        w = ca.MX.sym("w", self.size)
        p = ca.MX.sym("p", nx)
        V = ca.reshape(w[: self.stage * N], self.stage, N)
        S, U = V[:nx, :], V[nx:, :]
        S_all = ca.horzcat(S, w[self.stage * N :])
        S_next, L = self.step.map(N)(S, U)
        gaps = S_next - S_all[:, 1:]
        terminal, t_lower, t_upper = ocp.terminal.constraint(S_all[:n, N], ocp.equilibrium.state)
        self.n_terminal = int(terminal.numel())
        blocks = [S_all[:, 0] - p, ca.vec(gaps), terminal]
        uu, yy = ca.SX.sym("u", m), ca.SX.sym("y", m)
        node = ocp.passivity.node_constraint(uu, yy, ca.DM(ocp.equilibrium.input), ca.DM(ocp.output_target))
        self.n_node = 0 if node is None else N
        if node is not None:
            c = ca.Function("pw", [uu, yy], [node])
            Y = ocp.model.output_map.map(N)(S[:n, :])
            blocks.append(ca.vec(c.map(N)(U, Y)))
        g = ca.vertcat(*blocks)
        f = ca.sum2(L)

        lbw = np.full(self.size, -np.inf)
        ubw = np.full(self.size, np.inf)
        Xb, Ub = ocp.state_bounds, ocp.input_bounds
        beta = self.beta
        soft = ocp.soft_state_bounds
        # the soft bounds of X and their weights (zero weight: the entry's bounds are hard)
        self.soft_lower, self.soft_upper = np.full(self.size, -np.inf), np.full(self.size, np.inf)
        self.soft_linear, self.soft_quadratic = np.zeros(self.size), np.zeros(self.size)
        if soft is not None:
            lin, quad = soft.weights(n)
            has_bound = np.isfinite(Xb.lower) | np.isfinite(Xb.upper)
        for k in range(N + 1):
            o = k * self.stage
            if k >= 1:
                if soft is None:
                    lbw[o : o + n], ubw[o : o + n] = Xb.lower, Xb.upper
                else:
                    self.soft_lower[o : o + n], self.soft_upper[o : o + n] = Xb.lower, Xb.upper
                    self.soft_linear[o : o + n] = np.where(has_bound, lin, 0.0)
                    self.soft_quadratic[o : o + n] = np.where(has_bound, quad, 0.0)
                ubw[o + n] = beta
            if k < N:
                lbw[o + nx : o + nx + m], ubw[o + nx : o + nx + m] = Ub.lower, Ub.upper
        # the entries with a soft lower / upper bound (every soft quantity below is indexed by these)
        self._soft_index = tuple(np.flatnonzero((self.soft_linear > 0) & np.isfinite(b)) for b in (self.soft_lower, self.soft_upper))
        self.soft = bool(self._soft_index[0].size or self._soft_index[1].size)  # whether X is soft
        soft_rows, penalties = self._soft_rows(w) if self.soft else (None, None)
        ng = nx + nx * N + self.n_terminal + self.n_node
        lbg, ubg = np.zeros(ng), np.zeros(ng)
        t0 = nx + nx * N
        lbg[t0 : t0 + self.n_terminal], ubg[t0 : t0 + self.n_terminal] = t_lower, t_upper
        lbg[ng - self.n_node :] = -np.inf  # node constraints <= 0
        self.nlp = NLP(w=w, p=p, f=f, g=g, lbw=lbw, ubw=ubw, lbg=lbg, ubg=ubg, soft=soft_rows)
        self.ng = ng
        fg = ca.Function("layout_fg", [w, p], [f, ca.densify(g)], ["w", "p"], ["f", "g"])
        costs = ca.Function("layout_L", [w], [ca.densify(L if penalties is None else L + penalties)])
        Xs = ca.MX.sym("X", n, N + 1)
        outputs = ca.Function("layout_y", [Xs], [ca.densify(self.ocp.model.output_map.map(N + 1)(Xs))])
        ss, us = ca.SX.sym("s", nx), ca.SX.sym("u", m)
        step = ca.Function("layout_step", [ss, us], [ca.densify(o) for o in self.step(ss, us)], ["s", "u"], ["s_next", "cost"])
        # Evaluated after every solve (residuals, decoding, the shifted plan's tail): compiled once,
        # cached (see _codegen), and called directly (ctypes). Through CasADi's Function call the
        # decoding and the tail took 2.5 ms per step at N = 1750 (before the inputs returned), and the
        # residuals of Theorem 1's candidate check in the closed loop 2.8 ms.
        functions = [fg, costs, outputs, step]
        self.compile_report = compile_functions(functions, self.method.compile, prefix="layout")[1] if self.method.compile is not None else None
        self._fg, self._stage_costs, self._outputs, self._step = direct_callables(functions, self.compile_report)

    def _soft_rows(self, w) -> tuple[SoftRows, ca.MX]:
        """The soft bounds' rows on slacks, and the penalty of each interval as a function of w alone
        (node k+1's violations, priced by the weights, belong to interval k)."""
        lo, up = self._soft_index
        nl, nu = lo.size, up.size
        lin_l, lin_u = self.soft_linear[lo], self.soft_linear[up]
        quad_l, quad_u = self.soft_quadratic[lo], self.soft_quadratic[up]
        sigma = ca.MX.sym("sigma", nl + nu)
        sl, su = sigma[:nl] / ca.DM(lin_l), sigma[nl:] / ca.DM(lin_u)  # the violations
        penalty = ca.dot(ca.DM(lin_l), sl) + ca.dot(ca.DM(lin_u), su)
        penalty = penalty + 0.5 * (ca.dot(ca.DM(quad_l), sl * sl) + ca.dot(ca.DM(quad_u), su * su))
        g = ca.vertcat(w[lo.tolist()] + sl, w[up.tolist()] - su)
        rows = SoftRows(
            sigma=sigma, g=g, lbg=np.concatenate([self.soft_lower[lo], np.full(nu, -np.inf)]),
            ubg=np.concatenate([np.full(nl, np.inf), self.soft_upper[up]]), penalty=penalty,
            lower_index=lo, upper_index=up, lower=self.soft_lower[lo], upper=self.soft_upper[up],
            linear=np.concatenate([lin_l, lin_u]), quadratic=np.concatenate([quad_l, quad_u]),
        )
        return rows, self.soft_penalties(w)

    def soft_penalties(self, w):
        """The soft bounds' penalty of each interval (1 x N, CasADi) for a symbolic w: node k+1's
        violations v, priced linear'v + 1/2 quadratic'v^2, belong to interval k (zero if X is hard)."""
        N = self.N
        per_interval = ca.MX.zeros(N, 1) if isinstance(w, ca.MX) else ca.SX.zeros(N, 1)
        for bound, sign, idx in ((self.soft_lower, 1.0, self._soft_index[0]), (self.soft_upper, -1.0, self._soft_index[1])):
            if not idx.size:
                continue
            v = ca.fmax(sign * (ca.DM(bound[idx]) - w[idx.tolist()]), 0)
            cost = ca.DM(self.soft_linear[idx]) * v + 0.5 * ca.DM(self.soft_quadratic[idx]) * v * v
            # entry i of w sits at node i // stage, whose penalty belongs to interval node - 1
            M = ca.DM.triplet(list(idx // self.stage - 1), list(range(idx.size)), ca.DM.ones(idx.size), N, idx.size)
            per_interval = per_interval + ca.mtimes(M, cost)
        return per_interval.T

    @property
    def qp_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) of every entry of w, hard or soft (the soft ones where `soft_linear` > 0)."""
        s = self.soft_linear > 0
        return np.where(s, self.soft_lower, self.nlp.lbw), np.where(s, self.soft_upper, self.nlp.ubw)

    def soft_violation(self, w) -> float:
        """The plan's largest violation of a soft state bound (0: inside X)."""
        return float(self.nlp.soft.violations(w).max(initial=0.0)) if self.soft else 0.0

    # ---------------------------------------------------------------- encode / decode
    def split(self, w) -> tuple[np.ndarray, np.ndarray]:
        """(S, U): augmented states (N+1, n+1) and inputs (N, m) from a raw vector."""
        w = np.asarray(w, dtype=float).reshape(-1)
        V = w[: self.stage * self.N].reshape(self.N, self.stage)
        S = np.vstack([V[:, : self.nx], w[self.stage * self.N :][None, :]])
        return S, V[:, self.nx :]

    def period(self, w, start: int, stop: int) -> tuple[np.ndarray, np.ndarray, float]:
        """(inputs, x, z) of plan w for the intervals start .. stop-1: their inputs (a copy, shape
        (stop - start, m)) and the state and z at node stop, without decoding the whole plan."""
        if not 0 <= start < stop <= self.N:
            raise InvalidArgumentError(f"period(start={start}, stop={stop}): need 0 <= start < stop <= N = {self.N}")
        w = np.asarray(w, dtype=float).reshape(-1)
        ns, i = self.stage, stop * self.stage
        inputs = w[start * ns : stop * ns].reshape(stop - start, ns)[:, self.nx :].copy()
        return inputs, w[i : i + self.n].copy(), float(w[i + self.n])

    def join(self, S, U) -> np.ndarray:
        S = np.asarray(S, dtype=float)
        U = np.asarray(U, dtype=float)
        return np.concatenate([np.hstack([S[:-1], U]).reshape(-1), S[-1]])

    # ---------------------------------------------------------------- indices (the only ones into w)
    # computed once, read-only (every real-time step reads them)
    @cached_property
    def z_index(self) -> np.ndarray:
        """Entries of w holding z at the nodes 0..N (read-only)."""
        return _read_only(np.arange(self.N + 1) * self.stage + self.n)

    @cached_property
    def initial_index(self) -> np.ndarray:
        """Entries of w holding s_0 = (x_0, z_0) (read-only)."""
        return _read_only(np.arange(self.nx))

    @cached_property
    def terminal_index(self) -> np.ndarray:
        """Entries of w holding x_N (without z_N) (read-only)."""
        return _read_only(self.N * self.stage + np.arange(self.n))

    def split_symbolic(self, w):
        """(S, U, s_N) of a CasADi vector w: S the nx x N interval states, U the m x N inputs."""
        V = ca.reshape(w[: self.stage * self.N], self.stage, self.N)
        return V[: self.nx, :], V[self.nx :, :], w[self.stage * self.N :]

    def nearest_shift(self, previous, w) -> int:
        """The number of intervals d by which plan `w` starts later than plan `previous`: the
        node of `previous` nearest to w's initial state."""
        s0 = np.asarray(w, dtype=float).reshape(-1)[: self.nx]
        # the distances as nx rows of N, written in one pass from the (nx, N) view of the nodes: the
        # max over the short axis of the (N, nx) view took 3.5 times as long at N = 1750, and a
        # difference of that view copied transposed 1.7 times
        nodes = np.asarray(previous, dtype=float).reshape(-1)[: self.stage * self.N].reshape(self.N, self.stage).T[: self.nx]
        gaps = np.empty((self.nx, self.N))
        np.subtract(nodes, s0[:, None], out=gaps)
        return int(np.argmin(np.abs(gaps, out=gaps).max(axis=0)))

    def shift_variables(self, v, d: int, *, repeat_tail: bool = False) -> np.ndarray:
        """A vector with one entry per entry of w (bound multipliers, say) shifted by d intervals like
        the plan: the dropped intervals' entries go, the last d intervals start at zero (with
        `repeat_tail`: at the entries of the last d intervals before the shift, the same place
        before the end of the horizon), the terminal node's entries are kept."""
        v = np.asarray(v, dtype=float).reshape(-1)
        out = np.empty_like(v)  # every entry written once
        ns, N = self.stage, self.N
        out[: (N - d) * ns] = v[d * ns : N * ns]
        out[(N - d) * ns : N * ns] = v[(N - d) * ns : N * ns] if repeat_tail else 0.0
        out[N * ns :] = v[N * ns :]
        return out

    def shift_intervals(self, values, d: int) -> np.ndarray:
        """One value per interval, shifted by d intervals (the last d start at zero)."""
        values = np.asarray(values, dtype=float).reshape(-1)
        return np.concatenate([values[d:], np.zeros(d)])

    def parameters(self, x, z) -> np.ndarray:
        return np.concatenate([np.asarray(x, dtype=float).reshape(-1), [float(z)]])

    def decode(self, w, stage_costs=None) -> Trajectory:
        """The `Trajectory` of plan w. `stage_costs`: its N stage costs where a solver evaluated them
        already (the SQP's step after a QP); None: evaluated here (an RK4 pass over the horizon)."""
        S, U = self.split(w)
        model = self.ocp.model
        # the node states column by column (CasADi's order), a copy that is also the trajectory's x;
        # y a copy, as the compiled functions' outputs are buffers that the next call overwrites
        x = np.ascontiguousarray(S[:, : self.n])
        y = np.array(self._outputs(x.reshape(-1))[0], dtype=float).T
        if stage_costs is None:
            L = np.array(self._stage_costs(np.asarray(w, dtype=float))[0], dtype=float).reshape(-1)
        else:
            L = np.array(stage_costs, dtype=float).reshape(-1)
            if L.size != self.N:
                raise DimensionError(f"stage_costs has {L.size} entries; plan w has N = {self.N} intervals (one cost each)")
        return Trajectory(
            t=np.arange(self.N + 1) * self.dt, x=x, u=U.copy(), y=y, z=S[:, self.n].copy(),
            stage_costs=L, state_names=model.states, input_names=model.inputs,
        )

    def initial_guess(self, x0, z0) -> np.ndarray:
        """States interpolated linearly from x0 to x_bar, z = z0, u = u_bar."""
        xbar, ubar = self.ocp.equilibrium.state, self.ocp.equilibrium.input
        a = np.linspace(0.0, 1.0, self.N + 1)[:, None]
        X = (1 - a) * np.asarray(x0, dtype=float) + a * xbar
        S = np.hstack([X, np.full((self.N + 1, 1), float(z0))])
        return self.join(S, np.tile(ubar, (self.N, 1)))

    def shift(self, w, d: int) -> np.ndarray:
        """The shifted plan of eqs. (9)-(10): drop d intervals, append u = u_bar from x_bar.

        The tail is rolled out through the same RK4 step, so its states stay at x_bar (an
        equilibrium) and z stays constant (the supply vanishes there), exactly as the NLP has it.
        With a terminal set the tail applies the local feedback instead (Remark 1).
        """
        w = np.asarray(w, dtype=float).reshape(-1)
        ns, nx, n, N = self.stage, self.nx, self.n, self.N
        if w.size != self.size:
            raise DimensionError(f"shift(w=...) has {w.size} entries; a plan of this problem has {self.size} (layout.size)")
        if not (isinstance(d, (int, np.integer)) and 0 <= d <= N):
            raise InvalidArgumentError(f"shift(d={d!r}): give a whole number of intervals from 0 to N = {N}")
        out = np.empty_like(w)
        # s_d, u_d, ..., u_{N-1}, s_N move to the front in one block (w stores s_k, u_k by interval)
        out[: (N - d) * ns + nx] = w[d * ns :]
        for k in range(N - d, N):
            s_k = out[k * ns : k * ns + nx]
            u_k = np.asarray(self.ocp.tail_input(s_k[:n]), dtype=float).reshape(-1)
            out[k * ns + nx : (k + 1) * ns] = u_k
            # `advance`'s step without its conversions (a quarter of the shift's time at N = 1750): the
            # node's s_k is a contiguous view of out, read by the call before the next node is written
            out[(k + 1) * ns : (k + 1) * ns + nx] = np.asarray(self._step(s_k, u_k)[0]).reshape(-1)
        return out

    def advance(self, s, u) -> tuple[np.ndarray, float]:
        """One interval of `step` (RK4 of [x; z] under the constant input u) on numbers: (s_next, cost)."""
        s_next, cost = self._step(np.asarray(s, dtype=float).reshape(-1), np.asarray(u, dtype=float).reshape(-1))
        return np.array(s_next, dtype=float).reshape(-1), float(np.asarray(cost).reshape(-1)[0])

    # ---------------------------------------------------------------- checks
    def evaluate(self, w, p) -> tuple[float, np.ndarray]:
        f, g = self._fg(np.asarray(w, dtype=float).reshape(-1), np.asarray(p, dtype=float).reshape(-1))
        return float(np.asarray(f).reshape(-1)[0]), np.array(g, dtype=float).reshape(-1)  # a copy: the buffer is reused

    def residuals(self, w, p, k: int = 5) -> Residuals:
        """Constraint violation of `w` for the problem with parameters `p`, worst entries named."""
        w = np.asarray(w, dtype=float)
        _, g = self.evaluate(w, p)
        gv = np.maximum(np.maximum(self.nlp.lbg - g, g - self.nlp.ubg), 0.0)
        bv = np.maximum(np.maximum(self.nlp.lbw - w, w - self.nlp.ubw), 0.0)
        order_g = _top(gv, k)
        order_b = _top(bv, k)
        worst = [(self.g_label(int(i)), float(gv[i])) for i in order_g if gv[i] > 0]
        worst += [(self.w_label(int(i)) + " bound", float(bv[i])) for i in order_b if bv[i] > 0]
        worst.sort(key=lambda item: -item[1])
        return Residuals(
            max_violation=float(max(gv.max(initial=0.0), bv.max(initial=0.0))),
            worst=worst[:k], max_gap=float(gv.max(initial=0.0)), max_bound=float(bv.max(initial=0.0)),
        )

    def candidate_check(self, w, x, z) -> tuple[float, float, str]:
        """Theorem 1's check of a candidate plan `w` for P(x, z).

        Returns the relative initial mismatch max |s_0 - (x, z)| / (1 + |(x, z)|) (the plant's
        deviation from the prediction: RK4 error on a nominal plant, model error otherwise),
        the worst residual of every other constraint (gaps, bounds, terminal), and its name.
        """
        S, _ = self.split(w)
        p = self.parameters(x, z)
        mismatch = float(np.max(np.abs(S[0] - p) / (1.0 + np.abs(p))))
        rest = self.residuals(w, S[0], k=1)
        return mismatch, rest.max_violation, (rest.worst[0][0] if rest.worst else "")

    def _s_name(self, j: int) -> str:
        return self.ocp.model.states[j] if j < self.n else "z"

    def w_label(self, i: int) -> str:
        k, j = divmod(i, self.stage)
        if k == self.N or j < self.nx:
            return f"{self._s_name(j)}[k={k}]"
        return f"{self.ocp.model.inputs[j - self.nx]}[k={k}]"

    def g_label(self, i: int) -> str:
        if i < self.nx:
            return f"initial condition {self._s_name(i)}"
        i -= self.nx
        if i < self.nx * self.N:
            k, j = divmod(i, self.nx)
            return f"dynamics gap {self._s_name(j)}[k={k}->{k + 1}]"
        i -= self.nx * self.N
        if i < self.n_terminal:
            return self.ocp.terminal.label(i, self.ocp.model.states)
        return f"pointwise passivity [k={i - self.n_terminal}]"


def _index_of(kind: str, name: str, names: tuple[str, ...]) -> int:
    if name not in names:
        raise InvalidArgumentError(f"{kind} {name!r} is not one of the model's {kind}s: {', '.join(names)}")
    return names.index(name)


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _top(values: np.ndarray, k: int) -> np.ndarray:
    """Indices of the k largest values, largest first."""
    k = min(k, values.size)
    idx = np.argpartition(values, values.size - k)[values.size - k :]
    return idx[np.argsort(values[idx])[::-1]]
