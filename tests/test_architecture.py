"""The shapes a user relies on: the controller owns z (eq. 12), solver state is declared and
forwarded, a run starts afresh, Layout shifts plans and multipliers consistently, no import cycle."""

import ast
from pathlib import Path

import numpy as np
import pytest

import passivempc as pm
from passivempc.bench import _Recorder
from passivempc.simulate import Plant

from conftest import msd_problem

SRC = Path(pm.__file__).parent


def test_a_reset_under_the_bench_recorder_clears_the_sqp_memory():
    mpc = pm.PassiveMPC(msd_problem(), sampling_period=0.2, solver=_Recorder(pm.SQP(qp=pm.StageIPM())))
    pm.simulate(mpc, msd_problem().model, [0.0, 0.0], 1.0)
    inner = mpc.problem.instance.inner
    assert inner.memory is not None and mpc.problem.instance.memory is inner.memory
    mpc.reset()
    assert inner.memory is None


def test_the_bench_recorder_keeps_the_numbers_not_the_arrays():
    """The bench records per solve the numbers it reports, equal to the solver's result's, and no
    array: a recorder that kept every plan and its multipliers grew the process by them each step,
    and the steps it timed paid for the fresh pages."""
    import dataclasses

    from passivempc.bench import SolveRecord

    rec = _Recorder(pm.SQP(qp=pm.StageIPM()))
    mpc = pm.PassiveMPC(msd_problem(), sampling_period=0.2, solver=rec)
    returned = []
    inner = mpc.problem.instance.inner
    inner_solve = inner.solve

    def solve(*a, **kw):
        r = inner_solve(*a, **kw)
        returned.append(r)
        return r

    inner.solve = solve
    pm.simulate(mpc, msd_problem().model, [0.0, 0.0], 1.0)
    assert len(rec.results) == len(returned) == 5
    for record, r in zip(rec.results, returned):
        assert isinstance(record, SolveRecord)
        for f in dataclasses.fields(SolveRecord):
            assert getattr(record, f.name) == getattr(r, f.name), f.name
            assert not isinstance(getattr(record, f.name), np.ndarray), f.name
    assert returned[-1].w is not None and returned[-1].status.ok  # the controller still got the whole result


def test_driving_the_controller_by_hand_is_simulate():
    """The step API with the supply a plant measures gives the run simulate() gives: simulate is a plant driver."""
    ocp = msd_problem()
    plant_model = ocp.model.with_params(m1=1.3, c1=0.05)
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.Ipopt())
    ref = pm.simulate(mpc, plant_model, [0.0, 0.0], 2.0)
    plant = Plant(plant_model, ocp.interval, supply_rate=mpc.supply_rate)
    x = np.zeros(2)
    mpc.start(x)
    zs, us = [], []
    for _ in range(ref.steps):
        zs.append(mpc.z)
        step = mpc.step(x)
        supply = 0.0
        for u in step.inputs:
            x, _, _, dz = plant.advance(x, u)
            supply += dz
        us.append(step.inputs[0])
        mpc.update_z(supply=supply)
    np.testing.assert_array_equal(np.array(zs), ref.z)
    np.testing.assert_array_equal(np.array(us), ref.u)
    assert mpc.z == ref.z_final


def test_z_from_measured_outputs_matches_the_integrated_supply():
    """update_z(outputs=...): eq. (12) from the outputs at the interval boundaries (trapezoidal rule)
    agrees with the supply the plant integrates, to the rule's accuracy."""
    ocp = msd_problem(intervals=40)
    real = ocp.model.with_params(m1=1.3, c1=0.05)
    by_outputs = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.Ipopt())
    plant = Plant(real, ocp.interval, supply_rate=by_outputs.supply_rate)
    x = np.zeros(2)
    by_outputs.start(x)
    z_exact = 0.0
    for _ in range(5):
        step = by_outputs.step(x)
        outputs = [real.output(x)]
        for u in step.inputs:
            x, _, _, dz = plant.advance(x, u)
            z_exact += dz
            outputs.append(real.output(x))
        by_outputs.update_z(outputs=np.array(outputs))
    assert abs(z_exact) > 1e-3  # energy did flow
    assert by_outputs.z == pytest.approx(z_exact, rel=2e-2)


