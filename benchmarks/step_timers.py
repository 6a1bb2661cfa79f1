"""Timers around the calls of one real-time step in the paper's closed loop, and the linearisation alone.

The closed loop (the real arm, ``SQP(qp=StageIPM())``, N = 1750, δ = 0.01 s unless given) runs for
``--duration`` seconds with each of these calls wrapped by a timer: the controller's ``step`` and
``prepare``, the SQP instance's ``solve`` and ``prepare``, the QP solver's ``solve`` and ``prepare``,
the linearisation (``SQPLinearization._prep``, the compiled QP data) and the post-processing. Printed
per call: how many, the median and the 90th percentile in ms, over the calls that belong to the
sampling instants ``--steps FIRST:LAST`` (1-based, the preparation counted with the step it prepares;
default 51 to the end; ``--steps 2:100`` is the transient of the first second).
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
    ap.add_argument("--steps", default="51:", help="the sampling instants whose calls count, FIRST:LAST (1-based; default 51:, to the end)")
    ap.add_argument("--threads", type=int, default=1, help="StageIPM(threads=...) (default 1; 2 splits the horizon between two threads)")
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    if args.duration <= 0:
        ap.error(f"--duration={args.duration}: give a positive number of seconds")
    try:
        first_text, last_text = args.steps.split(":")
        first, last = int(first_text), (int(last_text) if last_text else None)
    except ValueError:
        ap.error(f"--steps={args.steps!r}: give FIRST:LAST, e.g. 2:100 or 51: (to the end)")
    if first < 1 or (last is not None and last < first):
        ap.error(f"--steps={args.steps!r}: FIRST must be >= 1 and LAST >= FIRST")
    from passivempc._threads import limit_threads

    limit_threads()
    mpc = pm.PassiveMPC(paper_problem(intervals=args.intervals), sampling_period=args.sampling_period, solver=SQP(qp=StageIPM(threads=args.threads)))
    inst = mpc.problem.instance
    times: dict[str, list[tuple[int, float]]] = collections.defaultdict(list)  # (sampling instant, seconds)
    last_args = {}
    instant = {"begun": 0, "in_step": False}  # steps begun; whether a step call is running

    def timed(obj, name: str, label: str) -> None:
        call = getattr(obj, name)

        def wrapper(*a, **kw):
            step_call = label == "controller step"
            if step_call:
                instant["begun"] += 1
                instant["in_step"] = True
            # a call outside a step (the preparation) belongs to the next instant
            k = instant["begun"] if instant["in_step"] else instant["begun"] + 1
            t0 = time.perf_counter()
            try:
                out = call(*a, **kw)
            finally:
                if step_call:
                    instant["in_step"] = False
            times[label].append((k, time.perf_counter() - t0))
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
    last = instant["begun"] if last is None else last  # not a preparation for an instant the loop did not reach
    for label, v in times.items():
        ms = np.array([dt for k, dt in v if first <= k <= last]) * 1e3
        if ms.size == 0:
            raise SystemExit(f"--steps={args.steps}: no {label} call in those sampling instants of a {args.duration} s loop")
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
