"""Soft state bounds (SoftBounds, an exact penalty on leaving X): the solvers agree with an explicit
slack formulation, the penalty is exact above the bound multipliers, and the closed loop that hits
infeasible real-time QPs with hard X no longer fails there."""

import dataclasses
import warnings

import casadi as ca
import numpy as np
import pytest

import passivempc as pm
from passivempc._errors import InvalidArgumentError
from passivempc._stage_ipm_lib import IPMSettings, StageIPMSolver
from passivempc.models import REAL_PARAMS, flexible_joint_robot, paper_problem

from test_stage_ipm import _random_qp


def _soft_reference(dense, soft_mask, zl, zq):
    """The dense QP with explicit slacks: min ... + zl'(sl + su) + 1/2 zq'(sl^2 + su^2) s.t.
    v + sl >= lb, v - su <= ub on the soft entries (their box dropped), sl, su >= 0; by qpOASES."""
    nv = len(dense["g"])
    idx = np.flatnonzero(soft_mask)
    ns = idx.size
    n = nv + 2 * ns
    H = np.zeros((n, n))
    H[:nv, :nv] = dense["H"]
    H[nv:, nv:] = np.diag(np.concatenate([zq[idx], zq[idx]]))
    g = np.concatenate([dense["g"], zl[idx], zl[idx]])
    lbx = np.concatenate([dense["lb"], np.zeros(2 * ns)])
    ubx = np.concatenate([dense["ub"], np.full(2 * ns, np.inf)])
    lbx[idx], ubx[idx] = -np.inf, np.inf
    Aeq = np.hstack([dense["Aeq"], np.zeros((dense["Aeq"].shape[0], 2 * ns))])
    S = np.zeros((2 * ns, n))
    S[np.arange(ns), idx] = 1.0
    S[np.arange(ns), nv + np.arange(ns)] = 1.0
    S[ns + np.arange(ns), idx] = 1.0
    S[ns + np.arange(ns), nv + ns + np.arange(ns)] = -1.0
    A = np.vstack([Aeq, S])
    lba = np.concatenate([dense["beq"], dense["lb"][idx], np.full(ns, -np.inf)])
    uba = np.concatenate([dense["beq"], np.full(ns, np.inf), dense["ub"][idx]])
    qp = ca.conic("soft_ref", "qpoases", {"h": ca.DM(H).sparsity(), "a": ca.DM(A).sparsity()},
                  {"printLevel": "none", "error_on_fail": True})
    sol = qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    return np.asarray(sol["x"]).reshape(-1)[:nv], float(sol["cost"])


@pytest.mark.parametrize("seed,weights", [(0, (3.0, 0.0)), (1, (0.5, 2.0)), (2, (50.0, 0.0))])
def test_stage_ipm_soft_bounds_agree_with_explicit_slacks(seed, weights, tmp_path):
    """Soft bounds eliminated inside the Riccati sweep give the explicit-slack QP's solution, on QPs
    whose state box (0.05) is so tight that many soft bounds are violated at the optimum."""
    rng = np.random.default_rng(seed)
    N, nx, nu, ne = 10, 3, 2, 0
    data, dense = _random_qp(rng, N, nx, nu, ne, box=0.05)
    nv = N * (nx + nu) + nx
    state = np.zeros(nv, dtype=bool)
    for k in range(1, N + 1):
        state[k * (nx + nu): k * (nx + nu) + nx] = True
    zl = np.where(state, weights[0], 0.0)
    zq = np.where(state, weights[1], 0.0)
    solver = StageIPMSolver(N, nx, nu, np.arange(ne), compile=pm.CompileOptions(cache_dir=tmp_path))
    res = solver.solve(**data, settings=IPMSettings(tol=1e-10, optimality_tol=1e-10, max_iter=200),
                       soft_linear=zl, soft_quadratic=zq)
    assert res.ok, res.message
    ref, _ = _soft_reference(dense, state, zl, zq)
    assert np.max(np.abs(res.step - ref)) < 1e-6
    violation = np.maximum(np.maximum(data["lb"] - res.step, res.step - data["ub"]), 0.0)
    assert violation[state].max() > 1e-3  # the test is about violated soft bounds, not inactive ones
    assert violation[~state][(nx):].max() < 1e-9  # the inputs' bounds stay hard
    # the soft bounds' multipliers never exceed their linear weight (plus the quadratic term's share)
    lam = res.multipliers[:nv] + res.multipliers[nv:]
    assert np.all(lam[state] <= zl[state] + zq[state] * violation[state] + 1e-6)


