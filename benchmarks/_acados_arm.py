"""The acados side of ``benchmarks/acados_side_by_side.py``: runs in acados's own virtual environment.

Not importable next to passivempc: the acados wheel (``comma-deps-acados``) vendors its own CasADi,
so this file imports nothing of passivempc and is started as a subprocess by the benchmark with the
acados environment's python. It speaks JSON lines: one request per line on stdin, one answer per
line on the original stdout (which is kept for the protocol; everything acados, make and the C
compiler print goes to stderr). Requests: ``check`` (the model at given points), ``build`` (generate
and compile the solver), ``first`` (the cold first solve), ``step`` (the feedback phase of one
real-time step), ``prepare`` (shift the plan, then the preparation phase), ``quit``.

The OCP is the one of passivempc's ``paper_problem`` transcribed by ``MultipleShooting(substeps=1)``:
the augmented state s = [x; z] with z' = u'y + gamma u'u (y = theta', u_bar = y_bar = 0), RK4 with one
step per interval (acados ERK, 4 stages, 1 step), the stage cost integrated by the same RK4 points
with Simpson weights (written as a nonlinear least-squares residual, so acados's Gauss-Newton Hessian
is passivempc's), x in X and z <= beta at nodes 1..N, u in U, x_N = x_bar exactly.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time

# the protocol channel: the original stdout; fd 1 then points at stderr, so that acados's prints,
# make and the compiler cannot corrupt it
_PROTO = os.fdopen(os.dup(1), "w", buffering=1)
os.dup2(2, 1)
sys.stdout = sys.stderr

import numpy as np  # noqa: E402

import casadi as ca  # noqa: E402  (acados's vendored CasADi)

# ---------------------------------------------------------------------------------------------------
# The arm of src/passivempc/models/robot.py (eq. 18 of the paper), rewritten for acados's CasADi.
# KEEP IN SYNC with robot_matrices/_rhs there, and NOMINAL_PARAMS/PAPER_SETTINGS: the benchmark checks
# f(x, u), the RK4 step and the RK4 cost quadrature against passivempc's at random points to 1e-10
# before it times anything, and refuses to run if they differ.
# ---------------------------------------------------------------------------------------------------


def robot_rhs(x, u, p):
    """x' = f(x, u) for x = [theta1, theta2, dtheta1, dtheta2, q1, q2, dq1, dq2], u the motor torques."""
    theta, dtheta, q, dq = x[0:2], x[2:4], x[4:6], x[6:8]
    a1 = p["I1"] + p["m1"] * p["lc1"] ** 2 + p["Ie"] + p["me"] * p["lce"] ** 2 + p["me"] * p["l1"] ** 2
    a2 = p["Ie"] + p["me"] * p["lce"] ** 2
    a3 = p["me"] * p["l1"] * p["lce"] * math.cos(p["de"])
    a4 = p["me"] * p["l1"] * p["lce"] * math.sin(p["de"])
    c2, s2 = ca.cos(q[1]), ca.sin(q[1])
    m11 = a1 + 2 * a3 * c2 + 2 * a4 * s2
    m12 = a2 + a3 * c2 + a4 * s2
    m22 = a2
    hq = a3 * s2 - a4 * c2
    # C(q, dq) dq and F(dq)
    c1 = -hq * dq[1] * dq[0] - hq * (dq[0] + dq[1]) * dq[1]
    cc2 = hq * dq[0] * dq[0]
    spring1 = p["k1"] * (theta[0] - q[0])
    spring2 = p["k2"] * (theta[1] - q[1])
    r1 = spring1 - c1 - p["b1"] * dq[0]
    r2 = spring2 - cc2 - p["b2"] * dq[1]
    det = m11 * m22 - m12 * m12  # M(q) \ r by Cramer's rule (M is 2 x 2, symmetric positive definite)
    ddq1 = (m22 * r1 - m12 * r2) / det
    ddq2 = (m11 * r2 - m12 * r1) / det
    ddtheta1 = (u[0] - spring1) / p["J1"]
    ddtheta2 = (u[1] - spring2) / p["J2"]
    return ca.vertcat(dtheta[0], dtheta[1], ddtheta1, ddtheta2, dq[0], dq[1], ddq1, ddq2)


def augmented_rhs(s, u, p, gamma):
    """[x'; z'] with z' = u'y + gamma u'u, y = theta' (the paper's supply, u_bar = y_bar = 0)."""
    x = s[0:8]
    y = x[2:4]
    return ca.vertcat(robot_rhs(x, u, p), ca.dot(u, y) + gamma * ca.dot(u, u))


