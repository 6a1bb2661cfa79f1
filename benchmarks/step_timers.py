"""Timers around the calls of one real-time step in the paper's closed loop, and the linearisation alone.

The closed loop (the real arm, ``SQP(qp=StageIPM())``, N = 1750, δ = 0.01 s unless given) runs for
``--duration`` seconds with each of these calls wrapped by a timer: the controller's ``step`` and
``prepare``, the SQP instance's ``solve`` and ``prepare``, the QP solver's ``solve`` and ``prepare``,
the linearisation (``SQPLinearization._prep``, the compiled QP data) and the post-processing. Printed
per call: how many, the median and the 90th percentile in ms, over the calls after the first 50.
Then the linearisation alone: 300 calls at the loop's last plan, outside the loop (median and best).

Two versions of the code are compared back to back by running this script with each on the path,
e.g. an older commit checked out with ``git worktree add /tmp/old <commit>``:

    .venv/bin/python benchmarks/step_timers.py
    PYTHONPATH=/tmp/old/src .venv/bin/python benchmarks/step_timers.py
"""

from __future__ import annotations

import argparse
import collections
import json
import time

import numpy as np

import passivempc as pm
from passivempc.models import REAL_PARAMS, flexible_joint_robot, paper_problem
from passivempc.sqp import SQP
from passivempc.stage_ipm import StageIPM


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--intervals", type=int, default=1750)
    ap.add_argument("--sampling-period", type=float, default=0.01)
    ap.add_argument("--duration", type=float, default=5.0, help="seconds of the closed loop (default 5)")
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    if args.duration <= 0:
        ap.error(f"--duration={args.duration}: give a positive number of seconds")
    from passivempc._threads import limit_threads

    limit_threads()
    mpc = pm.PassiveMPC(paper_problem(intervals=args.intervals), sampling_period=args.sampling_period, solver=SQP(qp=StageIPM()))
    inst = mpc.problem.instance
    times: dict[str, list[float]] = collections.defaultdict(list)
    last_args = {}

    def timed(obj, name: str, label: str) -> None:
        call = getattr(obj, name)

        def wrapper(*a, **kw):
            t0 = time.perf_counter()
            out = call(*a, **kw)
            times[label].append(time.perf_counter() - t0)
            last_args[label] = a
            return out

        setattr(obj, name, wrapper)

    linearize = inst.linearization._prep
    for obj, name, label in ((inst.linearization, "_prep", "linearisation"), (inst.linearization, "post", "post-processing"),
                             (inst.qp_solver, "prepare", "QP prepare"), (inst.qp_solver, "solve", "QP solve"),
                             (inst, "prepare", "SQP prepare"), (inst, "solve", "SQP solve"),
                             (mpc, "prepare", "controller prepare"), (mpc, "step", "controller step")):
        timed(obj, name, label)
    pm.simulate(mpc, flexible_joint_robot(REAL_PARAMS), np.zeros(8), args.duration)
    rows = {}
    for label, v in times.items():
        ms = np.array(v[50:]) * 1e3
        rows[label] = {"calls": int(ms.size), "median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90))}
        print(f"{label:20s} {ms.size:5d} calls  median {rows[label]['median_ms']:.3f} ms  p90 {rows[label]['p90_ms']:.3f} ms")
    w, lz = last_args["linearisation"]
    alone = []
    for _ in range(300):
        t0 = time.perf_counter()
        linearize(w, lz)
        alone.append(time.perf_counter() - t0)
    rows["linearisation alone"] = {"calls": 300, "median_ms": float(np.median(alone) * 1e3), "best_ms": float(min(alone) * 1e3)}
    print(f"{'linearisation alone':20s}   300 calls  median {np.median(alone) * 1e3:.3f} ms  best {min(alone) * 1e3:.3f} ms")
    if args.out:
        from passivempc.bench import machine

        with open(args.out, "w") as fh:
            json.dump({"command": vars(args), "machine": machine(), "passivempc": pm.__file__, "timers": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
