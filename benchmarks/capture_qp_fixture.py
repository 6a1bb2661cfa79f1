"""Capture QPs of the arm's closed loop, with reference solutions, into ``tests/fixtures/arm_qps.npz``.

The paper's problem at N = 175 (``paper_problem(intervals=175)``, sampling period 0.02 s) runs in
closed loop on the real arm (``flexible_joint_robot(REAL_PARAMS)``) with ``SQP(qp=StageIPM(iterate_ahead=False))``
(real-time iterations). The QP-solver instance (``mpc.problem.instance.qp_solver``, the protocol of
``passivempc.qp``: ``solve(qp, warm, *, converge)``) is wrapped to record the data of every QP (a
``StageQP``), its warm start (a ``QPWarmStart``), the settings it is solved with
(``StageIPM.settings(converge=..., warm=..., centred_first=...)``: tolerances, iteration limit,
starting floors and whether the loop took its first step centred)
and what the solver returned. Kept: the cold first QP, a few of the transient, the hardest QP near
t = 2 s (the arm's near-infeasible ones) and a late one. Each kept QP is then solved by an
independent solver (cvxopt's sparse interior point on the same QP as one sparse problem: no
Riccati recursion, no stage structure) to tight tolerances; its solution and objective are stored
with the QP.

Run it from the repository's root with its own environment:

    .venv/bin/python benchmarks/capture_qp_fixture.py --out tests/fixtures/arm_qps.npz

``--intervals 1750 --sampling-period 0.01`` captures the real-time scenario instead.

``--all PATH`` also writes every QP of the run with the solver's outputs (large; not committed):
two versions of ``_stage_ipm.c`` can be checked to give the same results on all of them
(``benchmarks/ipm_sources.py``); with ``--out ''`` nothing else is written (no reference solves), and
``--all-after SECONDS`` keeps only the QPs from that time on.

The fixture's keys are ``<name>/<field>``; ``names`` lists the QPs. Fields: the data ``H g A B c
lb ub d0 e eidx`` (layout of ``_stage_ipm.c``), ``multipliers0`` (the warm start the loop passed;
empty for a cold QP), ``tol optimality_tol max_iter slack_min multiplier_min centred_first`` (the
loop's settings; a fixture without ``centred_first`` is of Mehrotra's first steps), ``real_time`` (a real-time step's QP rather than a converging SQP's), the loop solver's
``loop_status loop_iterations loop_step loop_multipliers loop_costates loop_terminal``, the
reference ``ref_step ref_cost ref_status`` (cvxopt's), ``ref_min_violation`` (the least
relaxation of the bounds that makes the QP feasible: 0 unless infeasible), and ``dims = (N, nx, nu)``, ``time``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def dense_qp(q):
    """The stage QP ``q`` (a dict of the fixture's fields) as one sparse QP over v: min 1/2 v'Pv + g'v,
    Aeq v = beq, Gv <= h. s_0 and the fixed terminal entries become equalities, their bounds are dropped
    (as in _stage_ipm.c); bounds with |value| >= 1e20 are absent."""
    import scipy.sparse as sp

    N, nx, nu = (int(x) for x in q["dims"])
    ns, nv = nx + nu, int(q["dims"][0]) * (nx + nu) + nx
    eidx = np.asarray(q["eidx"], dtype=int)
    blocks = [q["H"][k * ns * ns:(k + 1) * ns * ns].reshape(ns, ns, order="F") for k in range(N)]
    blocks.append(q["H"][N * ns * ns:].reshape(nx, nx, order="F"))
    P = sp.block_diag(blocks, format="csc")
    P = 0.5 * (P + P.T)
    rows, cols, vals, beq = [], [], [], []
    r = 0
    for k in range(N):
        Ak = q["A"][k * nx * nx:(k + 1) * nx * nx].reshape(nx, nx, order="F")
        Bk = q["B"][k * nx * nu:(k + 1) * nx * nu].reshape(nx, nu, order="F")
        M = np.hstack([Ak, Bk, -np.eye(nx)])
        ii, jj = np.nonzero(M)
        rows += list(r + ii); cols += list(k * ns + jj); vals += list(M[ii, jj])
        beq += list(-q["c"][k * nx:(k + 1) * nx])
        r += nx
    for i in range(nx):
        rows.append(r); cols.append(i); vals.append(1.0); beq.append(q["d0"][i]); r += 1
    for j, i in enumerate(eidx):
        rows.append(r); cols.append(N * ns + i); vals.append(1.0); beq.append(q["e"][j]); r += 1
    Aeq = sp.csc_matrix((vals, (rows, cols)), shape=(r, nv))
    lb, ub = q["lb"].copy(), q["ub"].copy()
    free = np.zeros(nv, dtype=bool)
    free[:nx] = True
    free[N * ns + eidx] = True
    lo = np.nonzero((lb > -1e20) & ~free)[0]
    hi = np.nonzero((ub < 1e20) & ~free)[0]
    G = sp.vstack([sp.csc_matrix((-np.ones(len(lo)), (np.arange(len(lo)), lo)), shape=(len(lo), nv)),
                   sp.csc_matrix((np.ones(len(hi)), (np.arange(len(hi)), hi)), shape=(len(hi), nv))]).tocsc()
    h = np.concatenate([-lb[lo], ub[hi]])
    return P, q["g"].copy(), Aeq, np.asarray(beq), G, h


def reference_solution(q, *, tol=1e-10):
    """cvxopt's solution of the QP: (v, objective, status)."""
    import cvxopt
    from cvxopt import solvers

    def spm(M):
        M = M.tocoo()
        return cvxopt.spmatrix(M.data.tolist(), M.row.tolist(), M.col.tolist(), M.shape)

    P, g, Aeq, beq, G, h = dense_qp(q)
    solvers.options.update({"show_progress": False, "abstol": tol, "reltol": tol, "feastol": tol, "maxiters": 200})
    sol = solvers.qp(spm(P), cvxopt.matrix(g), spm(G), cvxopt.matrix(h), spm(Aeq), cvxopt.matrix(beq))
    v = np.asarray(sol["x"]).reshape(-1)
    cost = float(0.5 * v @ (P @ v) + g @ v)
    return v, cost, sol["status"]


def min_violation(q):
    """The least uniform relaxation t >= 0 of the bounds that makes the QP's constraints feasible
    (an LP solved by HiGHS): 0 for a feasible QP, positive for an infeasible one."""
    import scipy.sparse as sp
    from scipy.optimize import linprog

    _, g, Aeq, beq, G, h = dense_qp(q)
    nv = len(g)
    cost = np.zeros(nv + 1)
    cost[-1] = 1.0
    A_ub = sp.hstack([G, -sp.csc_matrix(np.ones((G.shape[0], 1)))]).tocsc()
    A_eq = sp.hstack([Aeq, sp.csc_matrix((Aeq.shape[0], 1))]).tocsc()
    bounds = [(None, None)] * nv + [(0, None)]
    res = linprog(cost, A_ub=A_ub, b_ub=h, A_eq=A_eq, b_eq=beq, bounds=bounds, method="highs")
    if res.status != 0:
        raise RuntimeError(f"the feasibility LP failed: {res.message}")
    return float(res.x[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="tests/fixtures/arm_qps.npz", help="the fixture ('': none, with --all)")
    ap.add_argument("--duration", type=float, default=12.0, help="seconds of closed loop (the late QP is its last)")
    ap.add_argument("--transient", default="3,15", help="real-time steps of the transient to keep")
    ap.add_argument("--intervals", type=int, default=175)
    ap.add_argument("--sampling-period", type=float, default=0.02)
    ap.add_argument("--all", default=None, help="also write every QP of the run, with the solver's outputs, here")
    ap.add_argument("--all-after", type=float, default=0.0, help="--all keeps the QPs from this time on (seconds)")
    args = ap.parse_args(argv)

    import passivempc as pm
    from passivempc._stage_ipm_lib import QPStatus
    from passivempc.models import REAL_PARAMS, flexible_joint_robot, paper_problem
    from passivempc.sqp import SQP
    from passivempc.stage_ipm import StageIPM

    delta, N = args.sampling_period, args.intervals
    ocp = paper_problem(intervals=N)
    # without iterations ahead: each QP is then solved in one call (its prepared feedback is that solve to the bit)
    mpc = pm.PassiveMPC(ocp, sampling_period=delta, solver=SQP(qp=StageIPM(iterate_ahead=False)))
    ipm = mpc.problem.instance.qp_solver  # the QP-solver instance (protocol of passivempc.qp)
    if not isinstance(getattr(ipm, "options", None), StageIPM):
        raise SystemExit(f"the loop's QP solver is {type(ipm).__name__}, not StageIPM's instance")
    structure = ipm.structure
    status_of = {s.message: s for s in QPStatus}  # QPResult carries the C status as its message
    captured = []
    solve = ipm.solve
    clock = {"t": 0.0}

    def recording(qp, warm=None, *, converge, time_limit=None, prepared=None):
        centred = not converge and ipm.centred_next  # the loop's choice for this QP (StageIPM(rti_centred_step=...))
        settings = ipm.options.settings(converge=converge, warm=warm is not None, centred_first=centred)
        q = {n: np.array(getattr(qp, n), dtype=float, copy=True).reshape(-1) for n in "H g A B c lb ub d0 e".split()}
        q["eidx"] = np.array(structure.terminal_index, dtype=np.int32)
        q["dims"] = np.array([structure.N, structure.nx, structure.nu])
        q["multipliers0"] = (np.zeros(0) if warm is None else
                             np.concatenate([np.asarray(warm.lower, dtype=float).reshape(-1),
                                             np.asarray(warm.upper, dtype=float).reshape(-1)]))
        q["tol"], q["max_iter"] = float(settings.tol), int(settings.max_iter)
        q["optimality_tol"] = float(settings.optimality_tol)
        q["slack_min"], q["multiplier_min"] = float(settings.slack_min), float(settings.multiplier_min)
        q["real_time"] = not converge
        q["centred_first"] = centred
        q["time"] = clock["t"]
        res = solve(qp, warm, converge=converge, time_limit=time_limit, prepared=prepared)
        q["loop_status"], q["loop_iterations"] = int(status_of[res.message]), int(res.iterations)
        q["loop_step"] = np.array(res.step, dtype=float, copy=True)
        q["loop_multipliers"] = np.concatenate([np.asarray(res.lower, dtype=float), np.asarray(res.upper, dtype=float)])
        q["loop_costates"] = np.array(res.costates, dtype=float, copy=True).reshape(structure.N, structure.nx)
        q["loop_terminal"] = np.array(res.terminal, dtype=float, copy=True)
        captured.append(q)
        return res

    ipm.solve = recording
    plant = flexible_joint_robot(REAL_PARAMS)
    t0 = time.perf_counter()
    # the time of each QP: the controller's steps are counted
    step = mpc.step

    def counting(*a, **kw):
        out = step(*a, **kw)
        clock["t"] += delta
        return out

    mpc.step = counting
    try:
        pm.simulate(mpc, plant, np.zeros(8), args.duration)
    finally:
        ipm.solve = solve
        del mpc.step
    print(f"{len(captured)} QPs in {time.perf_counter() - t0:.1f} s")

    if args.all:
        kept = [q for q in captured if q["time"] >= args.all_after]
        np.savez_compressed(args.all, **{f"{i}/{k}": np.asarray(v) for i, q in enumerate(kept) for k, v in q.items()})
    if not args.out:
        return 0  # --out '': the QPs of --all only, without the fixture's reference solves

    rt = [i for i, q in enumerate(captured) if q["real_time"]]
    keep = {"cold": 0}
    for s in (int(x) for x in args.transient.split(",") if x.strip()):
        if s - 1 < len(rt):
            keep[f"transient{s}"] = rt[s - 1]
    # around t = 2 s the arm's QPs become infeasible for a few steps: the first of them, and the last
    # feasible one before it (near-infeasible)
    failed = [i for i in rt if 1.5 <= captured[i]["time"] <= 2.5 and captured[i]["loop_status"] != 0]
    if failed:
        before = [i for i in rt if i < failed[0] and captured[i]["loop_status"] == 0]
        if before:
            keep["near_infeasible"] = before[-1]
        keep["infeasible"] = failed[0]
    keep["late"] = rt[-1]
    out = {}
    for name, i in keep.items():
        q = captured[i]
        v, cost, status = reference_solution(q)
        violation = min_violation(q)
        print(f"{name:>16}: QP {i} t = {q['time']:.2f} s, loop status {q['loop_status']} in {q['loop_iterations']} its; "
              f"reference {status}, cost {cost:.12e}; least bound violation {violation:.3e}")
        q = dict(q, ref_step=v, ref_cost=cost, ref_status=str(status), ref_min_violation=violation)
        for k, val in q.items():
            out[f"{name}/{k}"] = np.asarray(val)
    out["names"] = np.array(list(keep))
    np.savez_compressed(args.out, **out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
