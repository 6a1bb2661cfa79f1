"""The compiled stage-structured interior point as a numerical library: its C interface, its binding,
and its answers on QPs of the arm's closed loop against an independent QP solver.

Everything here goes through ``passivempc._stage_ipm_lib`` only (not the SQP).

The fixture ``tests/fixtures/arm_qps.npz`` (regenerate with ``benchmarks/capture_qp_fixture.py``)
holds QPs captured from the closed loop of the paper's problem at N = 175 on the real arm: the cold
first QP, two of the transient, the last feasible one before the infeasible QPs near t = 1.9 s
(near-infeasible), the first infeasible one, and a late one; with cvxopt's solutions (a sparse
interior point on the whole QP: no Riccati recursion) and the least relaxation of the bounds that
makes each QP feasible (HiGHS). Tolerances against the reference, with tol = 1e-9 and
optimality_tol = 5e-9: objective 1e-9 relative (max(1, |cost|)) plus the duality gap (the
number of bounds times the mean complementarity, by which an interior point's objective may exceed
the optimum), primal step 1e-5 relative to
max(1, max |step|) (the cold QP has weakly active bounds: the point is determined to about
sqrt(complementarity)), equalities and bounds 1e-9.
"""

from __future__ import annotations

import ctypes
import dataclasses
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from passivempc._codegen import CompileOptions
from passivempc._errors import InvalidArgumentError, PassiveMPCError
from passivempc._stage_ipm_lib import (
    IPMSettings, QPStatus, StageIPMSolver, StageQPResult, _Info, _Settings, build_library, library_default_settings,
    stage_ipm_source,
)

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "arm_qps.npz"
HEADER = ROOT / "src" / "passivempc" / "_stage_ipm.h"
SOURCE = ROOT / "src" / "passivempc" / "_stage_ipm.c"
DATA = ("H", "g", "A", "B", "c", "lb", "ub", "d0", "e")

FIXTURE_SETTINGS = IPMSettings(tol=1e-9, optimality_tol=5e-9, max_iter=100)
WARM_FLOORS = {"slack_min": 1e-4, "multiplier_min": 1e-4}  # the real-time steps' floors
COST_RTOL, STEP_RTOL, FEAS_TOL = 1e-9, 1e-5, 1e-9


def _capture_module():
    spec = importlib.util.spec_from_file_location("capture_qp_fixture", ROOT / "benchmarks" / "capture_qp_fixture.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


capture = _capture_module()


def _fixture():
    z = np.load(FIXTURE)
    out = {}
    for name in z["names"]:
        out[str(name)] = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith(f"{name}/")}
    return out


QPS = _fixture()
FEASIBLE = [n for n, q in QPS.items() if float(q["ref_min_violation"]) == 0.0]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return CompileOptions(cache_dir=tmp_path_factory.mktemp("ipm_cache"))


@pytest.fixture(scope="module")
def arm_solver(cache):
    q = QPS["cold"]
    N, nx, nu = (int(x) for x in q["dims"])
    return StageIPMSolver(N, nx, nu, q["eidx"], compile=cache)


def _data(q):
    return [q[k] for k in DATA]


def _blocks(q, N, nx, nu):
    ns = nx + nu
    Hs = [q["H"][k * ns * ns:(k + 1) * ns * ns].reshape(ns, ns, order="F") for k in range(N)]
    return Hs, q["H"][N * ns * ns:].reshape(nx, nx, order="F")


def _gap(q, res, nx):
    """The interior point's duality gap at its last iterate, ncon * mu: how far its objective may be
    above the optimum (the reference's) at the tolerances it stopped at."""
    lb, ub = np.asarray(q["lb"]), np.asarray(q["ub"])
    free = np.ones(lb.size, bool)
    free[:nx] = False  # s_0 is fixed, and so are the terminal entries
    free[lb.size - nx + np.asarray(q["eidx"], int)] = False
    ncon = int(np.sum(free & (lb > -1e20)) + np.sum(free & (ub < 1e20)))
    return ncon * res.mu


def _cost_matches(q, res, N, nx, nu):
    ref_cost = float(q["ref_cost"])
    return abs(_cost(q, res.step, N, nx, nu) - ref_cost) <= COST_RTOL * max(1.0, abs(ref_cost)) + _gap(q, res, nx)


def _cost(q, v, N, nx, nu):
    ns = nx + nu
    Hs, HN = _blocks(q, N, nx, nu)
    quad = sum(0.5 * v[k * ns:(k + 1) * ns] @ Hs[k] @ v[k * ns:(k + 1) * ns] for k in range(N))
    return float(quad + 0.5 * v[N * ns:] @ HN @ v[N * ns:] + q["g"] @ v)


def _kkt(q, res: StageQPResult, N, nx, nu):
    """The KKT residuals of a result: (equalities, bound violation, stationarity relative to max(1, |g|),
    complementarity max |slack * multiplier|), from the dense form of capture_qp_fixture."""
    P, g, Aeq, beq, G, h = capture.dense_qp(dict(q, dims=np.array([N, nx, nu]), eidx=np.asarray(q["eidx"])))
    v, nv = res.step, len(res.step)
    eq = float(np.max(np.abs(Aeq @ v - beq)))
    viol = float(max(0.0, np.max(G @ v - h))) if G.shape[0] else 0.0
    ll, lu = res.multipliers[:nv], res.multipliers[nv:]
    # rows of Aeq: N dynamics blocks (A s + B u - s+ = -c: the costates enter with that sign), s_0, the terminal rows
    r = P @ v + g - ll + lu + Aeq[: N * nx].T @ res.costates.reshape(-1) + Aeq[N * nx + nx:].T @ res.terminal
    stat = float(np.max(np.abs(r[nx:]))) / max(1.0, float(np.max(np.abs(g[nx:]))))
    lb, ub = q["lb"], q["ub"]
    free = np.zeros(nv, dtype=bool)
    free[:nx] = True
    free[N * (nx + nu) + np.asarray(q["eidx"], dtype=int)] = True
    comp = 0.0
    for mask, slack, lam in ((lb > -1e20) & ~free, v - lb, ll), ((ub < 1e20) & ~free, ub - v, lu):
        if mask.any():
            comp = max(comp, float(np.max(np.abs(slack[mask] * lam[mask]))))
    return eq, viol, stat, comp


def _random_stage_qp(rng, N, nx, nu, ne, *, box, flat_last_state=False):
    """A random convex stage QP in the layout of _stage_ipm.c. ``flat_last_state``: the last state is
    like the real problem's z, an integrator of the others with no curvature in the Hessian (a linear
    cost and a lower bound keep it bounded)."""
    ns = nx + nu
    nv = N * ns + nx
    H, A, B = [], [], []
    for _ in range(N):
        M = rng.standard_normal((ns, ns))
        Hk = M @ M.T / ns + 0.1 * np.eye(ns)
        Ak = np.eye(nx) + 0.1 * rng.standard_normal((nx, nx))
        if flat_last_state:
            Hk[nx - 1, :] = Hk[:, nx - 1] = 0.0
            Ak[nx - 1, :] = 0.0
            Ak[nx - 1, nx - 1] = 1.0
            Ak[nx - 1, : nx - 1] = 0.05 * rng.standard_normal(nx - 1)
        H.append(Hk)
        A.append(Ak)
        B.append(rng.standard_normal((nx, nu)) / np.sqrt(nu))
    M = rng.standard_normal((nx, nx))
    HN = M @ M.T / nx + 0.1 * np.eye(nx)
    if flat_last_state:
        HN[nx - 1, :] = HN[:, nx - 1] = 0.0
    g = rng.standard_normal(nv)
    c = 0.1 * rng.standard_normal(N * nx)
    lb, ub = np.full(nv, -np.inf), np.full(nv, np.inf)
    lb[nx:], ub[nx:] = -box, box
    if flat_last_state:
        z = np.arange(1, N + 1) * ns + nx - 1
        g[z] = np.abs(g[z]) * 1e-2  # the cost pushes z down onto its lower bound
        lb[z], ub[z] = -0.2, np.inf
        c[nx - 1::nx] = 0.0
    return dict(
        H=np.concatenate([h.ravel(order="F") for h in H] + [HN.ravel(order="F")]), g=g,
        A=np.concatenate([a.ravel(order="F") for a in A]), B=np.concatenate([b.ravel(order="F") for b in B]),
        c=c, lb=lb, ub=ub, d0=np.zeros(nx), e=0.05 * rng.standard_normal(ne),
    )


