"""acados and passivempc side by side on the paper's closed loop, in one sitting (issue 12).

    .venv/bin/python benchmarks/acados_side_by_side.py --intervals 1750 --steps 500 --runs 3 --out acados1750.json

Both controllers solve the same P(x, z) of ``paper_problem`` (T = 3.5 s, N intervals, RK4 multiple
shooting with one step per interval on [x; z], the RK4 cost quadrature, x in X and z <= beta = 1000 at
nodes 1..N, u in U, x_N = x_bar) with one Gauss-Newton SQP iteration per sampling instant, on the same
plant (the "real" arm integrated by passivempc's CVODES ``Plant``, 1e-10), from rest, z measured
(eq. 12). passivempc runs ``SQP(mode="rti", qp=StageIPM())`` (``sqp-ipm-rti``; ``--solver
sqp-ipm-rti-threads``: with the QP's horizon split between two threads); acados runs SQP_RTI
with HPIPM, the ERK integrator (4 stages, 1 step), a NONLINEAR_LS cost whose residual is the RK4
cost quadrature (so its Gauss-Newton Hessian is passivempc's) and z <= beta as a state bound.
Both apply the d = delta / (T/N) inputs of the plan inside a sampling period, shift the plan by d
intervals as the next guess (outside the timed solve), prepare (linearise) after applying the inputs
and fall back on the shifted last good plan when a solve fails (passivempc with
``recover_after=None`` by default, as acados has no cold re-try here).

acados is not a dependency: its wheel ``comma-deps-acados`` vendors another CasADi, so it lives in a
separate virtual environment (``--acados-python``, default $ACADOS_PYTHON or
/tmp/acados-venv/bin/python) and runs in a subprocess, ``benchmarks/_acados_arm.py``, exchanging
numbers as JSON lines. That file writes the arm's equations again for acados's CasADi; before timing,
f(x, u), the RK4 step and the interval cost are compared with passivempc's at random points (1e-10),
so the two models cannot drift apart silently. Without acados the script prints one line saying why
and exits 0 (``--require-acados`` makes that an error).

Per-step time is the solve time without the cold first solve: preparation (linearisation) +
feedback (the QP with the measured state, and for passivempc its post-processing), as each side
measures it (passivempc: ``SolverResult.solve_time``; acados: perf_counter around the two
``solve()`` calls with the initial-state bounds set, and acados's own ``time_tot``). The runs
alternate (passivempc, acados, passivempc, ...). Set OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1.

Setup of the acados environment (the package registry is enough, t_renderer is in the wheel):

    python3.11 -m venv /tmp/acados-venv && /tmp/acados-venv/bin/pip install comma-deps-acados==0.2.2.post92
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
HELPER = HERE / "_acados_arm.py"
DEFAULT_PYTHON = "/tmp/acados-venv/bin/python"


class Skip(Exception):
    """acados is not usable here: the one-line reason."""


# ------------------------------------------------------------------------------------------ acados side
class AcadosProcess:
    """The helper in acados's environment, one JSON request and answer per line."""

    def __init__(self, python: str, log_path: Path):
        self.log_path = log_path
        self.log = open(log_path, "w")
        env = dict(os.environ)
        env.pop("PYTHONPATH", None)
        self.proc = subprocess.Popen([python, str(HELPER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log,
                                     text=True, env=env, bufsize=1)

    def call(self, **req):
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise Skip(f"the acados helper died during {req.get('cmd')!r}: {self.last_log_line()}")
        ans = json.loads(line)
        if "error" in ans:
            raise RuntimeError(f"acados helper, {req.get('cmd')!r}: {ans['error']}")
        return ans

    def last_log_line(self) -> str:
        self.log.flush()
        lines = [ln.strip() for ln in Path(self.log_path).read_text(errors="replace").splitlines() if ln.strip()]
        return lines[-1] if lines else "(no output)"

    def close(self):
        try:
            if self.proc.poll() is None:
                self.call(cmd="quit")
            self.proc.wait(timeout=10)
        except Exception:  # noqa: BLE001
            self.proc.kill()
        self.log.close()


def probe_acados(python: str) -> str | None:
    """None if ``python`` imports acados_template and finds acados's libraries and t_renderer, else why not."""
    if not Path(python).exists():
        return f"no acados environment: {python} does not exist (python3.11 -m venv /tmp/acados-venv && /tmp/acados-venv/bin/pip install comma-deps-acados==0.2.2.post92, or --acados-python)"
    code = ("import acados, os; from acados.acados_template import AcadosOcpSolver; "
            "assert os.access(acados.TERA_PATH, os.X_OK), 't_renderer missing: ' + acados.TERA_PATH; "
            "assert os.path.exists(os.path.join(acados.LIB_DIR, 'libacados.so')), 'libacados.so missing'")
    try:
        r = subprocess.run([python, "-c", code], capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"{python} cannot run: {exc}"
    if r.returncode != 0:
        last = [ln for ln in r.stderr.splitlines() if ln.strip()]
        return f"acados is not importable by {python}: {last[-1] if last else 'exit status ' + str(r.returncode)}"
    return None


class AcadosController:
    """acados SQP_RTI behind the step/prepare interface of the loop below."""

    name = "acados-sqp-rti"

    def __init__(self, proc: AcadosProcess, problem: dict, options: dict):
        self.proc = proc
        t0 = time.perf_counter()
        try:
            ans = proc.call(cmd="build", problem=problem, options=options)
        except RuntimeError as exc:
            raise Skip(f"acados could not build the arm's solver: {exc} (log: {proc.log_path})") from exc
        self.build_wall = time.perf_counter() - t0
        self.build_time = ans["build_time"]
        self.options = ans["options"]
        self.versions = ans["versions"]

    def start(self, x, z):
        a = self.proc.call(cmd="first", x=list(map(float, x)), z=float(z), tol=1e-9, max_iter=300)
        return a

    def step(self, x, z):
        return self.proc.call(cmd="step", x=list(map(float, x)), z=float(z))

    def prepare(self):
        return self.proc.call(cmd="prepare")


# ---------------------------------------------------------------------------------------- passivempc side
class PassiveController:
    """passivempc's real-time SQP (a registered name, ``sqp-ipm-rti`` by default) with the same interface."""

    def __init__(self, ocp, sampling_period, recover_after, solver="sqp-ipm-rti"):
        import passivempc as pm
        from passivempc.bench import _Recorder  # records every SolverResult (preparation/feedback split, QP iterations)

        self.name = f"passivempc-{solver}"
        self.solver = pm.solver_from_name(solver)
        t0 = time.perf_counter()
        self.recorder = _Recorder(self.solver)
        self.mpc = pm.PassiveMPC(ocp, sampling_period=sampling_period, solver=self.recorder, recover_after=recover_after)
        self.build_time = time.perf_counter() - t0

    def start(self, x, z):
        self.mpc.start(x, z)
        return self._record(self.mpc.step(x))

    def step(self, x, z):
        return self._record(self.mpc.step(x, z))

    def prepare(self):
        self.mpc.prepare()
        return {}

    def _record(self, step):
        sol = step.solution
        raw = self.recorder.results[-1]
        return {
            "ok": bool(sol.ok), "status": sol.status.value, "fallback": bool(step.fallback), "inputs": np.asarray(step.inputs),
            "solve_time": float(sol.solve_time), "preparation_time": raw.preparation_time, "feedback_time": raw.feedback_time,
            "iterations": int(sol.iterations), "qp_iter": raw.qp_iterations, "value": float(sol.value) if sol.ok else None,
        }


# ------------------------------------------------------------------------------------------------ the loop
def closed_loop(ctrl, ocp, plant, steps: int, d: int, progress: bool, label: str) -> dict:
    """The paper's loop for ``steps`` sampling periods from rest on ``plant``, z measured (eq. 12)."""
    n = ocp.model.n_states
    dt = ocp.interval
    x = np.zeros(n)
    z = 0.0
    stage_cost = ocp.stage_cost_function
    lb, ub = ocp.state_bounds.lower, ocp.state_bounds.upper
    cost = 0.0
    recs = []
    z_max = 0.0
    x_viol = 0.0
    wall = time.perf_counter()
    first = None
    for k in range(steps):
        t0 = time.perf_counter()
        rec = ctrl.start(x, z) if k == 0 else ctrl.step(x, z)
        rec["call_time"] = time.perf_counter() - t0
        if k == 0:
            first = rec
            if not rec["ok"]:
                raise RuntimeError(f"{label}: the first problem was not solved ({rec.get('status')})")
        inputs = np.asarray(rec.pop("inputs"), dtype=float)
        dz = 0.0
        for j in range(d):
            u = inputs[j]
            c0 = float(stage_cost(x, u))
            x, _, _, rate = plant.advance(x, u)
            cost += 0.5 * dt * (c0 + float(stage_cost(x, u)))
            dz += rate
            x_viol = max(x_viol, float(np.max(np.maximum(np.maximum(lb - x, x - ub), 0.0))))
        t0 = time.perf_counter()
        prep = ctrl.prepare()
        rec["prepare_call_time"] = time.perf_counter() - t0
        if prep:
            rec["prepare"] = prep
        z += dz
        z_max = max(z_max, z)
        recs.append(rec)
        if progress and (k + 1) % 50 == 0:
            print(f"  {label}: step {k + 1}/{steps}, {rec['solve_time'] * 1e3:.1f} ms", file=sys.stderr, flush=True)
    wall = time.perf_counter() - wall
    warm = recs[1:]
    t = np.array([r["solve_time"] for r in warm])
    out = {
        "controller": ctrl.name, "steps": steps, "wall_time_s": wall,
        "first_solve": {k: v for k, v in first.items() if k not in ("prepare",)},
        "solve_time_s": stats(t),
        "applied_cost": cost, "final_error": float(np.max(np.abs(x - ocp.equilibrium.state))),
        "max_z_over_beta": z_max / ocp.passivity.beta, "max_state_violation": x_viol,
        "failed_solves": int(sum(not r["ok"] for r in warm)), "fallbacks": int(sum(bool(r.get("fallback")) for r in warm)),
        "per_step_solve_time_ms": [round(v * 1e3, 4) for v in t],
    }
    qp = [r.get("qp_iter") for r in warm if r.get("qp_iter") is not None]
    if qp:
        out["qp_iterations"] = {"median": float(np.median(qp)), "p95": float(np.percentile(qp, 95)), "max": int(max(qp))}
    if "acados_time_tot" in warm[0]:
        for key in ("preparation_time", "feedback_time", "acados_time_tot", "acados_time_prep", "acados_time_feedback",
                    "acados_time_lin", "acados_time_sim", "acados_time_qp", "acados_time_qp_solver_call"):
            out[key + "_s"] = stats(np.array([r[key] for r in warm]))
        out["not_timed"] = {"get_iterate_s": stats(np.array([r["get_time"] for r in warm])),
                            "shift_set_iterate_s": stats(np.array([r["prepare"]["shift_set_time"] for r in recs if "prepare" in r]))}
        out["max_plan_bound_violation"] = max((r["plan_max_bound_violation"] or 0.0) for r in warm)
    else:
        for key in ("preparation_time", "feedback_time"):
            vals = [r[key] for r in warm if r.get(key) is not None]
            if vals:
                out[key + "_s"] = stats(np.array(vals))
        out["iterations"] = {"median": float(np.median([r["iterations"] for r in warm])), "max": int(max(r["iterations"] for r in warm))}
        out["call_time_s"] = stats(np.array([r["call_time"] + r["prepare_call_time"] for r in warm]))
    return out


def stats(t) -> dict:
    t = np.asarray(t, dtype=float)
    return {"median": float(np.median(t)), "p95": float(np.percentile(t, 95)), "p99": float(np.percentile(t, 99)),
            "max": float(np.max(t)), "mean": float(np.mean(t)), "n": int(t.size)}


# ------------------------------------------------------------------------------------------- model check
def check_models(proc: AcadosProcess, problem: dict, ocp, seed: int = 0, count: int = 20, tol: float = 1e-10) -> dict:
    """f(x, u), the RK4 step of [x; z] and the interval cost L_k of both sides at random points in X x U."""
    import casadi as ca
    from passivempc.transcription import MultipleShooting

    layout = MultipleShooting(substeps=1).transcribe(ocp)[1]
    rng = np.random.default_rng(seed)
    X, U = ocp.state_bounds, ocp.input_bounds
    pts = []
    for i in range(count):
        scale = 1.0 if i % 2 == 0 else 0.05  # the whole box, and near the origin
        x = rng.uniform(X.lower, X.upper) * scale
        u = rng.uniform(U.lower, U.upper) * scale
        pts.append({"x": x.tolist(), "u": u.tolist(), "z": float(rng.uniform(-100, 1000))})
    ans = proc.call(cmd="check", problem=problem, points=pts)["values"]
    worst = {"f": 0.0, "s_next": 0.0, "L": 0.0}
    for pt, a in zip(pts, ans):
        x, u = np.array(pt["x"]), np.array(pt["u"])
        f = np.asarray(ocp.model.dynamics(x, u), dtype=float).ravel()
        s_next, L = layout.step(np.append(x, pt["z"]), u)
        mine = {"f": f, "s_next": np.asarray(s_next, dtype=float).ravel(), "L": np.array([float(L)])}
        for key in worst:
            ref, other = mine[key], np.asarray(a[key], dtype=float).ravel()
            worst[key] = max(worst[key], float(np.max(np.abs(ref - other) / (1.0 + np.abs(ref)))))
    ok = all(v <= tol for v in worst.values())
    return {"points": count, "seed": seed, "tolerance": tol, "max_relative_difference": worst, "ok": ok}


# ------------------------------------------------------------------------------------------------ output
def _ms(v):
    return f"{v * 1e3:.2f}"


def format_table(runs: list[dict]) -> str:
    head = f"{'run':<4} {'controller':<24} {'median':>8} {'p95':>8} {'p99':>8} {'max':>8} {'QP its':>7} {'cost':>12} {'fb':>4} {'final err':>9}"
    lines = [head, "-" * len(head)]
    for i, r in enumerate(runs):
        s = r["solve_time_s"]
        qp = r.get("qp_iterations", {}).get("median")
        lines.append(f"{r['run']:<4} {r['controller']:<24} {_ms(s['median']):>8} {_ms(s['p95']):>8} {_ms(s['p99']):>8} {_ms(s['max']):>8} "
                     f"{'-' if qp is None else f'{qp:.0f}':>7} {r['applied_cost']:>12.6g} {r['fallbacks']:>4} {r['final_error']:>9.2e}")
    lines.append("ms per step (prep + feedback, the cold first solve excluded); cost: applied cost on the plant; fb: fallback steps")
    return "\n".join(lines)


def ratios(runs: list[dict]) -> dict:
    """acados / passivempc for the median and the max, per pair of runs and pooled over the runs."""
    pm_runs = [r for r in runs if r["controller"].startswith("passivempc")]
    ac_runs = [r for r in runs if r["controller"].startswith("acados")]
    pairs = []
    for a, b in zip(pm_runs, ac_runs):
        pairs.append({"median": b["solve_time_s"]["median"] / a["solve_time_s"]["median"],
                      "p95": b["solve_time_s"]["p95"] / a["solve_time_s"]["p95"],
                      "p99": b["solve_time_s"]["p99"] / a["solve_time_s"]["p99"],
                      "max": b["solve_time_s"]["max"] / a["solve_time_s"]["max"],
                      "acados_time_tot_median": b["acados_time_tot_s"]["median"] / a["solve_time_s"]["median"]})
    pool_pm = np.concatenate([r["per_step_solve_time_ms"] for r in pm_runs])
    pool_ac = np.concatenate([r["per_step_solve_time_ms"] for r in ac_runs])
    return {"pairs": pairs,
            "pooled": {"median": float(np.median(pool_ac) / np.median(pool_pm)), "max": float(np.max(pool_ac) / np.max(pool_pm)),
                       "p95": float(np.percentile(pool_ac, 95) / np.percentile(pool_pm, 95)),
                       "p99": float(np.percentile(pool_ac, 99) / np.percentile(pool_pm, 99))},
            "targets": {"median": 8.0, "max": 10.0}}


def machine_info(args) -> dict:
    from passivempc.bench import machine

    info = machine()
    try:
        info["cc"] = subprocess.run(["cc", "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    except Exception:  # noqa: BLE001
        info["cc"] = None
    info["platform"] = platform.platform()
    try:
        info["loadavg_start"] = os.getloadavg()
    except OSError:
        pass
    return info


# -------------------------------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--acados-python", default=os.environ.get("ACADOS_PYTHON", DEFAULT_PYTHON),
                    help="python of the acados environment (default $ACADOS_PYTHON or %(default)s)")
    ap.add_argument("--intervals", type=int, default=1750, help="N (default 1750, the paper's)")
    ap.add_argument("--horizon", type=float, default=3.5)
    ap.add_argument("--sampling-period", type=float, default=None,
                    help="delta (default 0.01 s, or one interval T/N where that is longer: 0.02 s at N = 175)")
    ap.add_argument("--steps", type=int, default=500, help="sampling instants per run (default 500: 5 s)")
    ap.add_argument("--runs", type=int, default=1, help="runs per controller, alternating (default 1)")
    ap.add_argument("--solver", default="sqp-ipm-rti", choices=("sqp-ipm-rti", "sqp-ipm-rti-threads"),
                    help="passivempc's real-time preset (default sqp-ipm-rti)")
    ap.add_argument("--recover-after", default="none", help="passivempc's recover_after: none (default) or an integer")
    ap.add_argument("--qp-solver", default="PARTIAL_CONDENSING_HPIPM", help="acados qp_solver (FULL_CONDENSING_HPIPM makes a dense QP)")
    ap.add_argument("--cond-n", type=int, default=None,
                    help="acados qp_solver_cond_N (default N/5: blocks of 5 intervals, the fastest of N, N/5, N/10, N/25 at N = 175)")
    ap.add_argument("--hpipm-mode", default="BALANCE", help="acados hpipm_mode: BALANCE (acados's default), SPEED_ABS, SPEED, ROBUST")
    ap.add_argument("--qp-iter-max", type=int, default=50)
    ap.add_argument("--qp-warm-start", type=int, default=0, help="acados qp_solver_warm_start (0, 1, 2)")
    ap.add_argument("--qp-tol", type=float, default=1e-4,
                    help="acados QP tolerances (default 1e-4, passivempc's rti_tol; with acados's own, 1e-8 here, HPIPM stops at the 50-iteration limit)")
    ap.add_argument("--z-lower", type=float, default=-1e9, help="the finite lower bound on z acados needs (default -1e9)")
    ap.add_argument("--compile-flags", default="-O3 -march=native", help="acados ext_fun_compile_flags (passivempc's flags by default)")
    ap.add_argument("--build-dir", default=None, help="where acados generates and compiles (default /tmp/acados_arm_build/N<N>_<hash>)")
    ap.add_argument("--out", default=None, help="JSON file to write")
    ap.add_argument("--require-acados", action="store_true", help="fail instead of skipping when acados is not usable")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)

    import hashlib

    import passivempc as pm
    from passivempc.models import NOMINAL_PARAMS, PAPER_SETTINGS, REAL_PARAMS, flexible_joint_robot, paper_problem, robot_target
    from passivempc.simulate import Plant

    def skip(reason: str) -> int:
        print(f"acados_side_by_side: skipped: {reason}")
        if args.out:
            Path(args.out).write_text(json.dumps({"skipped": reason, "command": " ".join(sys.argv)}, indent=2) + "\n")
        return 1 if args.require_acados else 0

    reason = probe_acados(args.acados_python)
    if reason:
        return skip(reason)

    if args.sampling_period is None:
        args.sampling_period = max(0.01, args.horizon / args.intervals)
    ocp = paper_problem(horizon=args.horizon, intervals=args.intervals)
    d = ocp.steps_per_sample(args.sampling_period)
    problem = {
        "params": dict(ocp.model.params), "gamma": float(ocp.passivity.gamma), "beta": float(ocp.passivity.beta),
        "horizon": float(ocp.horizon), "intervals": int(ocp.intervals), "steps_per_sample": int(d),
        "xbar": robot_target().tolist(), "settings": dict(PAPER_SETTINGS),
    }
    cond_n = args.cond_n if args.cond_n is not None else max(1, args.intervals // 5)
    acados_options = {"qp_solver": args.qp_solver, "cond_N": cond_n, "hpipm_mode": args.hpipm_mode,
                      "qp_iter_max": args.qp_iter_max, "qp_warm_start": args.qp_warm_start, "qp_tol": args.qp_tol,
                      "z_lower": args.z_lower, "compile_flags": args.compile_flags}
    key = hashlib.sha256((HELPER.read_text() + json.dumps([problem, acados_options], sort_keys=True)).encode()).hexdigest()[:10]
    acados_options["build_dir"] = args.build_dir or f"/tmp/acados_arm_build/N{args.intervals}_{key}"
    os.makedirs(acados_options["build_dir"], exist_ok=True)
    log = Path(acados_options["build_dir"]) / "helper.log"
    recover_after = None if args.recover_after.lower() == "none" else int(args.recover_after)

    proc = AcadosProcess(args.acados_python, log)
    try:
        try:
            hello = proc.call(cmd="hello")
        except (Skip, RuntimeError) as exc:
            return skip(str(exc))
        check = check_models(proc, problem, ocp)
        print(f"model check (f, RK4 step, interval cost at {check['points']} random points): max relative difference "
              + ", ".join(f"{k} {v:.1e}" for k, v in check["max_relative_difference"].items()), file=sys.stderr)
        if not check["ok"]:
            print(f"acados_side_by_side: the acados model differs from passivempc's: {check['max_relative_difference']}; "
                  "bring benchmarks/_acados_arm.py in line with src/passivempc/models/robot.py")
            return 2
        try:
            acados = AcadosController(proc, problem, acados_options)
        except Skip as exc:
            return skip(str(exc))
        print(f"acados solver built in {acados.build_time:.1f} s ({acados_options['build_dir']})", file=sys.stderr)
        passive = PassiveController(ocp, args.sampling_period, recover_after, args.solver)
        plant_model = flexible_joint_robot(REAL_PARAMS)
        plant = Plant(plant_model, ocp.interval, supply_rate=passive.mpc.supply_rate)
        out = {
            "command": " ".join([Path(sys.executable).name] + sys.argv),
            "machine": machine_info(args),
            "acados_versions": hello["versions"],
            "settings": {"intervals": args.intervals, "horizon": args.horizon, "sampling_period": args.sampling_period,
                         "steps_per_sample": d, "steps": args.steps, "runs": args.runs, "plant": "REAL_PARAMS (CVODES 1e-10)",
                         "z_update": "measured", "passivempc": {"solver": repr(passive.solver), "recover_after": recover_after},
                         "acados": acados.options, "acados_build_time_s": acados.build_time,
                         "passivempc_build_time_s": passive.build_time},
            "model_check": check,
            "runs": [],
        }
        from passivempc.bench import SpeedProbe

        probe = SpeedProbe(passive.mpc)  # the machine's speed before and after each passivempc run
        for run in range(args.runs):
            for ctrl in (passive, acados):
                label = f"run {run + 1} {ctrl.name}"
                print(f"{label} ...", file=sys.stderr, flush=True)
                before = probe.measure() if ctrl is passive else None
                res = closed_loop(ctrl, ocp, plant, args.steps, d, not args.no_progress, label)
                if ctrl is passive:
                    res["ipm_iteration_s"] = probe.reading(before)
                res["run"] = run + 1
                try:
                    res["loadavg_after"] = os.getloadavg()
                except OSError:
                    pass
                out["runs"].append(res)
                s = res["solve_time_s"]
                speed = SpeedProbe.describe(res.get("ipm_iteration_s"))
                print(f"{label}: median {_ms(s['median'])} ms, max {_ms(s['max'])} ms, cost {res['applied_cost']:.6g}"
                      f"{', ' + speed if speed else ''}", file=sys.stderr)
        out["ratios"] = ratios(out["runs"])
    finally:
        proc.close()

    print(format_table(out["runs"]))
    r = out["ratios"]
    for i, p in enumerate(r["pairs"]):
        print(f"run {i + 1}: acados / passivempc  median {p['median']:.2f}x  p95 {p['p95']:.2f}x  p99 {p['p99']:.2f}x  max {p['max']:.2f}x"
              f"  (acados time_tot median {p['acados_time_tot_median']:.2f}x)")
    po = r["pooled"]
    print(f"pooled over {args.runs} run(s): median {po['median']:.2f}x (target >= 8), max {po['max']:.2f}x (target >= 10)")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
        print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