def test_stage_ipm_hard_results_unchanged_by_zero_weights(tmp_path):
    """Zero soft weights are hard bounds: the same iterates to the bit as no soft arrays at all."""
    rng = np.random.default_rng(3)
    data, _ = _random_qp(rng, 8, 3, 2, 3, box=0.3)
    nv = 8 * 5 + 3
    solver = StageIPMSolver(8, 3, 2, np.arange(3), compile=pm.CompileOptions(cache_dir=tmp_path))
    st = IPMSettings(tol=1e-9, optimality_tol=1e-9)
    a = solver.solve(**data, settings=st)
    b = solver.solve(**data, settings=st, soft_linear=np.zeros(nv), soft_quadratic=np.zeros(nv))
    assert a.iterations == b.iterations and np.array_equal(a.step, b.step)
    with pytest.raises(InvalidArgumentError, match="soft_linear"):
        solver.solve(**data, settings=st, soft_linear=-np.ones(nv), soft_quadratic=np.zeros(nv))
    with pytest.raises(InvalidArgumentError, match="both"):
        solver.solve(**data, settings=st, soft_linear=np.zeros(nv))


@pytest.fixture(scope="module")
def arm():
    return paper_problem(intervals=175)


def _state_entries(layout):
    mask = np.zeros(layout.size, dtype=bool)
    for k in range(1, layout.N + 1):
        mask[k * layout.stage: k * layout.stage + layout.n] = True
    return mask


def test_penalty_is_exact_above_the_bound_multipliers(arm):
    """On the arm from rest (hard problem feasible, largest state-bound multiplier about 1.6e4): a
    weight above it gives the hard solution with IPOPT and with the SQP on StageIPM; a weight below
    it lets the plan leave X for a lower cost, and the plan's stage costs then carry the penalty."""
    x0 = np.zeros(8)
    hard = pm.OCPSolver(arm)
    lay = hard.layout
    raw = hard.instance.solve(lay.parameters(x0, 0.0), lay.initial_guess(x0, 0.0))
    largest = np.abs(raw.lam_w[_state_entries(lay)]).max()
    assert 1e3 < largest < 1e5
    exact = dataclasses.replace(arm, soft_state_bounds=pm.SoftBounds(10 * largest))
    for solver in (pm.Ipopt(), pm.SQP(mode="converged", qp=pm.StageIPM())):
        sol = pm.OCPSolver(exact, solver=solver).solve(x0)
        assert sol.ok
        assert abs(sol.value - raw.cost) <= 1e-9 * raw.cost
        assert sol.layout.soft_violation(sol.w) <= 1e-7
        assert abs(sol.trajectory.cost - sol.value) <= 1e-9 * sol.value
    low = dataclasses.replace(arm, soft_state_bounds=pm.SoftBounds(0.1 * largest))
    sol = pm.OCPSolver(low).solve(x0)
    assert sol.ok and sol.value < raw.cost * (1 - 1e-6)
    assert sol.layout.soft_violation(sol.w) > 1e-4
    assert sol.residuals.max_bound <= 1e-8  # leaving the soft X is no constraint violation
    assert abs(sol.trajectory.cost - sol.value) <= 1e-8 * sol.value  # the penalty is in the stage costs
    # the multipliers of the violated bounds sit at the weight: the sign that the penalty is binding
    lam = np.abs(pm.OCPSolver(low).instance.solve(lay.parameters(x0, 0.0), lay.initial_guess(x0, 0.0)).lam_w)
    assert lam[_state_entries(lay)].max() == pytest.approx(0.1 * largest, rel=1e-6)


def test_shifted_soft_plan_keeps_theorem_1_bookkeeping(arm):
    """The shift drops the first d intervals with their nodes' penalties: the shifted plan's cost is the
    old one minus the dropped stage costs (the tail at x_bar costs nothing), with a violating plan."""
    low = dataclasses.replace(arm, soft_state_bounds=pm.SoftBounds(1e3))
    sol = pm.OCPSolver(low).solve(np.zeros(8))
    lay = sol.layout
    assert lay.soft_violation(sol.w) > 1e-4
    d = 5
    shifted = lay.decode(lay.shift(sol.w, d))
    assert shifted.cost == pytest.approx(sol.trajectory.cost - sol.trajectory.stage_costs[:d].sum(), rel=1e-9, abs=1e-6)