def test_predicted_z_and_update_errors():
    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, z_update="predicted")
    with pytest.raises(pm.PassiveMPCError, match="before any step"):
        mpc.update_z(supply=0.0)
    step = mpc.step([0.0, 0.0])
    assert mpc.update_z(supply=123.0) == step.z_predicted  # the prediction, not the measurement
    measured = pm.PassiveMPC(ocp, sampling_period=0.2)
    measured.step([0.0, 0.0])
    with pytest.raises(pm.InvalidArgumentError, match="exactly one of supply"):
        measured.update_z()
    with pytest.raises(pm.DimensionError, match=r"outputs has shape \(2,\); expected \(3, 1\)"):
        measured.update_z(outputs=[0.0, 0.0])
    with pytest.raises(pm.InvalidArgumentError, match="z0=5 is above beta=2"):
        measured.start([0.0, 0.0], z0=5.0)


def test_a_second_run_on_the_same_controller_starts_afresh():
    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()))
    runs = [pm.simulate(mpc, ocp.model, [0.0, 0.0], 2.0) for _ in range(2)]
    assert runs[1].V[0] == runs[0].V[0]
    assert runs[1].applied_cost == runs[0].applied_cost


def test_the_one_shot_solver_needs_no_sampling_period_and_checks_its_guess():
    ocp = msd_problem()
    solver = pm.OCPSolver(ocp)
    sol = solver.solve([0.0, 0.0])
    assert sol.ok and sol.trajectory.z.max() <= ocp.passivity.beta * (1 + 1e-8)
    again = solver.solve([0.0, 0.0], initial_guess=sol.w)
    assert again.value == pytest.approx(sol.value, rel=1e-8)
    with pytest.raises(pm.DimensionError, match="initial_guess has 3 entries"):
        solver.solve([0.0, 0.0], initial_guess=np.zeros(3))
    with pytest.raises(pm.InvalidArgumentError, match="solver='ipopt' is not a solver strategy"):
        pm.OCPSolver(ocp, solver="ipopt")


def test_layout_shifts_plans_and_multipliers_by_the_same_intervals():
    ocp = msd_problem(intervals=12)
    layout = pm.OCPSolver(ocp).layout
    w = np.random.default_rng(3).standard_normal(layout.size)
    S0, U0 = layout.split(w)
    for d in (0, 1, 3, layout.N):
        shifted = layout.shift(w, d)
        # the plan's intervals d.. move to the front; the tail is the tail input rolled out by RK4
        Ss, Us = layout.split(shifted)
        np.testing.assert_array_equal(Ss[: layout.N - d + 1], S0[d:])
        np.testing.assert_array_equal(Us[: layout.N - d], U0[d:])
        for k in range(layout.N - d, layout.N):
            np.testing.assert_array_equal(Us[k], ocp.tail_input(Ss[k, : layout.n]))
            np.testing.assert_array_equal(Ss[k + 1], layout.advance(Ss[k], Us[k])[0])
        if 0 < d < layout.N:
            assert layout.nearest_shift(w, shifted) == d
        v = layout.shift_variables(w, d)
        S, U = layout.split(v)
        np.testing.assert_array_equal(S[: layout.N - d], S0[d : layout.N])
        np.testing.assert_array_equal(U[: layout.N - d], U0[d:])
        assert not U[layout.N - d :].any() and np.array_equal(S[-1], S0[-1])
        # repeat_tail: the new last d intervals take the old last d intervals' entries
        St, Ut = layout.split(layout.shift_variables(w, d, repeat_tail=True))
        np.testing.assert_array_equal(St[: layout.N - d], S0[d : layout.N])
        np.testing.assert_array_equal(Ut[: layout.N - d], U0[d:])
        np.testing.assert_array_equal(St[layout.N - d : layout.N], S0[layout.N - d : layout.N])
        np.testing.assert_array_equal(Ut[layout.N - d :], U0[layout.N - d :])
        assert np.array_equal(St[-1], S0[-1])
    with pytest.raises(pm.InvalidArgumentError, match=r"shift\(d=13\)"):
        layout.shift(w, layout.N + 1)
    with pytest.raises(pm.DimensionError, match=r"shift\(w=...\) has 3 entries"):
        layout.shift(np.zeros(3), 1)
    assert np.array_equal(w[layout.z_index], layout.split(w)[0][:, -1])
    assert np.array_equal(w[layout.terminal_index], layout.split(w)[0][-1, :-1])


