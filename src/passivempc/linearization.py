"""The SQP's linearisation of the multiple-shooting NLP of P(x, z) (eq. 6) into a stage QP.

One object owns the compiled stage functions: `qp(w, lz, p)` linearises every interval at the
plan w (the dynamics by the transcription's own RK4, `Layout.rk4`) into a
`StageQP`, and `post(w, dw, costates, p)` takes a QP step, projects it onto
the bounds, replaces z by the z the plan really accumulates and measures the plan. With soft X the
QP carries the soft bounds and their weights (the QP solver eliminates the slacks), the plan is
projected on the hard bounds only, and the plan's cost includes the penalty of its violations.

The Hessian is a Gauss-Newton Hessian of the RK4 cost quadrature: sum_i c_i J_i'(d^2 l)J_i over
the RK4 evaluation points (a convex stage cost is assumed, as QuadraticCost checks), plus, with
`lz > 0`, the convex part lz d^2(dz)/du^2 of the passivity dynamics' curvature (see
`passivempc.sqp`), plus `regularization` on the diagonal.
"""

from __future__ import annotations

import ctypes
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from ._codegen import CompileOptions, CompileReport, compile_functions, direct_callables
from ._errors import InvalidArgumentError
from ._simd import simd_source
from .qp import QPStructure, StageQP
from .transcription import Layout

__all__ = ["SQPLinearization"]


def _stage_functions(layout: Layout) -> tuple[ca.Function, ca.Function]:
    """`lin(s, u, lz) -> (F, L, A, B, H, g)` of one interval and `ev(s, u) -> (F, L)`, as SX functions.

    A = dF/ds, B = dF/du, g = dL/d(s, u), H the Gauss-Newton Hessian of L (plus lz d^2 dz/du^2).
    """
    ocp = layout.ocp
    n, m, nx = layout.n, layout.m, layout.nx
    s = ca.SX.sym("s", nx)
    u = ca.SX.sym("u", m)
    lz = ca.SX.sym("lz")
    xs, us = ca.SX.sym("x", n), ca.SX.sym("u", m)
    xu = ca.vertcat(xs, us)
    lfun = ocp.stage_cost_function
    hess_l = ca.Function("hl", [xs, us], [ca.hessian(ocp.stage_cost(xs, us), xu)[0]])
    hs = layout.dt / layout.method.substeps
    sk, nodes = layout.rk4(s, u)
    q, points = 0, []
    for p1, p2, p3, p4 in nodes:
        for wgt, pt in ((1, p1), (2, p2), (2, p3), (1, p4)):
            points.append((hs / 6 * wgt, pt))
            q = q + hs / 6 * wgt * lfun(pt[:n], u)
    su = ca.vertcat(s, u)
    H = ca.SX.zeros(nx + m, nx + m)
    for wgt, pt in points:
        J = ca.jacobian(ca.vertcat(pt[:n], u), su)
        H = H + wgt * J.T @ hess_l(pt[:n], u) @ J
    dz = sk[n] - s[n]
    Huu = ca.hessian(dz, u)[0]
    H[nx:, nx:] = H[nx:, nx:] + ca.fmax(lz, 0) * Huu
    H = 0.5 * (H + H.T)
    # dense outputs: the compiled driver (_linearize.c) writes them straight into the QP's arrays
    lin = ca.Function(
        "sqp_lin", [s, u, lz],
        [ca.densify(o) for o in (sk, q, ca.jacobian(sk, s), ca.jacobian(sk, u), H, ca.gradient(q, su))],
        ["s", "u", "lz"], ["F", "L", "A", "B", "H", "g"],
    )
    ev = ca.Function("sqp_ev", [s, u], [ca.densify(sk), ca.densify(q)], ["s", "u"], ["F", "L"])
    return lin, ev


