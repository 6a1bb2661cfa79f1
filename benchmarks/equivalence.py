"""Closed-loop numbers that a refactoring must keep: applied cost, final error, fallbacks, per solver.

Runs the paper's 25 s scenario on the real arm with each named solver (IPOPT and the converged
SQPs at N = 175, delta = 0.02 s; the real-time modes at N = 1750, delta = 0.01 s) and the
gallery examples, and writes one JSON record per run. Two versions of the library are compared
by running this script with each (for instance a checkout of an older commit installed into a
second virtual environment) and then ``--compare A.json B.json``, which prints the largest
relative differences and fails above ``--rtol``.

    .venv/bin/python benchmarks/equivalence.py --out after.json
    .venv/bin/python benchmarks/equivalence.py --compare before.json after.json --rtol 1e-9
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

RUNS = {
    # name: (solver, intervals, sampling period, duration)
    "robot/ipopt": ("ipopt", 175, 0.02, 25.0),
    "robot/sqp": ("sqp", 175, 0.02, 25.0),
    "robot/sqp-ipm": ("sqp-ipm", 175, 0.02, 25.0),
    "robot/sqp-rti2@175": ("sqp-rti2", 175, 0.02, 25.0),
    "robot/sqp-rti": ("sqp-rti", 1750, 0.01, 25.0),
    "robot/sqp-ipm-rti": ("sqp-ipm-rti", 1750, 0.01, 25.0),
    "robot/sqp-ipm-rti2": ("sqp-ipm-rti2", 1750, 0.01, 25.0),
    "msd-chain/ipopt": ("ipopt", None, None, None),
    "msd-chain/sqp-ipm-rti": ("sqp-ipm-rti", None, None, None),
    "dc-motor/ipopt": ("ipopt", None, None, None),
    "dc-motor/sqp-ipm-rti": ("sqp-ipm-rti", None, None, None),
}


def _solver(name):
    import passivempc
    registry = getattr(passivempc, "solver_from_name", None)
    if registry is not None:
        return registry(name)
    from passivempc.bench import make_bench_solver
    return make_bench_solver(name)


def run(key: str) -> dict:
    import passivempc as pm
    from passivempc.examples import EXAMPLES

    example, _ = key.split("/")
    solver, N, delta, duration = RUNS[key]
    ex = EXAMPLES[example]
    N = ex.intervals if N is None else N
    delta = ex.sampling_period if delta is None else delta
    duration = ex.duration if duration is None else duration
    ocp = ex.problem(intervals=N) if example == "robot" else ex.problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=delta, solver=_solver(solver))
    t0 = time.perf_counter()
    res = pm.simulate(mpc, ex.plant(), np.array(ex.x0), duration)
    return {
        "run": key, "solver": solver, "intervals": N, "sampling_period": delta, "duration": duration,
        "applied_cost": float(res.applied_cost),
        "final_error": float(np.max(np.abs(res.x_final - ocp.equilibrium.state))),
        "z_final": float(res.z_final),
        "fallbacks": int(res.fallbacks), "fallback_steps": [int(i) for i in np.flatnonzero(res.fallback)],
        "u_checksum": float(np.sum(np.abs(res.u_fine))),
        "wall_s": time.perf_counter() - t0,
    }


def compare(a_path: str, b_path: str, rtol: float) -> int:
    a = {r["run"]: r for r in json.load(open(a_path))}
    b = {r["run"]: r for r in json.load(open(b_path))}
    worst = 0.0
    bad = 0
    for key in sorted(set(a) & set(b)):
        ra, rb = a[key], b[key]
        line = [key]
        for f in ("applied_cost", "final_error", "z_final", "u_checksum"):
            rel = abs(ra[f] - rb[f]) / max(abs(ra[f]), 1e-300)
            worst = max(worst, rel)
            line.append(f"{f} {ra[f]:.12g} vs {rb[f]:.12g} (rel {rel:.1e})")
            bad += rel > rtol
        same_fb = ra["fallback_steps"] == rb["fallback_steps"]
        bad += not same_fb
        line.append(f"fallbacks {ra['fallbacks']} vs {rb['fallbacks']} ({'same steps' if same_fb else 'DIFFERENT steps'})")
        print("; ".join(line))
    print(f"largest relative difference {worst:.2e}; {'OK' if not bad else 'DIFFERENT'} at rtol {rtol:g}")
    return 1 if bad else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", default=",".join(RUNS), help="comma-separated run names (default: all)")
    ap.add_argument("--out", default="equivalence.json")
    ap.add_argument("--compare", nargs=2, metavar=("A", "B"))
    ap.add_argument("--rtol", type=float, default=1e-9)
    args = ap.parse_args(argv)
    if args.compare:
        return compare(*args.compare, args.rtol)
    out = []
    for key in [k for k in args.runs.split(",") if k]:
        if key not in RUNS:
            ap.error(f"--runs: unknown run {key!r}; known: {', '.join(RUNS)}")
        rec = run(key)
        print(json.dumps(rec)[:300], file=sys.stderr, flush=True)
        out.append(rec)
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
