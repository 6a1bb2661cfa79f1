"""Replay the real-time QPs of the paper's closed loop through StageIPM, one at a time.

The closed loop (the real arm, ``SQP(qp=StageIPM())``) runs up to the last requested step; the
QP of each requested step (its data, warm-start multipliers and whether the loop took its first
step centred, ``StageIPM(rti_centred_step=...)``) is kept and then solved again ``--repeats`` times
with the same compiled solver and that first step. Printed per QP: interior-point iterations,
status, best time and best time per iteration, and the best times of the same solve in two calls
(``prepare``, before the measurement, and the feedback that finishes it), and the same with the
preparation iterating ahead at the predicted state (``StageIPM(iterate_ahead=True)``, as many
iterations as the one-call solve took less one): its feedback's time and iterations and how far its
step is from the one-call solve's, over the whole horizon and over the inputs of the first sampling
period (what the plant gets), each beside the distance of the one-call step from the same QP solved
to convergence (the real-time tolerances leave the plans that loose); then the totals. This isolates the QP solver
from the rest of the step (linearisation, checks, Python) and from the closed loop's drift, so
two versions of ``_stage_ipm.c`` can be compared on the same QPs.

    .venv/bin/python benchmarks/replay_qps.py --out replay.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

import passivempc as pm
from passivempc.bench import machine
from passivempc.models import REAL_PARAMS, flexible_joint_robot, paper_problem
from passivempc.sqp import SQP
from passivempc.stage_ipm import StageIPM

# every third step of the transient (the first second) and a few after it, among them the
# infeasible QPs near t = 2 s
DEFAULT_STEPS = tuple(range(1, 101, 3)) + tuple(range(190, 211, 2)) + (500, 1500)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--intervals", type=int, default=1750)
    ap.add_argument("--sampling-period", type=float, default=0.01)
    ap.add_argument("--steps", default=",".join(map(str, DEFAULT_STEPS)), help="comma-separated real-time steps (1 = the first after the cold solve)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    steps = sorted({int(s) for s in args.steps.split(",") if s.strip()})
    if not steps or steps[0] < 1:
        ap.error(f"--steps={args.steps!r}: give positive step numbers, e.g. 1,4,7")
    if args.repeats < 1:
        ap.error(f"--repeats={args.repeats}: give at least 1")

    ocp = paper_problem(intervals=args.intervals)
    # captured without iterations ahead, so that the one-call replay takes the loop's iterations
    mpc = pm.PassiveMPC(ocp, sampling_period=args.sampling_period, solver=SQP(qp=StageIPM(iterate_ahead=False)))
    ipm = mpc.problem.instance.qp_solver  # the QP-solver instance (protocol of passivempc.qp)
    captured, count = {}, [0]
    solve = ipm.solve

    def capturing(qp, warm, *, converge, time_limit=None, prepared=None):
        count[0] += 0 if converge else 1
        keep = not converge and count[0] in steps
        centred = ipm.centred_next  # the loop's first step for this QP (StageIPM(rti_centred_step=...))
        res = solve(qp, warm, converge=converge, time_limit=time_limit, prepared=prepared)
        if keep:
            copy = lambda obj: dataclasses.replace(obj, **{f.name: np.array(getattr(obj, f.name), copy=True)
                                                          for f in dataclasses.fields(obj) if getattr(obj, f.name) is not None})
            captured[count[0]] = (copy(qp), None if warm is None else copy(warm), res.iterations, centred)
        return res

    ipm.solve = capturing
    duration = round((steps[-1] + 1) * args.sampling_period, 9)
    pm.simulate(mpc, flexible_joint_robot(REAL_PARAMS), np.zeros(8), duration)
    ipm.solve = solve

    nx, nu = ipm.structure.nx, ipm.structure.nu
    first = np.concatenate([np.arange(k * (nx + nu) + nx, (k + 1) * (nx + nu))
                            for k in range(ocp.steps_per_sample(args.sampling_period))])  # the first period's inputs
    rows = []
    print(f"{'step':>5} {'its':>4} {'status':<10} {'best ms':>8} {'ms/it':>6} {'prepare':>8} {'feedback':>8}"
          f" | ahead: {'prepare':>8} {'feedback':>8} {'fb its':>6} {'max |dstep|':>11} {'(conv.)':>8} {'|du_1|':>8} {'(conv.)':>8}")
    for k in steps:
        if k not in captured:
            continue
        qp, warm, loop_iterations, centred = captured[k]
        times, prep, fb, aprep, afb = [], [], [], [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            ipm.centred_next = centred  # each solve sets it for the next
            res = ipm.solve(qp, warm, converge=False)
            t1 = time.perf_counter()
            ipm.centred_next = centred  # each solve sets it for the next
            token = ipm.prepare(qp, warm, converge=False)
            t2 = time.perf_counter()
            split = ipm.solve(qp, warm, converge=False, prepared=token)
            t3 = time.perf_counter()
            times.append(t1 - t0)
            prep.append(t2 - t1)
            fb.append(t3 - t2)
            if not np.array_equal(split.step, res.step):
                raise SystemExit(f"step {k}: the prepared solve differs from the one-call solve")
            t0 = time.perf_counter()
            # the predicted initial state d0 = 0 (the replay does not know the loop's last prediction error)
            ipm.centred_next = centred  # each solve sets it for the next
            token = ipm.prepare(dataclasses.replace(qp, d0=None), warm, converge=False, ahead_iterations=res.iterations - 1)
            t1 = time.perf_counter()
            ahead = ipm.solve(qp, warm, converge=False, prepared=token)
            t2 = time.perf_counter()
            aprep.append(t1 - t0)
            afb.append(t2 - t1)
        best = min(times)
        fb_its = ahead.iterations - ahead.ahead_iterations
        dstep = float(np.max(np.abs(ahead.step - res.step)))
        du = float(np.max(np.abs(ahead.step[first] - res.step[first])))
        converged = ipm.solve(qp, warm, converge=True).step
        dconv = float(np.max(np.abs(converged - res.step)))
        duconv = float(np.max(np.abs(converged[first] - res.step[first])))
        rows.append({"step": k, "iterations": res.iterations, "loop_iterations": loop_iterations, "status": res.message, "best_s": best,
                     "per_iteration_s": best / max(res.iterations, 1), "prepare_s": min(prep), "feedback_s": min(fb),
                     "ahead_iterations": ahead.ahead_iterations, "ahead_feedback_iterations": fb_its, "ahead_status": ahead.message,
                     "ahead_prepare_s": min(aprep), "ahead_feedback_s": min(afb), "ahead_max_step_difference": dstep,
                     "converged_max_step_difference": dconv, "ahead_first_input_difference": du,
                     "converged_first_input_difference": duconv})
        print(f"{k:5d} {res.iterations:4d} {res.message[:10]:<10} {best * 1e3:8.2f} {best / max(res.iterations, 1) * 1e3:6.2f} "
              f"{min(prep) * 1e3:8.2f} {min(fb) * 1e3:8.2f} | {min(aprep) * 1e3:8.2f} {min(afb) * 1e3:8.2f} {fb_its:6d} {dstep:11.2e} {dconv:8.1e} {du:8.1e} {duconv:8.1e}")
    its = np.array([r["iterations"] for r in rows])
    per = np.array([r["per_iteration_s"] for r in rows])
    print(f"{len(rows)} QPs: {its.sum()} iterations (max {its.max()}), not converged {sum(not r['status'].startswith('converged') for r in rows)}, "
          f"median time per iteration {np.median(per) * 1e3:.2f} ms; in two calls: prepare median "
          f"{np.median([r['prepare_s'] for r in rows]) * 1e3:.2f} ms, feedback {np.median([r['feedback_s'] for r in rows]) * 1e3:.2f} ms "
          f"against {np.median([r['best_s'] for r in rows]) * 1e3:.2f} ms in one")
    afb = np.array([r["ahead_feedback_s"] for r in rows])
    print(f"iterating ahead: feedback median {np.median(afb) * 1e3:.2f} ms, max {afb.max() * 1e3:.2f} ms, "
          f"{sum(r['ahead_feedback_iterations'] for r in rows)} feedback iterations (max {max(r['ahead_feedback_iterations'] for r in rows)}), "
          f"largest step difference {max(r['ahead_max_step_difference'] for r in rows):.2e} (the one-call step from the converged one: "
          f"{max(r['converged_max_step_difference'] for r in rows):.2e}), in the first period's inputs "
          f"{max(r['ahead_first_input_difference'] for r in rows):.2e} ({max(r['converged_first_input_difference'] for r in rows):.2e})")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"command": vars(args), "machine": machine(), "qps": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
