"""The models' physics: energy balance, skew symmetry, numeric API."""

import casadi as ca
import numpy as np
import pytest

import passivempc as pm
from passivempc.models import NOMINAL_PARAMS, REAL_PARAMS, flexible_joint_robot, mass_spring_damper
from passivempc.models.robot import robot_matrices


def _random_states(rng, count, n):
    return rng.uniform(-2.0, 2.0, size=(count, n))


@pytest.mark.parametrize("params", [NOMINAL_PARAMS, REAL_PARAMS], ids=["nominal", "real"])
def test_arm_power_balance(params):
    """dH/dt = theta'u - q'F(q') along the dynamics, at random states and inputs."""
    model = flexible_joint_robot(params)
    x = ca.SX.sym("x", 8)
    u = ca.SX.sym("u", 2)
    H = model.storage_map(x)
    dH = ca.Function("dH", [x, u], [ca.jtimes(H, x, model.dynamics(x, u))])
    rng = np.random.default_rng(7)
    for xv, uv in zip(_random_states(rng, 50, 8), rng.uniform(-100, 100, size=(50, 2))):
        dq = xv[6:8]
        friction = params["b1"] * dq[0] ** 2 + params["b2"] * dq[1] ** 2
        expected = float(xv[2:4] @ uv) - friction
        assert float(dH(xv, uv)) == pytest.approx(expected, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("params", [NOMINAL_PARAMS, REAL_PARAMS], ids=["nominal", "real"])
def test_arm_mdot_minus_2c_is_skew(params):
    q = ca.SX.sym("q", 2)
    dq = ca.SX.sym("dq", 2)
    M, C, _ = robot_matrices(q, dq, params)
    Mdot = ca.reshape(ca.jtimes(ca.vec(M), q, dq), 2, 2)
    S = ca.Function("S", [q, dq], [Mdot - 2 * C])
    rng = np.random.default_rng(3)
    for qv, dqv in zip(rng.uniform(-3, 3, (30, 2)), rng.uniform(-20, 20, (30, 2))):
        Sv = np.asarray(S(qv, dqv))
        assert np.allclose(Sv, -Sv.T, atol=1e-12)
        assert np.abs(Sv).max() > 0  # a nonzero matrix: the check is not vacuous


def test_arm_mass_matrix_positive_definite():
    q, dq = ca.SX.sym("q", 2), ca.SX.sym("dq", 2)
    for params in (NOMINAL_PARAMS, REAL_PARAMS):
        M = ca.Function("M", [q], [robot_matrices(q, dq, params)[0]])
        for q2 in np.linspace(-np.pi, np.pi, 25):
            assert np.linalg.eigvalsh(np.asarray(M([0.0, q2]))).min() > 0


def test_arm_signals_and_equilibrium():
    model = flexible_joint_robot()
    assert model.states == ("theta1", "theta2", "dtheta1", "dtheta2", "q1", "q2", "dq1", "dq2")
    assert model.inputs == ("u1", "u2")
    x = np.arange(8.0)
    assert np.allclose(model.output(x), [2.0, 3.0])  # y = dtheta
    target = np.array([np.pi / 3, np.pi / 2, 0, 0, np.pi / 3, np.pi / 2, 0, 0])
    assert np.allclose(model.rhs(target, [0, 0]), 0.0)
    # A twisted spring is not an equilibrium without torque.
    assert np.abs(model.rhs(target + np.eye(8)[0], [0, 0])).max() > 0.1


def test_real_and_nominal_differ_only_in_listed_parameters():
    differ = {k for k in NOMINAL_PARAMS if NOMINAL_PARAMS[k] != REAL_PARAMS[k]}
    assert differ == {"me", "de", "lce", "k1", "k2", "b1", "b2"}
    real = flexible_joint_robot(REAL_PARAMS)
    x = np.linspace(0.1, 0.8, 8)
    assert not np.allclose(real.rhs(x, [1, 1]), flexible_joint_robot().rhs(x, [1, 1]))


@pytest.mark.parametrize("masses", [1, 3])
def test_mass_spring_damper_energy_balance(masses):
    model = mass_spring_damper(masses, {"c1": 0.3, f"k{masses}": 2.0})
    n = masses
    x = ca.SX.sym("x", 2 * n)
    u = ca.SX.sym("u", 1)
    dS = ca.Function("dS", [x, u], [ca.jtimes(model.storage_map(x), x, model.dynamics(x, u))])
    rng = np.random.default_rng(11)
    for xv, uv in zip(rng.normal(size=(20, 2 * n)), rng.normal(size=(20, 1))):
        vel = xv[n:]
        rel = vel - np.concatenate([[0.0], vel[:-1]])
        damping = sum(model.params[f"c{i + 1}"] * rel[i] ** 2 for i in range(n))
        assert float(dS(xv, uv)) == pytest.approx(float(uv[0] * vel[0]) - damping, abs=1e-12)


def test_user_model_in_a_few_lines_from_expressions():
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", 2)
    model = pm.Model.from_expressions(
        x=x, u=u, p=p, rhs=ca.vertcat(x[1], (u - p[0] * x[0]) / p[1]), output=x[1],
        states=["pos", "vel"], inputs=["f"], outputs=["vel"], params={"k": 2.0, "m": 0.5},
    )
    assert np.allclose(model.rhs([1.0, 3.0], [1.0]), [3.0, (1.0 - 2.0) / 0.5])
    assert model.with_params(k=4.0).rhs([1.0, 0.0], [0.0])[1] == pytest.approx(-8.0)
    assert model.params["k"] == 2.0  # with_params returns a new model


def test_model_numeric_api_rejects_bad_arrays():
    model = flexible_joint_robot()
    with pytest.raises(pm.DimensionError, match="expected \\(8,\\)"):
        model.rhs(np.zeros(7), [0, 0])
    with pytest.raises(pm.InvalidArgumentError, match="NaN"):
        model.output([0, 0, np.nan, 0, 0, 0, 0, 0])
    with pytest.raises(pm.InvalidArgumentError, match="u\\[u2\\]"):
        model.rhs(np.zeros(8), [0, np.inf])
