"""General supply rates (eq. 3), deviations from the target (Remark 2), pointwise and no passivity."""

import numpy as np
import pytest

import passivempc as pm

from conftest import msd_problem


def _with(ocp, **changes):
    return pm.PassiveOCP(**{**ocp.__dict__, **changes})


def test_psi_gamma_v_reproduces_the_default():
    ocp = msd_problem()
    custom = _with(ocp, passivity=pm.Passivity(beta=2.0, gamma=0.0, psi=lambda v: 0.05 * v))
    a = pm.PassiveMPC(ocp, sampling_period=0.2).solve([0.0, 0.0])
    b = pm.PassiveMPC(custom, sampling_period=0.2).solve([0.0, 0.0])
    assert a.ok and b.ok
    assert b.value == pytest.approx(a.value, rel=1e-8)
    assert np.allclose(a.trajectory.z, b.trajectory.z, atol=1e-7)


def test_phi_term_tightens_the_constraint():
    ocp = msd_problem(beta=0.3)
    loose = pm.PassiveMPC(ocp, sampling_period=0.2).solve([0.0, 0.0])
    tight = pm.PassiveMPC(
        _with(ocp, passivity=pm.Passivity(beta=0.3, gamma=0.05, phi=lambda y: 2.0 * y)), sampling_period=0.2
    ).solve([0.0, 0.0])
    assert loose.ok and tight.ok
    assert tight.value > loose.value * (1 + 1e-6)  # a stricter supply costs performance
    tr = tight.trajectory
    assert tr.z.max() <= 0.3 + 1e-8


@pytest.mark.parametrize("name, fun, var", [("psi", lambda v: -v, "v"), ("phi", lambda y: y**3 - 4 * y, "y")])
def test_sign_conditions_are_checked(name, fun, var):
    ocp = msd_problem()
    with pytest.raises(pm.InvalidArgumentError, match=rf"Passivity.{name} violates {var}'{name}\({var}\) > 0 at {var}="):
        _with(ocp, passivity=pm.Passivity(beta=2.0, gamma=0.05, **{name: fun}))


def test_supply_in_deviations_keeps_the_tail_feasible_at_a_nonzero_equilibrium():
    """u_bar = k x_bar != 0: with the supply in deviations z stays constant on the tail (Theorem 1)."""
    ocp = msd_problem(target=1.0)
    assert ocp.equilibrium.input[0] != 0
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2)
    sol = mpc.solve([0.0, 0.0])
    d = mpc.steps_per_sample
    cand = mpc.layout.shift(sol.w, d)
    S, U = mpc.layout.split(cand)
    assert np.allclose(S[-d - 1 :, 2], S[-d - 1, 2], atol=1e-12)  # z constant along the appended tail
    assert mpc.layout.residuals(cand, mpc.layout.parameters(*_next(sol, d))).max_violation <= 1e-8


def _next(sol, d):
    return sol.trajectory.x[d], sol.trajectory.z[d]


def test_passive_standard_and_pointwise_on_the_same_problem():
    base = msd_problem(beta=0.3)
    sols = {}
    for label, pas in {
        "standard": None,
        "integral": base.passivity,
        "pointwise": pm.PointwisePassivity(rho=0.0),
    }.items():
        sols[label] = pm.PassiveMPC(_with(base, passivity=pas), sampling_period=0.2).solve([0.0, 0.0])
        assert sols[label].ok, label
    # Constraints only raise the optimum.
    assert sols["standard"].value <= sols["integral"].value + 1e-9
    assert sols["standard"].value <= sols["pointwise"].value + 1e-9
    # The pointwise constraint holds at every node: (u - u_bar) (y - y_bar) <= 0.
    tr = sols["pointwise"].trajectory
    du = tr.u[:, 0] - base.equilibrium.input[0]
    assert np.all(du * tr.y[:-1, 0] <= 1e-8)
    # The integral constraint holds along the horizon; the standard MPC breaks it.
    assert sols["integral"].trajectory.z.max() <= 0.3 + 1e-8
    gamma = base.passivity.gamma
    std = sols["standard"].trajectory
    z_gamma = std.z + gamma * base.interval * np.concatenate([[0.0], np.cumsum((std.u[:, 0] - base.equilibrium.input[0]) ** 2)])
    assert z_gamma.max() > 0.3
    labels = pm.PassiveMPC(_with(base, passivity=pm.PointwisePassivity(0.1)), sampling_period=0.2).layout
    assert labels.g_label(labels.ng - 1).startswith("pointwise passivity")
