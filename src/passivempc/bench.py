"""`passivempc bench`: the paper's closed loop, solver against solver, in one process.

Every solver runs the same scenario (the nominal controller on the mismatched arm from rest,
N intervals over T = 3.5 s, one solve per sampling period); IPOPT runs fewer steps, and the
closed-loop cost of every solver is also compared with IPOPT's over IPOPT's steps. Per solver
the table and `bench.json` give the per-step solve time (median, p95, p99, max, and the
preparation/feedback split where the solver reports one), iterations, the accumulated
closed-loop cost and its ratio to IPOPT's, the worst bound violation on the plant and in the
plans, max z/beta with the measured output, failed solves and fallbacks. `--scaling` gives
the per-step time of each solver for N in {175, 350, 875, 1750, 3500} (delta = 0.02 s, a whole
number of intervals for every N).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from ._errors import InvalidArgumentError
from ._codegen import cpu_details, cpu_model, describe_cpu
from ._threads import THREAD_VARIABLES, limit_threads
from .registry import solver_from_name
from .solvers import SolveStatus
from .report import cycle_times, soft_bound_steps
from .report import statistics as _stats

__all__ = ["machine", "run_closed_loop", "compare", "scaling", "main", "format_table"]

def machine() -> dict:
    """nproc, CPU model (and its family, model and stepping numbers, vector extension and cache
    sizes: `cpu_details`), thread settings and versions: what a timing depends on."""
    from .report import versions

    return {
        "nproc": os.cpu_count(), "cpu": cpu_model(), "cpu_details": cpu_details(), "machine": platform.machine(),
        "threads": {v: os.environ.get(v) for v in (*THREAD_VARIABLES, "OPENBLAS_CORETYPE")},
        "versions": versions(),
    }


@dataclass(frozen=True)
class SolveRecord:
    """The numbers of one `SolverResult` that a benchmark reports, without its arrays.

    A recorder that kept every result kept its plan and multipliers (0.45 MB a step at N = 1750):
    the process grew by that much per step, and every step paid for about 110 fresh pages of memory
    inside its timed calls (some 0.4 ms of a real-time cycle; BENCHMARKS.md, "A benchmark that
    keeps no plans")."""

    status: SolveStatus
    iterations: int
    solve_time: float
    message: str = ""
    preparation_time: float | None = None
    feedback_time: float | None = None
    qp_iterations: int | None = None
    qp_iterations_ahead: int | None = None

    @classmethod
    def of(cls, r) -> SolveRecord:
        """The record of `SolverResult` r: its fields of these names."""
        return cls(**{f.name: getattr(r, f.name) for f in dataclasses.fields(cls)})


class _Recorder:
    """A solver strategy that records a `SolveRecord` of every result of the strategy it wraps."""

    def __init__(self, solver):
        self.solver = solver
        self.name = solver.name
        self.results: list = []
        self.cpu: list[tuple[float, float]] = []  # per solve: its thread's CPU seconds in the preparation before it and in it
        self.instance = None

    def build(self, nlp, layout):
        self.instance = _RecordingInstance(self.solver.build(nlp, layout), self.results, self.cpu)
        return self.instance


class _RecordingInstance:
    """A built solver that records its results (as `SolveRecord`s) and forwards the rest of the
    protocol unchanged."""

    def __init__(self, inner, results: list, cpu: list | None = None):
        self.inner = inner
        self.results = results
        self.cpu = [] if cpu is None else cpu
        # per prepare call: its wall and its thread's CPU seconds, and whether `end` left work to the solve after it
        self.prepared: list[tuple[float, float, bool]] = []
        self._prepared_cpu = 0.0
        self.warm_start_multipliers = inner.warm_start_multipliers
        self.compile_report = inner.compile_report
        self.supports_deadline = inner.supports_deadline

    def solve(self, p, w0, **kw):
        c0 = time.thread_time()
        r = self.inner.solve(p, w0, **kw)
        self.cpu.append((self._prepared_cpu, time.thread_time() - c0))
        self._prepared_cpu = 0.0
        self.results.append(SolveRecord.of(r))
        return r

    def reset(self) -> None:
        self.inner.reset()

    def prepare(self, w0, *, deadline: float | None = None, end: float | None = None) -> bool | None:
        t0, c0 = time.perf_counter(), time.thread_time()
        whole = self.inner.prepare(w0, deadline=deadline, end=end)
        self._prepared_cpu = time.thread_time() - c0
        self.prepared.append((time.perf_counter() - t0, self._prepared_cpu, whole is False))
        return whole

    @property
    def prepared_left(self) -> int:
        """The prepare calls whose `end` left work to the solve after them."""
        return sum(left for _, _, left in self.prepared)

    @property
    def memory(self):
        return self.inner.memory

    @memory.setter
    def memory(self, value) -> None:
        self.inner.memory = value


def held_off_periods(result, instance: _RecordingInstance, period: float) -> int | None:
    """The periods longer than `period` (`report.cycle_times`: a step and the preparation after it)
    in which the solver's calls took more than 1 ms longer on the wall clock than on its thread's CPU
    clock, the period's feedback and the preparation after it together: the process was held off the
    core (the machine's time, not the solver's). None where a period did not hold exactly one solve
    and one preparation (a cold re-try, the local feedback, the last resort)."""
    from .report import cycle_times

    if not len(instance.results) == len(instance.cpu) == len(instance.prepared) == result.steps:
        return None
    cycle = cycle_times(result)
    feedback_lost = np.array([r.solve_time - (r.preparation_time or 0.0) - cpu for r, (_, cpu) in zip(instance.results, instance.cpu)])
    prepare_lost = np.array([wall - cpu for wall, cpu, _ in instance.prepared])
    held = feedback_lost[1:] + prepare_lost[1:] > 1e-3
    return int(np.sum((cycle > period) & held))


def _interval_costs(result, ocp) -> np.ndarray:
    """The applied cost of every interval (the trapezoidal rule of simulate), to compare prefixes."""
    n, m = ocp.model.n_states, ocp.model.n_inputs
    xs, us = ca.SX.sym("x", n), ca.SX.sym("u", m)
    ell = ca.Function("l", [xs, us], [ocp.stage_cost(xs, us)])
    X, U = result.x_fine, result.u_fine
    K = U.shape[0]
    l0 = np.asarray(ell.map(K)(X[:-1].T, U.T)).reshape(-1)
    l1 = np.asarray(ell.map(K)(X[1:].T, U.T)).reshape(-1)
    return 0.5 * ocp.interval * (l0 + l1)


@dataclass
class LoopRun:
    """One solver's closed loop, with the numbers the table reports."""

    name: str
    steps: int
    summary: dict
    interval_costs: np.ndarray = field(repr=False)
    steps_per_sample: int = 1


class SpeedProbe:
    """The machine's speed in one number: the seconds of one StageIPM interior-point iteration on a QP
    of the loop's size (the controller's linearisation at the initial guess), best of `repeats`,
    the set-up and the final check excluded (solves of 1 and of up to 1 + `iterations` iterations,
    alternating, the difference of their times over that of their iterations; measured again, up
    to three times, where a slow moment hides the iterations), on one thread and a work array of
    its own.

    On this project's 2-core VMs the time of an iteration changes by up to 3x between sittings and
    within an hour (the operands stream from the L3 cache, which the VM's neighbours share), and every
    timing target depends on it: `passivempc bench` measures it before and after each closed loop, so
    that a run's times can be read against the speed they were measured at. None where the
    controller's solver is not an SQP on StageIPM (the probe uses its compiled solver and
    linearisation), or where the iterations are lost in the clock's noise (a QP of a few stages).

    **Raises**

    - `InvalidArgumentError`: if `iterations` or `repeats` is not an integer >= 1.
    """

    def __init__(self, mpc, *, iterations: int = 5, repeats: int = 5):
        for name, value in (("iterations", iterations), ("repeats", repeats)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise InvalidArgumentError(f"SpeedProbe({name}={value!r}) must be an integer >= 1")
        inst = getattr(mpc.problem.instance, "inner", mpc.problem.instance)
        detached = getattr(getattr(inst, "qp_solver", None), "detached_solver", None)  # StageIPM's
        self.iterations, self.repeats = int(iterations), int(repeats)
        self._probe = self._data = None
        if detached is None or not hasattr(inst, "linearization"):
            return
        layout = mpc.problem.layout
        x0 = np.zeros(mpc.ocp.model.n_states)
        qp = inst.linearization.qp(inst.project(layout.initial_guess(x0, 0.0)), np.zeros(layout.N), layout.parameters(x0, 0.0))
        # copies: the linearisation's buffers are rewritten by every later QP
        self._data = {k: np.array(getattr(qp, k), dtype=float) for k in ("H", "g", "A", "B", "c", "lb", "ub", "d0", "e")}
        self._probe = detached()

    @staticmethod
    def _settings(iterations: int):
        """Tight tolerances: a solve of `iterations` iterations, or fewer where it converges first."""
        from ._stage_ipm_lib import IPMSettings

        return IPMSettings(tol=1e-10, optimality_tol=1e-10, max_iter=iterations)

    def measure(self) -> float | None:
        """Seconds per interior-point iteration now (None: no StageIPM, or no clean measurement)."""
        if self._probe is None:
            return None
        # one solve first, untimed: its work array's pages are faulted in, the code and data brought into the caches
        self._probe.solve(**self._data, settings=self._settings(1 + self.iterations))
        sizes = (1, 1 + self.iterations)
        for _ in range(3):  # a tiny QP's few microseconds can be lost in a slow moment: measured again
            best, taken = {m: math.inf for m in sizes}, {}
            for _ in range(self.repeats):
                for m in sizes:  # alternating, so that a slow moment falls on both sizes alike
                    t0 = time.perf_counter()
                    res = self._probe.solve(**self._data, settings=self._settings(m))
                    best[m] = min(best[m], time.perf_counter() - t0)
                    taken[m] = res.iterations
            extra = taken[sizes[1]] - taken[1]
            if taken[1] != 1 or extra < 1:
                return None  # the QP converged at once: nothing to time
            per_iteration = (best[sizes[1]] - best[1]) / extra
            if per_iteration > 0.0:
                return per_iteration
        return None  # lost in the clock's noise (a QP of a few stages)

    def reading(self, before: float | None) -> dict | None:
        """What a run records as `ipm_iteration_s`: {"before": `before` (this probe's `measure()` before
        the run), "after": a measurement now}, or None where there is no probe or no measurement."""
        if before is None:
            return None
        return {"before": before, "after": self.measure()}

    @staticmethod
    def describe(reading: dict | None) -> str:
        """`reading` as a run prints it ("" for None)."""
        if not reading or reading.get("after") is None:
            return ""
        return (f"one interior-point iteration {_ms(reading['before'], 2)} ms before the run, {_ms(reading['after'], 2)} ms after "
                "(passivempc.bench.SpeedProbe)")


def run_closed_loop(name: str, *, intervals: int, steps: int, sampling_period: float, plant: str = "real",
                    horizon: float = 3.5, progress: bool = False, deadline: float | str | None = None,
                    soft_state_bounds=None) -> LoopRun:
    """The paper's closed loop for `steps` sampling periods with solver `name` (`soft_state_bounds`:
    a SoftBounds for X, None: hard)."""
    from .controller import PassiveMPC
    from .models import NOMINAL_PARAMS, REAL_PARAMS, flexible_joint_robot
    from .models.robot import paper_problem
    from .simulate import simulate

    ocp = paper_problem(horizon=horizon, intervals=intervals)
    if soft_state_bounds is not None:
        ocp = dataclasses.replace(ocp, soft_state_bounds=soft_state_bounds)
    model = flexible_joint_robot(REAL_PARAMS if plant == "real" else NOMINAL_PARAMS)
    rec = _Recorder(solver_from_name(name))
    t0 = time.perf_counter()
    mpc = PassiveMPC(ocp, sampling_period=sampling_period, solver=rec, deadline=None if name == "ipopt" else deadline)
    build = time.perf_counter() - t0
    probe = SpeedProbe(mpc)
    speed_before = probe.measure()
    plan_residual = []

    def _progress(k, K, t, step):
        plan_residual.append(step.solution.residuals.max_bound if step.solution is not None and step.solution.ok else np.nan)
        if progress and step.solution is not None:
            print(f"\r{name}: step {k + 1}/{K} {step.solution.solve_time * 1e3:8.1f} ms", end="" if k + 1 < K else "\n",
                  file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    res = simulate(mpc, model, np.zeros(ocp.model.n_states), steps * sampling_period, progress=_progress)
    wall = time.perf_counter() - t0
    speed = probe.reading(speed_before)
    results = rec.results
    warm = results[1:]
    solve = [r.solve_time for r in warm]
    prep = [r.preparation_time for r in warm if r.preparation_time is not None]
    feedback = [r.feedback_time for r in warm if r.feedback_time is not None]
    beta = ocp.passivity.beta
    cycle = cycle_times(res)
    held_off = held_off_periods(res, rec.instance, sampling_period)
    z_all = np.append(res.z, res.z_final)
    costs = _interval_costs(res, ocp)
    info = {}
    info["compile"] = mpc.problem.compile_summary
    summary = {
        "solver": name, "intervals": intervals, "sampling_period": sampling_period, "steps": int(res.steps),
        "build_time_s": build, "wall_time_s": wall,
        "first_solve_s": float(results[0].solve_time), "first_iterations": int(results[0].iterations),
        "solve_time_s": _stats(solve),
        "preparation_time_s": _stats(prep) if prep else None,
        "feedback_time_s": _stats(feedback) if feedback else None,
        # the controller's step call (what the plant waits for: the feedback and the controller's own
        # work on the plan) and the controller's computing time per period (the step() call and the
        # prepare() after it, report.cycle_times)
        "latency_s": _stats(res.latency[1:]),
        "cycle_time_s": _stats(cycle),
        # the periods whose step() and prepare() took longer than the period, and of those the ones in
        # which the solver took more than 1 ms longer on the wall clock than on its thread's CPU clock
        # (the process was held off the core: the machine's time, not the solver's)
        "cycles_over_period": int(np.sum(cycle > sampling_period)),
        "cycles_over_period_held_off": held_off,
        # the prepare() calls that deadline="cycle" cut at the period's end, leaving the QP's first
        # factorisation to the step after them
        "preparations_cut": int(rec.instance.prepared_left),
        "iterations": {"median": float(np.median([r.iterations for r in warm])) if warm else None,
                       "max": int(max((r.iterations for r in warm), default=0))},
        "qp_iterations": _qp_iterations(warm),
        "applied_cost": float(res.applied_cost),
        "max_state_violation": float(np.max(ocp.state_bounds.violation(res.x_fine))),
        "max_input_violation": float(np.max(ocp.input_bounds.violation(res.u_fine))),
        "max_plan_bound_violation": float(np.nanmax(plan_residual)) if np.any(np.isfinite(plan_residual)) else None,
        "max_z_over_beta": float(np.max(z_all) / beta),
        "final_error": float(np.max(np.abs(res.x_final - ocp.equilibrium.state))),
        "failed_solves": int(sum(not r.status.ok and r.status.value != "deadline" for r in results)),
        "deadline_steps": int(sum(r.status.value == "deadline" for r in results)),
        "truncated_steps": int(sum(r.status.value == "truncated" for r in results)),
        "fallbacks": int(res.fallbacks),
        "soft_bound_steps": soft_bound_steps(res, ocp),
        "max_plan_state_violation": float(np.max(res.plan_state_violation, initial=0.0)),
        # the machine's speed before and after the loop (SpeedProbe: one interior-point iteration, s)
        "ipm_iteration_s": speed,
        **info,
    }
    return LoopRun(name, int(res.steps), summary, costs, mpc.steps_per_sample)


def _qp_iterations(results) -> dict | None:
    """Median/p95/max of the QP iterations per step (SQP solvers only), and the median of solve time
    divided by QP iterations (the linearisation and checks included)."""
    its = np.array([r.qp_iterations for r in results if r.qp_iterations is not None], dtype=float)
    if its.size == 0:
        return None
    t = np.array([r.solve_time for r in results if r.qp_iterations is not None])
    return {"median": float(np.median(its)), "p95": float(np.percentile(its, 95)), "max": int(its.max()),
            "median_time_per_iteration_s": float(np.median(t / np.maximum(its, 1)))}


def compare(runs: list[LoopRun]) -> None:
    """Add to every run its cost ratio to IPOPT's, over the steps both ran."""
    ref = next((r for r in runs if r.name == "ipopt"), None)
    for r in runs:
        if ref is None:
            r.summary["cost_ratio_to_ipopt"] = None
            continue
        k = min(ref.steps, r.steps) * r.steps_per_sample
        mine, theirs = float(np.sum(r.interval_costs[:k])), float(np.sum(ref.interval_costs[:k]))
        r.summary["compared_steps"] = k // r.steps_per_sample
        r.summary["cost_over_compared_steps"] = mine
        r.summary["cost_ratio_to_ipopt"] = mine / theirs if theirs > 0 else None


def _ms(v, digits: int = 1):
    return "-" if v is None else f"{v * 1e3:.{digits}f}"


def _solver_width(rows: list[dict]) -> int:
    """The solver column's width: the longest name (at least 13)."""
    return max([13] + [len(r["solver"]) for r in rows])


def format_table(runs: list[dict]) -> str:
    sw = _solver_width(runs)
    head = (f"{'solver':<{sw}} {'steps':>5} {'median':>8} {'p95':>8} {'p99':>8} {'max':>8} {'prep':>7} {'fdbk':>7} {'fdbk99':>7} {'lat99':>7} "
            f"{'cycmax':>7} {'over':>9} "
            f"{'iters':>5} {'cost':>11} {'/ipopt':>8} {'viol':>8} {'z/beta':>8} {'fail':>4} {'dl':>4} {'tr':>4} {'fb':>4}")
    lines = [head, "-" * len(head)]
    for s in runs:
        st = s["solve_time_s"]
        prep = (s.get("preparation_time_s") or {}).get("median")
        fb = (s.get("feedback_time_s") or {}).get("median")
        fb99 = (s.get("feedback_time_s") or {}).get("p99")
        lat99 = (s.get("latency_s") or {}).get("p99")
        cycmax = (s.get("cycle_time_s") or {}).get("max")
        over, held = s.get("cycles_over_period"), s.get("cycles_over_period_held_off")
        over_text = "-" if over is None else f"{over}" + ("" if held is None else f" ({held})")
        ratio = s.get("cost_ratio_to_ipopt")
        viol = max(s["max_state_violation"], s["max_input_violation"])
        lines.append(
            f"{s['solver']:<{sw}} {s['steps']:>5} {_ms(st['median']):>8} {_ms(st['p95']):>8} {_ms(st['p99']):>8} {_ms(st['max']):>8} "
            f"{_ms(prep):>7} {_ms(fb):>7} {_ms(fb99):>7} {_ms(lat99):>7} {_ms(cycmax):>7} {over_text:>9} "
            f"{s['iterations']['median'] or 0:>5.0f} {s['applied_cost']:>11.6g} "
            f"{'-' if ratio is None else f'{ratio:.5f}':>8} {viol:>8.2g} {s['max_z_over_beta']:>8.5f} {s['failed_solves']:>4} {s.get('deadline_steps', 0):>4} {s.get('truncated_steps', 0):>4} {s['fallbacks']:>4}"
        )
    lines.append("times in ms per sampling instant (first, cold solve excluded); /ipopt: cost ratio over IPOPT's steps; "
                 "fdbk99: feedback p99; lat99: p99 of the controller's step call (measurement to inputs); cycmax: the longest step() and prepare() "
                 "of one period (a step and the preparation after it); over: periods whose step() and prepare() took longer than the period (in brackets: of those, the ones "
                 "the process was held off the core, wall over CPU time by more than 1 ms); fail: failed solves, dl: steps stopped by the deadline (shifted plan), "
                 "tr: steps whose QP the deadline stopped at a feasible point (its plan applied), fb: fallbacks (fail and dl)")
    for s in runs:
        speed = s.get("ipm_iteration_s")
        if speed is not None:
            lines.append(f"{s['solver']}: the machine's speed, one StageIPM interior-point iteration at N = {s['intervals']} "
                         f"(passivempc.bench.SpeedProbe): {_ms(speed['before'], 2)} ms before the loop, {_ms(speed['after'], 2)} ms after")
    return "\n".join(lines)


def scaling(solvers: list[str], *, sizes=(175, 350, 875, 1750, 3500), steps: int = 20, sampling_period: float = 0.02,
            progress: bool = False) -> list[dict]:
    """Per-step solve time against N at T = 3.5 s."""
    rows = []
    for N in sizes:
        for name in solvers:
            run = run_closed_loop(name, intervals=N, steps=steps, sampling_period=sampling_period, progress=progress)
            s = run.summary
            rows.append({"intervals": N, "solver": name, "steps": s["steps"], "build_time_s": s["build_time_s"],
                         "first_solve_s": s["first_solve_s"], "solve_time_s": s["solve_time_s"],
                         "preparation_time_s": s["preparation_time_s"], "feedback_time_s": s["feedback_time_s"],
                         "iterations": s["iterations"], "qp_iterations": s["qp_iterations"], "fallbacks": s["fallbacks"],
                         "ipm_iteration_s": s["ipm_iteration_s"]})
            if progress:
                print(f"N={N} {name}: median {_ms(s['solve_time_s']['median'])} ms", file=sys.stderr)
    return rows


def format_scaling(rows: list[dict]) -> str:
    sw = _solver_width(rows)
    head = (f"{'N':>6} {'solver':<{sw}} {'median':>8} {'p95':>8} {'max':>8} {'prep':>7} {'fdbk':>7} {'build s':>8} {'first s':>8} "
            f"{'us/N':>7} {'its':>4} {'us/N/it':>8} {'probe':>7}")
    lines = [head, "-" * len(head)]
    for r in rows:
        st = r["solve_time_s"]
        prep = (r.get("preparation_time_s") or {}).get("median")
        fb = (r.get("feedback_time_s") or {}).get("median")
        per_it = (r.get("qp_iterations") or {}).get("median_time_per_iteration_s")
        per_interval = "-" if per_it is None else f"{per_it / r['intervals'] * 1e6:.2f}"
        its = (r.get("qp_iterations") or {}).get("median")
        speed = (r.get("ipm_iteration_s") or {}).get("after")
        lines.append(f"{r['intervals']:>6} {r['solver']:<{sw}} {_ms(st['median']):>8} {_ms(st['p95']):>8} {_ms(st['max']):>8} "
                     f"{_ms(prep):>7} {_ms(fb):>7} {r['build_time_s']:>8.1f} {r['first_solve_s']:>8.2f} "
                     f"{st['median'] / r['intervals'] * 1e6:>7.3f} {'-' if its is None else f'{its:.0f}':>4} {per_interval:>8} {_ms(speed, 2):>7}")
    lines.append("times in ms per step; us/N: the median step per interval (the target: flat in N); its: the median QP iterations "
                 "of a step; us/N/it: the median of each step's time over its QP iterations, per interval (a step's work outside the "
                 "QP is counted once per iteration, so it reads higher where the steps take fewer iterations); "
                 "probe: one StageIPM interior-point iteration at that N after the loop (SpeedProbe, the machine's speed), ms")
    for name in dict.fromkeys(r["solver"] for r in rows):
        fit = linear_fit(rows, name)
        if fit is not None:
            a, b, worst = fit
            lines.append(f"{name}: a straight line through the median steps, t = {a * 1e3:.3f} ms + {b * 1e6:.3f} us x N, "
                         f"leaves each N within {worst * 100:.1f} %")
    return "\n".join(lines)


def linear_fit(rows: list[dict], solver: str) -> tuple[float, float, float] | None:
    """The least-squares line t = a + b N through `solver`'s median step times of `scaling` rows, as
    (a, b, the largest |t - (a + b N)| / t over the sizes) in seconds; None with fewer than three sizes."""
    pts = [(r["intervals"], r["solve_time_s"]["median"]) for r in rows if r["solver"] == solver]
    if len(pts) < 3:
        return None
    N, t = (np.array(v, dtype=float) for v in zip(*pts))
    (a, b), *_ = np.linalg.lstsq(np.column_stack([np.ones_like(N), N]), t, rcond=None)
    return float(a), float(b), float(np.max(np.abs(t - (a + b * N)) / t))


def main(args) -> int:
    """Entry point of `passivempc bench` (arguments parsed by the CLI)."""
    limit_threads()
    solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
    if not solvers:
        raise InvalidArgumentError(f"--solvers {args.solvers!r} names no solver; give a comma-separated list such as ipopt,sqp-ipm-rti")
    for s in solvers:
        solver_from_name(s)  # unknown names fail before anything runs
    path = Path(args.out)
    if path.is_dir():
        raise InvalidArgumentError(f"--out {path} is a folder; name the JSON file to write, such as {path / 'bench.json'}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if args.steps < 1 or args.ipopt_steps < 1:
        raise InvalidArgumentError(f"--steps={args.steps} / --ipopt-steps={args.ipopt_steps} must be >= 1")
    out = {"command": " ".join(sys.argv), "machine": machine()}
    if args.scaling:
        rows = scaling(solvers, steps=args.steps, progress=not args.no_progress)
        out["scaling"] = rows
        print(format_scaling(rows))
    else:
        runs = []
        for name in solvers:
            steps = args.ipopt_steps if name == "ipopt" else args.steps
            runs.append(run_closed_loop(name, intervals=args.intervals, steps=steps, sampling_period=args.sampling_period,
                                        plant=args.plant, progress=not args.no_progress, deadline=args.deadline,
                                        soft_state_bounds=args.soft_state_bounds))
        compare(runs)
        out["closed_loop"] = [r.summary for r in runs]
        out["settings"] = {"intervals": args.intervals, "sampling_period": args.sampling_period, "plant": args.plant,
                           "deadline": args.deadline, "soft_state_bounds": None if args.soft_state_bounds is None else {
                               "linear": args.soft_state_bounds.linear.tolist(), "quadratic": args.soft_state_bounds.quadratic.tolist()},
                           "steps": args.steps, "ipopt_steps": args.ipopt_steps}
        print(format_table(out["closed_loop"]))
    print(f"machine: {describe_cpu()}, {os.cpu_count()} cores")
    from .report import _jsonable

    path.write_text(json.dumps(_jsonable(out), indent=2) + "\n")
    print(f"written to {path}")
    return 0
