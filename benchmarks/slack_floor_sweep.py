"""The real-time QPs' starting slack floor (``StageIPM(rti_slack_min=...)``) over several plants.

For each floor, the paper's controller (``SQP(qp=StageIPM(rti_slack_min=floor))``, N = 1750, δ =
0.01 s unless given, no deadline, so every number is deterministic) runs ``--duration`` seconds
from rest on the paper's real arm and on ``--plants`` arms drawn as ``lost_plan_search.py`` draws
them (the seven parameters in which the real arm differs from the nominal, each uniform in nominal
* (1 +- ``--spread``), ``numpy.random.default_rng(--seed)``). Printed per floor and plant: the
interior-point iterations of the real-time QPs (the cold first solve excluded), how many QPs took 4
or more, the longest, the applied cost and the fallbacks; then per floor the totals.

    .venv/bin/python benchmarks/slack_floor_sweep.py --floors 1e-4,3e-4,1e-3,3e-3 --plants 5
"""

from __future__ import annotations

import argparse
import collections
import importlib.util
import json
from pathlib import Path

import numpy as np

import passivempc as pm
from passivempc.models import REAL_PARAMS, flexible_joint_robot, paper_problem
from passivempc.sqp import SQP
from passivempc.stage_ipm import StageIPM


def _draw_plants(plants: int, seed: int, spread: float) -> list[dict[str, float]]:
    spec = importlib.util.spec_from_file_location("lost_plan_search", Path(__file__).with_name("lost_plan_search.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.draw_plants(plants, seed, spread)


def _floats(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--floors={text!r}: give comma-separated numbers, e.g. 1e-4,1e-3") from None
    if not values or any(not v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"--floors={text!r}: give positive numbers")
    return values


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--floors", type=_floats, default=[1e-4, 3e-4, 1e-3, 3e-3], help="comma-separated rti_slack_min values")
    ap.add_argument("--plants", type=int, default=5, help="drawn arms besides the paper's real one (default 5)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--spread", type=float, default=0.5, help="relative half-width of the draws (default 0.5)")
    ap.add_argument("--duration", type=float, default=2.0, help="seconds of closed loop per run (default 2: the transient)")
    ap.add_argument("--intervals", type=int, default=1750)
    ap.add_argument("--sampling-period", type=float, default=0.01)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.plants < 0 or args.duration <= 0:
        ap.error("--plants must be >= 0 and --duration > 0")
    from passivempc._threads import limit_threads

    limit_threads()
    plants = [("real", dict(REAL_PARAMS))] + [(f"drawn {i + 1}", {**REAL_PARAMS, **p})
                                             for i, p in enumerate(_draw_plants(args.plants, args.seed, args.spread))]
    ocp = paper_problem(intervals=args.intervals)
    rows = []
    print(f"{'floor':>8s} {'plant':8s} {'QP its':>7s} {'>=4':>4s} {'max':>4s} {'cost':>12s} {'fallbacks':>9s}")
    for floor in args.floors:
        mpc = pm.PassiveMPC(ocp, sampling_period=args.sampling_period, solver=SQP(qp=StageIPM(rti_slack_min=floor)))
        inst = mpc.problem.instance
        counts: list[int] = []
        qp_solve = inst.qp_solver.solve

        def solve(*a, **kw):
            res = qp_solve(*a, **kw)
            counts.append(int(res.iterations))
            return res

        inst.qp_solver.solve = solve
        for name, params in plants:
            counts.clear()
            result = pm.simulate(mpc, flexible_joint_robot(params), np.zeros(8), args.duration)
            loop = counts[-(len(result.status) - 1):] if len(result.status) > 1 else []
            row = {"floor": floor, "plant": name, "qp_iterations": int(sum(loop)), "qps_4_or_more": int(sum(c >= 4 for c in loop)),
                   "max_iterations": int(max(loop, default=0)), "applied_cost": float(result.applied_cost),
                   "fallbacks": int(np.sum(result.fallback)), "statuses": dict(collections.Counter(result.status))}
            rows.append(row)
            print(f"{floor:8.0e} {name:8s} {row['qp_iterations']:7d} {row['qps_4_or_more']:4d} {row['max_iterations']:4d} "
                  f"{row['applied_cost']:12.2f} {row['fallbacks']:9d}")
    print("\ntotals over the plants")
    for floor in args.floors:
        mine = [r for r in rows if r["floor"] == floor]
        print(f"{floor:8.0e} QP iterations {sum(r['qp_iterations'] for r in mine):6d}  QPs of 4 or more {sum(r['qps_4_or_more'] for r in mine):4d}"
              f"  longest {max(r['max_iterations'] for r in mine):3d}  fallbacks {sum(r['fallbacks'] for r in mine)}")
    if args.out:
        from passivempc.bench import machine

        with open(args.out, "w") as fh:
            json.dump({"command": vars(args), "machine": machine(), "plants": plants, "runs": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