def rk4_points(s, u, p, gamma, h):
    """One classic RK4 step (passivempc's rk4_substeps with one substep): the end state and the four
    evaluation points s, s + h/2 k1, s + h/2 k2, s + h k3."""
    k1 = augmented_rhs(s, u, p, gamma)
    p2 = s + h / 2 * k1
    k2 = augmented_rhs(p2, u, p, gamma)
    p3 = s + h / 2 * k2
    k3 = augmented_rhs(p3, u, p, gamma)
    p4 = s + h * k3
    k4 = augmented_rhs(p4, u, p, gamma)
    return s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), (s, p2, p3, p4)


def cost_residual(s, u, p, gamma, h, settings, xbar):
    """The least-squares residual r and weight W with 0.5 h r'W r = L_k = h/6 sum_i c_i l(p_i, u),
    l = (x - x_bar)'Q(x - x_bar) + u'R u, c = (1, 2, 2, 1): passivempc's RK4 cost quadrature. Only the
    four angles carry weight (Q = diag(w, w, 0, 0, w, w, 0, 0))."""
    _, points = rk4_points(s, u, p, gamma, h)
    idx = [0, 1, 4, 5]
    w = settings["angle_weight"]
    parts, weights = [], []
    for c, pt in zip((1, 2, 2, 1), points):
        parts.append(ca.vertcat(*[pt[i] - xbar[i] for i in idx]))
        weights += [2 * c / 6 * w] * len(idx)
    parts.append(u)
    weights += [2 * settings["input_weight"]] * 2  # u is constant on the interval: sum c_i / 6 = 1
    return ca.vertcat(*parts), np.diag(weights)


def _functions(problem):
    p, gamma, h = problem["params"], problem["gamma"], problem["horizon"] / problem["intervals"]
    xbar = np.asarray(problem["xbar"], dtype=float)
    s = ca.SX.sym("s", 9)
    u = ca.SX.sym("u", 2)
    x = ca.SX.sym("x", 8)
    f = ca.Function("f", [x, u], [robot_rhs(x, u, p)])
    s_next, _ = rk4_points(s, u, p, gamma, h)
    r, W = cost_residual(s, u, p, gamma, h, problem["settings"], xbar)
    L = 0.5 * h * ca.mtimes([r.T, ca.DM(W), r])
    step = ca.Function("step", [s, u], [s_next, L])
    return f, step


# ---------------------------------------------------------------------------------------------------


def check(req):
    """f(x, u), the RK4 step and the interval cost L_k at the given points (model parameters of ``problem``)."""
    f, step = _functions(req["problem"])
    out = []
    for pt in req["points"]:
        x, u, z = np.array(pt["x"]), np.array(pt["u"]), float(pt["z"])
        s_next, L = step(np.append(x, z), u)
        out.append({"f": np.asarray(f(x, u)).ravel().tolist(), "s_next": np.asarray(s_next).ravel().tolist(), "L": float(L)})
    return {"values": out}


def _preload_libraries(lib_dir):
    """The wheel's libacados.so names libqpOASES_e.so.3.1, libhpipm.so and libblasfeo.so without an
    rpath, so the dynamic loader does not find them next to it; loaded first (RTLD_GLOBAL) by their
    full paths, they satisfy those names for libacados and the generated solver."""
    import ctypes

    for name in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1"):
        path = os.path.join(lib_dir, name)
        if os.path.exists(path):
            ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)


def _blasfeo_target(lib_dir):
    try:
        import ctypes

        lib = ctypes.CDLL(os.path.join(lib_dir, "libblasfeo.so"))
        buf = ctypes.create_string_buffer(256)
        lib.blasfeo_processor_library_string(buf)
        return buf.value.decode().strip()
    except Exception as exc:  # an older BLASFEO without it
        return f"unknown ({exc})"


