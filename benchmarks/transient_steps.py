"""Step by step through the transient of the paper's closed loop: where a real-time step's period goes.

The closed loop (the real arm, ``SQP(qp=StageIPM(threads=...))``, N = 1750, δ = 0.01 s unless given,
``PassiveMPC(deadline=...)``, "cycle" by default) runs for ``--duration`` seconds (default 1, the
transient). For every sampling instant after the first (cold) one it prints: the step's status
(success / truncated / deadline), its ``prepare()`` time (the call before it), the ``step`` call's time
(the latency), and the cycle: the step call and the ``prepare()`` after it, the computation of the
period before the next measurement (``passivempc.report.cycle_times``), the QP's interior-point iterations (those taken ahead in the preparation, and
in all), the time limit the feedback's QP was given, and the QP's equality and bound residual where it
stopped (``QPResult.residual``: a QP stopped by its limit ends above the real-time tolerance
``StageIPM.rti_tol``); then of the QP solver's ``prepare`` call: the iterations it was asked to take
ahead, its own time, its time limit, and when it gave up an iteration ahead at that limit. Then a
summary: the steps by status and QP iterations, with their median preparation, latency and cycle.
``--out`` writes it all as JSON, with the machine and the versions. The script keeps numbers only,
not the steps' plans (which would make every step pay for fresh pages of memory).

    .venv/bin/python benchmarks/transient_steps.py                  # one thread, deadline "cycle"
    .venv/bin/python benchmarks/transient_steps.py --threads 2      # the horizon split
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import time

import numpy as np

import passivempc as pm
from passivempc.cli import _number_or_word
from passivempc.models import REAL_PARAMS, flexible_joint_robot, paper_problem
from passivempc.sqp import SQP
from passivempc.stage_ipm import StageIPM


# PassiveMPC(deadline=...) as the command line reads it, with 'none' for no deadline
_deadline = _number_or_word("none", None, float, lambda v: math.isfinite(v) and v > 0, "a positive number of seconds",
                            also=("period", "cycle"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--intervals", type=int, default=1750)
    ap.add_argument("--sampling-period", type=float, default=0.01)
    ap.add_argument("--duration", type=float, default=1.0, help="seconds of the closed loop (default 1: the transient)")
    ap.add_argument("--threads", type=int, default=1, help="StageIPM(threads=...) (default 1)")
    ap.add_argument("--deadline", type=_deadline, default="cycle", help="PassiveMPC(deadline=...): seconds, 'cycle' (default), 'period' or 'none'")
    ap.add_argument("--quiet", action="store_true", help="print the summary only")
    ap.add_argument("--out", default=None, help="write the steps and the summary as JSON here")
    args = ap.parse_args(argv)
    if args.duration <= 0:
        ap.error(f"--duration={args.duration}: give a positive number of seconds")
    from passivempc._threads import limit_threads

    limit_threads()
    solver = SQP(qp=StageIPM(threads=args.threads))
    mpc = pm.PassiveMPC(paper_problem(intervals=args.intervals), sampling_period=args.sampling_period, solver=solver,
                        deadline=args.deadline)
    inst = mpc.problem.instance
    # per sampling instant the numbers only (iterations, residuals, times), not the results' arrays: a
    # recorder that keeps those makes every step pay for fresh pages of memory (BENCHMARKS.md, "A
    # benchmark that keeps no plans")
    qps: dict[int, list] = collections.defaultdict(list)  # sampling instant -> (iterations, ahead, residual, time limit) of its QPs
    steps = []  # (preparation, latency) of each step

    qp_solve = inst.qp_solver.solve

    def solve(*a, **kw):
        res = qp_solve(*a, **kw)
        qps[len(steps)].append((int(res.iterations), int(res.ahead_iterations), float(res.residual), kw.get("time_limit")))
        return res

    inst.qp_solver.solve = solve
    preps: dict[int, tuple] = {}  # sampling instant -> (iterations asked ahead, given up at, its limit, its seconds, factorisation left)
    qp_prepare = inst.qp_solver.prepare

    def prepare(*a, **kw):
        asked = inst.qp_solver.ahead_iterations(converge=kw.get("converge", False))
        t0 = time.perf_counter()
        token = qp_prepare(*a, **kw)
        preps[len(steps)] = (asked, token.abandoned_at, kw.get("time_limit"), time.perf_counter() - t0, token.factorisation_left)
        return token

    inst.qp_solver.prepare = prepare
    mpc_step = mpc.step

    def step(*a, **kw):
        s = mpc_step(*a, **kw)
        steps.append((s.preparation, s.latency))
        return s

    mpc.step = step
    result = pm.simulate(mpc, flexible_joint_robot(REAL_PARAMS), np.zeros(8), args.duration)
    rows = []
    after = result.preparation_after  # the prepare() after each step, in its period
    for k in range(1, len(steps)):  # the first solve is the cold one
        preparation, latency = steps[k]
        its, ahead, residual, limit = qps[k][-1] if qps[k] else (None, None, None, None)
        asked, given_up, prep_limit, prep_seconds, left = preps.get(k, (None, None, None, None, None))
        rows.append({
            "step": k, "status": result.status[k], "preparation_ms": preparation * 1e3, "latency_ms": latency * 1e3,
            "cycle_ms": (latency + after[k]) * 1e3, "qps": len(qps[k]),
            "qp_iterations": its, "ahead_iterations": ahead,
            "qp_time_limit_ms": None if limit is None else limit * 1e3,
            "qp_residual": residual,
            # the QP solver's prepare call: the iterations it was asked to take ahead, its time limit,
            # its own time, and when (ms into it) it gave up an iteration ahead at its limit (0: none)
            "ahead_asked": asked,
            "prepare_time_limit_ms": None if prep_limit is None else prep_limit * 1e3,
            "qp_prepare_ms": None if prep_seconds is None else prep_seconds * 1e3,
            "ahead_given_up_ms": None if given_up is None else given_up * 1e3,
            # whether it left the first factorisation to the feedback (deadline "cycle": the period's end)
            "factorisation_left": left,
        })
    if not args.quiet:
        print(f"{'step':>4s} {'status':10s} {'prep':>6s} {'step':>6s} {'cycle':>6s} {'QP its':>6s} {'ahead':>5s} {'limit':>6s} {'residual':>9s} "
              f"{'asked':>5s} {'qp prep':>7s} {'of':>6s} {'gave up':>7s}")
        for r in rows:
            limit = "-" if r["qp_time_limit_ms"] is None else f"{r['qp_time_limit_ms']:.2f}"
            its = "-" if r["qp_iterations"] is None else str(r["qp_iterations"])
            ahead = "-" if r["ahead_iterations"] is None else str(r["ahead_iterations"])
            resid = "-" if r["qp_residual"] is None else f"{r['qp_residual']:.2e}"
            asked = "-" if r["ahead_asked"] is None else str(r["ahead_asked"])
            qprep = "-" if r["qp_prepare_ms"] is None else f"{r['qp_prepare_ms']:.2f}"
            of = "-" if r["prepare_time_limit_ms"] is None else f"{r['prepare_time_limit_ms']:.2f}"
            gave = "-" if not r["ahead_given_up_ms"] else f"{r['ahead_given_up_ms']:.2f}"
            print(f"{r['step']:4d} {r['status']:10s} {r['preparation_ms']:6.2f} {r['latency_ms']:6.2f} {r['cycle_ms']:6.2f} "
                  f"{its:>6s} {ahead:>5s} {limit:>6s} {resid:>9s} {asked:>5s} {qprep:>7s} {of:>6s} {gave:>7s}")
    groups: dict[tuple, list] = collections.defaultdict(list)
    for r in rows:
        groups[(r["status"], r["qp_iterations"])].append(r)
    period_ms = args.sampling_period * 1e3
    summary = []
    print(f"\n{len(rows)} steps after the first; cycles over the period ({period_ms:g} ms): "
          f"{sum(r['cycle_ms'] > period_ms for r in rows)}; preparations that left the factorisation to the step: "
          f"{sum(bool(r['factorisation_left']) for r in rows)}")
    print(f"{'status':10s} {'QP its':>6s} {'steps':>5s} {'prep':>6s} {'step':>6s} {'cycle':>6s}  (medians, ms)")
    for (status, its), group in sorted(groups.items(), key=lambda item: (item[0][0], item[0][1] or 0)):
        med = {key: float(np.median([r[key] for r in group])) for key in ("preparation_ms", "latency_ms", "cycle_ms")}
        summary.append({"status": status, "qp_iterations": its, "steps": len(group), **{f"median_{k}": v for k, v in med.items()}})
        print(f"{status:10s} {'-' if its is None else its:>6} {len(group):5d} {med['preparation_ms']:6.2f} {med['latency_ms']:6.2f} {med['cycle_ms']:6.2f}")
    if args.out:
        from passivempc.bench import machine

        with open(args.out, "w") as fh:
            json.dump({"command": vars(args), "machine": machine(), "written": time.strftime("%Y-%m-%d %H:%M:%S"),
                       "steps": rows, "summary": summary}, fh, indent=1)
        print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
