"""Step by step through the transient of the paper's closed loop: where a real-time step's period goes.

The closed loop (the real arm, ``SQP(qp=StageIPM(threads=...))``, N = 1750, δ = 0.01 s unless given,
``PassiveMPC(deadline=...)``, "cycle" by default) runs for ``--duration`` seconds (default 1, the
transient). For every sampling instant after the first (cold) one it prints: the step's status
(success / truncated / deadline), its ``prepare()`` time, the ``step`` call's time (the latency) and
their sum (the cycle), the QP's interior-point iterations (those taken ahead in the preparation, and
in all), the time limit the feedback's QP was given, and the QP's equality and bound residual where it
stopped (``QPResult.residual``: a QP stopped by its limit ends above the real-time tolerance
``StageIPM.rti_tol``). Then a summary: the steps by status and QP iterations, with their median
preparation, latency and cycle. ``--out`` writes it all as JSON, with the machine and the versions.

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
    qps: dict[int, list] = collections.defaultdict(list)  # sampling instant -> (QPResult, time limit) of its QPs
    steps = []

    qp_solve = inst.qp_solver.solve

    def solve(*a, **kw):
        res = qp_solve(*a, **kw)
        qps[len(steps)].append((res, kw.get("time_limit")))
        return res

    inst.qp_solver.solve = solve
    mpc_step = mpc.step

    def step(*a, **kw):
        s = mpc_step(*a, **kw)
        steps.append(s)
        return s

    mpc.step = step
    result = pm.simulate(mpc, flexible_joint_robot(REAL_PARAMS), np.zeros(8), args.duration)
    rows = []
    for k in range(1, len(steps)):  # the first solve is the cold one
        s = steps[k]
        last, limit = qps[k][-1] if qps[k] else (None, None)
        rows.append({
            "step": k, "status": result.status[k], "preparation_ms": s.preparation * 1e3, "latency_ms": s.latency * 1e3,
            "cycle_ms": (s.preparation + s.latency) * 1e3, "qps": len(qps[k]),
            "qp_iterations": None if last is None else int(last.iterations),
            "ahead_iterations": None if last is None else int(last.ahead_iterations),
            "qp_time_limit_ms": None if limit is None else limit * 1e3,
            "qp_residual": None if last is None else float(last.residual),
        })
    if not args.quiet:
        print(f"{'step':>4s} {'status':10s} {'prep':>6s} {'step':>6s} {'cycle':>6s} {'QP its':>6s} {'ahead':>5s} {'limit':>6s} {'residual':>9s}")
        for r in rows:
            limit = "-" if r["qp_time_limit_ms"] is None else f"{r['qp_time_limit_ms']:.2f}"
            its = "-" if r["qp_iterations"] is None else str(r["qp_iterations"])
            ahead = "-" if r["ahead_iterations"] is None else str(r["ahead_iterations"])
            resid = "-" if r["qp_residual"] is None else f"{r['qp_residual']:.2e}"
            print(f"{r['step']:4d} {r['status']:10s} {r['preparation_ms']:6.2f} {r['latency_ms']:6.2f} {r['cycle_ms']:6.2f} "
                  f"{its:>6s} {ahead:>5s} {limit:>6s} {resid:>9s}")
    groups: dict[tuple, list] = collections.defaultdict(list)
    for r in rows:
        groups[(r["status"], r["qp_iterations"])].append(r)
    period_ms = args.sampling_period * 1e3
    summary = []
    print(f"\n{len(rows)} steps after the first; cycles over the period ({period_ms:g} ms): "
          f"{sum(r['cycle_ms'] > period_ms for r in rows)}")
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
