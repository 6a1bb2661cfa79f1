"""Accuracy at real-time cost (issue 12, item 4): real-time SQP modes against IPOPT on the paper scenario.

Runs each named mode on the paper's closed loop (the nominal controller on the mismatched arm
from rest, T = 3.5 s, N = ``--intervals``, delta = ``--sampling-period``) for ``--steps`` steps
and prints, per mode: the applied cost against IPOPT's over the first second (the interval costs
of IPOPT's own first ``--ipopt-steps`` steps, run once and cached in ``--ipopt-cache``, as
``passivempc bench`` compares them) and over the whole run (against ``--ipopt-total``, by default
BENCHMARKS.md's 104734.85 for the 25 s scenario at N = 1750; IPOPT takes 30 minutes there), the
per-step solve time (median, p95, p99, max; preparation included, as in ``passivempc bench``) and
its feedback part (the QPs after the measurement), the same in the thread's CPU time (robust to other
processes taking the cores, not to their sharing of the caches), the QPs per step and the fallbacks.

    .venv/bin/python benchmarks/accuracy_modes.py --steps 2500 --modes sqp-ipm-rti sqp-ipm-rti-adaptive sqp-ipm-rti2 --out modes.json

A mode is a registered solver name (``passivempc.SOLVER_NAMES``) or ``LABEL:key=value,...``
with SQP options (``qp.key=value``: StageIPM options) on top of ``sqp-ipm-rti``, for instance
``gap1e-5:rti_iterations=2,rti_gap_tol=1e-5`` or ``tol1e-3:qp.rti_tol=1e-3``.
``--repeat R`` runs the list R times, alternating (timings on a shared machine drift).
``--deadline period`` runs every mode with a deadline of one sampling period (the truncated and
deadline steps are then counted).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from passivempc.bench import _RecordingInstance as _BenchRecordingInstance  # noqa: E402

#: IPOPT's applied cost over the 25 s paper scenario at N = 1750, delta = 0.01 s (BENCHMARKS.md, command B)
IPOPT_TOTAL_1750_25S = 104734.85

_BOOL = {"true": True, "false": False}


def parse_mode(spec: str):
    """(label, solver strategy) of ``NAME`` (registered) or ``NAME:key=value,...`` (SQP options over sqp-ipm-rti)."""
    import dataclasses

    import passivempc as pm
    from passivempc.sqp import SQP
    from passivempc.stage_ipm import StageIPM

    if ":" not in spec:
        return spec, pm.solver_from_name(spec)
    label, _, rest = spec.partition(":")
    options: dict = {}
    qp_options: dict = {}
    for item in filter(None, rest.split(",")):
        key, _, value = item.partition("=")
        target = qp_options if key.startswith("qp.") else options
        key = key.removeprefix("qp.")
        if value.lower() in _BOOL:
            target[key] = _BOOL[value.lower()]
        elif value.lower() == "none":
            target[key] = None
        else:
            try:
                target[key] = int(value)
            except ValueError:
                target[key] = float(value)
    base = SQP(qp=StageIPM())
    return label, dataclasses.replace(base, qp=dataclasses.replace(base.qp, **qp_options), **options)


def ipopt_reference(path: Path, *, intervals: int, sampling_period: float, steps: int) -> np.ndarray:
    """IPOPT's applied cost per interval over its first ``steps`` steps (cached in ``path``)."""
    key = {"intervals": intervals, "sampling_period": sampling_period, "steps": steps}
    if path.exists():
        data = json.loads(path.read_text())
        if data.get("key") == key:
            return np.asarray(data["interval_costs"])
    from passivempc.bench import run_closed_loop

    print(f"IPOPT reference: {steps} steps at N = {intervals} (cached in {path})", file=sys.stderr)
    run = run_closed_loop("ipopt", intervals=intervals, steps=steps, sampling_period=sampling_period)
    path.write_text(json.dumps({"key": key, "interval_costs": run.interval_costs.tolist(), "summary": run.summary}, default=str))
    return run.interval_costs


class _Recorder:
    """A solver strategy that records, per call of the strategy it wraps, the library's times and
    counts and the thread's CPU time (``time.thread_time``: what the call computed, not the time
    other processes on a shared machine took from it), without keeping the results' arrays."""

    def __init__(self, solver):
        self.solver = solver
        self.name = solver.name
        self.calls: list[dict] = []
        self.instance = None

    def build(self, nlp, layout):
        self.instance = _RecordingInstance(self.solver.build(nlp, layout), self.calls)
        return self.instance


