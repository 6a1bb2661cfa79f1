"""check_passivity: verdicts on both sides of the threshold, counter-examples, the LTI cross-check."""

import pytest

import passivempc as pm
from passivempc.models import NOMINAL_PARAMS, REAL_PARAMS, flexible_joint_robot, mass_spring_damper
from passivempc.passivity import check_passivity, linearize, lti_cross_check

X2, U1 = pm.Box.symmetric([2.0, 3.0]), pm.Box.symmetric([5.0])


@pytest.mark.parametrize("c", [0.2, 0.5])
def test_verdict_flips_at_the_output_feedback_index(c):
    """A mass with damper c, output its velocity: dS/dt = u v - c v^2, so the index is exactly c."""
    model = mass_spring_damper(1, {"c1": c})
    below = check_passivity(model, state_bounds=X2, input_bounds=U1, rho=0.99 * c)
    above = check_passivity(model, state_bounds=X2, input_bounds=U1, rho=1.01 * c)
    assert below.passive and not above.passive
    assert below.rho_estimate == pytest.approx(c, rel=1e-9)
    assert "not passive" in above.message and above.worst_value > 0


def test_a_model_that_creates_energy_is_not_passive_with_a_counter_example():
    model = mass_spring_damper(1, {"c1": -0.3})  # negative damping
    rep = check_passivity(model, state_bounds=X2, input_bounds=U1, rho=0.0)
    assert not rep.passive and rep.rho_estimate < 0
    # The counter-example is real: recompute dS/dt - u'y at the reported point.
    x, u = rep.worst_state, rep.worst_input
    dS = model.params["m1"] * x[1] * model.rhs(x, u)[1] + model.params["k1"] * x[0] * x[1]
    assert dS - u[0] * x[1] == pytest.approx(rep.worst_value, rel=1e-9)
    assert rep.trajectory_worst < 0


@pytest.mark.parametrize("params", [NOMINAL_PARAMS, REAL_PARAMS], ids=["nominal", "real"])
def test_the_arm_is_passive_but_not_strictly_in_theta_dot(params):
    arm = flexible_joint_robot(params)
    X = pm.Box.symmetric([2.6, 2.6, 50, 50, 2.6, 2.6, 50, 50])
    U = pm.Box.symmetric([1000, 1000])
    assert check_passivity(arm, state_bounds=X, input_bounds=U, rho=0.0, trajectories=3, tolerance=1e-8).passive
    # Friction acts on q', not theta': no positive rho holds where theta' != 0 and q' = 0.
    assert not check_passivity(arm, state_bounds=X, input_bounds=U, rho=1e-3, trajectories=0).passive


def test_linearize_rejects_a_nonlinear_model():
    with pytest.raises(pm.InvalidArgumentError, match="is not linear"):
        linearize(flexible_joint_robot())


def test_lti_cross_check_with_python_control():
    pytest.importorskip("control")
    pytest.importorskip("cvxopt")
    for masses, c in ((1, 0.2), (1, 0.5)):
        model = mass_spring_damper(masses, {"c1": c})
        ref = lti_cross_check(model)
        assert ref["passive"]
        index = ref["output_fb_index"]
        ours = check_passivity(model, state_bounds=X2, input_bounds=U1, rho=index)
        assert ours.rho_estimate == pytest.approx(index, rel=1e-6)
        assert check_passivity(model, state_bounds=X2, input_bounds=U1, rho=index * 0.99).passive
        assert not check_passivity(model, state_bounds=X2, input_bounds=U1, rho=index * 1.01).passive
    # A non-passive LTI system: both sides agree.
    bad = mass_spring_damper(1, {"c1": -0.2})
    assert not lti_cross_check(bad)["passive"]
    assert not check_passivity(bad, state_bounds=X2, input_bounds=U1).passive
