"""Terminal sets (Remark 1): level, invariance, input bound, and their use in P and in the loop."""

import dataclasses

import numpy as np
import pytest

import passivempc as pm
from passivempc.models import paper_problem
from passivempc.models.robot import robot_terminal_set

from conftest import msd_problem


@pytest.fixture(scope="module")
def arm_set():
    return robot_terminal_set(samples=20000, boundary_simulations=10)


def test_arm_terminal_set_is_invariant_with_inputs_in_bounds(arm_set):
    rep = arm_set.report
    assert rep.invariant and rep.inputs_within_bounds and rep.level > 0
    assert rep.max_lyapunov_rate <= 0
    assert rep.max_level_reached <= rep.level * (1 + 1e-6)
    # Independent check at fresh boundary points: W does not grow along the closed loop.
    model = pm.models.flexible_joint_robot()
    xbar = pm.models.robot_target()
    rng = np.random.default_rng(5)
    for d in rng.normal(size=(5, 8)):
        a = 1.0
        while float(arm_set.lyapunov(xbar + a * d)) > arm_set.level:
            a *= 0.9
        x = xbar + a * d
        W0 = float(arm_set.lyapunov(x))
        u = np.asarray(arm_set.feedback(x)).reshape(-1)
        assert np.all(np.abs(u) <= 1000)
        dt = 1e-3
        for _ in range(200):  # explicit Euler with a small step: 0.2 s of the closed loop
            x = x + dt * model.rhs(x, np.asarray(arm_set.feedback(x)).reshape(-1))
        assert float(arm_set.lyapunov(x)) <= W0 + 1e-3


def test_arm_problem_with_terminal_set(arm_set, arm_first):
    ocp = dataclasses.replace(paper_problem(intervals=175), terminal=arm_set)
    mpc = pm.PassiveMPC(ocp, sampling_period=0.02)
    sol = mpc.solve(np.zeros(8), 0.0)
    assert sol.ok
    assert float(arm_set.lyapunov(sol.trajectory.x[-1])) <= arm_set.level + 1e-8
    # The set contains x_bar: relaxing the terminal equality can only lower the optimum.
    assert sol.value <= arm_first.value * (1 + 1e-9)
    # Theorem 1 with the local feedback on the tail: the shifted plan is feasible for the next problem.
    d = mpc.steps_per_sample
    cand = mpc.layout.shift(sol.w, d)
    res = mpc.layout.residuals(cand, mpc.layout.parameters(sol.trajectory.x[d], sol.trajectory.z[d]))
    assert res.max_violation <= 1e-6, res.describe()
    assert mpc.layout.g_label(mpc.layout.nx * (1 + ocp.intervals)) == "terminal set W(x_N) <= level"


def _msd_set(ocp, kp=2.0, kd=1.0):
    model, xbar = ocp.model, ocp.equilibrium.state
    m, k = model.params["m1"], model.params["k1"]
    ubar = ocp.equilibrium.input[0]
    return pm.terminal_set(
        model,
        feedback=lambda x: ubar - kp * (x[0] - xbar[0]) - kd * x[1],
        lyapunov=lambda x: 0.5 * m * x[1] ** 2 + 0.5 * (k + kp) * (x[0] - xbar[0]) ** 2,
        state_bounds=ocp.state_bounds, input_bounds=ocp.input_bounds, target=xbar, spread=1.5,
    )


def test_loop_switches_to_the_local_feedback_or_keeps_the_mpc():
    base = msd_problem()
    tset = _msd_set(base)
    assert tset.report.invariant and "limited by" in tset.report.message
    ocp = dataclasses.replace(base, terminal=tset)
    dual = pm.simulate(pm.PassiveMPC(ocp, sampling_period=0.2, local_feedback=True), ocp.model, [0.0, 0.0], 6.0)
    first_local = dual.status.index("local")
    assert all(s == "local" for s in dual.status[first_local:])
    assert tset.contains(dual.x[first_local])
    assert any("switched to its local feedback" in e for e in dual.events)
    assert np.abs(dual.x_final - base.equilibrium.state).max() < 0.05
    keep = pm.simulate(pm.PassiveMPC(ocp, sampling_period=0.2), ocp.model, [0.0, 0.0], 6.0)
    assert "local" not in keep.status
    assert np.abs(keep.x_final - base.equilibrium.state).max() < 0.05


def test_terminal_set_errors():
    base = msd_problem()
    with pytest.raises(pm.InvalidArgumentError, match="local_feedback=True needs a terminal set"):
        pm.PassiveMPC(base, sampling_period=0.2, local_feedback=True)
    with pytest.raises(pm.InvalidArgumentError, match="W must vanish at the target"):
        pm.terminal_set(
            base.model, feedback=lambda x: 1.0 - x[1], lyapunov=lambda x: x[0] ** 2 + 1,
            state_bounds=base.state_bounds, input_bounds=base.input_bounds, target=base.equilibrium.state,
        )
    # Positive feedback: W grows, the set is not invariant.
    with pytest.raises(pm.InvalidArgumentError, match="not invariant"):
        _msd_set(base, kp=0.0, kd=-1.5)