class _RecordingInstance(_BenchRecordingInstance):
    """The bench's forwarding instance (which times each solve and the preparation before it on the
    thread's CPU clock), recording per-call numbers instead of results."""

    def __init__(self, inner, calls: list):
        super().__init__(inner, [])
        self.calls = calls

    def solve(self, p, w0, **kw):
        r = super().solve(p, w0, **kw)
        prepare_cpu, cpu = self.cpu[-1]
        self.calls.append({
            "solve": r.solve_time, "preparation": r.preparation_time, "feedback": r.feedback_time,
            "cpu": cpu + prepare_cpu, "feedback_cpu": cpu, "sqp": r.iterations, "qp": r.qp_iterations or 0,
            "ok": r.status.ok, "status": r.status.value,
        })
        return r


def run_mode(label: str, solver, *, intervals: int, sampling_period: float, steps: int, recover_after: int | None = 1,
             deadline=None) -> dict:
    """One closed loop; the per-step results of the solver and the applied cost per interval."""
    import passivempc as pm
    from passivempc.bench import _interval_costs, held_off_periods
    from passivempc.models import REAL_PARAMS, flexible_joint_robot, paper_problem
    from passivempc.report import cycle_times, statistics

    ocp = paper_problem(intervals=intervals)
    rec = _Recorder(solver)
    mpc = pm.PassiveMPC(ocp, sampling_period=sampling_period, solver=rec, recover_after=recover_after, deadline=deadline)
    from passivempc.bench import SpeedProbe

    probe = SpeedProbe(mpc)  # the machine's speed before and after the loop (None without StageIPM)
    speed_before = probe.measure()
    t0, c0 = time.perf_counter(), time.process_time()
    res = pm.simulate(mpc, flexible_joint_robot(REAL_PARAMS), np.zeros(ocp.model.n_states), steps * sampling_period)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    speed = probe.reading(speed_before)
    warm = rec.calls[1:]  # the first, cold solve excluded

    def ms(key):
        return statistics([c[key] * 1e3 for c in warm if c[key] is not None], percentiles=(95, 99))

    sqp = np.array([c["sqp"] for c in warm])
    # steps whose call took longer than the period, and periods whose computation did (a step and the
    # prepare() after it, report.cycle_times); "paused": the solver's feedback (and the preparation
    # after it) took more than 1 ms longer on the wall clock than on its thread's CPU clock (the
    # process was held off the core)
    latency, cycle = res.latency[1:], cycle_times(res)
    same = len(warm) == latency.size
    paused = np.array([c["feedback"] - c["feedback_cpu"] > 1e-3 for c in warm]) if same else None
    over = latency > sampling_period
    cycle_paused = held_off_periods(res, rec.instance, sampling_period)
    overruns = {"latency": int(over.sum()), "cycle": int(np.sum(cycle > sampling_period)),
                "latency_paused": None if paused is None else int((over & paused).sum()),
                "cycle_paused": cycle_paused}
    if mpc.deadline is not None and deadline != "cycle":
        # a fixed deadline: the step calls that returned after it, and by how much at most
        past = latency - mpc.deadline
        overruns["past_deadline"] = int((past > 0).sum())
        overruns["past_deadline_max_ms"] = float(max(past.max(), 0.0) * 1e3)
    return {
        "mode": label, "solver": repr(solver), "steps": int(res.steps), "wall_time_s": wall, "cpu_share": cpu / wall,
        "solve_ms": ms("solve"), "preparation_ms": ms("preparation"), "feedback_ms": ms("feedback"),
        "cpu_ms": ms("cpu"), "feedback_cpu_ms": ms("feedback_cpu"),
        # the controller's step call (measurement to inputs) and, with its prepare() call, its time per period
        "latency_ms": statistics(res.latency[1:] * 1e3, percentiles=(95, 99)),
        "cycle_ms": statistics(cycle * 1e3, percentiles=(95, 99)),
        "overruns": overruns,
        "sqp_iterations": {"mean": float(sqp.mean()), "share_above_1": float(np.mean(sqp > 1)), "max": int(sqp.max())},
        "qp_iterations": statistics([c["qp"] for c in warm], percentiles=(95, 99)),
        "applied_cost": float(res.applied_cost), "interval_costs": _interval_costs(res, ocp).tolist(),
        "fallbacks": int(res.fallbacks), "fallback_steps": [int(i) for i in np.flatnonzero(res.fallback)],
        "deadline_steps": sum(c["status"] == "deadline" for c in warm), "truncated_steps": sum(c["status"] == "truncated" for c in warm),
        "final_error": float(np.max(np.abs(res.x_final - ocp.equilibrium.state))),
        "max_state_violation": float(np.max(ocp.state_bounds.violation(res.x_fine))),
        "ipm_iteration_s": speed,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--modes", nargs="+", default=["sqp-ipm-rti", "sqp-ipm-rti-adaptive", "sqp-ipm-rti2"],
                    help="modes (space-separated): registered names or LABEL:key=value,... (SQP options over sqp-ipm-rti)")
    ap.add_argument("--steps", type=int, default=2500)
    ap.add_argument("--intervals", type=int, default=1750)
    ap.add_argument("--sampling-period", type=float, default=0.01)
    ap.add_argument("--ipopt-steps", type=int, default=100, help="IPOPT's steps for the first-second comparison")
    ap.add_argument("--ipopt-cache", default="results/ipopt_reference.json")
    ap.add_argument("--ipopt-total", type=float, default=None,
                    help="IPOPT's applied cost over the whole run (default: 104734.85 for 2500 steps at N = 1750, delta = 0.01)")
    ap.add_argument("--recover-after", default="1", help="PassiveMPC(recover_after=...): N or none (default 1, the library's)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--deadline", default=None, help="PassiveMPC(deadline=...): seconds, 'period' or 'cycle' (default: none)")
    ap.add_argument("--out", default="results/accuracy_modes.json")
    args = ap.parse_args(argv)
    from passivempc._threads import limit_threads

    limit_threads()
    modes = [parse_mode(s.strip()) for s in args.modes if s.strip()]
    recover_after = None if args.recover_after.lower() == "none" else int(args.recover_after)
    deadline = None if args.deadline is None else (args.deadline if args.deadline in ("period", "cycle") else float(args.deadline))
    total = args.ipopt_total
    if total is None and (args.steps, args.intervals, args.sampling_period) == (2500, 1750, 0.01):
        total = IPOPT_TOTAL_1750_25S
    cache = Path(args.ipopt_cache)
    cache.parent.mkdir(parents=True, exist_ok=True)
    from passivempc.models import paper_problem

    d = paper_problem(intervals=args.intervals).steps_per_sample(args.sampling_period)  # intervals per step
    ref = ipopt_reference(cache, intervals=args.intervals, sampling_period=args.sampling_period, steps=args.ipopt_steps)
    k = min(args.ipopt_steps, args.steps) * d
    rows = []
    for rep in range(args.repeat):
        for label, solver in modes:
            row = run_mode(label, solver, intervals=args.intervals, sampling_period=args.sampling_period, steps=args.steps,
                           recover_after=recover_after, deadline=deadline)
            costs = np.asarray(row.pop("interval_costs"))
            row["repeat"] = rep
            row["first_steps_compared"] = k // d
            row["cost_first"] = float(np.sum(costs[:k]))
            row["ratio_first"] = row["cost_first"] / float(np.sum(ref[:k]))
            row["ratio_total"] = None if total is None else row["applied_cost"] / total
            rows.append(row)
            print(_line(row), flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    from passivempc.bench import machine

    out.write_text(json.dumps({"command": " ".join(sys.argv), "machine": machine(), "ipopt_total": total, "runs": rows}, indent=2) + "\n")
    print(f"written to {out}")
    return 0


def _line(r: dict) -> str:
    s, f, c, o = r["solve_ms"], r["feedback_ms"], r["cpu_ms"], r["overruns"]
    tot = "-" if r["ratio_total"] is None else f"{(r['ratio_total'] - 1) * 100:+.3f} %"
    return (f"{r['mode']:<24} first {r['first_steps_compared']} steps {(r['ratio_first'] - 1) * 100:+.3f} %  all {tot}  "
            f"cost {r['applied_cost']:.2f}  step ms median {s['median']:.2f} p95 {s['p95']:.2f} p99 {s['p99']:.2f} max {s['max']:.2f}  "
            f"feedback median {f['median']:.2f} p99 {f['p99']:.2f} max {f['max']:.2f}  "
            f"latency median {r['latency_ms']['median']:.2f} p99 {r['latency_ms']['p99']:.2f} max {r['latency_ms']['max']:.2f}  "
            f"cycle median {r['cycle_ms']['median']:.2f} p99 {r['cycle_ms']['p99']:.2f}  "
            f"CPU ms median {c['median']:.2f} p99 {c['p99']:.2f} max {c['max']:.2f} (share {r['cpu_share']:.2f})  QPs/step {r['sqp_iterations']['mean']:.2f} "
            f"(>1: {r['sqp_iterations']['share_above_1'] * 100:.0f} %)  fallbacks {r['fallbacks']} (deadline {r['deadline_steps']})  "
            f"truncated {r['truncated_steps']}  over the period: latency {o['latency']} ({o['latency_paused']} paused), cycle {o['cycle']} ({o['cycle_paused']} paused)  "
            + (f"past the deadline {o['past_deadline']} (at most {o['past_deadline_max_ms']:.2f} ms)  " if "past_deadline" in o else "") +
            f"wall {r['wall_time_s']:.1f} s")


if __name__ == "__main__":
    sys.exit(main())
