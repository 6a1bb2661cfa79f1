"""Theorem 1 on the nominal loop: the shifted plan (9)-(10) is feasible and V decreases."""

import numpy as np
import pytest

import passivempc as pm

from conftest import msd_problem


def test_shifted_candidate_is_feasible_and_value_decreases(arm_mpc, arm_first):
    layout, d = arm_mpc.layout, arm_mpc.steps_per_sample
    sol = arm_first
    tr = sol.trajectory
    # The nominal discrete model: the next state is the plan's own x0(delta), z0(delta).
    x1, z1 = tr.x[d], tr.z[d]
    p1 = layout.parameters(x1, z1)
    candidate = layout.shift(sol.w, d)
    res = layout.residuals(candidate, p1)
    assert res.max_violation <= 1e-6, res.describe()
    cost_candidate, _ = layout.evaluate(candidate, p1)
    spent = tr.stage_costs[:d].sum()
    assert cost_candidate == pytest.approx(sol.value - spent, rel=1e-9)
    nxt = arm_mpc.solve(x1, z1, initial_guess=candidate)
    assert nxt.ok
    assert nxt.value <= sol.value - spent + 1e-6 * sol.value


def test_nominal_closed_loop_decreases_value_each_step():
    """Closed loop on the nominal plant (CVODES): V(x+, z+) - V(x, z) + sum of stage costs <= tolerance."""
    ocp = msd_problem(intervals=40, horizon=4.0)
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, z_update="predicted")
    res = pm.simulate(mpc, ocp.model, [0.0, 0.0], 3.0)
    assert res.fallbacks == 0
    decrease = res.V[1:] - res.V[:-1] + res.predicted_cost[:-1]
    # The plant (CVODES) and the RK4 model differ by the RK4 error only.
    assert decrease.max() <= 1e-4 * res.V[0]
    assert res.V[-1] < 0.05 * res.V[0]


def test_nominal_arm_loop_certifies_decrease_and_feasibility(arm_ocp):
    """The arm on its nominal model (CVODES): the Lyapunov decrease holds at every step."""
    from passivempc.certificates import certify

    mpc = pm.PassiveMPC(arm_ocp, sampling_period=0.02)
    res = pm.simulate(mpc, arm_ocp.model, np.zeros(8), 1.0)
    cert = certify(res, arm_ocp, arm_ocp.model)
    assert cert.lyapunov["violations"] == 0 and cert.lyapunov["checked_steps"] == res.steps - 1
    assert cert.recursive_feasibility["worst_residual"] <= 1e-7
    assert cert.recursive_feasibility["worst_initial_mismatch"] <= 1e-5  # RK4 at dt = 0.02 s vs CVODES
    assert cert.plant_dissipation["holds"]
    assert res.V[-1] < res.V[0]
