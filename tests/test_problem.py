"""One solve of P(x, z) for the arm: constraints at every node, terminal equality, z active."""

import numpy as np
import pytest

import passivempc as pm
from passivempc.models import paper_problem


def test_first_problem_meets_every_constraint(arm_ocp, arm_first):
    sol = arm_first
    assert sol.status is pm.SolveStatus.SUCCESS
    tr = sol.trajectory
    X, U = arm_ocp.state_bounds, arm_ocp.input_bounds
    assert tr.x.shape == (arm_ocp.intervals + 1, 8) and tr.u.shape == (arm_ocp.intervals, 2)
    assert X.violation(tr.x).max() <= 1e-9
    assert U.violation(tr.u).max() <= 1e-9
    assert sol.residuals.max_gap <= 1e-7  # gaps, initial condition and terminal equality
    assert np.allclose(tr.x[0], 0.0) and tr.z[0] == pytest.approx(0.0, abs=1e-9)
    assert np.abs(tr.x[-1] - arm_ocp.equilibrium.state).max() <= 1e-7
    beta = arm_ocp.passivity.beta
    assert tr.z.max() <= beta + 1e-7
    # The paper: "z(t)/beta <= 1 is satisfied as well and it becomes active during the transient".
    assert tr.z.max() >= beta * (1 - 1e-6)
    assert np.allclose(tr.y, tr.x[:, 2:4])  # y = dtheta


def test_value_is_the_sum_of_stage_costs_and_close_to_the_integral(arm_ocp, arm_first):
    sol = arm_first
    assert sol.value == pytest.approx(sol.trajectory.cost, rel=1e-12)
    # Trapezoidal integral of l over the nodes agrees with the RK4 quadrature to discretisation error.
    tr = sol.trajectory
    xbar = arm_ocp.equilibrium.state
    ang = tr.x[:, [0, 1, 4, 5]] - xbar[[0, 1, 4, 5]]
    l_nodes = 5000 * np.sum(ang**2, axis=1)
    l_nodes[:-1] += 0.01 * np.sum(tr.u**2, axis=1)
    trap = np.sum(0.5 * (l_nodes[1:] + l_nodes[:-1])) * arm_ocp.interval
    assert sol.value == pytest.approx(trap, rel=0.05)


def test_z_is_the_integral_of_the_supply(arm_ocp, arm_first):
    """z_N - z_0 = int u'y + gamma u'u along the plan (checked by a finer RK4 of the plan's inputs)."""
    tr = arm_first.trajectory
    model, gamma, dt = arm_ocp.model, arm_ocp.passivity.gamma, arm_ocp.interval
    x = tr.x[0].copy()
    z = 0.0
    sub = 8
    h = dt / sub

    def rhs(xv, u):
        return model.rhs(xv, u), float(u @ model.output(xv) + gamma * u @ u)

    for k in range(20):
        for _ in range(sub):
            k1, z1 = rhs(x, tr.u[k])
            k2, z2 = rhs(x + h / 2 * k1, tr.u[k])
            k3, z3 = rhs(x + h / 2 * k2, tr.u[k])
            k4, z4 = rhs(x + h * k3, tr.u[k])
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            z += h / 6 * (z1 + 2 * z2 + 2 * z3 + z4)
    assert z == pytest.approx(tr.z[20], rel=1e-3)
    assert np.allclose(x, tr.x[20], rtol=1e-3, atol=1e-3)


def test_more_substeps_converge_to_the_same_value(arm_ocp, arm_first):
    """Two transcriptions (1 and 2 RK4 sub-steps) agree to discretisation accuracy."""
    mpc2 = pm.PassiveMPC(arm_ocp, sampling_period=0.02, transcription=pm.MultipleShooting(substeps=2))
    sol2 = mpc2.solve(np.zeros(8), 0.0, initial_guess=arm_first.w)
    assert sol2.ok
    assert sol2.value == pytest.approx(arm_first.value, rel=1e-3)