def _as_fixture(data, N, nx, nu, ne):
    return dict(data, dims=np.array([N, nx, nu]), eidx=np.arange(ne, dtype=np.int32))


# ---------------------------------------------------------------------------------------------
# 1. the arm's QPs against the reference


@pytest.mark.parametrize("centred", [False, True])
@pytest.mark.parametrize("start", ["cold", "warm"])
@pytest.mark.parametrize("name", FEASIBLE)
def test_fixture_qp_matches_the_reference_solution(name, start, centred, arm_solver):
    """Mehrotra's iterations, or a centred first step and Mehrotra's after it (centred_first): the
    same QP solution, the reference's, to the tolerances."""
    q = QPS[name]
    N, nx, nu = (int(x) for x in q["dims"])
    settings = FIXTURE_SETTINGS.replace(centred_first=centred)
    if start == "cold":
        res = arm_solver.solve(*_data(q), settings=settings)
    else:
        # the loop's warm start (the previous QP's multipliers, shifted); the cold QP has none: its own solution's
        lam0 = q["multipliers0"] if q["multipliers0"].size else q["loop_multipliers"]
        res = arm_solver.solve(*_data(q), multipliers0=lam0, settings=settings.replace(**WARM_FLOORS))
    assert res.status is QPStatus.CONVERGED and res.ok, res.message
    ref = q["ref_step"]
    assert _cost_matches(q, res, N, nx, nu)
    assert np.max(np.abs(res.step - ref)) <= STEP_RTOL * max(1.0, float(np.max(np.abs(ref))))
    eq, viol, stat, comp = _kkt(q, res, N, nx, nu)
    assert eq <= FEAS_TOL and viol <= FEAS_TOL
    # each bound's slack * multiplier is at most their sum, the duality gap (a weakly active bound
    # can hold most of it)
    assert stat <= 1e-7 and comp <= max(1e-6, 1.01 * _gap(q, res, nx))
    assert res.residual <= FIXTURE_SETTINGS.tol and res.mu <= FIXTURE_SETTINGS.optimality_tol
    assert np.all(res.multipliers >= 0)


def test_warm_start_takes_fewer_iterations_on_the_arm(arm_solver):
    for name in FEASIBLE:
        q = QPS[name]
        cold = arm_solver.solve(*_data(q), settings=FIXTURE_SETTINGS)
        warm = arm_solver.solve(*_data(q), multipliers0=cold.multipliers, settings=FIXTURE_SETTINGS.replace(**WARM_FLOORS))
        assert cold.ok and warm.ok and warm.iterations < cold.iterations, name


@pytest.mark.parametrize("name", list(QPS))
def test_fixture_qp_reproduces_the_closed_loop(name, arm_solver):
    """With the loop's settings (its tolerances, iteration limit and starting floors) the solver takes the
    iterations it took in the loop and returns the same step (to the bit on the CPU that captured it)."""
    q = QPS[name]
    settings = IPMSettings(tol=float(q["tol"]), optimality_tol=float(q["optimality_tol"]), max_iter=int(q["max_iter"]),
                           slack_min=float(q["slack_min"]), multiplier_min=float(q["multiplier_min"]))
    lam0 = q["multipliers0"] if q["multipliers0"].size else None
    res = arm_solver.solve(*_data(q), multipliers0=lam0, settings=settings)
    assert int(res.status) == int(q["loop_status"]) and res.iterations == int(q["loop_iterations"])
    scale = max(1.0, float(np.max(np.abs(q["loop_step"]))))
    assert np.max(np.abs(res.step - q["loop_step"])) <= 1e-9 * scale


def test_a_centred_first_step_takes_the_late_qp_in_one_iteration(arm_solver):
    """The loop's QP after the transient, warm-started, with its real-time settings: one interior-point
    iteration with Mehrotra's step and one with the centred step (one backward and one forward sweep
    instead of two each), both within the real-time tolerances (residuals 1e-4, complementarity and
    stationarity 0.3) and near each other. The centred step's target is in its right-hand side:
    after its full step the mean complementarity is that target plus the mean of the step's own
    products dt dlambda (measured: 0.02999994 against 0.03)."""
    q = QPS["late"]
    N, nx, nu = (int(x) for x in q["dims"])
    settings = IPMSettings(tol=float(q["tol"]), optimality_tol=float(q["optimality_tol"]), max_iter=int(q["max_iter"]),
                           slack_min=float(q["slack_min"]), multiplier_min=float(q["multiplier_min"]))
    results = {c: arm_solver.solve(*_data(q), multipliers0=q["multipliers0"], settings=settings.replace(centred_first=c))
               for c in (False, True)}
    for res in results.values():
        assert res.status is QPStatus.CONVERGED and res.iterations == 1
        assert res.residual <= settings.tol and res.mu <= settings.optimality_tol
        eq, viol, stat, _ = _kkt(q, res, N, nx, nu)
        assert eq <= 10 * settings.tol and viol <= 10 * settings.tol
        # a full Newton step on the linear rows of the KKT system leaves them exact: stationarity at
        # rounding level (measured 1.1e-13 for both), not just below the loose tolerance
        assert stat <= 1e-9
    plain, centred = results[False], results[True]
    assert not np.array_equal(plain.step, centred.step)  # another step
    scale = max(1.0, float(np.max(np.abs(plain.step))))
    assert np.max(np.abs(centred.step - plain.step)) <= 0.05 * scale
    target = 0.1 * settings.optimality_tol  # max(0.1 mu, min(mu, 0.1 optimality_tol)) at this start
    assert centred.mu == pytest.approx(target, rel=1e-3)


def test_a_centred_first_step_with_soft_bounds_is_mehrotras(cache):
    """Soft bounds: every iteration is Mehrotra's (centred_first changes nothing, to the bit), and the
    horizon split takes the centred first step like one thread, to the tolerances."""
    N, nx, nu, ne = 12, 3, 2, 2
    rng = np.random.default_rng(3)
    data = _random_stage_qp(rng, N, nx, nu, ne, box=0.4)
    ns, nv = nx + nu, N * (nx + nu) + nx
    zl, zq = np.zeros(nv), np.zeros(nv)
    soft = np.arange(ns, nv - nx, ns)[::2]
    zl[soft], zq[soft] = 5.0, 0.5
    solver = StageIPMSolver(N, nx, nu, np.arange(ne), compile=cache)
    plain = solver.solve(**data, settings=IPMSettings(), soft_linear=zl, soft_quadratic=zq)
    _same(plain, solver.solve(**data, settings=IPMSettings(centred_first=True), soft_linear=zl, soft_quadratic=zq))
    one = solver.solve(**data, settings=IPMSettings(centred_first=True))
    assert one.ok
    if solver.max_threads > 1:
        two = solver.solve(**data, settings=IPMSettings(centred_first=True, threads=2))
        assert two.ok
        for name in ("step", "multipliers", "costates", "terminal"):
            np.testing.assert_allclose(getattr(two, name), getattr(one, name), rtol=1e-7, atol=1e-7, err_msg=name)