class ArmSolver:
    """acados SQP_RTI for the arm's P(x, z), driven one real-time step at a time."""

    def __init__(self, req):
        import acados
        os.environ.setdefault("ACADOS_SOURCE_DIR", acados.DIR)
        os.environ.setdefault("TERA_PATH", acados.TERA_PATH)  # the wheel bundles t_renderer
        # the template's json layouts sit next to the package, not under ACADOS_SOURCE_DIR/interfaces
        os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", acados.TEMPLATE_DIR)
        from acados.acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver

        _preload_libraries(acados.LIB_DIR)

        pr = req["problem"]
        opt = req["options"]
        self.N = N = int(pr["intervals"])
        self.d = int(pr["steps_per_sample"])
        T = float(pr["horizon"])
        h = T / N
        p, gamma, settings = pr["params"], float(pr["gamma"]), pr["settings"]
        self.xbar = xbar = np.asarray(pr["xbar"], dtype=float)
        self.beta = beta = float(pr["beta"])
        self.gamma = gamma
        self.h = h

        model = AcadosModel()
        model.name = f"pmpc_arm_{N}"
        s = ca.SX.sym("s", 9)
        u = ca.SX.sym("u", 2)
        sdot = ca.SX.sym("sdot", 9)
        model.x, model.u, model.xdot = s, u, sdot
        model.f_expl_expr = augmented_rhs(s, u, p, gamma)
        model.f_impl_expr = sdot - model.f_expl_expr
        r, W = cost_residual(s, u, p, gamma, h, settings, xbar)
        model.cost_y_expr = r

        ocp = AcadosOcp()
        ocp.model = model
        ocp.dims.N = N
        ocp.cost.cost_type = "NONLINEAR_LS"
        ocp.cost.W = W
        ocp.cost.yref = np.zeros(r.shape[0])
        # no terminal cost: x_N = x_bar is a constraint
        ocp.cost.cost_type_e = "LINEAR_LS"
        ocp.cost.Vx_e = np.zeros((0, 9))
        ocp.cost.W_e = np.zeros((0, 0))
        ocp.cost.yref_e = np.zeros(0)

        angle, rate, torque = settings["angle_bound"], settings["rate_bound"], settings["torque_bound"]
        self.xub = xub = np.array([angle, angle, rate, rate, angle, angle, rate, rate])
        self.torque = torque
        # z has no lower bound; acados has no infinite bounds here (ACADOS_INFTY = 1e9), so a finite one
        self.zlow = zlow = float(opt.get("z_lower", -1e9))
        ocp.constraints.idxbu = np.arange(2)
        ocp.constraints.lbu = -torque * np.ones(2)
        ocp.constraints.ubu = torque * np.ones(2)
        ocp.constraints.idxbx = np.arange(9)
        ocp.constraints.lbx = np.append(-xub, zlow)
        ocp.constraints.ubx = np.append(xub, beta)
        ocp.constraints.idxbx_e = np.arange(9)
        ocp.constraints.lbx_e = np.append(xbar, zlow)
        ocp.constraints.ubx_e = np.append(xbar, beta)
        ocp.constraints.x0 = np.zeros(9)  # node 0: s_0 = (x, z), set at every step

        so = ocp.solver_options
        so.tf = T
        so.nlp_solver_type = "SQP_RTI"
        so.hessian_approx = "GAUSS_NEWTON"
        so.integrator_type = "ERK"
        so.sim_method_num_stages = 4
        so.sim_method_num_steps = 1
        so.qp_solver = opt["qp_solver"]
        if opt.get("cond_N"):
            so.qp_solver_cond_N = int(opt["cond_N"])
        so.hpipm_mode = opt["hpipm_mode"]
        so.qp_solver_iter_max = int(opt["qp_iter_max"])
        so.qp_solver_warm_start = int(opt["qp_warm_start"])
        if opt.get("qp_tol") is not None:
            so.qp_solver_tol_stat = so.qp_solver_tol_eq = so.qp_solver_tol_ineq = so.qp_solver_tol_comp = float(opt["qp_tol"])
        so.print_level = 0
        so.ext_fun_compile_flags = opt["compile_flags"]
        build_dir = opt["build_dir"]
        os.makedirs(build_dir, exist_ok=True)
        ocp.code_export_directory = os.path.join(build_dir, "c_generated_code")
        self.options = {
            "nlp_solver_type": so.nlp_solver_type, "hessian_approx": so.hessian_approx, "integrator_type": so.integrator_type,
            "sim_method_num_stages": so.sim_method_num_stages, "sim_method_num_steps": so.sim_method_num_steps,
            "qp_solver": so.qp_solver, "qp_solver_cond_N": so.qp_solver_cond_N, "hpipm_mode": so.hpipm_mode,
            "qp_solver_iter_max": so.qp_solver_iter_max, "qp_solver_warm_start": so.qp_solver_warm_start,
            "qp_tol": opt.get("qp_tol"), "ext_fun_compile_flags": so.ext_fun_compile_flags, "cost_type": "NONLINEAR_LS",
            "z_lower_bound": zlow, "code_export_directory": ocp.code_export_directory,
        }
        t0 = time.perf_counter()
        cwd = os.getcwd()
        os.chdir(build_dir)
        try:
            self.solver = AcadosOcpSolver(ocp, json_file=os.path.join(build_dir, f"{model.name}.json"), verbose=False)
        finally:
            os.chdir(cwd)
        self.build_time = time.perf_counter() - t0
        self.lib_dir = acados.LIB_DIR
        self.good_u = None  # the inputs of the last successful plan, (N, 2)
        self.offset = 0  # intervals of that plan already applied

    # -- iterate access
    def _get_iterate(self):
        S = np.array([self.solver.get(k, "x") for k in range(self.N + 1)])
        U = np.array([self.solver.get(k, "u") for k in range(self.N)])
        return S, U

    def _set_iterate(self, S, U):
        for k in range(self.N + 1):
            self.solver.set(k, "x", S[k])
        for k in range(self.N):
            self.solver.set(k, "u", U[k])

    def _set_x0(self, x, z):
        s0 = np.append(np.asarray(x, dtype=float), float(z))
        self.solver.set(0, "lbx", s0)
        self.solver.set(0, "ubx", s0)

    def _shifted(self, S, U, d):
        """passivempc's Layout.shift: drop d intervals, append u = u_bar = 0 from x_bar (an equilibrium,
        so the tail stays at x_bar and z constant)."""
        S_new, U_new = np.empty_like(S), np.empty_like(U)
        keep = self.N - d
        S_new[: keep + 1], U_new[:keep] = S[d:], U[d:]
        S_new[keep + 1 :] = S_new[keep]
        S_new[keep + 1 :, :8] = self.xbar
        U_new[keep:] = 0.0
        return S_new, U_new

    def _violation(self, S, U):
        """The plan's worst bound violation: x in X and z <= beta at nodes 1..N, u in U."""
        vx = np.max(np.abs(S[1:, :8]) - self.xub)
        vz = np.max(S[1:, 8]) - self.beta
        vu = np.max(np.abs(U)) - self.torque
        return float(max(0.0, vx, vz, vu))

    def _stats(self):
        st = {k: float(np.asarray(self.solver.get_stats(k)).ravel()[0]) for k in ("time_tot", "time_lin", "time_sim", "time_qp", "time_qp_solver_call", "time_reg")}
        try:
            qp = np.atleast_1d(self.solver.get_stats("qp_iter"))
            st["qp_iter"] = int(qp[-1]) if qp.size else 0
        except Exception:  # noqa: BLE001
            st["qp_iter"] = None
        return st

    def first(self, req):
        """The cold first solve: passivempc's initial guess (x linear from x0 to x_bar, z = z0, u = 0),
        real-time iterations repeated until the step and the residuals are below ``tol``."""
        x0, z0 = np.asarray(req["x"], dtype=float), float(req["z"])
        a = np.linspace(0.0, 1.0, self.N + 1)[:, None]
        S = np.hstack([(1 - a) * x0 + a * self.xbar, np.full((self.N + 1, 1), z0)])
        U = np.zeros((self.N, 2))
        self.solver.reset()
        self._set_iterate(S, U)
        self._set_x0(x0, z0)
        self.solver.options_set("rti_phase", 0)
        t0 = time.perf_counter()
        its, status, res = 0, None, None
        prev = np.concatenate([S.ravel(), U.ravel()])
        tol = float(req.get("tol", 1e-8))
        for its in range(1, int(req.get("max_iter", 200)) + 1):
            status = self.solver.solve()
            if status not in (0, 2):
                break
            S, U = self._get_iterate()
            cur = np.concatenate([S.ravel(), U.ravel()])
            step = float(np.max(np.abs(cur - prev)) / (1 + np.max(np.abs(cur))))
            prev = cur
            res = np.asarray(self.solver.get_residuals(recompute=True)).ravel().tolist()
            if step <= tol and res[1] <= 1e-6:
                break
        elapsed = time.perf_counter() - t0
        S, U = self._get_iterate()
        ok = status in (0, 2) and np.all(np.isfinite(U))
        if ok:
            self.good_u, self.offset = U.copy(), 0
        self.S, self.U = S, U
        self.prepared = False
        return {"ok": bool(ok), "status": int(status), "iterations": its, "solve_time": elapsed, "residuals": res,
                "inputs": U[: self.d].tolist(), "z_plan_max": float(S[:, 8].max()), "value": float(self.solver.get_cost()),
                "max_bound_violation": self._violation(S, U)}

    def prepare(self, req):
        """Shift the plan by d intervals (not timed: passivempc's shift is outside its solve time too),
        then the preparation phase (linearisation at the shifted plan), timed."""
        S, U = self._shifted(self.S, self.U, self.d)
        t0 = time.perf_counter()
        self._set_iterate(S, U)
        t_set = time.perf_counter() - t0
        self.solver.options_set("rti_phase", 1)
        t0 = time.perf_counter()
        status = self.solver.solve()
        t_prep = time.perf_counter() - t0
        self.prep_stats = self._stats()
        self.prep_time = t_prep
        self.prepared = status == 0
        self.S_guess, self.U_guess = S, U
        return {"status": int(status), "preparation_time": t_prep, "shift_set_time": t_set}

    def step(self, req):
        """The feedback phase: set s_0 = (x, z), solve the prepared QP. On failure the next d inputs
        of the last successful plan (as passivempc's controller does) and the shifted guess is kept."""
        x, z = np.asarray(req["x"], dtype=float), float(req["z"])
        t0 = time.perf_counter()
        self._set_x0(x, z)
        self.solver.options_set("rti_phase", 2)
        status = self.solver.solve()
        t_fb = time.perf_counter() - t0
        fb_stats = self._stats()
        t0 = time.perf_counter()
        S, U = self._get_iterate()
        t_get = time.perf_counter() - t0
        ok = status == 0 and np.all(np.isfinite(U)) and np.all(np.isfinite(S))
        fallback = False
        if ok:
            self.good_u, self.offset = U.copy(), 0
            self.S, self.U = S, U
            inputs = U[: self.d]
        else:
            fallback = True
            self.offset += self.d
            self.S, self.U = self.S_guess, self.U_guess  # shifted again by the next prepare
            if self.offset + self.d <= self.N:
                inputs = self.good_u[self.offset : self.offset + self.d]
            else:
                inputs = np.zeros((self.d, 2))
        prep = self.prep_stats
        # each phase reports its own part: the linearisation in the preparation, the QP in the feedback
        return {
            "ok": bool(ok), "status": int(status), "fallback": fallback, "inputs": np.asarray(inputs).tolist(),
            "solve_time": self.prep_time + t_fb, "preparation_time": self.prep_time, "feedback_time": t_fb,
            "acados_time_tot": prep["time_tot"] + fb_stats["time_tot"],
            "acados_time_prep": prep["time_tot"], "acados_time_feedback": fb_stats["time_tot"],
            "acados_time_lin": prep["time_lin"], "acados_time_sim": prep["time_sim"],
            "acados_time_qp": fb_stats["time_qp"], "acados_time_qp_solver_call": fb_stats["time_qp_solver_call"],
            "qp_iter": fb_stats["qp_iter"], "get_time": t_get,
            "plan_max_bound_violation": self._violation(S, U) if ok else None,
            "z_plan_max": float(np.max(S[:, 8])) if ok else None,
            "terminal_error": float(np.max(np.abs(S[-1, :8] - self.xbar))) if ok else None,
        }


