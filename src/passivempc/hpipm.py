"""The stage QP of P(x, z)'s SQP (eq. 6 linearised) by HPIPM, through CasADi's `conic` interface.

HPIPM (a Riccati-based interior point) is told the OCP structure (N, nx, nu per stage). The
stage QP's dense blocks are placed into the sparsity its interface is built for: the Hessian is
block diagonal (N blocks (nx+nu)^2 and the terminal nx^2; the CCS nonzeros of such a matrix are
the blocks one after another), the equality rows of gap k are [A_k B_k -I].
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import ClassVar, Literal

import casadi as ca
import numpy as np

from ._codegen import CompileOptions
from ._errors import InvalidArgumentError, UnknownOptionError
from ._validation import positive, positive_int
from .qp import QPResult, QPStructure, QPWarmStart, StageQP

__all__ = ["Hpipm", "HpipmInstance"]

# HPIPM options set from typed fields.
_OWN = {"iter_max", "res_g_max", "res_b_max", "res_d_max", "res_m_max", "mode", "mu0"}
_MODES = ("speed_abs", "speed", "balance", "robust")


@dataclass(frozen=True)
class Hpipm:
    """HPIPM's options as the QP solver of the SQP on P(x, z) (eq. (6) linearised): `SQP(qp=Hpipm(...))`.

    The SQP's default QP solver, through CasADi's `conic` interface. HPIPM's `warm_start` is not
    offered: CasADi 3.8.2's interface hands HPIPM only the primal guess (`lam_a0`/`lam_x0` are
    ignored), and with it `warm_start=1` saved no iterations on the arm while `warm_start=2` (duals
    not passed) fails every QP. It takes no soft state bounds (use `StageIPM`) and cannot stop on a
    clock.

    **Parameters**

    - `tol`: HPIPM's residual tolerances, > 0; default 1e-6 (its own default 1e-8 makes real-time
      QPs run to the iteration limit, and at N = 1750 even the robust preset does not reach it); it
      also caps the accuracy of a converged SQP (measured: 1e-7 relative in value on the
      mass-spring-damper, 2e-13 on the arm at N = 1750).
    - `max_iter`: iterations per QP, an integer >= 1; default 100.
    - `mode`: HPIPM's preset for real-time QPs: "speed_abs" (the default), "speed", "balance" or
      "robust"; a QP it fails on is retried once in "robust" mode, and QPs of a converging SQP
      (mode "converged", and the first, cold solve) always use "robust" (measured on the arm at
      N = 1750: "speed_abs" 12 iterations and about 50 ms per real-time QP, "balance" 16 and
      100 ms; but "speed_abs" fails on the cold problem, and its less accurate QP solutions let a
      converged SQP stop 4e-5 (relative) off the optimum).
    - `mu0`: the initial barrier parameter of the real-time QPs, > 0 (None, the default: the
      preset's, 10 for "speed_abs"); the robust retry and the converging QPs keep the robust
      preset's. Measured on the arm (BENCHMARKS.md): 100 cuts the iterations per step by a quarter
      at N = 175 but adds iterations and robust retries at N = 1750, where 10 was the best value
      tried.
    - `options`: further raw HPIPM options by name; not those set by the fields above.

    **Raises**

    - `InvalidArgumentError`: if `mode` is unknown, `tol` or `mu0` is not > 0, or `max_iter` is not
      an integer >= 1; when built, if the problem has soft state bounds.
    - `UnknownOptionError`: if `options` sets an option of the fields above, or CasADi's HPIPM
      interface refuses a name in it (when built).
    """

    tol: float = 1e-6
    max_iter: int = 100
    mode: Literal["speed_abs", "speed", "balance", "robust"] = "speed_abs"
    mu0: float | None = None
    options: Mapping[str, object] = field(default_factory=dict)
    name: str = field(default="hpipm", init=False)
    label: ClassVar[str] = "HPIPM"
    supports_soft_bounds: ClassVar[bool] = False  # CasADi's HPIPM interface takes no soft constraints
    uses_warm_start: bool = field(default=False, init=False)

    def __post_init__(self):
        if self.mode not in _MODES:
            raise InvalidArgumentError(f"Hpipm(mode={self.mode!r}); use 'speed_abs', 'speed', 'balance' or 'robust'")
        positive("tol", self.tol)
        positive_int("max_iter", self.max_iter)
        if self.mu0 is not None:
            positive("mu0", self.mu0)
        clash = sorted(set(self.options) & _OWN)
        if clash:
            raise UnknownOptionError(
                f"Hpipm(options={dict(self.options)!r}) sets {clash}; pass these as Hpipm(tol=..., max_iter=..., mode=..., mu0=...)"
            )
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))

    def build(self, structure: QPStructure, compile: CompileOptions | None = None) -> HpipmInstance:
        """The QP solver for one stage-QP shape (the SQP calls it; `compile` is not used by HPIPM)."""
        if structure.soft:
            raise InvalidArgumentError(
                "soft_state_bounds: SQP(qp=Hpipm(...)) cannot solve QPs with soft bounds (CasADi's HPIPM interface "
                "takes none); use SQP(qp=StageIPM()) (slacks eliminated in its Riccati sweep) or Ipopt()"
            )
        return HpipmInstance(self, structure)


class HpipmInstance:
    """Two CasADi `conic` objects (the real-time preset and the robust one) for one QP shape."""

    compile_report = None
    supports_time_limit = False  # CasADi's HPIPM interface cannot stop on a clock

    def __init__(self, options: Hpipm, structure: QPStructure):
        self.options = options
        self.structure = structure
        self._build_sparsity()
        self._qp = self._make_qp(options.mode, real_time=True)
        same = options.mode == "robust" and options.mu0 is None
        self._qp_robust = self._qp if same else self._make_qp("robust", real_time=False)

    def _build_sparsity(self):
        st = self.structure
        N, nx, m = st.N, st.nx, st.nu
        ns = nx + m
        self._Hsp = ca.diagcat(*([ca.Sparsity.dense(ns, ns)] * N + [ca.Sparsity.dense(nx, nx)]))
        rows, cols, src = [], [], []
        nA, nB = nx * nx, nx * m
        for k in range(N):
            r0, c0 = k * nx, k * ns
            # column-major within a block, as the stage QP stores it
            cc, rr = np.meshgrid(np.arange(nx), np.arange(nx), indexing="ij")
            rows.append(r0 + rr.ravel()); cols.append(c0 + cc.ravel()); src.append(k * nA + np.arange(nA))
            cc, rr = np.meshgrid(np.arange(m), np.arange(nx), indexing="ij")
            rows.append(r0 + rr.ravel()); cols.append(c0 + nx + cc.ravel()); src.append(N * nA + k * nB + np.arange(nB))
            rows.append(r0 + np.arange(nx)); cols.append((k + 1) * ns + np.arange(nx)); src.append(np.full(nx, N * (nA + nB)))
        rows, cols, src = map(np.concatenate, (rows, cols, src))
        order = np.lexsort((rows, cols))  # CCS: by column, then row
        self._Asp = ca.Sparsity.triplet(N * nx, st.nv, rows[order].tolist(), cols[order].tolist())
        self._A_src = src[order]
        self._terminal = N * ns + np.asarray(st.terminal_index, dtype=int)

    def _make_qp(self, mode: str, *, real_time: bool) -> ca.Function:
        st, opts = self.structure, self.options
        N, nx, m = st.N, st.nx, st.nu
        hp = {
            "iter_max": opts.max_iter, "mode": mode, "res_g_max": opts.tol, "res_b_max": opts.tol,
            "res_d_max": opts.tol, "res_m_max": opts.tol, **dict(opts.options),
        }
        if opts.mu0 is not None and real_time:
            hp["mu0"] = float(opts.mu0)
        qp_opts = {
            "N": N, "nx": [nx] * (N + 1), "nu": [m] * N + [0], "ng": [0] * (N + 1), "hpipm": hp,
            "error_on_fail": False, "print_problem": False,
        }
        try:
            return ca.conic(f"sqp_qp_{mode}{'' if real_time else '_fallback'}", "hpipm", {"h": self._Hsp, "a": self._Asp}, qp_opts)
        except RuntimeError as exc:
            reason = str(exc).strip().splitlines()[-1]
            raise UnknownOptionError(
                f"Hpipm(options={dict(opts.options)!r}) was refused by CasADi's HPIPM interface ({reason}); "
                "known names: alpha_min, stat_max, pred_corr, cond_pred_corr, itref_pred_max, itref_corr_max, "
                "reg_prim, lq_fact, lam_min, t_min, warm_start, abs_form, comp_dual_sol_eq, comp_res_exit (not split_step, ric_alg)"
            ) from None

    def prepare(self, qp: StageQP, warm: QPWarmStart | None = None, *, converge: bool,
                time_limit: float | None = None, prepare_limit: float | None = None) -> None:
        """Nothing to do ahead: CasADi's HPIPM interface solves a QP in one call."""
        return None

    def solve(self, qp: StageQP, warm: QPWarmStart | None = None, *, converge: bool, time_limit: float | None = None,
              prepared: None = None) -> QPResult:
        nx = self.structure.nx
        flat = {k: np.asarray(getattr(qp, k), dtype=float).reshape(-1) for k in ("H", "g", "A", "B", "c", "lb", "ub", "d0", "e")}
        lbx, ubx = flat["lb"].copy(), flat["ub"].copy()
        lbx[:nx] = ubx[:nx] = flat["d0"]
        lbx[self._terminal] = ubx[self._terminal] = flat["e"]
        Anz = np.concatenate([flat["A"], flat["B"], [-1.0]])[self._A_src]
        b = ca.DM(-flat["c"])
        args = dict(h=ca.DM(self._Hsp, ca.DM(flat["H"])), g=ca.DM(flat["g"]), a=ca.DM(self._Asp, ca.DM(Anz)), lba=b, uba=b,
                    lbx=ca.DM(lbx), ubx=ca.DM(ubx))
        iters = 0
        chain = (self._qp_robust,) if converge or self._qp_robust is self._qp else (self._qp, self._qp_robust)
        ok = False
        for solver in chain:
            sol = solver(**args)
            st = solver.stats()
            iters += int(st.get("iter_count", 0) or 0)
            if st.get("success", False):
                ok = True
                break
        message = "converged" if ok else str(st.get("return_status", ""))
        lam_x = np.asarray(sol["lam_x"], dtype=float).reshape(-1)
        return QPResult(
            ok=ok, message=message, iterations=iters, step=np.asarray(sol["x"], dtype=float).reshape(-1),
            costates=np.asarray(sol["lam_a"], dtype=float).reshape(-1), initial=lam_x[:nx].copy(),
            terminal=lam_x[self._terminal].copy(), lower=np.maximum(-lam_x, 0.0), upper=np.maximum(lam_x, 0.0),
        )