def test_fixture_infeasible_qp_is_reported(arm_solver):
    q = QPS["infeasible"]
    assert float(q["ref_min_violation"]) > 1e-4  # independent: no point satisfies the bounds within 1e-4
    assert str(q["ref_status"]) != "optimal"
    for lam0, settings in ((None, FIXTURE_SETTINGS), (q["multipliers0"], FIXTURE_SETTINGS.replace(**WARM_FLOORS))):
        res = arm_solver.solve(*_data(q), multipliers0=lam0, settings=settings)
        assert res.status in (QPStatus.INFEASIBLE, QPStatus.STALLED) and "infeasible" in res.message
        assert res.residual > settings.tol


def test_fixture_is_small_and_complete():
    assert FIXTURE.stat().st_size < 4e6
    assert {"cold", "late", "near_infeasible", "infeasible"} <= set(QPS) and len(FEASIBLE) >= 4
    for q in QPS.values():
        N, nx, nu = (int(x) for x in q["dims"])
        assert N == 175 and q["H"].size == N * (nx + nu) ** 2 + nx * nx
        # the real problem's Hessian has no curvature in z (the state after the arm's 8) but the SQP's
        # regularisation 1e-9 on the diagonal
        Hs, HN = _blocks(q, N, nx, nu)
        for h in Hs + [HN]:
            assert 0 <= h[nx - 1, nx - 1] <= 1e-9
            assert np.all(np.delete(h[nx - 1], nx - 1) == 0) and np.all(np.delete(h[:, nx - 1], nx - 1) == 0)


# ---------------------------------------------------------------------------------------------
# 2. each status on purpose


SMALL = (8, 3, 2, 2)


@pytest.fixture(scope="module")
def small_solver(cache):
    N, nx, nu, ne = SMALL
    return StageIPMSolver(N, nx, nu, np.arange(ne), compile=cache)


def _small(seed, box=0.3):
    N, nx, nu, ne = SMALL
    return _random_stage_qp(np.random.default_rng(seed), N, nx, nu, ne, box=box)


def test_status_converged(small_solver):
    res = small_solver.solve(**_small(0), settings=IPMSettings())
    assert res.status is QPStatus.CONVERGED and res.ok and res.message == "converged"
    assert 0 <= res.stationarity <= 1e-8 * res.gradient_scale and res.residual <= 1e-8


@pytest.mark.parametrize("max_iter", [0, 1])
def test_status_iteration_limit(small_solver, max_iter):
    res = small_solver.solve(**_small(0), settings=IPMSettings(max_iter=max_iter))
    assert res.status is QPStatus.MAX_ITER and not res.ok and res.iterations == max_iter
    assert res.message == "iteration limit" and res.stationarity >= 0  # evaluated at the limit


def test_status_factorization_failed_on_an_indefinite_hessian(small_solver):
    data = _small(0)
    N, nx, nu, _ = SMALL
    ns = nx + nu
    H = data["H"].copy()
    k = N // 2
    block = H[k * ns * ns:(k + 1) * ns * ns].reshape(ns, ns, order="F")
    block[nx:, nx:] -= 50.0 * np.eye(nu)  # negative curvature in the inputs of one stage
    H[k * ns * ns:(k + 1) * ns * ns] = block.ravel(order="F")
    res = small_solver.solve(**dict(data, H=H), settings=IPMSettings())
    assert res.status is QPStatus.FACTORIZATION_FAILED and "factorisation failed" in res.message
    assert res.iterations == 0


def test_status_terminal_unreachable(cache):
    N, nx, nu, ne = 6, 3, 1, 3
    data = _random_stage_qp(np.random.default_rng(3), N, nx, nu, ne, box=np.inf)
    data["B"] = np.zeros_like(data["B"])  # the inputs cannot move the state: s_N is fixed by s_0
    res = StageIPMSolver(N, nx, nu, np.arange(ne), compile=cache).solve(**data, settings=IPMSettings(max_iter=30))
    assert res.status is QPStatus.TERMINAL_UNREACHABLE and "terminal equality not reachable" in res.message


