"""P0 (eq. 8): the chosen beta makes P feasible, meets the cost tolerance, and is the smallest such."""

import dataclasses

import pytest

import passivempc as pm
from passivempc.tuning import tune_passivity

from conftest import msd_problem


@pytest.mark.parametrize("tolerance", [0.01, 0.05])
def test_tuned_beta_is_feasible_within_tolerance_and_minimal(tolerance):
    ocp = msd_problem()
    t = tune_passivity(ocp, [0.0, 0.0], cost_tolerance=tolerance)
    assert t.solution.ok and t.beta > 0
    assert t.best_cost <= t.cost <= (1 + tolerance) * t.best_cost * (1 + 1e-9)
    assert t.beta < t.unconstrained_max_z  # the bound is active: it does cost something
    # With 2 % less energy budget the cost leaves the tolerance (or P becomes infeasible).
    tighter = dataclasses.replace(ocp, passivity=pm.Passivity(beta=0.98 * t.beta, gamma=t.gamma))
    sol = pm.PassiveMPC(tighter, sampling_period=0.2).solve([0.0, 0.0])
    assert (not sol.ok) or sol.value > (1 + tolerance) * t.best_cost
    # The z of the check solve stays below the chosen beta at every node.
    assert t.solution.trajectory.z.max() <= t.beta + 1e-8


def test_looser_tolerance_needs_less_energy():
    ocp = msd_problem()
    strict = tune_passivity(ocp, [0.0, 0.0], cost_tolerance=0.005)
    loose = tune_passivity(ocp, [0.0, 0.0], cost_tolerance=0.05)
    assert loose.beta < strict.beta


def test_the_controller_starts_from_the_tuned_parameters():
    ocp = msd_problem()
    t = tune_passivity(ocp, [0.0, 0.0])
    mpc = pm.PassiveMPC(dataclasses.replace(ocp, passivity=t.passivity), sampling_period=0.2)
    res = pm.simulate(mpc, ocp.model, [0.0, 0.0], 2.0)
    assert res.V[0] == pytest.approx(t.cost, rel=1e-6)
    assert max(res.z.max(), res.z_final) <= t.beta * (1 + 1e-6)


def test_bad_tolerance():
    with pytest.raises(pm.InvalidArgumentError, match="cost_tolerance=0 must be finite and > 0"):
        tune_passivity(msd_problem(), [0.0, 0.0], cost_tolerance=0)