def _loop(ocp, seconds):
    mpc = pm.PassiveMPC(ocp, sampling_period=0.02, solver=pm.solver_from_name("sqp-ipm-rti"), recover_after=None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = pm.simulate(mpc, flexible_joint_robot(REAL_PARAMS), np.zeros(8), seconds)
    return res, [w for w in caught if "soft_state_bounds" in str(w.message)]


def test_soft_x_removes_the_infeasible_real_time_qps(arm):
    """Near t = 2 s the real arm's q2 meets its bound and the real-time QPs with hard X are infeasible
    (the shifted plan is applied); with soft X every QP is solved, the plans leave X there by little,
    the controller says so once, and the plant stays about as close to X."""
    hard, _ = _loop(arm, 2.6)
    soft_ocp = dataclasses.replace(arm, soft_state_bounds=pm.SoftBounds(1e5))
    soft, said = _loop(soft_ocp, 2.6)
    assert hard.fallbacks > 0 and any(s == "failed" for s in hard.status)
    assert soft.fallbacks == 0 and all(s == "success" for s in soft.status)
    left = soft.plan_state_violation > soft_ocp.soft_state_bounds.tolerance
    assert left.any() and soft.plan_state_violation.max() < 0.05
    assert len(said) == 1
    assert np.all(hard.plan_state_violation == 0.0)
    X = arm.state_bounds
    assert X.violation(soft.x_fine).max() <= 2 * X.violation(hard.x_fine).max()


def test_soft_bound_arguments_are_checked(arm):
    for bad, match in (({"linear": 0.0}, "linear"), ({"linear": -1.0}, "linear"), ({"linear": np.nan}, "linear"),
                       ({"linear": 1.0, "quadratic": -1.0}, "quadratic"), ({"linear": "x"}, "linear"),
                       ({"linear": 1.0, "tolerance": -1.0}, "tolerance")):
        with pytest.raises(InvalidArgumentError, match=match):
            pm.SoftBounds(**bad)
    with pytest.raises(InvalidArgumentError, match="8 states"):
        dataclasses.replace(arm, soft_state_bounds=pm.SoftBounds([1.0, 2.0]))
    with pytest.raises(InvalidArgumentError, match="soft_state_bounds="):
        dataclasses.replace(arm, soft_state_bounds=1e5)
    soft = dataclasses.replace(arm, soft_state_bounds=pm.SoftBounds(np.full(8, 1e5)))
    with pytest.raises(InvalidArgumentError, match="StageIPM"):
        pm.OCPSolver(soft, solver=pm.SQP(qp=pm.Hpipm()))
    # with soft X a start outside X is allowed (the point of softening it); with hard X it is refused
    outside = np.zeros(8)
    outside[1] = arm.state_bounds.upper[1] + 0.01
    assert np.array_equal(soft.check_initial_state(outside), outside)
    with pytest.raises(InvalidArgumentError, match="outside X"):
        arm.check_initial_state(outside)


def test_cli_soft_state_bounds_option():
    from passivempc.cli import build_parser

    args = build_parser().parse_args(["robot", "--soft-state-bounds", "1e5,10"])
    assert args.soft_state_bounds.linear == 1e5 and args.soft_state_bounds.quadratic == 10
    for bad in ("x", "0", "1,2,3", "1e5,-1"):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["robot", "--soft-state-bounds", bad])


def test_soft_weights_are_checked_once_per_array(tmp_path, monkeypatch):
    """The real-time loop passes the same weight arrays with every QP: they are converted and checked
    on the first call only (not on the MPC step's path every time); other arrays are checked again."""
    rng = np.random.default_rng(0)
    data, _ = _random_qp(rng, 4, 2, 1, 0, box=0.3)
    nv = 4 * 3 + 2
    solver = StageIPMSolver(4, 2, 1, np.arange(0), compile=pm.CompileOptions(cache_dir=tmp_path))
    zl, zq = np.full(nv, 5.0), np.zeros(nv)
    calls = []
    real = np.isfinite
    monkeypatch.setattr(np, "isfinite", lambda a: calls.append(1) or real(a))
    for _ in range(3):
        solver.solve(**data, settings=IPMSettings(), soft_linear=zl, soft_quadratic=zq)
    assert len(calls) == 2  # one check per array, on the first solve
    solver.solve(**data, settings=IPMSettings(), soft_linear=zl.copy(), soft_quadratic=zq)
    assert len(calls) == 4