class SQPLinearization:
    """The compiled linearisation and step of one transcription (`compile=None`: CasADi's VM)."""

    def __init__(self, layout: Layout, *, regularization: float, compile: CompileOptions | None):
        self.layout = layout
        self.regularization = float(regularization)
        self.structure = QPStructure(layout.N, layout.nx, layout.m, np.arange(layout.n), soft=layout.soft)
        self._lbw, self._ubw = layout.nlp.lbw.copy(), layout.nlp.ubw.copy()  # the hard bounds (the plan is projected on them)
        self._qp_lower, self._qp_upper = layout.qp_bounds  # the QP's bounds, soft ones included
        # the soft bounds' weights (None: X is hard), passed with every QP
        self._soft = (layout.soft_linear.copy(), layout.soft_quadratic.copy()) if layout.soft else (None, None)
        self.xbar = np.asarray(layout.ocp.equilibrium.state, dtype=float)
        lin, ev, dense, post = self._build()
        self.compile_report: CompileReport | None = None
        if compile is not None:
            # one interval's linearisation and evaluation, with the drivers that linearise every interval
            # straight into the QP's arrays and take the step after a QP (_linearize.c)
            # the SIMD forms with the drivers' strides (_linearize.c): per interval s, u every stage, lz every one;
            # F into a buffer of nx per lane, L every one, then A, B, H and g every block
            ns, nx, m = layout.nx + layout.m, layout.nx, layout.m
            simd = simd_source(lin, (ns, ns, 1), (nx, 1, nx * nx, nx * m, ns * ns, ns)) + simd_source(ev, (ns, ns), (nx, 1))
            extra = simd + linearize_source()
            _, self.compile_report = compile_functions([lin, ev], compile, prefix="pmpc_sqp", extra_source=extra)
        # the compiled drivers called directly (ctypes), else the mapped functions in CasADi's virtual
        # machine (the same numbers): through CasADi's Function call the post step took 3.6 ms more at
        # N = 1750, and as a compiled mapped function 0.78 ms, twice the driver's time
        report = self.compile_report
        if report is not None and report.compiled:
            self._prep = CompiledLinearization(report.library, layout, self.regularization, self._qp_lower, self._qp_upper)
            self._post = CompiledPost(report.library, layout, self._lbw, self._ubw, self.xbar)
        else:
            self._prep, self._post = direct_callables([dense, post], None)

    def share_threads(self, runner: int | None) -> None:
        """Run the compiled linearisation's and step's loops over the intervals through `runner`, the C
        address of a `pmpc_ipm_run_chunks` (the QP solver's `chunk_runner`: its helper thread takes
        part; the results are the same to the bit), or on the calling thread alone (None). Without
        compiled drivers (CasADi's virtual machine) there is nothing to share."""
        for driver in (self._prep, self._post):
            if isinstance(driver, (CompiledLinearization, CompiledPost)):
                driver.runner = runner

    @property
    def threads(self) -> int:
        """The threads the compiled linearisation and step take part of their loops on (see `share_threads`)."""
        return 2 if isinstance(self._prep, CompiledLinearization) and self._prep.runner is not None else 1

    @property
    def lanes(self) -> int | None:
        """Intervals per call of the compiled linearisation: PMPC_SIMD_WIDTH (`passivempc._simd`: 8 with AVX-512, else 4) with the stage
        functions' SIMD form, 1 with CasADi's scalar code, None in CasADi's virtual machine."""
        return self._prep.lanes if isinstance(self._prep, CompiledLinearization) else None

    def _build(self) -> tuple[ca.Function, ca.Function, ca.Function, ca.Function]:
        """(one interval's linearisation, its evaluation, the horizon's linearisation as one mapped
        function, the post step as one mapped function)."""
        lay = self.layout
        N, nx, m, n = lay.N, lay.nx, lay.m, lay.n
        ns = nx + m
        lin, ev = _stage_functions(lay)
        w = ca.MX.sym("w", lay.size)
        lz = ca.MX.sym("lz", 1, N)
        S, U, sN = lay.split_symbolic(w)
        S_next = ca.horzcat(S[:, 1:], sN)
        F, L, A, B, Hs, G = lin.map(N, "serial")(S, U, lz)
        reg = self.regularization
        H = ca.vertcat(ca.vec(Hs) + reg * np.tile(np.eye(ns).ravel(), N), reg * np.eye(nx).ravel())
        g = ca.vertcat(ca.vec(G), ca.DM.zeros(nx))
        c = ca.vec(F - S_next)
        lb, ub = ca.DM(self._qp_lower) - w, ca.DM(self._qp_upper) - w
        dense = ca.Function(
            "sqp_prep_dense", [w, lz], [ca.densify(o) for o in (H, g, ca.vec(A), ca.vec(B), c, lb, ub, ca.sum2(L))],
            ["w", "lz"], ["h", "g", "a", "b", "c", "lb", "ub", "f"],
        )

        dw = ca.MX.sym("dw", lay.size)
        lam = ca.MX.sym("lam", nx * N)
        p = ca.MX.sym("p", nx)
        w1 = ca.fmin(ca.fmax(w + dw, ca.DM(self._lbw)), ca.DM(self._ubw))
        S1, U1, sN1 = lay.split_symbolic(w1)
        F1, L1 = ev.map(N, "serial")(S1, U1)
        dz = F1[n, :] - S1[n, :]
        z_nl = ca.vertcat(p[n], p[n] + ca.cumsum(dz.T))
        zi = lay.z_index.tolist()
        term = lay.terminal_index.tolist()
        w2 = ca.MX(w1)
        w2[zi] = z_nl
        Sn1 = ca.horzcat(S1[:, 1:], sN1)
        gap = ca.mmax(ca.fabs(F1[:n, :] - Sn1[:n, :]))
        gap = ca.fmax(gap, ca.mmax(ca.fabs(w1[lay.initial_index[:n].tolist()] - p[:n])))
        gap = ca.fmax(gap, ca.mmax(ca.fabs(w1[term] - ca.DM(self.xbar))))
        viol = ca.fmax(ca.fmax(ca.DM(self._lbw) - w2, w2 - ca.DM(self._ubw)), 0)
        viol[zi] = 0
        beta = lay.beta
        scale = float(beta) if np.isfinite(beta) else 1.0
        z_excess = (ca.mmax(z_nl[1:]) - float(beta if np.isfinite(beta) else 1e300)) / scale
        step = ca.mmax(ca.fabs(w2 - w)) / (1 + ca.mmax(ca.fabs(w2)))
        lz_new = ca.reshape(lam, nx, N)[n, :]
        # the stage costs (they do not depend on z), with soft X each interval's penalty added once
        pen = lay.soft_penalties(w2) if lay.soft else None
        cost = ca.sum2(L1) if pen is None else ca.sum2(L1) + ca.sum2(pen)
        stats = ca.vertcat(gap, ca.mmax(viol), z_excess, cost, step)
        costs = L1 if pen is None else L1 + pen
        post = ca.Function("sqp_post", [w, dw, lam, p], [w2, lz_new, stats, ca.densify(costs)], ["w", "dw", "lam", "p"],
                           ["w_next", "lz", "stats", "stage_costs"])
        return lin, ev, dense, post

    def qp(self, w: np.ndarray, lz: np.ndarray, p: np.ndarray | None) -> StageQP:
        """The stage QP in the step from plan w, for the problem with parameters p = (x, z) (None: d0
        is left empty, to be filled when the measurement arrives). The arrays are the compiled
        function's output buffers, overwritten by the next call."""
        H, g, A, B, c, lb, ub, _ = self._prep(w, lz)
        lay = self.layout
        d0 = None if p is None else p - w[lay.initial_index]
        return StageQP(H=H, g=g, A=A, B=B, c=c, lb=lb, ub=ub, d0=d0, e=self.xbar - w[lay.terminal_index],
                       soft_linear=self._soft[0], soft_quadratic=self._soft[1])

    def post(self, w, dw, costates, p) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(w + dw projected onto the bounds with z replaced by the nonlinear z~, the z-costates,
        [max gap, max bound violation, (max z~ - beta)/beta, cost, step length], the N stage costs of
        that plan (`Trajectory.stage_costs`: evaluated along the way, so that decoding the plan need
        not integrate the horizon again))."""
        w_next, lz, stats, costs = self._post(w, dw, costates, p)
        return (np.array(w_next, dtype=float).reshape(-1), np.array(lz, dtype=float), np.array(stats, dtype=float).reshape(-1),
                np.array(costs, dtype=float).reshape(-1))

    def measure(self, w, p) -> tuple[np.ndarray, np.ndarray]:
        """The report of `post` on plan w itself (no step)."""
        w_next, _, stats, _ = self.post(w, np.zeros_like(w), np.zeros(self.layout.nx * self.layout.N), p)
        return w_next, stats


def linearize_source() -> str:
    """The C drivers that linearise every interval into the QP's arrays and take the step after a
    QP (`_linearize.c`)."""
    return resources.files("passivempc").joinpath("_linearize.c").read_text()


class CompiledLinearization:
    """`pmpc_lin_dense` of `_linearize.c` (compiled with the generated `sqp_lin`), called with ctypes.

    `__call__(w, lz)` returns the QP data in the order and shapes of the mapped CasADi function
    `sqp_prep_dense` (H, g, A, B, c, lb, ub, f), equal to its compiled form to the last bit or two
    (the compiler fuses multiply-adds differently once the interval's code is inlined into the map,
    or written on vector types: `lanes` intervals per evaluation, `passivempc._simd`);
    the arrays are allocated once and overwritten by each call (copy them to keep a result).
    """

    def __init__(self, library: Path, layout: Layout, regularization: float, qp_lower: np.ndarray, qp_upper: np.ndarray):
        self._lib = ctypes.CDLL(str(library))
        N, nx, nu = layout.N, layout.nx, layout.m
        ns, nv = nx + nu, layout.size
        self._dims = (N, nx, nu)
        self._reg = float(regularization)
        self._lower = np.ascontiguousarray(qp_lower, dtype=float)
        self._upper = np.ascontiguousarray(qp_upper, dtype=float)
        self._ptrs, self._ints, self._reals = _driver_work(self._lib.pmpc_lin_work_size, nx)
        self.lanes = int(self._lib.pmpc_lin_lanes())  # intervals per evaluation: PMPC_SIMD_WIDTH (passivempc._simd), or 1 (scalar)
        self._stage_costs = np.zeros(N)
        # the shapes of the mapped function's outputs (column vectors)
        self.outputs = [np.zeros((n, 1), order="F") for n in (N * ns * ns + nx * nx, nv, N * nx * nx, N * nx * nu, N * nx, nv, nv, 1)]
        fn = self._lib.pmpc_lin_dense
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_long] * 3 + [ctypes.c_void_p] * 2 + [ctypes.c_double] + [ctypes.c_void_p] * 15
        self._fn = fn
        self.runner: int | None = None  # a pmpc_ipm_run_chunks to share the intervals with (SQPLinearization.share_threads)
        self._n_in = (nv, N)
        # the addresses of the arrays this object owns, taken once (a.ctypes.data costs about a
        # microsecond per array and call)
        self._bounds_at = (_addr(self._lower), _addr(self._upper))
        self._outputs_at = (*[_addr(o) for o in self.outputs], _addr(self._stage_costs))
        self._work_at = (self._ptrs, _addr(self._ints), _addr(self._reals))

    def __call__(self, w: np.ndarray, lz: np.ndarray) -> list[np.ndarray]:
        w = np.ascontiguousarray(w, dtype=float).reshape(-1)
        lz = np.ascontiguousarray(lz, dtype=float).reshape(-1)
        for name, a, n in (("w", w, self._n_in[0]), ("lz", lz, self._n_in[1])):
            if a.size != n:
                raise InvalidArgumentError(f"sqp_prep_dense: {name} has {a.size} entries; expected {n}")
        status = self._fn(*self._dims, _addr(w), _addr(lz), self._reg, *self._bounds_at, *self._outputs_at, *self._work_at,
                          self.runner)
        if status != 0:
            raise RuntimeError("sqp_prep_dense: the compiled linearisation reported an error")
        return self.outputs


class CompiledPost:
    """`pmpc_post` of `_linearize.c` (compiled with the generated `sqp_ev`), called with ctypes.

    `__call__(w, dw, lam, p)` returns (w_next, lz, stats, stage_costs) in the shapes of the mapped CasADi function
    `sqp_post`, whose numbers it reproduces (the plan to 1e-14 and the report to 1e-12, as the test
    checks: the same generated interval code, the cost summed in another order), except that a NaN in the step stays NaN and reaches the stats (CasADi's
    fmax and fmin put the bound in its place and its mmax drops it); the arrays
    are allocated once and overwritten by each call.
    """

    def __init__(self, library: Path, layout: Layout, lbw: np.ndarray, ubw: np.ndarray, xbar: np.ndarray):
        self._lib = ctypes.CDLL(str(library))
        N, nx, nu = layout.N, layout.nx, layout.m
        self._dims = (N, nx, nu)
        self._n_in = (layout.size, layout.size, N * nx, nx)
        self._bounds = [np.ascontiguousarray(b, dtype=float) for b in (lbw, ubw, xbar)]
        beta = float(layout.beta)
        self._beta = (beta, beta) if np.isfinite(beta) else (1e300, 1.0)  # (cap, scale) of z_excess, as sqp_post
        self._soft = [np.ascontiguousarray(a, dtype=float) for a in (layout.soft_lower, layout.soft_upper, layout.soft_linear,
                                                                     layout.soft_quadratic)] if layout.soft else None
        self._ptrs, self._ints, self._reals = _driver_work(self._lib.pmpc_post_work_size, N, nx)
        self.outputs = [np.zeros((layout.size, 1), order="F"), np.zeros((1, N)), np.zeros((5, 1), order="F"), np.zeros((1, N))]
        fn = self._lib.pmpc_post
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_long] * 3 + [ctypes.c_void_p] * 7 + [ctypes.c_double] * 2 + [ctypes.c_void_p] * 12
        self._fn = fn
        self.runner: int | None = None  # as CompiledLinearization.runner
        # the addresses of the arrays this object owns, taken once (as CompiledLinearization's)
        self._bounds_at = tuple(_addr(b) for b in self._bounds)
        self._soft_at = (None,) * 4 if self._soft is None else tuple(_addr(a) for a in self._soft)
        self._outputs_at = tuple(_addr(o) for o in self.outputs)
        self._work_at = (self._ptrs, _addr(self._ints), _addr(self._reals))

    def __call__(self, w, dw, lam, p) -> list[np.ndarray]:
        inputs = []
        for name, a, n in zip(("w", "dw", "lam", "p"), (w, dw, lam, p), self._n_in):
            a = np.ascontiguousarray(a, dtype=float).reshape(-1)
            if a.size != n:
                raise InvalidArgumentError(f"sqp_post: {name} has {a.size} entries; expected {n}")
            inputs.append(a)
        status = self._fn(*self._dims, *[_addr(a) for a in inputs], *self._bounds_at, *self._beta, *self._soft_at,
                          *self._outputs_at, *self._work_at, self.runner)
        if status != 0:
            raise RuntimeError("sqp_post: the compiled step reported an error")
        return self.outputs


def _addr(a: np.ndarray) -> int:
    """The address of a contiguous array's first entry."""
    return a.ctypes.data


def _driver_work(size_function, *sizes: int) -> tuple:
    """The work arrays of a driver of `_linearize.c`: (pointers, integers, doubles), in the sizes its
    `*_work_size(sizes..., &n_ptr, &n_int, &n_real)` reports."""
    out = [ctypes.c_long() for _ in range(3)]
    size_function(*[ctypes.c_long(v) for v in sizes], *[ctypes.byref(v) for v in out])
    n_ptr, n_int, n_real = (max(int(v.value), 1) for v in out)
    return (ctypes.c_void_p * n_ptr)(), np.zeros(n_int, dtype=np.int64), np.zeros(n_real)