def versions():
    out = {"python": sys.version.split()[0], "casadi": ca.__version__, "numpy": np.__version__}
    try:
        from importlib.metadata import version

        out["comma-deps-acados"] = version("comma-deps-acados")
    except Exception:  # noqa: BLE001
        pass
    try:
        import acados

        out["blasfeo_target"] = _blasfeo_target(acados.LIB_DIR)
    except Exception as exc:  # noqa: BLE001
        out["acados_import_error"] = f"{type(exc).__name__}: {exc}"
    return out


def main():
    solver = None
    for line in sys.stdin:
        if not line.strip():
            continue
        req = json.loads(line)
        cmd = req.get("cmd")
        try:
            if cmd == "hello":
                ans = {"versions": versions()}
            elif cmd == "check":
                ans = check(req)
            elif cmd == "build":
                solver = ArmSolver(req)
                ans = {"build_time": solver.build_time, "options": solver.options, "versions": versions()}
            elif cmd == "first":
                ans = solver.first(req)
            elif cmd == "prepare":
                ans = solver.prepare(req)
            elif cmd == "step":
                ans = solver.step(req)
            elif cmd == "quit":
                _PROTO.write(json.dumps({"ok": True}) + "\n")
                break
            else:
                ans = {"error": f"unknown command {cmd!r}"}
        except Exception as exc:  # noqa: BLE001  (reported to the benchmark, which prints it)
            import traceback

            traceback.print_exc()
            ans = {"error": f"{type(exc).__name__}: {exc}"}
        _PROTO.write(json.dumps(ans) + "\n")


if __name__ == "__main__":
    main()