def test_a_period_read_from_w_is_the_decoded_trajectorys():
    """Layout.period gives the inputs of intervals start..stop-1 and the state and z at node stop as
    the decoded trajectory has them, without decoding; bad bounds name the fix."""
    ocp = msd_problem(intervals=12)
    layout = pm.OCPSolver(ocp).layout
    w = np.random.default_rng(5).standard_normal(layout.size)
    traj = layout.decode(w)
    for start, stop in ((0, 1), (0, 3), (4, 9), (11, 12), (0, 12)):
        inputs, x, z = layout.period(w, start, stop)
        np.testing.assert_array_equal(inputs, traj.u[start:stop])
        np.testing.assert_array_equal(x, traj.x[stop])
        assert z == traj.z[stop]
        inputs[:] = 0.0  # a copy: the plan is not changed
    assert np.array_equal(layout.decode(w).u, traj.u)
    for start, stop in ((3, 3), (-1, 2), (0, 13)):
        with pytest.raises(pm.InvalidArgumentError, match=rf"period\(start={start}, stop={stop}\)"):
            layout.period(w, start, stop)


def test_a_step_leaves_its_plan_undecoded_until_asked_and_applies_the_plans_first_period():
    """The controller's step reads the period it applies from the plan's w (decoding the whole plan
    was a tenth of a real-time step's latency at the paper's size); the plan's trajectory, decoded
    when asked for, is the one the step applied from, with the SQP's own stage costs."""
    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()))
    x = np.array([0.1, 0.0])
    for _ in range(3):
        step = mpc.step(x)
        sol = step.solution
        assert sol.ok and sol.stage_costs is not None
        assert "trajectory" not in sol.__dict__  # not decoded by the step
        d = mpc.steps_per_sample
        traj = sol.trajectory
        np.testing.assert_array_equal(step.inputs, traj.u[:d])
        np.testing.assert_array_equal(step.x_predicted, traj.x[d])
        assert step.z_predicted == traj.z[d]
        assert step.predicted_cost == pytest.approx(float(np.sum(traj.stage_costs[:d])), rel=1e-15)
        np.testing.assert_array_equal(traj.stage_costs, sol.stage_costs)
        # the stage costs the SQP evaluated are the plan's (an RK4 pass over the horizon to 1e-12)
        np.testing.assert_allclose(mpc.problem.layout.decode(sol.w).stage_costs, sol.stage_costs, rtol=1e-12, atol=1e-14)
        mpc.prepare()
        x = step.x_predicted


def _imports(module: str) -> set[str]:
    tree = ast.parse((SRC / f"{module}.py").read_text())
    return {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module}


def test_problem_modules_have_no_import_cycle_and_solvers_do_not_index_w():
    assert "ocp" not in _imports("terminal") and "ocp" not in _imports("sets") and "terminal" not in _imports("sets")
    for module in ("sqp", "hpipm", "stage_ipm", "controller", "simulate"):
        text = (SRC / f"{module}.py").read_text()
        assert "stage * " not in text and "layout.stage" not in text, module  # offsets into w live in transcription.py


def _prepared_runs(qp, prepares=(False, True)):
    """Eight steps of the mass-spring-damper loop on a mismatched plant, with and without prepare()."""
    ocp = msd_problem()
    plant_model = ocp.model.with_params(m1=1.3, c1=0.05)
    runs = []
    for prepare in prepares:
        mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=_Recorder(pm.SQP(qp=qp)))
        plant = Plant(plant_model, ocp.interval, supply_rate=mpc.supply_rate)
        x = np.zeros(2)
        mpc.start(x)
        us = []
        for _ in range(8):
            step = mpc.step(x)
            us.append(step.inputs.copy())
            if prepare:
                mpc.prepare()
            supply = 0.0
            for u in step.inputs:
                x, _, _, dz = plant.advance(x, u)
                supply += dz
            mpc.update_z(supply=supply)
        runs.append((np.array(us), mpc.z, mpc.solver.results))
    return runs


def test_prepare_then_feedback_is_the_same_step():
    """prepare() linearises at the shifted plan before the measurement; the step that follows (the
    feedback phase) gives the inputs a step without preparation gives, to the bit (without
    iterations ahead at the predicted state)."""
    runs = _prepared_runs(pm.StageIPM(iterate_ahead=False))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]
    prepared = runs[1][2][1:]
    assert all(r.feedback_time < r.solve_time and r.preparation_time > 0 for r in prepared)