@pytest.mark.parametrize("where", ["g", "c", "e"])
def test_status_not_finite(small_solver, where):
    data = _small(0)
    bad = data[where].copy()
    bad[len(bad) // 2] = np.nan
    res = small_solver.solve(**dict(data, **{where: bad}), settings=IPMSettings())
    assert res.status is QPStatus.NOT_FINITE and res.message == "not finite"


def test_nan_in_matrices_and_bounds(small_solver):
    """What NaN elsewhere does (the C code's semantics, documented): in A or H the Cholesky test
    !(d > 0) fails, a NaN bound compares false with the infinity test and counts as absent."""
    data = _small(0)
    A = data["A"].copy()
    A[len(A) // 2] = np.nan
    assert small_solver.solve(**dict(data, A=A), settings=IPMSettings()).status in (QPStatus.FACTORIZATION_FAILED, QPStatus.NOT_FINITE)
    lb = data["lb"].copy()
    lb[7] = np.nan
    assert small_solver.solve(**dict(data, lb=lb), settings=IPMSettings()).status is QPStatus.CONVERGED


def _contradictory(seed=1):
    N, nx, nu, _ = SMALL
    data = _small(seed)
    lb, ub = data["lb"].copy(), data["ub"].copy()
    i = nx + nu + nx  # the first input of stage 1
    lb[i], ub[i] = 0.5, -0.5  # lower bound above the upper one
    return dict(data, lb=lb, ub=ub)


def test_status_infeasible_on_contradictory_bounds(small_solver):
    res = small_solver.solve(**_contradictory(), settings=IPMSettings(max_iter=200))
    assert res.status is QPStatus.INFEASIBLE and "infeasible" in res.message and res.residual > 1e-8


def test_status_stalled(small_solver):
    # the same QP with the divergence test switched off stalls; and a QP whose state is pushed out of
    # a tiny box every interval stalls with the defaults
    res = small_solver.solve(**_contradictory(), settings=IPMSettings(max_iter=200, divergence_factor=1e300))
    assert res.status is QPStatus.STALLED and res.iterations == 5
    data = _small(4, box=1e-3)
    data["c"] = np.full_like(data["c"], 0.5)
    res = small_solver.solve(**data, settings=IPMSettings(max_iter=200))
    assert res.status is QPStatus.STALLED and "stalled" in res.message
    longer = small_solver.solve(**data, settings=IPMSettings(max_iter=200, stall_iterations=7))
    assert longer.status is QPStatus.STALLED and longer.iterations == res.iterations + 2


def test_every_status_has_a_code_in_the_header_and_a_message():
    text = HEADER.read_text()
    codes = {m.group(1): int(m.group(2)) for m in re.finditer(r"PMPC_IPM_([A-Z_]+)\s*=\s*(\d+)", text)}
    assert codes == {s.name: int(s) for s in QPStatus}
    assert all(s.message for s in QPStatus) and len({s.message for s in QPStatus}) == len(QPStatus)


# ---------------------------------------------------------------------------------------------
# 3. a long horizon with a flat direction like z


LONG = (1000, 4, 2, 3)


@pytest.fixture(scope="module")
def long_qp(cache):
    N, nx, nu, ne = LONG
    data = _random_stage_qp(np.random.default_rng(11), N, nx, nu, ne, box=0.5, flat_last_state=True)
    solver = StageIPMSolver(N, nx, nu, np.arange(ne), compile=cache)
    return data, solver.solve(**data, settings=IPMSettings(tol=1e-9, optimality_tol=1e-8))


def test_long_horizon_with_zero_curvature_in_the_last_state(long_qp):
    """N = 1000, the last state an integrator without curvature (like z): the KKT conditions, computed
    here from the dense form, certify the solution (a convex QP: feasible, multipliers >= 0, stationary,
    complementary)."""
    N, nx, nu, ne = LONG
    data, res = long_qp
    assert res.ok, res.message
    q = _as_fixture(data, N, nx, nu, ne)
    eq, viol, stat, comp = _kkt(q, res, N, nx, nu)
    assert eq <= 1e-6 and viol <= 1e-6 and stat <= 1e-6 and comp <= 1e-6
    assert np.all(res.multipliers >= 0)
    # bounds bind, z among them (its cost pushes it down onto its lower bound)
    z = np.arange(1, N + 1) * (nx + nu) + nx - 1
    assert np.sum(np.abs(res.step[z] - data["lb"][z]) < 1e-6) > 10
    assert np.sum(np.abs(np.abs(res.step[nx:]) - 0.5) < 1e-6) > 10


@pytest.mark.slow
def test_long_horizon_agrees_with_an_active_set_solver(long_qp):
    """The same QP by HiGHS's active-set QP solver through CasADi (about 15 s)."""
    import casadi as ca
    import scipy.sparse as sp

    N, nx, nu, ne = LONG
    data, res = long_qp
    q = _as_fixture(data, N, nx, nu, ne)
    P, g, Aeq, beq, _, _ = capture.dense_qp(q)
    nv = len(g)
    free = np.zeros(nv, dtype=bool)
    free[:nx] = True
    free[N * (nx + nu) + np.arange(ne)] = True
    lbx = np.where((data["lb"] > -1e20) & ~free, data["lb"], -np.inf)
    ubx = np.where((data["ub"] < 1e20) & ~free, data["ub"], np.inf)

    def dm(M):
        M = sp.csc_matrix(M)
        return ca.DM(ca.Sparsity(M.shape[0], M.shape[1], M.indptr.tolist(), M.indices.tolist()), M.data)

    H, A = dm(P), dm(Aeq)
    qp = ca.conic("ref", "highs", {"h": H.sparsity(), "a": A.sparsity()}, {"error_on_fail": True, "highs": {"output_flag": False}})
    sol = qp(h=H, g=g, a=A, lba=beq, uba=beq, lbx=lbx, ubx=ubx)
    ref, ref_cost = np.asarray(sol["x"]).reshape(-1), float(sol["cost"])
    assert abs(_cost(q, res.step, N, nx, nu) - ref_cost) <= 1e-8 * max(1.0, abs(ref_cost))
    assert np.max(np.abs(res.step - ref)) <= 1e-3


# ---------------------------------------------------------------------------------------------
# 4. step-length and warm-start paths


def test_common_step_length_path(arm_solver):
    """One step length for primal and dual (split_steps=False) reaches the reference solution too.

    At optimality_tol 1e-8 rather than the fixture's 5e-9: with common lengths this QP's
    stationarity falls below 1e-8 (relative) in 12-14 iterations and then wanders at
    complementarity's floor, so that meeting 5e-9 took 27, 28 or 93 iterations depending on the
    build's rounding (the compiler's fused multiply-adds, 4- or 8-wide vectors)."""
    q = QPS["transient15"]
    N, nx, nu = (int(x) for x in q["dims"])
    settings = FIXTURE_SETTINGS.replace(optimality_tol=1e-8)
    split = arm_solver.solve(*_data(q), settings=settings)
    common = arm_solver.solve(*_data(q), settings=settings.replace(split_steps=False))
    assert split.ok and common.ok and split.iterations != common.iterations
    assert _cost_matches(q, common, N, nx, nu)
    assert np.max(np.abs(common.step - q["ref_step"])) <= STEP_RTOL * max(1.0, float(np.max(np.abs(q["ref_step"]))))


def test_warm_start_floors_and_no_state_between_solves(small_solver):
    data = _small(2)
    nv = small_solver.nv
    settings = IPMSettings()
    cold = small_solver.solve(**data, settings=settings)
    # zero (or negative) multipliers are floored: the same as no warm start, to the bit
    for lam0 in (np.zeros(2 * nv), -np.ones(2 * nv)):
        same = small_solver.solve(**data, multipliers0=lam0, settings=settings)
        assert np.array_equal(same.step, cold.step) and np.array_equal(same.multipliers, cold.multipliers)
        assert same.iterations == cold.iterations
    # the warm start is copied, not overwritten
    lam0 = cold.multipliers.copy()
    warm = small_solver.solve(**data, multipliers0=lam0, settings=settings.replace(slack_min=1e-4, multiplier_min=1e-4))
    assert np.array_equal(lam0, cold.multipliers)
    assert warm.ok and warm.iterations < cold.iterations
    assert np.max(np.abs(warm.step - cold.step)) <= 1e-6
    # nothing carries over from one solve to the next (another QP in between)
    small_solver.solve(**_small(5), settings=settings)
    again = small_solver.solve(**data, settings=settings)
    assert np.array_equal(again.step, cold.step) and np.array_equal(again.costates, cold.costates)
    assert np.array_equal(again.terminal, cold.terminal)


def test_a_warm_start_handed_over_is_iterated_on_in_place(small_solver):
    """copy_multipliers0=False: a flat float64 warm start becomes the array the solver iterates on
    and returns (no copy), with the result of a copied one to the bit; any other array (another
    dtype, strided, read-only) is still copied, and a preparation takes it over the same way."""
    data = _small(2)
    settings = IPMSettings(slack_min=1e-4, multiplier_min=1e-4)
    lam0 = small_solver.solve(**_small(3), settings=settings).multipliers.copy()
    ref = small_solver.solve(**data, multipliers0=lam0.copy(), settings=settings)
    own = lam0.copy()
    res = small_solver.solve(**data, multipliers0=own, settings=settings, copy_multipliers0=False)
    _same(res, ref)
    assert res.multipliers is own
    read_only = lam0.copy()
    read_only.flags.writeable = False
    for other in (lam0.astype(np.float32), np.repeat(lam0, 2)[::2], read_only):
        kept = other.copy()
        res = small_solver.solve(**data, multipliers0=other, settings=settings, copy_multipliers0=False)
        assert res.multipliers is not other and np.array_equal(other, kept)
        assert res.ok
    _same(small_solver.solve(**data, multipliers0=read_only, settings=settings, copy_multipliers0=False), ref)
    own = lam0.copy()
    token = small_solver.prepare(**{k: v for k, v in data.items() if k != "d0"}, multipliers0=own, settings=settings,
                                 copy_multipliers0=False)
    res = small_solver.solve(**data, settings=settings, prepared=token)
    _same(res, ref)
    assert res.multipliers is own


def test_settings_reach_the_solver(small_solver):
    data = _small(0)
    loose = small_solver.solve(**data, settings=IPMSettings(optimality_tol=1e-3))
    tight = small_solver.solve(**data, settings=IPMSettings(optimality_tol=1e-9, tol=1e-9))
    assert loose.ok and tight.ok and loose.iterations < tight.iterations and loose.mu <= 1e-3 and tight.mu <= 1e-9
    # infinity: bounds of 1e6 are absent if infinity is below them
    wide = dict(data, lb=np.maximum(data["lb"], -1e6), ub=np.minimum(data["ub"], 1e6))
    wide["lb"][3:], wide["ub"][3:] = -1e6, 1e6
    free = small_solver.solve(**wide, settings=IPMSettings(infinity=1e5))
    boxed = small_solver.solve(**wide, settings=IPMSettings())
    assert free.ok and boxed.ok and np.count_nonzero(free.multipliers) == 0 < np.count_nonzero(boxed.multipliers)


# ---------------------------------------------------------------------------------------------
# 5. the binding: defaults, struct mirrors, typed arrays, shapes


def test_python_defaults_equal_the_c_defaults(small_solver):
    assert small_solver.default_settings == IPMSettings()
    assert library_default_settings(small_solver._lib) == IPMSettings()
    # the mirror has the header's fields in the header's order
    body = re.search(r"typedef struct pmpc_ipm_settings \{(.*?)\} pmpc_ipm_settings;", HEADER.read_text(), re.S).group(1)
    names = re.findall(r"^\s*(?:double|int)\s+(\w+);", body, re.M)
    assert names == [f.name for f in dataclasses.fields(IPMSettings)] == [n for n, _ in _Settings._fields_]
    body = re.search(r"typedef struct pmpc_ipm_info \{(.*?)\} pmpc_ipm_info;", HEADER.read_text(), re.S).group(1)
    assert re.findall(r"^\s*(?:double|int|long)\s+(\w+);", body, re.M) == [n for n, _ in _Info._fields_]


def test_settings_are_validated():
    for bad in ({"tol": 0.0}, {"optimality_tol": -1.0}, {"max_iter": -1}, {"max_iter": 2.5}, {"slack_min": np.nan},
                {"stall_iterations": 0}, {"boundary_fraction_min": 1.0}, {"slack_width_min": 1e4}, {"verbose": "yes"}):
        with pytest.raises(InvalidArgumentError, match=next(iter(bad))):
            IPMSettings(**bad)
    assert IPMSettings(max_iter=np.int64(3)).max_iter == 3 and IPMSettings(verbose=1).verbose is True


def test_wrong_arrays_raise_at_the_c_boundary(small_solver):
    """The raw entry point's ndpointer argtypes refuse a wrong dtype, a non-contiguous array, a wrong
    length and a read-only output, instead of reading or writing out of bounds."""
    s = small_solver
    data = _small(0)
    args = [np.ascontiguousarray(data[k], dtype=float) for k in DATA[:8]]
    e = np.ascontiguousarray(data["e"])
    nv, N, nx = s.nv, s.N, s.nx
    out = [np.zeros(nv), np.zeros(2 * nv), np.zeros(N * nx), np.zeros(s._ne1)]
    st, info = _Settings.of(IPMSettings()), _Info()

    def call(args=args, eidx=s._eidx1, e=e, out=out, work=s._work):
        return s._solve(N, *args[:7], None, None, args[7], eidx, e, *out, ctypes.byref(st), ctypes.byref(info), work)

    assert call() == 0 and info.iterations > 0
    wrong = [
        dict(args=[args[0].astype(np.float32)] + args[1:]),  # dtype
        dict(args=[np.repeat(args[0], 2)[::2]] + args[1:]),  # not contiguous
        dict(args=args[:1] + [args[1][:-1]] + args[2:]),  # one entry short
        dict(eidx=s._eidx1.astype(np.int64)),  # the indices' dtype
        dict(out=[out[0][:-1]] + out[1:]),  # output too short
        dict(work=s._work[:-1]),  # work array too short
    ]
    ro = np.zeros(2 * nv)
    ro.setflags(write=False)
    wrong.append(dict(out=[out[0], ro] + out[2:]))  # read-only output
    for kw in wrong:
        with pytest.raises(ctypes.ArgumentError):
            call(**kw)


def test_arrays_rewritten_in_place_are_read_anew(small_solver):
    """The binding passes the caller's arrays by address and keeps, per argument, the last array it
    passed without a copy: the same array objects rewritten in place between calls (as the
    linearisation rewrites its output buffers for every QP) give the new QP's solution, to the bit
    of a solve from fresh arrays, and so does an array converted at every call (float32 here)."""
    first, second = _small(0), _small(1)
    reused = {k: np.array(v, dtype=float) for k, v in first.items()}
    reused["g"] = first["g"].astype(np.float32)  # converted (copied) at every call
    second_as_passed = dict(second, g=second["g"].astype(np.float32).astype(float))
    ref_a = small_solver.solve(**{k: v.copy() for k, v in reused.items()}, settings=IPMSettings())
    ref_b = small_solver.solve(**{k: v.copy() for k, v in second_as_passed.items()}, settings=IPMSettings())
    a = small_solver.solve(**reused, settings=IPMSettings())
    for k in DATA:
        reused[k][...] = second[k]  # the same objects, another QP
    b = small_solver.solve(**reused, settings=IPMSettings())
    _same(a, ref_a)
    _same(b, ref_b)
    assert not np.array_equal(a.step, b.step)
    # and through a preparation: the feedback reads the prepared arrays, its d0 new
    without_d0 = {k: v for k, v in reused.items() if k != "d0"}
    token = small_solver.prepare(**without_d0, settings=IPMSettings())
    _same(small_solver.solve(**reused, settings=IPMSettings(), prepared=token), b)

def test_wrong_arrays_raise_in_solve(small_solver):
    data = _small(0)
    for name in DATA:
        bad = dict(data, **{name: np.zeros(data[name].size + 1)})
        with pytest.raises(InvalidArgumentError, match=rf"{name}=.*has {data[name].size + 1} entries; expected {data[name].size}"):
            small_solver.solve(**bad, settings=IPMSettings())
    with pytest.raises(InvalidArgumentError, match=rf"multipliers0=.*expected {2 * small_solver.nv}"):
        small_solver.solve(**data, multipliers0=np.ones(small_solver.nv), settings=IPMSettings())
    with pytest.raises(InvalidArgumentError, match="settings"):
        small_solver.solve(**data, settings={"tol": 1e-8})
    # arrays of another dtype or layout are converted, not misread
    ref = small_solver.solve(**data, settings=IPMSettings())
    strided = {k: np.repeat(v, 2)[::2] for k, v in data.items()}
    assert not strided["H"].flags.c_contiguous
    res = small_solver.solve(**strided, settings=IPMSettings())
    assert np.array_equal(res.step, ref.step)
    res = small_solver.solve(**dict(data, d0=np.zeros(3, dtype=np.int32), c=data["c"].astype(np.float32).astype(object)), settings=IPMSettings())
    assert res.ok


def test_shape_is_checked(cache, small_solver):
    for bad in (dict(N=0), dict(nx=0), dict(nu=-1), dict(terminal_index=[0, 3]), dict(terminal_index=[1, 1]), dict(terminal_index=[0.5])):
        kw = dict(N=4, nx=3, nu=2, terminal_index=[0, 1]) | bad
        with pytest.raises(InvalidArgumentError):
            StageIPMSolver(kw.pop("N"), kw.pop("nx"), kw.pop("nu"), kw.pop("terminal_index"), compile=cache)
    with pytest.raises(PassiveMPCError, match="needs a C compiler.*no-such-cc"):
        StageIPMSolver(4, 2, 1, [0], compile=CompileOptions(compiler="no-such-cc", cache_dir=cache.cache_dir))


def test_a_library_of_other_dimensions_raises_on_load(small_solver):
    lib = small_solver.compile_report.library  # compiled for nx = 3, nu = 2, ne = 2
    assert StageIPMSolver.from_library(lib, 5, 3, 2, [0, 1]).nv == 5 * 5 + 3
    for nx, nu, eidx in ((4, 2, [0, 1]), (3, 1, [0, 1]), (3, 2, [0])):
        with pytest.raises(PassiveMPCError, match=r"compiled for nx=3, nu=2, ne=2; the problem has"):
            StageIPMSolver.from_library(lib, 5, nx, nu, eidx)


def test_library_is_cached_per_shape_and_flags(cache):
    a = build_library(3, 2, 2, compile=cache)
    assert a.compiled and a.cache_hit  # built by the fixtures above
    assert build_library(3, 2, 2, flags=("-O2",), compile=cache).library != a.library
    assert '#include "_stage_ipm.h"' not in stage_ipm_source() and "pmpc_ipm_settings" in stage_ipm_source()


# ---------------------------------------------------------------------------------------------
# 6. strict compiler warnings and sanitizers


def _gcc():
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not on PATH")
    return gcc


SHAPES = [(9, 2, 8), (3, 2, 2), (3, 1, 3), (4, 2, 3), (4, 1, 0), (2, 1, 1)]  # the arm's, the tests', NE = 0


def test_builds_without_warnings(tmp_path):
    gcc = _gcc()
    procs = []
    for nx, nu, ne in SHAPES:
        cmd = [gcc, "-std=c11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O3", "-march=native", f"-DNX={nx}", f"-DNU={nu}",
               f"-DNE={ne}", "-I", str(SOURCE.parent), "-c", str(SOURCE), "-o", str(tmp_path / f"ipm_{nx}_{nu}_{ne}.o")]
        procs.append((cmd, subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)))
    for cmd, p in procs:
        _, err = p.communicate()
        assert p.returncode == 0 and not err.strip(), f"{' '.join(cmd)}\n{err}"


_ASAN_DRIVER = textwrap.dedent("""
    import sys
    import numpy as np
    from passivempc._stage_ipm_lib import IPMSettings, QPStatus, StageIPMSolver
    library, fixture = sys.argv[1], sys.argv[2]
    z = np.load(fixture)
    data_names = ("H", "g", "A", "B", "c", "lb", "ub", "d0", "e")
    solver = None
    seen = set()
    for name in z["names"]:
        q = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith(f"{name}/")}
        N, nx, nu = (int(x) for x in q["dims"])
        if solver is None:
            solver = StageIPMSolver.from_library(library, N, nx, nu, q["eidx"])
        data = [q[k] for k in data_names]
        lam0 = q["multipliers0"] if q["multipliers0"].size else None
        for settings, m0 in ((IPMSettings(tol=1e-9, optimality_tol=5e-9), None),
                             (IPMSettings(tol=float(q["tol"]), optimality_tol=float(q["optimality_tol"]), max_iter=int(q["max_iter"]),
                                          slack_min=float(q["slack_min"]), multiplier_min=float(q["multiplier_min"])), lam0),
                             (IPMSettings(split_steps=False, max_iter=3), lam0)):
            res = solver.solve(*data, multipliers0=m0, settings=settings)
            seen.add(res.status)
            if settings.max_iter == int(q["max_iter"]) and settings.tol == float(q["tol"]):
                assert res.iterations == int(q["loop_iterations"]), (name, res.iterations)
    # the failure paths: an indefinite Hessian, NaN, an unreachable terminal state
    q = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith("late/")}
    data = {k: q[k].copy() for k in data_names}
    ns = nx + nu
    H = data["H"].copy(); H[(N - 1) * ns * ns + nx * ns + nx] = -1e6
    seen.add(solver.solve(**dict(data, H=H)).status)
    g = data["g"].copy(); g[20] = np.nan
    seen.add(solver.solve(**dict(data, g=g)).status)
    seen.add(solver.solve(**dict(data, B=np.zeros_like(data["B"]))).status)
    print(sorted(int(s) for s in seen))
""")


def test_sanitizers_on_the_fixture(tmp_path):
    gcc = _gcc()
    libasan = subprocess.run([gcc, "-print-file-name=libasan.so"], capture_output=True, text=True).stdout.strip()
    if not libasan or not os.path.isabs(libasan) or not os.path.exists(libasan):
        pytest.skip("libasan is not installed for gcc")
    q = QPS["cold"]
    N, nx, nu = (int(x) for x in q["dims"])
    flags = ("-O1", "-g", "-fsanitize=address,undefined", "-fno-omit-frame-pointer", "-fno-sanitize-recover=undefined")
    report = build_library(nx, nu, len(q["eidx"]), flags=flags, compile=CompileOptions(compiler=gcc, cache_dir=tmp_path))
    assert report.compiled, report.message
    script = tmp_path / "drive.py"
    script.write_text(_ASAN_DRIVER)
    env = dict(os.environ, LD_PRELOAD=libasan, ASAN_OPTIONS="detect_leaks=0:abort_on_error=0:halt_on_error=1",
               UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1")
    proc = subprocess.run([sys.executable, str(script), str(report.library), str(FIXTURE)], capture_output=True, text=True,
                          env=env, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "runtime error" not in proc.stderr and "AddressSanitizer" not in proc.stderr, proc.stderr[-4000:]
    seen = eval(proc.stdout.strip().splitlines()[-1])
    assert {0, 2, 3, 4} <= set(seen) and ({5, 6} & set(seen)), seen


# ---------------------------------------------------------------------------------------------
# 4. the solve in two calls: prepare (no d0) and feedback (d0)


def _same(a: StageQPResult, b: StageQPResult):
    assert (a.status, a.iterations) == (b.status, b.iterations)
    for name in ("step", "multipliers", "costates", "terminal"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert (a.mu, a.residual, a.initial_residual) == (b.mu, b.residual, b.initial_residual)
    assert a.stationarity == b.stationarity or (np.isnan(a.stationarity) and np.isnan(b.stationarity))


def _prepared(solver, data, **kw):
    """prepare (from the data without d0), then the feedback with d0"""
    token = solver.prepare(**{k: v for k, v in data.items() if k != "d0"}, **kw)
    kw.pop("multipliers0", None)
    return solver.solve(**data, prepared=token, **kw)


@pytest.mark.parametrize("centred", [False, True])
@pytest.mark.parametrize("name", list(QPS))
def test_prepare_then_feedback_is_the_one_call_solve_to_the_bit_on_the_arm(name, centred, arm_solver):
    """The preparation does everything of the solve that does not depend on d0 (the set-up and the
    first iteration's factorisation, with a centred first step its target in the right-hand side);
    the feedback finishes it: the same iterates, bit for bit."""
    q = QPS[name]
    lam0 = q["multipliers0"] if q["multipliers0"].size else None
    settings = FIXTURE_SETTINGS.replace(**WARM_FLOORS) if lam0 is not None else FIXTURE_SETTINGS
    settings = settings.replace(centred_first=centred)
    whole = arm_solver.solve(*_data(q), multipliers0=lam0, settings=settings)
    data = dict(zip(DATA, _data(q)))
    _same(whole, _prepared(arm_solver, data, multipliers0=lam0, settings=settings))
    assert whole.initial_residual > 0 and whole.iterations > 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_prepare_then_feedback_with_an_initial_state_soft_and_fixed_entries(seed, cache):
    """A random QP with s_0 != 0 (it enters the first iteration through stage 0 only), soft bounds
    and a zero-width box: feedback after prepare equals the one-call solve, and the initial state
    matters (another d0 gives another solution)."""
    N, nx, nu, ne = 12, 3, 2, 2
    rng = np.random.default_rng(seed)
    data = _random_stage_qp(rng, N, nx, nu, ne, box=0.4)
    data["d0"] = 0.3 * rng.standard_normal(nx)
    ns, nv = nx + nu, N * (nx + nu) + nx
    fixed = 3 * ns + nx  # an input with lb = ub
    data["lb"][fixed] = data["ub"][fixed] = 0.1
    zl, zq = np.zeros(nv), np.zeros(nv)
    soft = np.arange(ns, nv - nx, ns)[::2]  # first states of every other stage
    zl[soft], zq[soft] = 5.0, 0.5
    solver = StageIPMSolver(N, nx, nu, np.arange(ne), compile=cache)
    kw = dict(settings=IPMSettings(), soft_linear=zl, soft_quadratic=zq)
    whole = solver.solve(**data, **kw)
    assert whole.ok
    _same(whole, _prepared(solver, data, **kw))
    other = _prepared(solver, dict(data, d0=-data["d0"]), **kw)
    assert other.ok and np.max(np.abs(other.step - whole.step)) > 1e-3
    if solver.max_threads > 1:  # the horizon split (m = 5 of 12) takes the fixed input's stage and some soft bounds
        kw2 = dict(kw, settings=IPMSettings(threads=2))
        for two in (solver.solve(**data, **kw2), _prepared(solver, data, **kw2)):
            assert two.ok
            for name in ("step", "multipliers", "costates", "terminal"):
                np.testing.assert_allclose(getattr(two, name), getattr(whole, name), rtol=1e-7, atol=1e-7, err_msg=name)


def _indefinite_small():
    """A small QP whose third stage's input Hessian is negative definite: a Riccati stage fails."""
    data = _small(0)
    N, nx, nu, _ = SMALL
    ns = nx + nu
    H = data["H"].copy()
    H[2 * ns * ns:3 * ns * ns].reshape(ns, ns, order="F")[nx:, nx:] -= 50.0 * np.eye(nu)
    data["H"] = H
    return data


def test_a_failed_factorisation_found_by_the_preparation_is_the_solves_status(small_solver):
    data = _indefinite_small()
    token = small_solver.prepare(**{k: v for k, v in data.items() if k != "d0"}, settings=IPMSettings())
    assert token.status is QPStatus.FACTORIZATION_FAILED
    _same(small_solver.solve(**data, settings=IPMSettings()), _prepared(small_solver, data, settings=IPMSettings()))


def test_a_feedback_needs_its_own_fresh_preparation(small_solver):
    data = _small(0)
    without_d0 = {k: v for k, v in data.items() if k != "d0"}
    token = small_solver.prepare(**without_d0, settings=IPMSettings())
    small_solver.solve(**data, prepared=token)
    with pytest.raises(InvalidArgumentError, match="last preparation, or it was used"):
        small_solver.solve(**data, prepared=token)  # used
    token = small_solver.prepare(**without_d0, settings=IPMSettings())
    small_solver.solve(**data, settings=IPMSettings())  # a one-call solve overwrites the work array
    with pytest.raises(InvalidArgumentError, match="last preparation"):
        small_solver.solve(**data, prepared=token)
    token = small_solver.prepare(**without_d0, settings=IPMSettings())
    with pytest.raises(InvalidArgumentError, match="other QP data"):
        small_solver.solve(**dict(data, g=data["g"].copy()), prepared=token)
    with pytest.raises(InvalidArgumentError, match="more than time_limit"):
        small_solver.solve(**data, settings=IPMSettings(tol=1e-3), prepared=token)
    # the time limit may differ: a generous one changes nothing
    _same(small_solver.solve(**data, settings=IPMSettings()),
          _prepared(small_solver, data, settings=IPMSettings()))
    token = small_solver.prepare(**without_d0, settings=IPMSettings())
    roomy = small_solver.solve(**data, settings=IPMSettings(time_limit=1e6), prepared=token)
    _same(small_solver.solve(**data, settings=IPMSettings()), roomy)


def test_the_c_feedback_refuses_a_work_array_without_a_preparation(small_solver):
    """Called directly (the binding always prepares first), pmpc_ipm_feedback reports NOT_PREPARED."""
    data = _small(0)
    small_solver.solve(**data, settings=IPMSettings())
    arrays = [np.ascontiguousarray(data[k], dtype=float).reshape(-1) for k in DATA]
    v, lam = np.zeros(small_solver.nv), np.zeros(2 * small_solver.nv)
    info = _Info()
    code = small_solver._call(small_solver._feedback, arrays, None, v, lam, IPMSettings(), info)
    assert QPStatus(code) is QPStatus.NOT_PREPARED and "without a preparation" in QPStatus(code).message



# the solve in two calls with iterations ahead: the preparation iterates at a predicted d0


def _ahead(solver, data, ahead, guess=None, ahead_limit=None, **kw):
    """prepare with `ahead` iterations at the predicted initial state `guess` (None: zeros) within
    `ahead_limit` seconds (the time_limit of the iterations ahead), then the feedback with the data's d0: (result, token)"""
    token = solver.prepare(**{k: v for k, v in data.items() if k != "d0"}, ahead_iterations=ahead, d0=guess,
                           time_limit=ahead_limit, **kw)
    kw.pop("multipliers0", None)
    kw.pop("prepare_limit", None)
    return solver.solve(**data, prepared=token, **kw), token


@pytest.mark.parametrize("name", FEASIBLE)
@pytest.mark.parametrize("ahead", [1, 3, 100])
def test_iterations_ahead_solve_the_same_qp_on_the_arm(name, ahead, arm_solver):
    """Iterating ahead at d0 = 0 before the measurement, then finishing from there with the measured d0,
    solves the same QP: the same solution to the tolerances, every constraint held, the initial
    residual of the zero step reported, and the iterations counted (ahead + feedback).

    The near-infeasible QP is the exception the solver reports rather than hides: from the iterate
    its iterations ahead at d0 = 0 leave (its multipliers large, complementarity at its floor) the
    Newton system is too ill-conditioned for the tight stationarity tolerance, which then wanders
    above it (1e-2 to 2e-1 against 1.5e-6); depending on rounding (the compiler's fused
    multiply-adds; 1 and 3 iterations ahead converged at commit 7e64aea, 2 did not; at 367e535
    3 does, 1 and 2 do not) the feedback
    converges or ends at max_iter with complementarity and the residuals met, never reporting a
    solution it has not reached."""
    q = QPS[name]
    N, nx, nu = (int(x) for x in q["dims"])
    lam0 = q["multipliers0"] if q["multipliers0"].size else None
    settings = FIXTURE_SETTINGS.replace(**WARM_FLOORS) if lam0 is not None else FIXTURE_SETTINGS
    whole = arm_solver.solve(*_data(q), multipliers0=lam0, settings=settings)
    data = dict(zip(DATA, _data(q)))
    res, token = _ahead(arm_solver, data, ahead, multipliers0=lam0, settings=settings)
    assert whole.ok, whole.message
    if name == "near_infeasible" and not res.ok:
        assert res.status is QPStatus.MAX_ITER, res.message
        assert res.mu <= settings.optimality_tol and res.residual <= settings.tol
        assert res.stationarity > settings.optimality_tol * res.gradient_scale
        return
    assert res.ok, res.message
    assert 1 <= token.ahead <= ahead and res.ahead_iterations == token.ahead
    assert res.iterations == token.ahead + (res.iterations - res.ahead_iterations) > token.ahead
    assert res.initial_residual == pytest.approx(whole.initial_residual, rel=1e-12)
    scale = max(1.0, float(np.max(np.abs(whole.step))))
    assert np.max(np.abs(res.step - whole.step)) <= 1e3 * STEP_RTOL * scale
    eq, viol, stat, comp = _kkt(q, res, N, nx, nu)
    assert eq <= FEAS_TOL and viol <= FEAS_TOL and stat <= 1e-7


def test_iterations_ahead_at_the_measured_state_leave_one_feedback_iteration(arm_solver):
    """With the loop's real-time tolerances, on its hardest QP: where the prediction is exact (the guess
    is the measured d0) the iterations ahead leave the feedback one iteration, against all of them for
    the one-call solve; predicting d0 = 0 leaves the feedback more (here as many as the one-call
    solve's: what the QP needs comes from d0)."""
    realtime = [n for n in FEASIBLE if n != "cold" and QPS[n]["multipliers0"].size]
    name = max(realtime, key=lambda n: int(QPS[n]["loop_iterations"]))
    q = QPS[name]
    settings = IPMSettings(tol=float(q["tol"]), optimality_tol=float(q["optimality_tol"]), max_iter=int(q["max_iter"]),
                           slack_min=float(q["slack_min"]), multiplier_min=float(q["multiplier_min"]))
    data = dict(zip(DATA, _data(q)))
    lam0 = q["multipliers0"]
    whole = arm_solver.solve(**data, multipliers0=lam0, settings=settings)
    assert whole.ok and whole.iterations >= 3 and np.max(np.abs(data["d0"])) > 1e-3
    exact, token = _ahead(arm_solver, data, 100, guess=data["d0"], multipliers0=lam0, settings=settings)
    assert exact.ok and token.ahead_converged and exact.iterations - exact.ahead_iterations == 1
    off, token = _ahead(arm_solver, data, 100, multipliers0=lam0, settings=settings)
    assert off.ok and token.ahead_converged and off.iterations - off.ahead_iterations > 1


def test_a_preparation_with_no_time_for_iterations_ahead_is_the_one_call_solve_to_the_bit(arm_solver):
    """A time limit that leaves no iteration ahead (one, plus the factorisation after it, would pass it)
    leaves the plain preparation: the feedback is the one-call solve, bit for bit."""
    for name in FEASIBLE[:3]:
        q = QPS[name]
        data = dict(zip(DATA, _data(q)))
        whole = arm_solver.solve(**data, settings=FIXTURE_SETTINGS)
        res, token = _ahead(arm_solver, data, 5, guess=0.5 * data["d0"], settings=FIXTURE_SETTINGS, ahead_limit=1e-9)
        assert token.ahead == 0 and not token.ahead_converged
        _same(whole, res)


@pytest.mark.parametrize("centred", [False, True])
def test_a_preparation_that_leaves_its_factorisation_to_the_feedback_is_the_one_call_solve_to_the_bit(centred, arm_solver):
    """`prepare_limit` bounds the preparation's end: a limit the set-up has passed already leaves the
    first factorisation to the feedback, which then factorises at its own first iteration; limits
    across the preparation's time (which skip the factorisation, give it up or let it finish, as the
    clock falls) too. Whichever, the feedback is the one-call solve, bit for bit."""
    for name in FEASIBLE[:3]:
        q = QPS[name]
        lam0 = q["multipliers0"] if q["multipliers0"].size else None
        settings = (FIXTURE_SETTINGS.replace(**WARM_FLOORS) if lam0 is not None else FIXTURE_SETTINGS).replace(centred_first=centred)
        data = dict(zip(DATA, _data(q)))
        whole = arm_solver.solve(**data, multipliers0=lam0, settings=settings)
        token = arm_solver.prepare(**{k: v for k, v in data.items() if k != "d0"}, multipliers0=lam0, settings=settings,
                                   prepare_limit=1e-9)
        assert token.factorisation_left
        _same(whole, arm_solver.solve(**data, prepared=token, settings=settings))
        t0 = time.perf_counter()
        full = arm_solver.prepare(**{k: v for k, v in data.items() if k != "d0"}, multipliers0=lam0, settings=settings)
        took = time.perf_counter() - t0
        assert not full.factorisation_left
        _same(whole, arm_solver.solve(**data, prepared=full, settings=settings))
        none = arm_solver.prepare(**{k: v for k, v in data.items() if k != "d0"}, multipliers0=lam0, settings=settings,
                                  prepare_limit=0.0)  # 0: no limit, as in the settings
        assert not none.factorisation_left
        _same(whole, arm_solver.solve(**data, prepared=none, settings=settings))
        for limit in np.linspace(0.2, 1.5, 8) * took:
            token = arm_solver.prepare(**{k: v for k, v in data.items() if k != "d0"}, multipliers0=lam0, settings=settings,
                                       prepare_limit=limit)
            _same(whole, arm_solver.solve(**data, prepared=token, settings=settings))


def test_iterations_ahead_then_the_factorisation_left_to_the_feedback(arm_solver):
    """After iterations ahead, a preparation past its `prepare_limit` applies the last step's costates
    without the factorisation sweep that would have applied them: the feedback's result is the one
    of the same preparation with its factorisation done, bit for bit."""
    for name in FEASIBLE[:3]:
        q = QPS[name]
        data = dict(zip(DATA, _data(q)))
        done, token = _ahead(arm_solver, data, 2, guess=0.5 * data["d0"], settings=FIXTURE_SETTINGS)
        assert token.ahead > 0 and not token.factorisation_left
        left, token = _ahead(arm_solver, data, 2, guess=0.5 * data["d0"], settings=FIXTURE_SETTINGS, prepare_limit=1e-9)
        assert token.ahead == 2 and token.factorisation_left
        _same(done, left)


def test_the_preparation_limit_is_checked(small_solver):
    without_d0 = {k: v for k, v in _small(0).items() if k != "d0"}
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(InvalidArgumentError, match="prepare_limit"):
            small_solver.prepare(**without_d0, prepare_limit=bad)
        with pytest.raises(InvalidArgumentError, match="prepare_limit"):
            IPMSettings(prepare_limit=bad)


def test_a_failure_found_ahead_is_the_feedbacks_status(small_solver):
    """A Riccati stage that is not positive definite stops the iterations ahead; the feedback reports it."""
    res, token = _ahead(small_solver, _indefinite_small(), 4, settings=IPMSettings())
    assert token.status is QPStatus.FACTORIZATION_FAILED and token.ahead == 0
    assert res.status is QPStatus.FACTORIZATION_FAILED


def test_iterations_ahead_are_checked(small_solver):
    without_d0 = {k: v for k, v in _small(0).items() if k != "d0"}
    for bad in (-1, 1.5, True):
        with pytest.raises(InvalidArgumentError, match="ahead_iterations"):
            small_solver.prepare(**without_d0, ahead_iterations=bad)
    with pytest.raises(InvalidArgumentError, match="time_limit"):
        small_solver.prepare(**without_d0, time_limit=-1.0)
    with pytest.raises(InvalidArgumentError, match="d0"):
        small_solver.prepare(**without_d0, ahead_iterations=1, d0=np.zeros(SMALL[1] + 1))


def test_a_step_far_inside_the_bounds_is_taken_in_full(small_solver):
    """The step lengths are min(1, tau alpha_max) with alpha_max the longest step to the boundary: when
    no bound is near, the first Newton step is taken whole and the QP's linear equalities (the
    dynamics, the terminal state) hold after one iteration. Capping alpha_max at 1 before the
    fraction tau left (1 - tau) of the residual, 10 % at tau = 0.9."""
    q = _small(3, box=1e3)
    one = small_solver.solve(**q, settings=IPMSettings(max_iter=1))
    assert one.status is QPStatus.MAX_ITER and one.iterations == 1
    assert one.initial_residual > 1e-2
    assert one.residual <= 1e-12 * one.initial_residual
    # with a bound in the way the step stops short of it, inside by the fraction tau
    tight = small_solver.solve(**_small(3, box=0.05), settings=IPMSettings(max_iter=1))
    assert 0.0 < tight.residual < tight.initial_residual and tight.residual > 1e-3 * tight.initial_residual


def test_the_source_comparison_finds_a_changed_solver_and_only_that():
    """benchmarks/ipm_sources.py: two builds of the same source solve the fixture's real-time QPs
    alike to the bit; a source whose fraction to the boundary is changed (a different algorithm) is
    reported with other iteration counts. Both are compiled from source text, as the script does
    for git revisions."""
    spec = importlib.util.spec_from_file_location("ipm_sources", ROOT / "benchmarks" / "ipm_sources.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    qps = tool.load_qps(str(FIXTURE))
    assert qps and all(bool(q["real_time"]) for q in qps)
    source = tool.source_of(".")
    assert source == stage_ipm_source()
    flags = ("-O3", "-march=native")
    best, same = tool.compare(qps, [(source, flags), (source, flags)], 1)
    assert best.shape == (2, len(qps)) and np.all(np.isfinite(best)) and np.all(best > 0)
    for a, b in zip(*same):
        assert a[:2] == b[:2] and all(np.array_equal(x, y) for x, y in zip(a[2:], b[2:]))
    line = "const double tau = dmax(settings->boundary_fraction_min, 1.0 - mu);"
    assert source.count(line) == 1
    changed = source.replace(line, "const double tau = 0.5;")
    _, other = tool.compare(qps, [(source, flags), (changed, flags)], 1)
    assert any(a[1] != b[1] for a, b in zip(*other))
