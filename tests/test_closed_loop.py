"""Closed loops: failure fallbacks, z bookkeeping, a user model through the public API."""

import numpy as np
import pytest

import passivempc as pm
from passivempc.models import mass_spring_damper

from conftest import FailingSolver, msd_problem


def test_injected_failures_fall_back_to_the_shifted_plan_and_are_counted():
    ocp = msd_problem()
    d = 2
    healthy = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.Ipopt())
    # recover_after=None: no cold re-try after a failure (that path, and its event, are tested in test_recovery.py)
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=FailingSolver({3, 4}), recover_after=None)
    ref = pm.simulate(healthy, ocp.model, [0.0, 0.0], 2.0)
    res = pm.simulate(mpc, ocp.model, [0.0, 0.0], 2.0)
    assert res.fallbacks == 2 and list(np.flatnonzero(res.fallback)) == [3, 4]
    assert res.status[3] == "failed" and np.isnan(res.V[3])
    assert len(res.events) == 2 and "injected failure" in res.events[0]
    # Steps 0-2 are identical; steps 3 and 4 replay the plan made at step 2, intervals 2..5.
    assert np.allclose(res.u_fine[: 3 * d], ref.u_fine[: 3 * d])
    plan_inputs = mpc_plan_inputs(healthy, ocp, ref)
    assert np.allclose(res.u_fine[3 * d : 5 * d], plan_inputs[d : 3 * d], atol=1e-9)
    assert not res.plan_exhausted.any()
    # The loop went on after the failures and still converged.
    assert np.abs(res.x_final - ocp.equilibrium.state).max() < 0.1


def mpc_plan_inputs(mpc, ocp, ref):
    """The plan the healthy controller computed at step 2, from the logged state."""
    sol = mpc.solve(ref.x[2], ref.z[2])
    return sol.trajectory.u


def test_plan_runs_out_then_u_bar_is_applied_and_reported():
    ocp = msd_problem(intervals=10, horizon=1.0)
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=FailingSolver(range(1, 100)))
    res = pm.simulate(mpc, ocp.model, [0.0, 0.0], 2.0)
    assert res.fallbacks == 9
    assert res.plan_exhausted.sum() == 5  # the 10-interval plan covers 5 sampling periods
    assert np.allclose(res.u_fine[-2:], ocp.equilibrium.input)
    assert "plan exhausted" in res.events[-1]


def test_first_problem_infeasible_raises_with_named_residuals():
    # |u| <= 5 cannot move the mass by 1.5 within a 0.4 s horizon.
    ocp = msd_problem(target=1.5, horizon=0.4, intervals=4)
    mpc = pm.PassiveMPC(ocp, sampling_period=0.1)
    with pytest.raises(pm.InfeasibleProblemError) as info:
        pm.simulate(mpc, ocp.model, [0.0, 0.0], 1.0)
    assert "first problem" in str(info.value)
    assert info.value.residuals and isinstance(info.value.residuals[0][0], str)
    assert any(("terminal" in name) or ("z[" in name) or ("gap" in name) for name, _ in info.value.residuals)


@pytest.mark.parametrize("mode", ["measured", "predicted"])
def test_z_carried_over_by_the_chosen_mode(mode):
    ocp = msd_problem()
    real = ocp.model.with_params(m1=1.3, k1=1.0, c1=0.05)
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, z_update=mode)
    res = pm.simulate(mpc, real, [0.0, 0.0], 2.0)
    d, dt, gamma = mpc.steps_per_sample, ocp.interval, ocp.passivity.gamma
    # Independent recomputation of the measured increment of z' = (u - u_bar)(w - y_bar) + gamma (u - u_bar)^2
    # from the applied inputs and the plant's log: y_bar = 0 and w = v1, so int u_bar w = u_bar * (change of p1).
    ubar = ocp.equilibrium.input[0]
    du = res.u_fine[:, 0] - ubar
    per_interval = res.supply_fine - ubar * np.diff(res.x_fine[:, 0]) + gamma * dt * du**2
    measured_dz = per_interval.reshape(-1, d).sum(axis=1)
    z_next = np.append(res.z[1:], res.z_final)
    if mode == "measured":
        assert np.allclose(z_next, res.z + measured_dz, atol=1e-10)
    else:
        assert np.allclose(z_next, res.z_predicted, atol=1e-10)
        # On a mismatched plant the two differ: the mode matters.
        assert np.abs(z_next - (res.z + measured_dz)).max() > 1e-3


def test_measured_supply_matches_the_plant_energy_balance():
    """int u'w = S(x_end) - S(x_0) + dissipated energy for the passive plant (CVODES accuracy)."""
    ocp = msd_problem()
    plant = ocp.model.with_params(c1=0.0)  # lossless plant: supply = change of energy exactly
    res = pm.simulate(pm.PassiveMPC(ocp, sampling_period=0.2), plant, [0.0, 0.0], 2.0)
    energy = np.array([plant.storage(x) for x in res.x_fine])
    assert np.allclose(np.cumsum(res.supply_fine), energy[1:] - energy[0], atol=1e-7)


def test_user_model_closed_loop_keeps_z_below_beta():
    """A two-mass chain written by a user, against a mismatched plant, with predicted z."""
    nominal = mass_spring_damper(2)
    real = nominal.with_params(m2=1.5, k2=0.7, c2=0.1)
    xbar = np.array([0.5, 0.5, 0.0, 0.0])
    ubar = np.array([nominal.params["k1"] * 0.5])
    ocp = pm.PassiveOCP(
        model=nominal,
        stage_cost=lambda x, u: 10 * (x[1] - 0.5) ** 2 + (x[0] - 0.5) ** 2 + 0.1 * (u[0] - ubar[0]) ** 2,
        horizon=6.0, intervals=30, state_bounds=pm.Box.symmetric([2, 2, 3, 3]), input_bounds=pm.Box([-4], [4]),
        equilibrium=pm.Equilibrium(xbar, ubar), passivity=pm.Passivity(beta=3.0, gamma=0.05),
    )
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, z_update="predicted")
    res = pm.simulate(mpc, real, np.zeros(4), 16.0)
    assert res.fallbacks == 0
    assert max(res.z.max(), res.z_final) <= 3.0 + 1e-6
    assert ocp.input_bounds.violation(res.u_fine).max() == 0.0
    assert np.abs(res.x_final - xbar).max() < 0.05