def test_standard_mpc_without_passivity_is_cheaper_and_exceeds_beta(arm_ocp, arm_first):
    free = paper_problem(intervals=arm_ocp.intervals, passivity=None)
    sol = pm.PassiveMPC(free, sampling_period=0.02).solve(np.zeros(8), 0.0)
    assert sol.ok
    # Dropping a constraint cannot raise the optimum; here the constraint is active, so it lowers it.
    assert sol.value < arm_first.value - 1e-6 * arm_first.value
    # Without the constraint z tracks int u'y only (gamma = 0); with the paper's gamma it breaks z <= beta.
    tr = sol.trajectory
    gamma = arm_ocp.passivity.gamma
    z_gamma = tr.z + gamma * arm_ocp.interval * np.concatenate([[0.0], np.cumsum(np.sum(tr.u**2, axis=1))])
    assert z_gamma.max() > arm_ocp.passivity.beta


def test_layout_round_trip_and_labels(arm_mpc, arm_first):
    layout = arm_mpc.layout
    S, U = layout.split(arm_first.w)
    assert np.array_equal(layout.join(S, U), arm_first.w)
    assert layout.w_label(0) == "theta1[k=0]"
    assert layout.w_label(layout.nx) == "u1[k=0]"
    assert layout.g_label(layout.ng - 1) == "terminal equality dq2"
    assert layout.g_label(layout.nx) == "dynamics gap theta1[k=0->1]"


def test_compile_cache_reused_and_invalidated(tmp_path, arm_ocp, arm_first):
    """A second construction loads the cached library; a changed problem compiles its own."""
    opts = pm.CompileOptions(cache_dir=tmp_path)
    first = pm.PassiveMPC(arm_ocp, sampling_period=0.02, solver=pm.Ipopt(compile=opts))
    report = first.problem.instance.compile_report
    assert report.compiled and not report.cache_hit and report.library.exists()
    again = pm.PassiveMPC(arm_ocp, sampling_period=0.02, solver=pm.Ipopt(compile=opts))
    assert again.problem.instance.compile_report.cache_hit
    assert again.problem.instance.compile_report.library == report.library
    # beta enters only the bounds, not the compiled functions: same library.
    bounds_only = paper_problem(intervals=arm_ocp.intervals, passivity=pm.Passivity(beta=900.0, gamma=0.01))
    same = pm.PassiveMPC(bounds_only, sampling_period=0.02, solver=pm.Ipopt(compile=opts))
    assert same.problem.instance.compile_report.cache_hit
    other = paper_problem(intervals=arm_ocp.intervals, passivity=pm.Passivity(beta=1000.0, gamma=0.02))
    changed = pm.PassiveMPC(other, sampling_period=0.02, solver=pm.Ipopt(compile=opts))
    assert not changed.problem.instance.compile_report.cache_hit
    assert changed.problem.instance.compile_report.library != report.library
    # Compiled and interpreted derivatives give the same optimum.
    sol = again.solve(np.zeros(8), 0.0)
    assert sol.value == pytest.approx(arm_first.value, rel=1e-9)
    plain = pm.PassiveMPC(arm_ocp, sampling_period=0.02, solver=pm.Ipopt(compile=None)).solve(np.zeros(8), 0.0)
    assert plain.value == pytest.approx(sol.value, rel=1e-9)


def test_missing_compiler_falls_back_with_a_message(tmp_path):
    from conftest import msd_problem

    opts = pm.CompileOptions(compiler="no-such-cc", cache_dir=tmp_path)
    mpc = pm.PassiveMPC(msd_problem(), sampling_period=0.2, solver=pm.Ipopt(compile=opts))
    report = mpc.problem.instance.compile_report
    assert not report.compiled and "no C compiler 'no-such-cc'" in report.message
    assert mpc.solve([0.0, 0.0]).ok
