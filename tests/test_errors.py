"""Bad input: each case raises an exception that names the argument, the value and the fix."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

import passivempc as pm
from passivempc.models import flexible_joint_robot, mass_spring_damper

from conftest import msd_problem


@pytest.fixture(scope="module")
def msd_mpc():
    return pm.PassiveMPC(msd_problem(), sampling_period=0.2)


def test_exceptions_subclass_builtins():
    assert issubclass(pm.DimensionError, ValueError)
    assert issubclass(pm.InvalidArgumentError, ValueError)
    assert issubclass(pm.UnknownOptionError, TypeError)
    assert issubclass(pm.InfeasibleProblemError, RuntimeError)


def test_wrong_state_shape(msd_mpc):
    with pytest.raises(pm.DimensionError, match=r"x has shape \(3,\), expected \(2,\) \(p1, v1\)"):
        msd_mpc.solve([0.0, 0.0, 0.0])
    with pytest.raises(pm.DimensionError, match="x0 has shape"):
        pm.simulate(msd_mpc, msd_mpc.ocp.model, np.zeros((2, 2)), 1.0)


def test_nan_or_inf_in_a_state(msd_mpc):
    with pytest.raises(pm.InvalidArgumentError, match=r"x\[v1\] = nan is NaN or inf; pass finite"):
        msd_mpc.solve([0.0, np.nan])
    with pytest.raises(pm.InvalidArgumentError, match=r"x0\[p1\] = inf"):
        pm.simulate(msd_mpc, msd_mpc.ocp.model, [np.inf, 0.0], 1.0)


def test_nan_or_inf_in_a_parameter():
    with pytest.raises(pm.InvalidArgumentError, match=r"parameter k1=nan is NaN or inf; pass a finite value"):
        flexible_joint_robot({"k1": float("nan")})
    with pytest.raises(pm.InvalidArgumentError, match=r"parameter m1=inf"):
        mass_spring_damper(1).with_params(m1=np.inf)


def test_unknown_parameter_name():
    with pytest.raises(pm.InvalidArgumentError, match=r"unknown parameter\(s\) \['k3'\].*known: \["):
        flexible_joint_robot({"k3": 1.0})


def test_lower_bound_above_upper():
    with pytest.raises(pm.InvalidArgumentError, match=r"lower\[1\] = 3.0 is above upper\[1\] = 2.0; swap"):
        pm.Box([0.0, 3.0], [1.0, 2.0])
    with pytest.raises(pm.InvalidArgumentError, match=r"Box.lower\[0\] = nan is NaN"):
        pm.Box([np.nan], [1.0])


def test_x0_outside_state_bounds(msd_mpc):
    with pytest.raises(pm.InvalidArgumentError, match=r"x0\[p1\] = 2.5 is outside X = \[-2.0, 2.0\]; start inside"):
        pm.simulate(msd_mpc, msd_mpc.ocp.model, [2.5, 0.0], 1.0)


@pytest.mark.parametrize("beta", [0.0, -1.0, float("inf"), float("nan")])
def test_beta_must_be_positive(beta):
    with pytest.raises(pm.InvalidArgumentError, match=r"beta=.* must be finite and > 0"):
        pm.Passivity(beta=beta, gamma=0.01)


def test_gamma_must_be_nonnegative():
    with pytest.raises(pm.InvalidArgumentError, match=r"gamma=-0.1 must be finite and >= 0"):
        pm.Passivity(beta=1.0, gamma=-0.1)
    assert pm.Passivity(beta=1.0, gamma=0.0).gamma == 0.0


def test_sampling_period_not_a_whole_number_of_intervals():
    ocp = msd_problem(intervals=40, horizon=4.0)
    with pytest.raises(pm.InvalidArgumentError, match=r"sampling_period=0.15 is 1.5 intervals of T/N = 0.1 s; it must be a whole number"):
        pm.PassiveMPC(ocp, sampling_period=0.15)
    with pytest.raises(pm.InvalidArgumentError, match="longer than the horizon"):
        pm.PassiveMPC(ocp, sampling_period=8.0)


def test_duration_not_a_whole_number_of_periods(msd_mpc):
    with pytest.raises(pm.InvalidArgumentError, match=r"duration=0.3 is not a whole number of sampling periods"):
        pm.simulate(msd_mpc, msd_mpc.ocp.model, [0.0, 0.0], 0.3)


def test_outputs_must_match_inputs():
    with pytest.raises(pm.DimensionError, match=r"1 inputs .* but 2 outputs .*needs as many outputs as inputs"):
        pm.Model.from_functions(
            lambda x, u, p: [x[1], u[0]], lambda x, p: [x[0], x[1]],
            states=["a", "b"], inputs=["u"], outputs=["a", "b"],
        )
    with pytest.raises(pm.DimensionError, match=r"h maps inputs"):
        pm.Model.from_functions(
            lambda x, u, p: [x[1], u[0]], lambda x, p: [x[0], x[1]], states=["a", "b"], inputs=["u"], outputs=["y"],
        )


def test_plant_with_other_dimensions(msd_mpc):
    with pytest.raises(pm.DimensionError, match="plant 'mass_spring_damper_2' has 4 states"):
        pm.simulate(msd_mpc, mass_spring_damper(2), [0.0, 0.0], 1.0)


def test_unknown_solver_option():
    with pytest.raises(pm.UnknownOptionError, match=r"refused by IPOPT \(.*No such IPOPT option: not_an_option"):
        pm.Ipopt(options={"not_an_option": 1})
    with pytest.raises(pm.UnknownOptionError, match=r"sets \['tol'\]; pass these as Ipopt\(...\) fields"):
        pm.Ipopt(options={"tol": 1e-3})
    with pytest.raises(TypeError):
        pm.Ipopt(tolerance=1e-3)  # not a field


def test_unknown_z_update_mode():
    with pytest.raises(pm.InvalidArgumentError, match=r"z_update='estimated'; use 'measured' or 'predicted'"):
        pm.PassiveMPC(msd_problem(), sampling_period=0.2, z_update="estimated")


def test_target_must_be_an_equilibrium():
    with pytest.raises(pm.InvalidArgumentError, match=r"not an equilibrium .*\|f\(x_bar, u_bar\)\| = 1; pick u_bar"):
        msd_problem(target=1.0, model=mass_spring_damper(1)).__class__(
            **{**msd_problem().__dict__, "equilibrium": pm.Equilibrium([1.0, 0.0], [0.0])}
        )


def test_weights_and_cost_checks():
    with pytest.raises(pm.DimensionError, match="state_weight has shape"):
        pm.QuadraticCost(state_weight=[1.0, 2.0, 3.0], input_weight=[1.0], state_ref=[0, 0], input_ref=[0])
    with pytest.raises(pm.InvalidArgumentError, match="not positive semidefinite"):
        pm.QuadraticCost(state_weight=[1.0, -2.0], input_weight=[1.0], state_ref=[0, 0], input_ref=[0])
    ocp = msd_problem()
    with pytest.raises(pm.InvalidArgumentError, match=r"stage_cost\(x_bar, u_bar\) = 1; the stage cost must vanish"):
        pm.PassiveOCP(**{**ocp.__dict__, "stage_cost": lambda x, u: ca.sumsqr(x)})


@pytest.mark.parametrize("make, match", [
    (lambda: pm.Ipopt(print_level="x"), r"print_level='x'"),
    (lambda: pm.PassiveMPC(msd_problem(), sampling_period=0.2, solver="ipopt"), r"solver='ipopt' is not a solver strategy"),
    (lambda: pm.Box.unbounded(-1), r"Box.unbounded\(size=-1\)"),
    (lambda: pm.Box([np.inf], [np.inf]), r"contains no real number"),
    (lambda: pm.Plant(msd_problem().model, 0.1, rtol=-1.0), r"rtol=-1.0 must be finite and > 0"),
    (lambda: pm.simulate(pm.PassiveMPC(msd_problem(), sampling_period=0.2), msd_problem().model, [0, 0], 0.2, rtol=-1), r"rtol=-1"),
])
def test_more_bad_arguments_are_named(make, match):
    with pytest.raises((pm.InvalidArgumentError, pm.DimensionError), match=match):
        make()


def test_problem_and_analysis_arguments_are_named():
    from passivempc.passivity import check_passivity
    from passivempc.tuning import tune_passivity

    ocp = msd_problem()
    with pytest.raises(pm.InvalidArgumentError, match="model='x' is not a Model"):
        pm.PassiveOCP(**{**{f: getattr(ocp, f) for f in ("stage_cost", "horizon", "intervals", "state_bounds",
                                                          "input_bounds", "equilibrium")}, "model": "x"})
    with pytest.raises(pm.InvalidArgumentError, match="equilibrium_tol=nan"):
        dataclasses.replace(ocp, equilibrium_tol=float("nan"))
    with pytest.raises(pm.InvalidArgumentError, match="intervals"):
        check_passivity(ocp.model, state_bounds=ocp.state_bounds, input_bounds=ocp.input_bounds, intervals=0)
    for kw, name in (({"beta_rtol": float("nan")}, "beta_rtol"), ({"max_trials": 0}, "max_trials")):
        with pytest.raises(pm.InvalidArgumentError, match=name):
            tune_passivity(ocp, [0.0, 0.0], **kw)
    with pytest.raises(pm.InvalidArgumentError, match="spread=nan"):
        pm.terminal_set(ocp.model, feedback=lambda x: [0.0], lyapunov=lambda x: x[0] ** 2, state_bounds=ocp.state_bounds,
                        input_bounds=ocp.input_bounds, target=[1.0, 0.0], spread=float("nan"))


def test_small_argument_checks_name_the_argument(arm_ocp):
    """Non-numeric or unknown arguments raise the library's errors, naming the argument."""
    from passivempc.passivity import check_passivity

    with pytest.raises(pm.InvalidArgumentError, match="sampling_period"):
        pm.PassiveMPC(arm_ocp, sampling_period="fast")
    with pytest.raises(pm.InvalidArgumentError, match="rho="):
        check_passivity(arm_ocp.model, state_bounds=arm_ocp.state_bounds, input_bounds=arm_ocp.input_bounds, rho="x")
    with pytest.raises(pm.InvalidArgumentError, match="mu_init"):
        pm.Ipopt(mu_init=-1.0)


def test_trajectory_names_and_empty_runs_raise_clearly(arm_first):
    from passivempc.report import summarize
    from passivempc.simulate import ClosedLoopResult

    with pytest.raises(pm.InvalidArgumentError, match="'q9' is not one of the model's states"):
        arm_first.trajectory.state("q9")
    np.testing.assert_array_equal(arm_first.trajectory.state("q2"), arm_first.trajectory.x[:, 5])
    # a run stopped during its first step (exc.partial_result with no step): a clear error, not an IndexError
    fields = {f.name: None for f in dataclasses.fields(ClosedLoopResult)}
    empty = ClosedLoopResult(**{**fields, "t": np.zeros(0), "x": np.zeros((0, 8)), "u": np.zeros((0, 2)), "V": np.zeros(0),
                                "z": np.zeros(0), "x_final": np.zeros(8), "z_final": 0.0, "u_fine": np.zeros((0, 2)),
                                "plan_state_violation": np.zeros(0), "completed": False, "stop_reason": "stopped at t=0"})
    with pytest.raises(pm.InvalidArgumentError, match="no completed step.*stopped at t=0"):
        summarize(empty, arm_first.layout.ocp)
