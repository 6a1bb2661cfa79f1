"""SQP with a structure-exploiting QP (HPIPM) for the multiple-shooting NLP of P(x, z).

Each iteration linearises the dynamics s_{k+1} = F(s_k, u_k) of every interval and solves the
stage-structured QP in the step dw

    min  1/2 dw'H dw + grad f'dw
    s.t. A_k ds_k + B_k du_k - ds_{k+1} = -(F(s_k, u_k) - s_{k+1})
         lbw - w <= dw <= ubw - w,   ds_0 = p - s_0,   dx_N = x_bar - x_N

with HPIPM (Riccati-based interior point; the OCP structure N, nx, nu is declared). H is a
Gauss-Newton Hessian of the RK4 cost quadrature: sum_i c_i J_i' (d^2 l) J_i over the RK4
evaluation points (a convex stage cost is assumed, as QuadraticCost checks), exact for a
quadratic stage cost up to the dynamics' curvature (the
constraint curvature is dropped, so the fixed point is IPOPT's KKT point and only the rate of
convergence is affected). The bilinear passivity dynamics z' = u'y + gamma u'u (eq. 6) have an
indefinite Hessian [[0, dy/dx'], [dy/dx, 2 gamma I]] that would make the QP non-convex; only its
convex part, the input block lambda_z d^2(dz)/du^2 (about 2 gamma dt lambda_z I, PSD because the
z-multiplier of an upper bound is >= 0), is added, with the previous QP's z-multipliers
(``passivity_curvature``). On the arm it changed neither the optimum nor the iteration count.

The bilinear dynamics also make a single linearisation unreliable for z <= beta: a QP step can
satisfy the linearised bound while the plan's true z overshoots beta (by 94 % of beta from the
interpolated guess on the arm). Every step therefore replaces the plan's z by the z it really
accumulates, z~ = z0 + cumsum dz(x_k, u_k) (z enters neither the cost nor the x-dynamics, so
this is exact and leaves zero z-gaps), and z~ <= beta (1 + z_tol) is required of the returned
plan; where it fails, up to ``max_corrections`` further SQP iterations are taken, and then the
status is FAILED so that the controller's fallback takes over.

Modes: ``"rti"`` (real-time iteration: ``rti_iterations`` QPs per call, linearised at the warm
start; the linearisation is the *preparation*, independent of the measured state, and the QP
with the step the *feedback*, both timed in the result; the first call, with no previous plan,
iterates to convergence) and ``"converged"`` (iterate to tolerance).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

import casadi as ca
import numpy as np

from ._codegen import CompileOptions, CompileReport, NativeFunction, compile_functions
from ._errors import InvalidArgumentError, UnknownOptionError
from ._validation import positive, positive_int
from .ocp import Passivity
from .solvers import SolverResult, SolveStatus
from .stage_ipm import StageIPM, StageIPMSolver
from .transcription import NLP, Layout

__all__ = ["SQP", "SQPInstance"]

SQPMode = Literal["rti", "converged"]

# HPIPM options set from typed fields.
_OWN_HPIPM = {"iter_max", "res_g_max", "res_b_max", "res_d_max", "res_m_max", "mode", "mu0"}


@dataclass(frozen=True)
class SQP:
    """SQP with HPIPM and a Gauss-Newton Hessian; ``mode`` "rti" (real-time iteration) or "converged".

    ``rti_iterations``: QPs per call in rti mode (1: classic real-time iteration; 2 holds the
    closed-loop cost within 0.4 % of IPOPT's on the arm, see BENCHMARKS.md).

    ``tol``: converged mode stops when the step and the constraint residual are below it (the
    step relative to 1 + |w|). ``qp_tol``: HPIPM's tolerances (its default 1e-8 makes real-time
    QPs run to the iteration limit, and at N = 1750 even the robust preset does not reach it);
    it also caps the accuracy of a converged solve (measured: 1e-7 relative in value on the
    mass-spring-damper, 2e-13 on the arm at N = 1750). ``max_corrections``: extra SQP iterations in rti mode when the
    plan violates z <= beta (or the bounds) with the nonlinear dynamics. ``z_tol``: how far above
    beta (relative to beta) the nonlinear z of the plan may go and still count as held.
    ``regularization``: added to H's diagonal (z and unweighted states have no curvature).
    ``compile``: C code generation of the linearisation (None: CasADi's virtual machine).
    ``hpipm_mode``: HPIPM's preset for real-time QPs; a QP it fails on is retried once in
    "robust" mode, and iterations to convergence (mode "converged", and the first, cold solve)
    always use "robust" (measured on the arm at N = 1750: "speed_abs" 12 iterations and about
    50 ms per real-time QP, "balance" 16 and 100 ms; but "speed_abs" fails on the cold problem,
    and its less accurate QP solutions let a converged SQP stop 4e-5 (relative) off the optimum).
    ``qp_mu0``: HPIPM's initial barrier parameter mu0 for the real-time QPs (None: the preset's,
    10 for "speed_abs"); the robust retry and the converged/cold solves keep the robust
    preset's. Measured on the arm (BENCHMARKS.md, "Warm-starting HPIPM"): 100 cuts the HPIPM
    iterations per step by a quarter at N = 175 (same closed-loop cost within 0.004 %), but
    adds iterations and robust retries at N = 1750, where 10 was the best value tried.
    HPIPM's ``warm_start`` is not offered: CasADi 3.8.2's interface hands HPIPM only the primal
    guess ``x0`` (``lam_a0``/``lam_x0`` are ignored), and with it ``warm_start=1`` saved no
    iterations on the arm while ``warm_start=2`` (duals not passed) fails every QP.
    ``hpipm_options``: further raw HPIPM options by name.
    ``qp``: the QP solver; None is HPIPM through CasADi (configured by the fields above),
    ``StageIPM()`` the project's own compiled Riccati interior point (src/passivempc/stage_ipm.py;
    ``qp_tol``/``qp_max_iter`` apply unless it sets its own): the same QPs, with no set-up cost
    (0.4 s instead of 15 s at N = 1750) and a real-time step 7x faster (6.5 ms against 49 ms median on
    the arm at N = 1750, BENCHMARKS.md; its real-time QPs stop at 1e-4). It needs a C compiler.
    """

    mode: SQPMode = "rti"
    max_iter: int = 100
    tol: float = 1e-8
    qp_tol: float = 1e-6
    qp_max_iter: int = 100
    hpipm_mode: Literal["speed_abs", "speed", "balance", "robust"] = "speed_abs"
    qp_mu0: float | None = None
    rti_iterations: int = 1
    max_corrections: int = 2
    z_tol: float = 1e-6
    passivity_curvature: bool = True
    regularization: float = 1e-9
    compile: CompileOptions | None = field(default_factory=CompileOptions)
    hpipm_options: Mapping[str, object] = field(default_factory=dict)
    qp: StageIPM | None = None

    def __post_init__(self):
        if self.qp is not None and not isinstance(self.qp, StageIPM):
            raise InvalidArgumentError(f"SQP(qp={self.qp!r}); use None (HPIPM through CasADi) or StageIPM(...)")
        if self.mode not in ("rti", "converged"):
            raise InvalidArgumentError(f"SQP(mode={self.mode!r}); use 'rti' (one QP per call) or 'converged'")
        if self.hpipm_mode not in ("speed_abs", "speed", "balance", "robust"):
            raise InvalidArgumentError(f"SQP(hpipm_mode={self.hpipm_mode!r}); use 'speed_abs', 'speed', 'balance' or 'robust'")
        positive_int("max_iter", self.max_iter)
        positive_int("qp_max_iter", self.qp_max_iter)
        positive_int("rti_iterations", self.rti_iterations)
        positive_int("max_corrections", self.max_corrections, minimum=0)
        positive("tol", self.tol)
        positive("qp_tol", self.qp_tol)
        positive("z_tol", self.z_tol, strict=False)
        positive("regularization", self.regularization, strict=False)
        if self.qp_mu0 is not None:
            positive("qp_mu0", self.qp_mu0)
        clash = sorted(set(self.hpipm_options) & _OWN_HPIPM)
        if clash:
            raise UnknownOptionError(
                f"hpipm_options={dict(self.hpipm_options)!r} sets {clash}; pass these as SQP(qp_tol=..., qp_max_iter=..., hpipm_mode=..., qp_mu0=...)"
            )
        object.__setattr__(self, "hpipm_options", MappingProxyType(dict(self.hpipm_options)))

    @property
    def name(self) -> str:
        base = "sqp" if self.qp is None else "sqp-ipm"
        if self.mode == "converged":
            return base
        return f"{base}-rti" if self.rti_iterations == 1 else f"{base}-rti{self.rti_iterations}"

    def build(self, nlp: NLP, layout: Layout) -> SQPInstance:
        ocp = layout.ocp
        if ocp.terminal_set is not None:
            raise InvalidArgumentError(
                "SQP handles the terminal equality x(T) = x_bar only, not terminal_set=...; use Ipopt() for a terminal set"
            )
        if not (ocp.passivity is None or isinstance(ocp.passivity, Passivity)):
            raise InvalidArgumentError(
                f"SQP handles the integral passivity constraint (Passivity) only, not {type(ocp.passivity).__name__}; use Ipopt()"
            )
        if len(nlp.lbg) != layout.nx * (layout.N + 1) + layout.n:
            raise InvalidArgumentError(f"SQP expects the multiple-shooting NLP of {layout.N} intervals; got {len(nlp.lbg)} constraints")
        return SQPInstance(self, nlp, layout)


def _stage_functions(layout: Layout) -> tuple[ca.Function, ca.Function]:
    """The linearisation of one interval and its plain evaluation, both as SX functions.

    ``lin(s, u, lz) -> (F, L, A, B, H, g)`` with A = dF/ds, B = dF/du, g = dL/d(s, u) and H the
    Gauss-Newton Hessian of L (plus the passivity curvature lz * d^2 dz/du^2 when lz > 0).
    ``ev(s, u) -> (F, L)`` is layout.step. The RK4 evaluation points are those of the
    transcription (same sub-steps), so F and L agree with it to rounding.
    """
    ocp = layout.ocp
    model = ocp.model
    n, m, nx = layout.n, layout.m, layout.nx
    rate = layout.supply_rate
    substeps = layout.method.substeps
    s = ca.SX.sym("s", nx)
    u = ca.SX.sym("u", m)
    lz = ca.SX.sym("lz")
    xs, us = ca.SX.sym("x", n), ca.SX.sym("u", m)
    xu = ca.vertcat(xs, us)
    lfun = ca.Function("l", [xs, us], [ocp.stage_cost(xs, us)])
    hess_l = ca.Function("hl", [xs, us], [ca.hessian(ocp.stage_cost(xs, us), xu)[0]])
    f, h = model.dynamics, model.output_map

    def aug(sv):
        xv = sv[:n]
        return ca.vertcat(f(xv, u), rate(u, h(xv)))

    hs = layout.dt / substeps
    sk, q, points = s, 0, []
    for _ in range(substeps):
        k1 = aug(sk)
        p2 = sk + hs / 2 * k1
        k2 = aug(p2)
        p3 = sk + hs / 2 * k2
        k3 = aug(p3)
        p4 = sk + hs * k3
        k4 = aug(p4)
        for wgt, pt in ((1, sk), (2, p2), (2, p3), (1, p4)):
            points.append((hs / 6 * wgt, pt))
            q = q + hs / 6 * wgt * lfun(pt[:n], u)
        sk = sk + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    su = ca.vertcat(s, u)
    H = ca.SX.zeros(nx + m, nx + m)
    for wgt, pt in points:
        J = ca.jacobian(ca.vertcat(pt[:n], u), su)
        H = H + wgt * J.T @ hess_l(pt[:n], u) @ J
    dz = sk[n] - s[n]
    Huu = ca.hessian(dz, u)[0]
    H[nx:, nx:] = H[nx:, nx:] + ca.fmax(lz, 0) * Huu
    H = 0.5 * (H + H.T)
    lin = ca.Function(
        "sqp_lin", [s, u, lz],
        [sk, q, ca.jacobian(sk, s), ca.jacobian(sk, u), ca.densify(H), ca.densify(ca.gradient(q, su))],
        ["s", "u", "lz"], ["F", "L", "A", "B", "H", "g"],
    )
    ev = ca.Function("sqp_ev", [s, u], [sk, q], ["s", "u"], ["F", "L"])
    return lin, ev


class SQPInstance:
    """The built solver: two compiled functions around the HPIPM QP, and the warm-start memory.

    ``prep(w, lz) -> (H, A, g, b, lbx, ubx)`` is the linearisation at w (independent of the
    measured state): the QP matrices come out of the compiled code already in the sparsity
    HPIPM's interface is built for, so no matrix crosses into Python. ``post(w, dw, lam, p)``
    takes the step, projects it onto the bounds, replaces z by the nonlinear z~ and measures the
    plan (gaps, bounds, (z~ - beta)/beta, cost, step length).
    """

    def __init__(self, options: SQP, nlp: NLP, layout: Layout):
        self.options = options
        self.nlp = nlp
        self.layout = layout
        N, nx, m, n = layout.N, layout.nx, layout.m, layout.n
        self.N, self.nx, self.m, self.n = N, nx, m, n
        self._lbw, self._ubw = nlp.lbw.copy(), nlp.ubw.copy()
        self.beta = layout.ocp.passivity.beta if isinstance(layout.ocp.passivity, Passivity) else np.inf
        self.xbar = np.asarray(layout.ocp.equilibrium.state, dtype=float)
        self._fix_terminal = N * (nx + m) + np.arange(n)
        self._z_idx = np.arange(N + 1) * (nx + m) + n
        self._build_sparsity()
        prep, post = self._build_functions()
        self.compile_report: CompileReport | None = None
        self._ipm: StageIPMSolver | None = None
        if options.qp is not None:
            # own QP solver: the dense stage blocks go straight from compiled code into it
            dense = self._build_dense_prep()
            compiled = [dense, post]
            if options.compile is not None:
                compiled, self.compile_report = compile_functions(compiled, options.compile, prefix="pmpc_sqp")
            if self.compile_report is not None and self.compile_report.compiled:
                self._dense = NativeFunction(dense, self.compile_report.library)
                self._post_native = NativeFunction(post, self.compile_report.library)
            else:
                self._dense = lambda *a, _f=compiled[0]: [np.asarray(o) for o in _f(*a)]
                self._post_native = lambda *a, _f=compiled[1]: [np.asarray(o) for o in _f(*a)]
            self._post = compiled[1]
            self._ipm = StageIPMSolver(N, nx, m, np.arange(n), options.qp, options.compile)
        else:
            if options.compile is not None:
                (prep, post), self.compile_report = compile_functions([prep, post], options.compile, prefix="pmpc_sqp")
            self._prep, self._post = prep, post
            self._build_qp()
        self._qp_name = "HPIPM" if self._ipm is None else "StageIPM"
        self._last_w: np.ndarray | None = None
        self._last_lz: np.ndarray | None = None
        self._last_lam: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the previous plan and multipliers: the next solve is a first (converging) one."""
        self._last_w = self._last_lz = self._last_lam = None

    @property
    def memory(self) -> tuple:
        """The warm-start memory (previous plan, z-multipliers, bound multipliers), to save and restore."""
        return (self._last_w, self._last_lz, self._last_lam)

    @memory.setter
    def memory(self, value: tuple) -> None:
        self._last_w, self._last_lz, self._last_lam = value

    # ---------------------------------------------------------------- structure
    def _build_sparsity(self):
        N, nx, m = self.N, self.nx, self.m
        ns = nx + m
        size = self.layout.size
        # H: N dense (nx+m) blocks and an (nx) terminal block on the diagonal; the CCS nonzeros of
        # a block-diagonal matrix of dense blocks are the blocks one after another, column-major.
        self._Hsp = ca.diagcat(*([ca.Sparsity.dense(ns, ns)] * N + [ca.Sparsity.dense(nx, nx)]))
        # A: the rows of gap k are [A_k B_k -I] in the columns of (s_k, u_k, s_{k+1}).
        rows, cols, src = [], [], []
        nA, nB = nx * nx, nx * m
        for k in range(N):
            r0, c0 = k * nx, k * ns
            # column-major within a block, as CasADi returns it
            cc, rr = np.meshgrid(np.arange(nx), np.arange(nx), indexing="ij")
            rows.append(r0 + rr.ravel()); cols.append(c0 + cc.ravel()); src.append(k * nA + np.arange(nA))
            cc, rr = np.meshgrid(np.arange(m), np.arange(nx), indexing="ij")
            rows.append(r0 + rr.ravel()); cols.append(c0 + nx + cc.ravel()); src.append(N * nA + k * nB + np.arange(nB))
            rows.append(r0 + np.arange(nx)); cols.append((k + 1) * ns + np.arange(nx)); src.append(np.full(nx, N * (nA + nB)))
        rows, cols, src = map(np.concatenate, (rows, cols, src))
        order = np.lexsort((rows, cols))  # CCS: by column, then row
        self._Asp = ca.Sparsity.triplet(N * nx, size, rows[order].tolist(), cols[order].tolist())
        self._A_src = src[order].tolist()

    def _linearisation(self):
        """Symbols w, lz and the linearisation of all intervals at w: F, L, A, B, the regularised
        Hessian blocks (stacked column-major, terminal block last), G and the next states."""
        N, nx, m = self.N, self.nx, self.m
        ns = nx + m
        lin, ev = _stage_functions(self.layout)
        w = ca.MX.sym("w", self.layout.size)
        lz = ca.MX.sym("lz", 1, N)
        V = ca.reshape(w[: ns * N], ns, N)
        S, U = V[:nx, :], V[nx:, :]
        S_next = ca.horzcat(S[:, 1:], w[ns * N :])
        F, L, A, B, Hs, G = lin.map(N, "serial")(S, U, lz)
        reg = self.options.regularization
        Hnz = ca.vertcat(ca.vec(Hs) + reg * np.tile(np.eye(ns).ravel(), N), reg * np.eye(nx).ravel())
        return w, lz, F, L, A, B, Hnz, G, S_next, ev

    def _build_functions(self) -> tuple[ca.Function, ca.Function]:
        lay = self.layout
        N, nx, m, n = self.N, self.nx, self.m, self.n
        ns = nx + m
        w, lz, F, L, A, B, Hnz, G, S_next, ev = self._linearisation()
        H = ca.MX(self._Hsp, Hnz)
        Asrc = ca.vertcat(ca.vec(A), ca.vec(B), -1)
        Amat = ca.MX(self._Asp, Asrc[self._A_src])
        g = ca.vertcat(ca.vec(G), ca.DM.zeros(nx))
        b = -ca.vec(F - S_next)
        lbx, ubx = ca.DM(self._lbw) - w, ca.DM(self._ubw) - w
        term = self._fix_terminal.tolist()
        lbx[term] = ca.DM(self.xbar) - w[term]
        ubx[term] = ca.DM(self.xbar) - w[term]
        prep = ca.Function("sqp_prep", [w, lz], [H, Amat, g, b, lbx, ubx, ca.sum2(L)], ["w", "lz"], ["h", "a", "g", "b", "lbx", "ubx", "f"])

        dw = ca.MX.sym("dw", lay.size)
        lam = ca.MX.sym("lam", nx * N)
        p = ca.MX.sym("p", nx)
        w1 = ca.fmin(ca.fmax(w + dw, ca.DM(self._lbw)), ca.DM(self._ubw))
        V1 = ca.reshape(w1[: ns * N], ns, N)
        S1, U1 = V1[:nx, :], V1[nx:, :]
        F1, L1 = ev.map(N, "serial")(S1, U1)
        dz = F1[n, :] - S1[n, :]
        z_nl = ca.vertcat(p[n], p[n] + ca.cumsum(dz.T))
        zi = self._z_idx.tolist()
        w2 = ca.MX(w1)
        w2[zi] = z_nl
        Sn1 = ca.horzcat(S1[:, 1:], w1[ns * N :])
        gap = ca.mmax(ca.fabs(F1[:n, :] - Sn1[:n, :]))
        gap = ca.fmax(gap, ca.mmax(ca.fabs(w1[:n] - p[:n])))
        gap = ca.fmax(gap, ca.mmax(ca.fabs(w1[self._fix_terminal.tolist()] - ca.DM(self.xbar))))
        viol = ca.fmax(ca.fmax(ca.DM(self._lbw) - w2, w2 - ca.DM(self._ubw)), 0)
        viol[zi] = 0
        scale = float(self.beta) if np.isfinite(self.beta) else 1.0
        z_excess = (ca.mmax(z_nl[1:]) - float(self.beta if np.isfinite(self.beta) else 1e300)) / scale
        step = ca.mmax(ca.fabs(w2 - w)) / (1 + ca.mmax(ca.fabs(w2)))
        lz_new = ca.reshape(lam, nx, N)[n, :]
        stats = ca.vertcat(gap, ca.mmax(viol), z_excess, ca.sum2(L1), step)
        post = ca.Function("sqp_post", [w, dw, lam, p], [w2, lz_new, stats], ["w", "dw", "lam", "p"], ["w_next", "lz", "stats"])
        return prep, post

    def _build_dense_prep(self) -> ca.Function:
        """The QP data for StageIPM: dense column-major stage blocks, stacked (see _stage_ipm.c)."""
        nx = self.nx
        w, lz, F, L, A, B, H, G, S_next, _ = self._linearisation()
        g = ca.vertcat(ca.vec(G), ca.DM.zeros(nx))
        c = ca.vec(F - S_next)
        lb, ub = ca.DM(self._lbw) - w, ca.DM(self._ubw) - w
        return ca.Function(
            "sqp_prep_dense", [w, lz], [ca.densify(o) for o in (H, g, ca.vec(A), ca.vec(B), c, lb, ub, ca.sum2(L))],
            ["w", "lz"], ["h", "g", "a", "b", "c", "lb", "ub", "f"],
        )

    def _shift_of(self, w0) -> int | None:
        """How many intervals the warm start w0 is shifted from the last plan (None: no last plan)."""
        if self._last_w is None:
            return None
        lay = self.layout
        Sl = self._last_w[: lay.stage * self.N].reshape(self.N, lay.stage)[:, : self.nx]
        return int(np.argmin(np.max(np.abs(Sl - w0[: self.nx]), axis=1)))

    def _ipm_multipliers(self, d: int | None) -> np.ndarray | None:
        """The last QP's bound multipliers, shifted by d intervals like the plan (the tail starts at zero)."""
        if d is None or self._last_lam is None or not self.options.qp.warm_start:
            return None
        ns, N = self.nx + self.m, self.N
        out = np.zeros_like(self._last_lam)
        for half in (0, 1):
            old = self._last_lam[half * self.layout.size : (half + 1) * self.layout.size]
            new = out[half * self.layout.size : (half + 1) * self.layout.size]
            new[: (N - d) * ns] = old[d * ns : N * ns]
            new[N * ns :] = old[N * ns :]
        return out

    def _ipm_step(self, w, p, lz, lam0, *, converge: bool):
        """One QP with StageIPM: (time spent on its data, the StageQPResult)."""
        opts = self.options
        t0 = time.perf_counter()
        H, g, A, B, c, lb, ub, _ = self._dense(w, lz)
        self._qp_data = (H, g, A)  # for the initial-condition multiplier of the result
        t1 = time.perf_counter()
        tol = opts.qp.tol if opts.qp.tol is not None else opts.qp_tol
        if not converge and opts.qp.rti_tol is not None:
            tol = opts.qp.rti_tol
        opt_tol = opts.qp.rti_optimality_tol if not converge else None
        max_iter = opts.qp.max_iter if opts.qp.max_iter is not None else (max(opts.qp_max_iter, 100) if converge else opts.qp_max_iter)
        res = self._ipm.solve(
            H, g, A, B, c, lb, ub, p - w[: self.nx], self.xbar - w[self._fix_terminal],
            multipliers0=lam0, tol=tol, max_iter=max_iter, real_time=not converge, optimality_tol=opt_tol,
        )
        return t1 - t0, res

    def _initial_multiplier(self, res) -> np.ndarray:
        """The multiplier of s_0 = p from the stationarity of the last QP in s_0 (StageIPM eliminates s_0)."""
        H, g, A = self._qp_data
        nx, ns = self.nx, self.nx + self.m
        H0 = np.asarray(H).reshape(-1)[: ns * ns].reshape(ns, ns, order="F")
        A0 = np.asarray(A).reshape(-1)[: nx * nx].reshape(nx, nx, order="F")
        r = np.asarray(g).reshape(-1)[:nx] + H0[:nx] @ res.step[:ns] + A0.T @ res.costates[0]
        return -r

    def _build_qp(self):
        opts = self.options
        self._qp = self._make_qp(opts.hpipm_mode, real_time=True)
        same = opts.hpipm_mode == "robust" and opts.qp_mu0 is None
        self._qp_robust = self._qp if same else self._make_qp("robust", real_time=False)

    def _make_qp(self, mode: str, *, real_time: bool) -> ca.Function:
        N, nx, m, opts = self.N, self.nx, self.m, self.options
        hp = {
            "iter_max": opts.qp_max_iter, "mode": mode, "res_g_max": opts.qp_tol, "res_b_max": opts.qp_tol,
            "res_d_max": opts.qp_tol, "res_m_max": opts.qp_tol, **dict(opts.hpipm_options),
        }
        if opts.qp_mu0 is not None and real_time:
            hp["mu0"] = float(opts.qp_mu0)
        qp_opts = {
            "N": N, "nx": [nx] * (N + 1), "nu": [m] * N + [0], "ng": [0] * (N + 1), "hpipm": hp,
            "error_on_fail": False, "print_problem": False,
        }
        try:
            return ca.conic(f"sqp_qp_{mode}{'' if real_time else '_fallback'}", "hpipm", {"h": self._Hsp, "a": self._Asp}, qp_opts)
        except RuntimeError as exc:
            reason = str(exc).strip().splitlines()[-1]
            raise UnknownOptionError(
                f"SQP(hpipm_options={dict(opts.hpipm_options)!r}) was refused by CasADi's HPIPM interface ({reason}); "
                "known names: alpha_min, stat_max, pred_corr, cond_pred_corr, itref_pred_max, itref_corr_max, "
                "reg_prim, lq_fact, lam_min, t_min, warm_start, abs_form, comp_dual_sol_eq, comp_res_exit (not split_step, ric_alg)"
            ) from None

    # ---------------------------------------------------------------- pieces
    def linearize(self, w, lz=None) -> dict:
        """The QP data at w (CasADi DMs): h, a, g, b, lbx, ubx and the cost f."""
        lz = np.zeros((1, self.N)) if lz is None else lz
        return self._prep(w=w, lz=lz)

    def _qp_solve(self, w, p, data, *, robust: bool = False):
        nx = self.nx
        lbx, ubx = data["lbx"], data["ubx"]
        fix = ca.DM(p - w[:nx])
        lbx[:nx] = fix
        ubx[:nx] = fix
        args = dict(h=data["h"], g=data["g"], a=data["a"], lba=data["b"], uba=data["b"], lbx=lbx, ubx=ubx)
        iters = 0
        chain = (self._qp_robust,) if robust or self._qp_robust is self._qp else (self._qp, self._qp_robust)
        for qp in chain:
            sol = qp(**args)
            st = qp.stats()
            iters += int(st.get("iter_count", 0) or 0)
            if st.get("success", False):
                return sol, True, "0", iters
        return sol, False, str(st.get("return_status", "")), iters

    def _lz(self, d: int | None):
        """The z-multipliers for the passivity curvature: the last QP's, shifted by d intervals like the plan."""
        if not self.options.passivity_curvature or self._last_lz is None or d is None:
            return np.zeros((1, self.N))
        return np.concatenate([self._last_lz[d:], np.zeros(d)])[None, :]

    def measure(self, w, p):
        """(w with z replaced by the nonlinear z~, [max gap, max bound violation, (max z~ - beta)/beta, cost])."""
        dw, lam = np.zeros_like(w), np.zeros(self.nx * self.N)
        if self._ipm is not None:
            # the compiled function called directly: through CasADi's Function call this took 3.6 ms
            # at N = 1750, a quarter of a failed real-time step
            w_next, _, stats = self._post_native(w, dw, lam, p)
            return np.array(w_next, dtype=float).reshape(-1), np.array(stats, dtype=float).reshape(-1)
        out = self._post(w=w, dw=dw, lam=lam, p=p)
        return np.asarray(out["w_next"].full()).reshape(-1), np.asarray(out["stats"].full()).reshape(-1)

    # ---------------------------------------------------------------- solve
    def solve(self, p, w0, *, lam_g0=None, lam_w0=None) -> SolverResult:
        opts = self.options
        p = np.asarray(p, dtype=float).reshape(-1)
        # the warm start is projected onto the bounds (a QP step from outside may not exist)
        w = np.clip(np.asarray(w0, dtype=float).reshape(-1), self._lbw, self._ubw)
        t_start = time.perf_counter()
        shift = self._shift_of(w)
        lz = self._lz(shift)
        lam_b = self._ipm_multipliers(shift) if self._ipm is not None else None
        qp_res = None
        prep = feedback = 0.0
        qp_iters = 0
        first_prep = None
        # A first solve has no previous plan to be near: real-time iteration converges it fully.
        converge = opts.mode == "converged" or self._last_w is None
        max_sqp = opts.max_iter if converge else opts.rti_iterations + opts.max_corrections
        status, message = SolveStatus.MAX_ITERATIONS, "iteration limit reached"
        sol = None
        stats = None
        k = 0
        for k in range(1, max_sqp + 1):
            t0 = time.perf_counter()
            if self._ipm is not None:
                t_data, qp_res = self._ipm_step(w, p, lz, lam_b, converge=converge)
                t1 = t0 + t_data
                ok, qp_msg, it = qp_res.ok, qp_res.message, qp_res.iterations
                lam_b = qp_res.multipliers
            else:
                data = self._prep(w=w, lz=lz)
                t1 = time.perf_counter()
                sol, ok, qp_msg, it = self._qp_solve(w, p, data, robust=converge)
            qp_iters += it
            if not ok:
                feedback += time.perf_counter() - t1
                prep += t1 - t0
                first_prep = t1 - t0 if first_prep is None else first_prep
                status, message = SolveStatus.FAILED, f"QP failed in SQP iteration {k} ({self._qp_name} status {qp_msg})"
                sol = qp_res = None
                break
            if self._ipm is not None:
                w_next, lz, stats = self._post_native(w, qp_res.step, qp_res.costates.reshape(-1), p)
                w, lz, stats = w_next.reshape(-1).copy(), lz.copy(), stats.reshape(-1).copy()
            else:
                out = self._post(w=w, dw=sol["x"], lam=sol["lam_a"], p=p)
                w = np.asarray(out["w_next"].full()).reshape(-1)
                lz = np.asarray(out["lz"].full())
                stats = np.asarray(out["stats"].full()).reshape(-1)
            t2 = time.perf_counter()
            prep += t1 - t0
            feedback += t2 - t1
            first_prep = t1 - t0 if first_prep is None else first_prep
            gap, _, z_excess, _, step = stats
            if not np.all(np.isfinite(stats)):
                status, message = SolveStatus.FAILED, f"SQP iteration {k} produced NaN"
                break
            if not converge:
                if k >= opts.rti_iterations and z_excess <= opts.z_tol:
                    status, message = SolveStatus.SUCCESS, f"real-time iteration ({k} QP{'s' if k > 1 else ''})"
                    break
                message = f"plan violates z <= beta by {z_excess:.3g} beta with the nonlinear z-dynamics after {k} QPs"
                status = SolveStatus.FAILED
            elif step <= opts.tol and gap <= opts.tol and z_excess <= opts.z_tol:
                status, message = SolveStatus.SUCCESS, f"converged in {k} SQP iterations"
                break
        if stats is None:  # no QP step was taken: report on the (projected) warm start
            w, stats = self.measure(w, p)
            w = w.copy()
        gap, bound, z_excess, cost, _ = stats
        elapsed = time.perf_counter() - t_start
        if status.ok:
            self._last_w = w.copy()
            self._last_lz = np.asarray(lz).reshape(-1).copy()
            self._last_lam = None if qp_res is None else qp_res.multipliers.copy()
        message += f"; {qp_iters} {self._qp_name} iterations, max gap {gap:.2g}, max (z~ - beta)/beta {z_excess:.3g}"
        lam_g = lam_w = None
        if qp_res is not None:
            nv = self.layout.size
            lam_w = qp_res.multipliers[nv:] - qp_res.multipliers[:nv]
            lam_w[: self.nx] = 0.0
            lam_w[self._fix_terminal] = 0.0
            lam_g = np.concatenate([self._initial_multiplier(qp_res), qp_res.costates.reshape(-1), qp_res.terminal])
        elif sol is not None:
            # NLP multipliers in the order of nlp.g: initial condition, gaps, terminal (the QP's
            # bound multipliers of s_0 and x_N stand in for the first and last).
            lam_x = np.asarray(sol["lam_x"].full()).reshape(-1)
            lam_g = np.concatenate([lam_x[: self.nx], np.asarray(sol["lam_a"].full()).reshape(-1), lam_x[self._fix_terminal]])
            lam_w = lam_x.copy()
            lam_w[: self.nx] = 0.0
            lam_w[self._fix_terminal] = 0.0
        return SolverResult(
            w=w, cost=float(cost), status=status, iterations=k, solve_time=elapsed, message=message,
            lam_g=lam_g, lam_w=lam_w, preparation_time=first_prep if not converge else prep,
            feedback_time=(elapsed - first_prep) if not converge and first_prep is not None else feedback,
            qp_iterations=qp_iters,
        )
