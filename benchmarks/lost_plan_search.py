"""Search random mismatched arms for one on which the real-time loop loses its plan.

Draws K plants of the paper's flexible-joint arm: each of the seven parameters in which the
paper's "real" arm differs from the nominal (me, de, lce, k1, k2, b1, b2) is drawn uniformly in
nominal * (1 +- spread), independently, with ``numpy.random.default_rng(seed)`` (default seed 1,
spread 0.9; b1 and b2 are tiny but treated the same way, relative to their nominal values). The
draws are made in the order plant 0..K-1, parameter order PARAMS within a plant, so plant i of a
seed is the same whatever K is.

On each plant it runs the nominal controller at N = 175 (T = 3.5 s), delta = 0.02 s, for 24 s
from rest with the one-QP real-time SQP ``sqp-ipm-rti`` (with the controller's last resort and
cold recovery) and records: fallbacks, steps with the plan exhausted, recoveries (cold re-tries
that succeeded: the "back to the MPC" events) and the final error max|x_final - x_bar|.
With ``--ipopt M`` it also runs IPOPT on the M plants with the most fallbacks (minutes each).

    .venv/bin/python benchmarks/lost_plan_search.py --seed 1 --plants 30 --out lost_plan_seed1.json
    .venv/bin/python benchmarks/lost_plan_search.py --seed 1 --only 17 --ipopt 1 --out worst.json
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import passivempc as pm  # noqa: E402
from passivempc.models import NOMINAL_PARAMS, flexible_joint_robot, paper_problem  # noqa: E402

PARAMS = ("me", "de", "lce", "k1", "k2", "b1", "b2")
INTERVALS = 175
DELTA = 0.02
DURATION = 24.0


def draw_plants(plants: int, seed: int, spread: float) -> list[dict[str, float]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(plants):
        out.append({p: float(NOMINAL_PARAMS[p] * (1.0 + rng.uniform(-spread, spread))) for p in PARAMS})
    return out


def run(mpc: pm.PassiveMPC, params: dict[str, float]) -> dict:
    ocp = mpc.ocp
    target = np.asarray(ocp.equilibrium.state, dtype=float)
    t0 = time.perf_counter()
    try:
        res = pm.simulate(mpc, flexible_joint_robot(params), np.zeros(8), DURATION)
        note = ""
    except Exception as exc:  # a run that stops early: keep what it completed
        res = getattr(exc, "partial_result", None)
        note = f"{type(exc).__name__}: {exc}"
        if res is None:
            return {"error": note, "wall_s": time.perf_counter() - t0}
    wall = time.perf_counter() - t0
    back = sum("back to the MPC" in e for e in res.events)
    exhausted = np.asarray(res.plan_exhausted, dtype=bool)
    first_exhausted = float(res.t[np.argmax(exhausted)]) if exhausted.any() else None
    err = np.abs(res.x_fine - target).max(axis=1)
    return {
        "fallbacks": int(res.fallbacks),
        "exhausted": int(exhausted.sum()),
        "recoveries": int(back),
        "final_error": float(np.max(np.abs(res.x_final - target))),
        "max_error": float(err.max()),
        "first_exhausted_t": first_exhausted,
        "applied_cost": float(res.applied_cost),
        "steps": int(res.steps),
        "completed": bool(res.completed),
        "note": note,
        "wall_s": wall,
    }


def fmt_row(i, params, r, solver):
    if "error" in r:
        return f"{i:3d} {solver:12s} error: {r['error']}"
    ps = " ".join(f"{params[p]:.4g}" for p in PARAMS)
    return (f"{i:3d} {solver:12s} fb={r['fallbacks']:5d} exh={r['exhausted']:5d} rec={r['recoveries']:4d} "
            f"err={r['final_error']:.4g} maxerr={r['max_error']:.4g} ({r['wall_s']:.1f} s)  [{ps}]")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plants", type=int, default=30, help="K, the number of plants drawn (default 30)")
    ap.add_argument("--seed", type=int, default=1, help="numpy.random.default_rng seed (default 1)")
    ap.add_argument("--spread", type=float, default=0.9, help="relative half-width of the uniform draws (default 0.9)")
    ap.add_argument("--only", type=int, nargs="*", default=None, help="run only these plant indices (of the K drawn)")
    ap.add_argument("--solver", default="sqp-ipm-rti", help="the real-time solver (default sqp-ipm-rti)")
    ap.add_argument("--ipopt", type=int, default=0, metavar="M", help="also run IPOPT on the M plants with the most fallbacks")
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)

    plants = draw_plants(args.plants, args.seed, args.spread)
    indices = list(range(args.plants)) if args.only is None else args.only
    ocp = paper_problem(intervals=INTERVALS)
    mpc = pm.PassiveMPC(ocp, sampling_period=DELTA, solver=pm.solver_from_name(args.solver))
    print(f"seed={args.seed} spread={args.spread} plants={args.plants} solver={args.solver} "
          f"last_resort={mpc.last_resort.name}; params {PARAMS}", flush=True)
    rows = []
    for i in indices:
        r = run(mpc, plants[i])
        rows.append({"index": i, "params": plants[i], "rti": r})
        print(fmt_row(i, plants[i], r, args.solver), flush=True)

    if args.ipopt > 0:
        ranked = sorted((row for row in rows if "error" not in row["rti"]), key=lambda row: -row["rti"]["fallbacks"])
        ipopt = pm.PassiveMPC(ocp, sampling_period=DELTA, solver=pm.Ipopt())
        for row in ranked[: args.ipopt]:
            r = run(ipopt, row["params"])
            row["ipopt"] = r
            print(fmt_row(row["index"], row["params"], r, "ipopt"), flush=True)

    print("\n idx  fallbacks  exhausted  recoveries  final_err   | ipopt fallbacks  final_err")
    for row in rows:
        r = row["rti"]
        if "error" in r:
            print(f"{row['index']:4d}  error")
            continue
        line = f"{row['index']:4d}  {r['fallbacks']:9d}  {r['exhausted']:9d}  {r['recoveries']:10d}  {r['final_error']:9.4g}"
        if "ipopt" in row and "error" not in row["ipopt"]:
            line += f"   | {row['ipopt']['fallbacks']:15d}  {row['ipopt']['final_error']:9.4g}"
        print(line)
    lost = [row["index"] for row in rows if row["rti"].get("exhausted", 0) > 0]
    print(f"plants whose plan ran out at least once: {lost}")

    if args.out:
        with open(args.out, "w") as f:
            json.dump({"seed": args.seed, "spread": args.spread, "plants": args.plants, "solver": args.solver,
                       "intervals": INTERVALS, "sampling_period": DELTA, "duration": DURATION,
                       "params_order": PARAMS, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
