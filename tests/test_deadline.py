"""Deadline-bounded real-time steps: a step that cannot finish in time applies the shifted plan,
is logged as 'deadline' and counted apart from failures; no deadline changes nothing."""

import dataclasses

import numpy as np
import pytest

import passivempc as pm
from passivempc._stage_ipm_lib import IPMSettings, QPStatus, StageIPMSolver
from passivempc.report import summarize

from conftest import msd_problem


def _random_qp(rng, N=30, nx=3, nu=1):
    ns = nx + nu
    H = np.concatenate([np.eye(ns).ravel()] * N + [np.eye(nx).ravel()])
    nv = N * ns + nx
    data = dict(H=H, g=rng.standard_normal(nv), A=np.tile((0.9 * np.eye(nx)).ravel(order="F"), N),
                B=np.tile(rng.standard_normal(nx * nu), N), c=np.zeros(N * nx), lb=np.full(nv, -1.0), ub=np.full(nv, 1.0),
                d0=np.zeros(nx), e=np.zeros(0))
    return data


def test_the_c_solver_stops_on_its_time_limit_and_a_generous_one_changes_nothing(tmp_path):
    rng = np.random.default_rng(0)
    data = _random_qp(rng)
    solver = StageIPMSolver(30, 3, 1, [], compile=pm.CompileOptions(cache_dir=tmp_path))
    free = solver.solve(**data, settings=IPMSettings(tol=1e-8, optimality_tol=1e-8))
    roomy = solver.solve(**data, settings=IPMSettings(tol=1e-8, optimality_tol=1e-8, time_limit=1e6))
    tight = solver.solve(**data, settings=IPMSettings(tol=1e-8, optimality_tol=1e-8, time_limit=1e-12))
    assert free.status == QPStatus.CONVERGED and free.iterations > 2
    assert roomy.status == QPStatus.CONVERGED and roomy.iterations == free.iterations
    np.testing.assert_array_equal(roomy.step, free.step)  # the clock is read, nothing else changes
    assert tight.status == QPStatus.TIME_LIMIT and tight.iterations == 0 and "time limit" in tight.message
    with pytest.raises(pm.InvalidArgumentError, match="time_limit=-1"):
        IPMSettings(time_limit=-1.0)


def test_steps_that_reach_the_deadline_apply_the_shifted_plan_and_are_counted_apart():
    ocp = msd_problem()
    # without iterations ahead (see the next test): every QP stops before its first iteration
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM(iterate_ahead=False)), deadline=1e-9)
    res = pm.simulate(mpc, ocp.model, [0.0, 0.0], 1.0)
    assert res.status[0] == "success"  # the first, cold solve has no deadline
    assert res.status[1:] == ["deadline"] * (res.steps - 1)
    assert res.fallback[1:].all() and not res.plan_exhausted.any()
    s = summarize(res, ocp)
    assert s["deadline_steps"] == res.steps - 1 and s["failed_solves"] == 0
    assert all("deadline: the QP of SQP iteration 1 stopped after 0 iterations" in e for e in res.events)
    # a deadline is no failure of the problem: it does not start the cold re-tries of recover_after=1
    # (a converging SQP would not fit the next deadline either)
    assert mpc.recover_after == 1 and not any("cold re-try" in e for e in res.events)
    # the applied inputs are the first plan's, shifted: the same as a run whose solves all fail
    first = mpc.plan
    np.testing.assert_array_equal(res.u_fine, first.trajectory.u[: res.u_fine.shape[0]])



def test_deadlines_that_use_up_the_plan_are_said_once():
    """A deadline no QP iteration fits: the steps apply the first plan, shifted, until it runs out;
    then the last resort, and one RuntimeWarning that names the deadline, the run of deadline steps
    and the fix (the events and the summary count every step)."""
    ocp = msd_problem()  # 40 intervals over 4 s: with d = 2 the first plan lasts 20 steps
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM(iterate_ahead=False)), deadline=1e-9)
    with pytest.warns(RuntimeWarning, match=r"deadline='1e-09': 20 steps in a row ended on the deadline") as caught:
        res = pm.simulate(mpc, ocp.model, [0.0, 0.0], 6.0)
    said = [str(w.message) for w in caught if "ended on the deadline" in str(w.message)]
    assert len(said) == 1
    message = said[0]
    assert "last resort" in message and "give a longer deadline" in message
    first = int(np.argmax(res.plan_exhausted))
    # the first plan's 20 periods: the cold first solve's, then 19 shifted ones; the 20th deadline step has none left
    assert first == 20 and res.plan_exhausted[first:].all()
    assert res.status[1:] == ["deadline"] * (res.steps - 1)
    assert summarize(res, ocp)["deadline_steps"] == res.steps - 1


def test_with_no_time_after_the_measurement_the_iterations_ahead_leave_a_plan():
    """StageIPM(iterate_ahead=True) with a deadline that leaves the feedback no iteration: the first
    real-time step stops before its first iteration (nothing was iterated ahead yet) and applies the
    shifted plan; from then on each preparation iterates ahead at the predicted state in the rest of
    the period, and the steps apply those plans (truncated, from the measured state) instead of the
    shifted plan."""
    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()), deadline=1e-9)
    res = pm.simulate(mpc, ocp.model, [0.0, 0.0], 1.0)
    assert res.status[:2] == ["success", "deadline"] and res.fallback[1]
    assert res.status[2:] == ["truncated"] * (res.steps - 2) and not res.fallback[2:].any()
    s = summarize(res, ocp)
    assert s["deadline_steps"] == 1 and s["truncated_steps"] == res.steps - 2 and s["failed_solves"] == 0


def test_a_deadline_needs_a_solver_that_stops_on_time():
    ocp = msd_problem()
    with pytest.raises(pm.InvalidArgumentError, match="deadline=0.01 needs a solver that stops on time"):
        pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.Ipopt(), deadline=0.01)
    with pytest.raises(pm.InvalidArgumentError, match="deadline=0.01 needs a solver that stops on time"):
        pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.Hpipm()), deadline=0.01)
    with pytest.raises(pm.InvalidArgumentError, match="deadline=-1"):
        pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()), deadline=-1)
    assert pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()), deadline="period").deadline == 0.2


def _after_cold_solve(rti_iterations: int):
    """A controller on the mass-spring-damper with `rti_iterations` QPs per real-time step, after its
    cold first solve (the next solve is a real-time one)."""
    mpc = pm.PassiveMPC(msd_problem(), sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM(), rti_iterations=rti_iterations))
    mpc.start(np.zeros(2))
    mpc.step(np.zeros(2))  # the cold first solve
    mpc.update_z(supply=0.0)
    return mpc


def test_a_second_qp_without_time_leaves_the_first_qps_plan(monkeypatch):
    """With two QPs per step, a deadline that leaves no time for the second returns the plan of the
    first (a valid real-time iteration, z <= beta held), not the shifted plan: equal to the one-QP
    step. The SQP's clock is replaced by one that advances 1 s per reading, so that the first QP
    fits (its C time limit is the seconds left, read on the real clock) and the second does not."""
    import passivempc.sqp as sqp_module

    x, z = np.array([0.2, 0.1]), 0.0
    results = {}
    for name, iterations in (("one", 1), ("two", 2)):
        mpc = _after_cold_solve(iterations)
        inst = mpc.problem.instance
        guess = mpc.warm_start
        clock = iter(np.arange(0.0, 1e4, 1.0))
        monkeypatch.setattr(sqp_module.time, "perf_counter", lambda: float(next(clock)))
        results[name] = inst.solve(mpc.problem.layout.parameters(x, z), guess, deadline=5.0)
        monkeypatch.undo()
    one, two = results["one"], results["two"]
    assert two.status is pm.SolveStatus.SUCCESS and "no time for QP 2" in two.message
    np.testing.assert_array_equal(two.w, one.w)
    # the stage costs returned are those of the plan returned (the first QP's)
    np.testing.assert_array_equal(two.stage_costs, one.stage_costs)
    own = mpc.problem.layout.decode(two.w).stage_costs
    assert np.max(np.abs(two.stage_costs - own)) <= 1e-12 * max(1.0, np.max(np.abs(own)))


def test_a_truncated_second_qp_whose_plan_breaks_z_leaves_the_first_qps_plan(monkeypatch):
    """With two QPs per step, a second QP stopped by the deadline at a feasible point (truncated) whose
    plan then violates z <= beta with the nonlinear z-dynamics gives way to the first QP's plan (a
    valid real-time iteration), not the shifted plan: the step equals the one-QP step, its plan and
    the stage costs returned with it. Made deterministic: the second QP reports the deadline's stop
    and the post-processing after it reports z~ above beta."""
    import dataclasses

    x, z = np.array([0.2, 0.1]), 0.0
    results = {}
    for name, iterations in (("one", 1), ("two", 2)):
        mpc = _after_cold_solve(iterations)
        inst = mpc.problem.instance
        calls = {"qp": 0, "post": 0}
        solve, post = inst.qp_solver.solve, inst.linearization.post

        def stopped(qp, warm=None, *, converge, time_limit=None, prepared=None):
            res = solve(qp, warm, converge=converge, time_limit=time_limit, prepared=prepared)
            calls["qp"] += 1
            if calls["qp"] == 2:  # the second QP: stopped by the deadline, residual within truncated_tol
                res = dataclasses.replace(res, ok=False, timed_out=True, residual=0.0)
            return res

        def breaking_z(w, dw, costates, p):
            w2, lz, stats, costs = post(w, dw, costates, p)
            calls["post"] += 1
            if calls["post"] == 2:
                stats = np.array(stats, dtype=float, copy=True)
                stats[2] = 0.5  # (max z~ - beta) / beta
                calls["second plan"] = w2.copy()
            return w2, lz, stats, costs

        monkeypatch.setattr(inst.qp_solver, "solve", stopped)
        monkeypatch.setattr(inst.linearization, "post", breaking_z)
        results[name] = inst.solve(mpc.problem.layout.parameters(x, z), mpc.warm_start, deadline=1e6)
        monkeypatch.undo()
        assert calls["qp"] == iterations
        second = calls.get("second plan")
    one, two = results["one"], results["two"]
    assert not np.array_equal(second, one.w)  # the second QP moved the plan: the check below can fail
    assert one.status is pm.SolveStatus.SUCCESS
    assert two.status is pm.SolveStatus.SUCCESS and "whose plan violates z <= beta" in two.message, two.message
    np.testing.assert_array_equal(two.w, one.w)
    np.testing.assert_array_equal(two.stage_costs, one.stage_costs)


def _capped(mpc, monkeypatch, cap):
    """Make every real-time QP of `mpc` stop after `cap` interior-point iterations as if its deadline
    had come (the C time limit reads the real clock; this is the same stop, made deterministic)."""
    import dataclasses

    inst = mpc.problem.instance.qp_solver
    for key in [k for k in inst._settings if not k[0]]:  # the real-time QPs' settings (warm or cold, centred or not)
        inst._settings[key] = inst._settings[key].replace(max_iter=cap)
    solve = inst.solve

    def stopped(qp, warm=None, *, converge, time_limit=None, prepared=None):
        res = solve(qp, warm, converge=converge, time_limit=time_limit, prepared=prepared)
        if not converge and not res.ok and res.iterations == cap:
            res = dataclasses.replace(res, timed_out=True)
        return res

    monkeypatch.setattr(inst, "solve", stopped)


def _kicked_step(monkeypatch, *, cap=2, **sqp):
    """A controller after its cold first solve, whose next state is off the plan (a kick in velocity),
    stepped once with QPs that stop after `cap` iterations; returns (mpc, step, shifted plan)."""
    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM(), **sqp), deadline=1e3)
    mpc.start(np.zeros(2))
    mpc.step(np.zeros(2))
    mpc.update_z(supply=0.0)
    shifted = mpc.warm_start.copy()
    _capped(mpc, monkeypatch, cap)
    x = np.array(mpc.plan.trajectory.x[mpc.steps_per_sample]) + np.array([0.0, 2.0])
    return mpc, mpc.step(x), shifted, x


def test_a_qp_stopped_at_a_feasible_point_has_its_plan_applied(monkeypatch):
    """Suboptimal MPC: a real-time QP stopped by the deadline after some interior-point iterations is
    inside its bounds and satisfies its equalities to the residual it reports (a fraction of the shifted
    plan's); its plan (z <= beta checked on the nonlinear z) is applied instead of the shifted plan."""
    mpc, step, shifted, x = _kicked_step(monkeypatch, truncated_tol=None, truncated_ratio=1.0)
    sol = step.solution
    assert sol.status is pm.SolveStatus.TRUNCATED and sol.ok and not step.fallback
    assert "stopped after 2 iterations at a feasible point" in sol.message
    ocp, traj = mpc.ocp, sol.trajectory
    assert np.all(ocp.input_bounds.violation(traj.u) <= 1e-9)
    assert np.max(traj.z) <= ocp.passivity.beta * (1 + 1e-6)
    np.testing.assert_allclose(traj.x[0], x, atol=1e-12)  # the plan starts at the measured state
    # the applied input is the new plan's (it reacts to the kick), not the shifted plan's
    _, U_shifted = mpc.problem.layout.split(shifted)
    assert np.max(np.abs(step.inputs[0] - U_shifted[0])) > 1e-3


def test_without_the_feasibility_tests_a_stopped_qp_leaves_the_shifted_plan(monkeypatch):
    _, step, _, _ = _kicked_step(monkeypatch, truncated_tol=None, truncated_ratio=None)
    assert step.solution.status is pm.SolveStatus.DEADLINE and step.fallback
    _, step, _, _ = _kicked_step(monkeypatch, truncated_tol=0.0, truncated_ratio=0.0)
    assert step.solution.status is pm.SolveStatus.DEADLINE and step.fallback


def test_a_qp_stopped_short_of_a_plan_leaves_its_multipliers_to_the_next_step(monkeypatch):
    """After a step on the deadline the shifted plan is applied, but the SQP's memory is the stopped
    QP's: its linearisation point and the multipliers where it stopped, so that the next QP goes on
    from there rather than from those of the last applied plan's QP (a period older with every such
    step; kept, the arm's loop at N = 2100 lost 140-161 steps in a row in slow stretches)."""
    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM(), truncated_tol=None, truncated_ratio=None),
                        deadline=1e3)
    mpc.start(np.zeros(2))
    mpc.step(np.zeros(2))
    mpc.update_z(supply=0.0)
    sqp, lay, d = mpc.problem.instance, mpc.problem.layout, mpc.steps_per_sample
    before = sqp.memory
    _capped(mpc, monkeypatch, 2)
    qp_solver = sqp.qp_solver
    capped, results = qp_solver.solve, []
    monkeypatch.setattr(qp_solver, "solve", lambda *a, **kw: results.append(capped(*a, **kw)) or results[-1])
    shifted = mpc.warm_start.copy()
    x = np.array(mpc.plan.trajectory.x[d]) + np.array([0.0, 2.0])
    step = mpc.step(x)
    assert step.solution.status is pm.SolveStatus.DEADLINE and step.fallback
    stopped, mem = results[-1], sqp.memory
    assert stopped.timed_out and stopped.iterations == 2
    np.testing.assert_array_equal(mem.lower, stopped.lower)
    np.testing.assert_array_equal(mem.upper, stopped.upper)
    np.testing.assert_array_equal(mem.w, sqp.project(shifted))  # the QP's linearisation point
    assert lay.nearest_shift(mem.w, mpc.warm_start) == d  # the next warm start: that point shifted by a period
    # not the old memory's multipliers shifted (which the next QP would otherwise start from)
    assert np.max(np.abs(mem.lower - lay.shift_variables(before.lower, d, repeat_tail=True))) > 1e-6
    # the next QP starts from them, shifted like the plan
    warm = sqp._warm_start(mem, d)
    np.testing.assert_array_equal(warm.lower, lay.shift_variables(stopped.lower, d, repeat_tail=True))


def test_the_residual_of_a_stopped_qp_shrinks_with_its_iterations(monkeypatch):
    """An interior point's linear residuals shrink by (1 - primal step) per iteration: a QP stopped
    later is nearer feasible; the first iterations take it from the shifted plan's residual."""
    residuals = []
    for cap in (1, 2, 3):  # the kicked QP converges in 4 iterations
        mpc, step, _, _ = _kicked_step(monkeypatch, cap=cap, truncated_tol=None, truncated_ratio=1.0)
        msg = step.solution.message
        assert step.solution.status is pm.SolveStatus.TRUNCATED, msg
        residuals.append(float(msg.split("(residual ")[1].split(",")[0]))
        monkeypatch.undo()
    assert all(b <= a for a, b in zip(residuals, residuals[1:])) and residuals[-1] < residuals[0]


def test_truncated_steps_are_counted_apart_and_are_no_failures(monkeypatch):
    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM(), truncated_ratio=1.0), deadline=1e3)
    plant = ocp.model.with_params(m1=3.0)  # mismatched: the first real-time QPs need several iterations
    mpc.start(np.zeros(2))
    _capped(mpc, monkeypatch, 1)
    res = pm.simulate(mpc, plant, [0.0, 0.0], 2.0)
    s = summarize(res, ocp)
    assert s["truncated_steps"] == res.status.count("truncated") > 0
    assert s["failed_solves"] == sum(st not in ("success", "deadline", "truncated") for st in res.status)
    assert not res.fallback[[st == "truncated" for st in res.status]].any()


def test_the_truncation_tests_check_their_arguments():
    for name in ("truncated_tol", "truncated_ratio"):
        with pytest.raises(pm.InvalidArgumentError, match=f"{name}=-1"):
            pm.SQP(**{name: -1})
        with pytest.raises(pm.InvalidArgumentError, match=f"{name}='x'"):
            pm.SQP(**{name: "x"})
    assert pm.SQP(truncated_tol=None, truncated_ratio=None).truncated_tol is None


def test_a_second_qp_stopped_by_the_deadline_leaves_the_first_qps_plan(monkeypatch):
    """With two QPs per step, a second QP that the deadline stops (and whose iterate is not taken)
    leaves the plan of the first, not the shifted plan: equal to the one-QP step, with the first
    QP's multipliers kept for the next warm start."""
    import dataclasses

    steps = {}
    for name, iterations in (("one", 1), ("two", 2)):
        ocp = msd_problem()
        solver = pm.SQP(qp=pm.StageIPM(), rti_iterations=iterations, truncated_tol=None, truncated_ratio=None)
        mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=solver, deadline=1e3)
        mpc.start(np.zeros(2))
        mpc.step(np.zeros(2))
        mpc.update_z(supply=0.0)
        inst = mpc.problem.instance.qp_solver
        solve, calls = inst.solve, []

        def second_stopped(qp, warm=None, *, converge, time_limit=None, prepared=None, solve=solve, calls=calls):
            res = solve(qp, warm, converge=converge, time_limit=time_limit, prepared=prepared)
            calls.append(res)
            return dataclasses.replace(res, ok=False, timed_out=True) if len(calls) == 2 else res

        monkeypatch.setattr(inst, "solve", second_stopped)
        x = np.array(mpc.plan.trajectory.x[mpc.steps_per_sample]) + np.array([0.0, 2.0])
        steps[name] = (mpc.step(x), calls, mpc.problem.instance.memory)
        monkeypatch.undo()
    (one, _, mem_one), (two, calls, mem_two) = steps["one"], steps["two"]
    assert len(calls) == 2
    assert two.solution.status is pm.SolveStatus.SUCCESS and "the deadline stopped QP 2" in two.solution.message
    assert not two.fallback
    np.testing.assert_array_equal(two.inputs, one.inputs)
    np.testing.assert_array_equal(mem_two.lower, mem_one.lower)


def test_one_slow_post_processing_does_not_take_the_time_of_later_qps():
    """The deadline reserves the post-processing's time (the median of the last ones, at most half the
    time left): a QP after a post-processing that a pause of the machine made slow still gets time."""
    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()), deadline=2.0)
    mpc.start(np.zeros(2))
    mpc.step(np.zeros(2))
    mpc.update_z(supply=0.0)
    inst = mpc.problem.instance
    inst._post_times.clear()
    inst._post_times.append(1e3)  # one post-processing of 1000 s: more than the deadline
    x = np.array(mpc.plan.trajectory.x[mpc.steps_per_sample]) + np.array([0.0, 2.0])
    step = mpc.step(x)
    assert step.solution.status is pm.SolveStatus.SUCCESS and not step.fallback, step.solution.message
    assert len(inst._post_times) == 2 and inst._post_times.median() < 1e3


def test_a_loop_runs_with_the_objects_before_it_frozen_and_gives_them_back():
    """simulate keeps the objects made before the loop (controller, compiled code, first plan) out of
    the garbage collector's scans while it runs, with or without a deadline, and gives them back at
    the end, also when the run stops early."""
    import gc

    ocp = msd_problem()
    for deadline in (1e3, None):
        mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()), deadline=deadline)
        seen = []
        pm.simulate(mpc, ocp.model, [0.0, 0.0], 0.6, progress=lambda k, K, t, step: seen.append(gc.get_freeze_count()))
        assert seen[0] == 0 and all(n > 0 for n in seen[1:]), seen
        assert gc.get_freeze_count() == 0

    def stop_at_the_second(k, K, t, step):
        if k == 1:
            raise KeyboardInterrupt

    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()))
    with pytest.raises(KeyboardInterrupt) as info:
        pm.simulate(mpc, ocp.model, [0.0, 0.0], 0.6, progress=stop_at_the_second)
    assert len(info.value.partial_result.t) == 2 and gc.get_freeze_count() == 0


def _record_solver_budgets(mpc) -> list[float]:
    """Wrap the controller's solves: the list gets the seconds each solve was given (its deadline
    less the time of the call)."""
    import time

    seen, iterate = [], mpc.problem.iterate

    def recording(*args, deadline=None, **kw):
        seen.append(deadline - time.perf_counter())
        return iterate(*args, deadline=deadline, **kw)

    mpc.problem.iterate = recording
    return seen


def test_a_cycle_deadline_leaves_the_feedback_the_period_minus_the_preparation():
    """deadline="cycle": the step's solve gets the period minus the time of its own preparation (the
    prepare() call since the last step; without one, the median of the last preparations' times) and
    minus CYCLE_MARGIN of the period, so that both fit in one period, at least a quarter of the period;
    before any preparation the whole period."""
    from passivempc.controller import CYCLE_MARGIN

    assert CYCLE_MARGIN == 0.03  # the value the documents state (docs/features.md, PassiveMPC's docstring)
    kept = 0.2 * (1.0 - CYCLE_MARGIN)
    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()), deadline="cycle")
    assert mpc.deadline == 0.2 and mpc.feedback_budget() == 0.2
    mpc.start(np.zeros(2))
    mpc.step(np.zeros(2))
    mpc.update_z(supply=0.0)
    mpc.prepare()
    assert len(mpc._prepare_times) == 1 and kept - mpc._prepare_times[0] == mpc.feedback_budget()
    mpc._prepare_times.extend([0.15, 0.15])  # the recent median is 0.15, but this step's own preparation counts
    assert mpc.feedback_budget() == kept - mpc._prepared_for
    mpc._prepared_for = 0.12  # a long preparation of this step: the solver gets the rest of the period
    seen = _record_solver_budgets(mpc)
    mpc.step(np.array(mpc.plan.trajectory.x[mpc.steps_per_sample]))
    assert 0.0 < seen[-1] <= kept - 0.12 + 1e-12
    # no preparation since that step: the median of the last ones (0.15, 0.15 and the first)
    assert mpc._prepared_for == 0.0 and mpc.feedback_budget() == pytest.approx(0.05)
    mpc._prepare_times.extend([0.5] * 5)  # preparations longer than the period: a quarter of it is left
    assert mpc.feedback_budget() == pytest.approx(0.05)
    mpc.prepare()
    mpc._prepared_for = 0.3
    assert mpc.feedback_budget() == pytest.approx(0.05)
    with pytest.raises(pm.InvalidArgumentError, match="'cycle'"):
        pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()), deadline="fast")



@pytest.mark.parametrize("deadline, spent, share", [
    ("period", None, 0.0), ("cycle", None, 0.1), (0.05, None, 0.15), (None, None, None),
    # "cycle" after a step call that took 0.15 s or 0.25 s of the 0.2 s period: what it left, less
    # CYCLE_MARGIN of the period (0.044 s), or nothing; a fixed deadline's share does not follow it
    ("cycle", 0.15, 0.97 * 0.2 - 0.15), ("cycle", 0.25, 0.0), (0.05, 0.15, 0.15)])
def test_the_preparation_iterates_ahead_in_what_the_steps_budget_leaves_of_the_period(deadline, spent, share):
    """StageIPM(iterate_ahead=True): the preparation's iterations at the predicted state end by its start
    plus the period less a fixed deadline (none with "period"; with "cycle" half the period, whose
    next step gets the rest, and at most what the step call before it left of its period, so that
    the two end within that period); without a deadline they have no time limit (results
    independent of the machine). The QP solver gets that limit."""
    import dataclasses
    import time

    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()), deadline=deadline)
    mpc.start(np.zeros(2))
    mpc.step(np.zeros(2))
    mpc.update_z(supply=0.0)
    assert mpc._last.latency < 0.09  # the mass-spring-damper's step: milliseconds
    if spent is not None:  # as if the step call had taken `spent` seconds
        mpc._last = dataclasses.replace(mpc._last, latency=spent)
    qp = mpc.problem.instance.qp_solver
    limits, prepare = [], qp.prepare

    def recording(*args, time_limit=None, **kw):
        limits.append((time.perf_counter(), time_limit))
        return prepare(*args, time_limit=time_limit, **kw)

    qp.prepare = recording
    t0 = time.perf_counter()
    mpc.prepare()
    (t_qp, limit), = limits
    if share is None:
        assert limit is None
    else:  # the limit is counted from the controller's prepare() call, the QP's share from its own call
        assert share - (t_qp - t0) - 1e-9 <= limit <= share


def _cycle_controller():
    mpc = pm.PassiveMPC(msd_problem(), sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()), deadline="cycle")
    mpc.start(np.zeros(2))
    mpc.step(np.zeros(2))
    mpc.update_z(supply=0.0)
    return mpc


def test_a_cycle_preparation_ends_by_the_period_but_is_not_cut_twice_running():
    """deadline="cycle": prepare() asks the solver to end by the period less CYCLE_MARGIN less the
    step call before it; not after a preparation that was cut (that one's step is then asked for
    nothing), and not after a step call that used up the period. The step after a cut preparation
    counts the recent whole preparations' time for the next one."""
    import time

    from passivempc.controller import CYCLE_MARGIN

    mpc = _cycle_controller()
    inst = mpc.problem.instance
    calls, prepare, cut = [], inst.prepare, [False]

    def recording(w0, **kw):
        calls.append((time.perf_counter(), kw.get("end")))
        whole = prepare(w0, **kw)
        return False if cut[0] else whole

    inst.prepare = recording
    latency = mpc._last.latency
    t0 = time.perf_counter()
    mpc.prepare()
    t_call, end = calls[-1]
    assert end is not None and t0 <= end - ((1.0 - CYCLE_MARGIN) * 0.2 - latency) <= t_call
    assert mpc._prepared_whole and len(mpc._prepare_times) == 1
    cut[0] = True  # as if the next one were cut at its end
    mpc.prepare()
    assert calls[-1][1] is not None and not mpc._prepared_whole
    assert len(mpc._prepare_times) == 1  # a cut preparation's time is no estimate of a whole one's
    kept = (1.0 - CYCLE_MARGIN) * 0.2
    mpc._prepare_times.extend([0.05, 0.05])
    mpc._prepared_for = 0.01  # the cut one: the budget counts the recent whole ones (median 0.05)
    assert mpc.feedback_budget() == pytest.approx(kept - 0.05)
    mpc._prepared_for = 0.08  # longer than they: its own time
    assert mpc.feedback_budget() == pytest.approx(kept - 0.08)
    mpc.prepare()  # after a cut: not cut again
    assert calls[-1][1] is None
    cut[0] = False
    mpc.prepare()
    assert calls[-1][1] is None and mpc._prepared_whole  # the call before it was cut
    mpc.prepare()
    assert calls[-1][1] is not None
    mpc._last = dataclasses.replace(mpc._last, latency=0.25)  # a step call longer than the period
    mpc.prepare()
    assert calls[-1][1] is None


def test_a_preparation_cut_at_the_period_end_gives_the_same_step():
    """A preparation whose end has passed before the QP's factorisation leaves it to the step after
    it, which does it after the measurement: the same inputs and plan, to the bit, as after a whole
    preparation (two controllers in lockstep)."""
    import time

    whole, cut = _cycle_controller(), _cycle_controller()
    prepare, seen = cut.problem.instance.prepare, []

    def past_end(w0, **kw):
        seen.append(prepare(w0, **dict(kw, end=time.perf_counter() - 1.0)))
        return seen[-1]

    cut.problem.instance.prepare = past_end
    for k in range(3):
        x = np.array(whole.plan.trajectory.x[whole.steps_per_sample])
        whole.prepare()
        cut.prepare()
        assert seen[-1] is False
        a, b = whole.step(x), cut.step(x)
        whole.update_z(supply=0.0)
        cut.update_z(supply=0.0)
        assert not a.fallback and not b.fallback and a.solution.status == b.solution.status
        np.testing.assert_array_equal(a.inputs, b.inputs)
        np.testing.assert_array_equal(whole.plan.trajectory.x, cut.plan.trajectory.x)


def test_a_stopped_qp_that_started_feasible_is_reported_without_a_ratio(monkeypatch):
    """A stopped QP whose start already satisfied its equalities (initial residual 0) passes the
    absolute test; its message has no ratio to the start's residual (there is none to divide by)."""
    import dataclasses

    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()), deadline=1e3)
    mpc.start(np.zeros(2))
    mpc.step(np.zeros(2))
    mpc.update_z(supply=0.0)
    inst = mpc.problem.instance.qp_solver
    solve = inst.solve

    def stopped_at_zero_residual(qp, warm=None, *, converge, time_limit=None, prepared=None):
        res = solve(qp, warm, converge=converge, time_limit=time_limit, prepared=prepared)
        return dataclasses.replace(res, ok=False, timed_out=True, residual=0.0, initial_residual=0.0)

    monkeypatch.setattr(inst, "solve", stopped_at_zero_residual)
    step = mpc.step(np.array(mpc.plan.trajectory.x[mpc.steps_per_sample]))
    assert step.solution.status is pm.SolveStatus.TRUNCATED and "(residual 0)" in step.solution.message


def test_the_controllers_own_work_after_a_solve_is_reserved_from_the_solvers_deadline():
    """The controller decodes and shifts the plan after the solve, before the inputs return: the
    deadline it passes to the solver is the step's less the median of its last such times (at most
    half the budget), so that the step itself, not only the solve, ends by the deadline."""
    import time

    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()), deadline="period")
    mpc.start(np.zeros(2))
    mpc.step(np.zeros(2))
    assert len(mpc._after_times) == 1 and 0.0 < mpc._after_times[0] < mpc._last.latency
    seen = _record_solver_budgets(mpc)
    mpc._after_times.clear()
    mpc._after_times.extend([0.05] * 3)
    mpc.update_z(supply=0.0)
    mpc.step(np.array(mpc.plan.trajectory.x[mpc.steps_per_sample]))
    assert 0.0 < seen[-1] <= 0.15
    mpc._after_times.extend([0.5] * 10)  # longer than the period: half of the budget is left to the solver
    mpc.update_z(supply=0.0)
    mpc.step(np.array(mpc.plan.trajectory.x[mpc.steps_per_sample]))
    assert 0.09 < seen[-1] <= 0.1


def test_a_run_of_one_step_has_no_period_to_time():
    """The period's computation (a step and the prepare() after it) is counted from the period after
    the cold one to the last: a run of two steps has one such period, a run of one step none, and
    summary.json says so with nulls rather than a count of zero."""
    from passivempc.models import mass_spring_damper
    from passivempc.report import cycle_times

    mpc = pm.PassiveMPC(msd_problem(), sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()))
    res = pm.simulate(mpc, mass_spring_damper(1), np.zeros(2), 0.4)
    assert res.steps == 2 and list(cycle_times(res)) == [res.latency[1] + res.preparation_after[1]]
    assert summarize(res, msd_problem())["cycles_over_period"] == 0
    res = pm.simulate(mpc, mass_spring_damper(1), np.zeros(2), 0.2)
    assert res.steps == 1 and cycle_times(res).size == 0
    s = summarize(res, msd_problem())
    assert s["cycle_time_s"] is None and s["cycles_over_period"] is None


def test_held_off_periods_count_the_periods_over_the_period_that_lost_the_core():
    """The bench's held-off count: a period over δ counts where its feedback and the preparation
    after it lost more than 1 ms of wall time against their thread's CPU time, and only then; runs
    whose periods do not hold one solve and one preparation each give None."""
    from types import SimpleNamespace

    from passivempc.bench import SolveRecord, held_off_periods
    from passivempc.simulate import ClosedLoopResult

    ms = 1e-3
    # four steps: the cold one, then periods of 11, 11 and 9 ms; the second long one was held off
    latency = np.array([50, 6, 6, 5]) * ms
    after = np.array([4, 5, 5, 4]) * ms
    fields = {f.name: None for f in dataclasses.fields(ClosedLoopResult)
              if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}
    res = ClosedLoopResult(**{**fields, "t": np.arange(4) * 0.01}, latency=latency, preparation_after=after,
                           preparation_time=np.append(0.0, after[:-1]))
    records = [SolveRecord(status=pm.SolveStatus.SUCCESS, iterations=1, solve_time=p + f, preparation_time=p)
               for p, f in zip(np.append(0.0, after[:-1]), latency - 0.1 * ms)]
    # per solve (preparation CPU, feedback CPU), per prepare (wall, CPU): the third period's preparation lost 1.5 ms
    cpu = [(0.0, f) for f in latency - 0.1 * ms]
    prepared = [(a, a, False) for a in after]  # (wall, CPU, whether it left work to the solve)
    prepared[2] = (after[2], after[2] - 1.5 * ms, False)
    instance = SimpleNamespace(results=records, cpu=cpu, prepared=prepared)
    assert list(res.latency[1:] + res.preparation_after[1:] > 0.01) == [True, True, False]
    assert held_off_periods(res, instance, 0.01) == 1
    assert held_off_periods(res, instance, 0.012) == 0
    assert held_off_periods(res, SimpleNamespace(results=records, cpu=cpu, prepared=prepared[:-1]), 0.01) is None


def test_every_step_records_its_latency_and_the_preparation_before_it(tmp_path):
    """ControlStep.latency (the step call, measurement to inputs) and .preparation (the prepare() call
    before it) reach the closed-loop result, results.csv and summary.json; the solver's own solve time
    (preparation included) lies inside the two together."""
    import csv

    from passivempc.models import mass_spring_damper
    from passivempc.report import write_csv

    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()))
    res = pm.simulate(mpc, mass_spring_damper(1), np.zeros(2), 2.0)
    assert res.latency.shape == res.preparation_time.shape == (res.steps,)
    assert np.all(res.latency > 0) and res.preparation_time[0] == 0.0 and np.all(res.preparation_time[1:] > 0)
    assert np.all(res.latency + res.preparation_time >= res.solve_time)
    s = summarize(res, ocp)
    assert s["latency_s"]["max"] == pytest.approx(float(np.max(res.latency[1:])))
    # the cycle (prepare() and step()) per period, and the periods it overran (here none: the
    # mass-spring-damper's solves take milliseconds of the 0.2 s period)
    # the prepare() after a step is the one the next step records as its preparation
    assert res.preparation_after.shape == (res.steps,) and list(res.preparation_after[:-1]) == list(res.preparation_time[1:])
    assert res.preparation_after[-1] > 0
    cycle = res.latency[1:] + res.preparation_after[1:]  # a period's step and the preparation after it
    assert s["cycle_time_s"]["max"] == pytest.approx(float(np.max(cycle)))
    assert s["cycle_time_s"]["median"] == pytest.approx(float(np.median(cycle)))
    assert s["cycle_time_s"]["max"] >= s["latency_s"]["max"]
    assert s["cycles_over_period"] == 0
    slow = dataclasses.replace(res, settings=dict(res.settings, sampling_period=float(np.median(cycle))))
    assert summarize(slow, ocp)["cycles_over_period"] == int(np.sum(cycle > np.median(cycle))) > 0
    path = write_csv(res, tmp_path / "results.csv")
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["latency_s"]) for r in rows] == pytest.approx(list(res.latency), abs=1e-6)
    assert [float(r["preparation_s"]) for r in rows] == pytest.approx(list(res.preparation_time), abs=1e-6)
    assert [float(r["preparation_after_s"]) for r in rows] == pytest.approx(list(res.preparation_after), abs=1e-6)


def test_the_c_solver_reports_when_its_last_iteration_ended(tmp_path):
    """info.last_iteration_end: 0 without an iteration, else inside the call (what follows it, the
    convergence check, is what a time limit must keep back)."""
    import time

    data = _random_qp(np.random.default_rng(1))
    solver = StageIPMSolver(30, 3, 1, [], compile=pm.CompileOptions(cache_dir=tmp_path))
    t0 = time.perf_counter()
    res = solver.solve(**data, settings=IPMSettings(tol=1e-8, optimality_tol=1e-8))
    call = time.perf_counter() - t0
    assert res.status == QPStatus.CONVERGED and res.iterations > 2
    assert 0.0 < res.last_iteration_end < call
    none = solver.solve(**data, settings=IPMSettings(tol=1e-8, optimality_tol=1e-8, time_limit=1e-12))
    assert none.iterations == 0 and none.last_iteration_end == 0.0


def _limits(seconds: float) -> np.ndarray:
    """Time limits from a thousandth of `seconds` to twice it, geometric (some inside each iteration)."""
    return seconds * np.geomspace(1e-3, 2.0, 60)


def _same_iterate(a, b):
    """The same iterate and multipliers (to the bit) and costates (to rounding: a step's costates are
    applied in the next factorisation sweep or at the end, two inlined copies of one formula that
    the compiler may contract differently, an ulp apart)."""
    for name in ("step", "multipliers"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for name in ("costates", "terminal"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-13, atol=1e-15, err_msg=name)


def test_a_qp_stopped_by_a_real_time_limit_returns_the_iterate_of_its_completed_iterations(tmp_path):
    """On the real clock, over limits from below one iteration to above the solve: every result
    is the solve stopped by max_iter after as many iterations (the iterate and multipliers to the
    bit, costates to rounding), whether the limit stopped it before an iteration or in one
    (`abandoned_at`, after the limit); the first iteration is never given up."""
    import time

    data = _random_qp(np.random.default_rng(2), N=2000)
    solver = StageIPMSolver(2000, 3, 1, [], compile=pm.CompileOptions(cache_dir=tmp_path))
    settings = IPMSettings(tol=1e-8, optimality_tol=1e-8)
    t0 = time.perf_counter()
    free = solver.solve(**data, settings=settings)
    seconds = time.perf_counter() - t0
    assert free.status == QPStatus.CONVERGED and free.iterations > 3 and free.abandoned_at == 0.0
    before_any = solver.solve(**data, settings=settings.replace(time_limit=1e-12))
    assert before_any.iterations == 0 and before_any.abandoned_at == 0.0
    for limit in _limits(seconds):
        res = solver.solve(**data, settings=settings.replace(time_limit=float(limit)))
        if res.status == QPStatus.CONVERGED:
            _same_iterate(res, free)
            assert res.abandoned_at == 0.0
            continue
        assert res.status == QPStatus.TIME_LIMIT
        ref = (before_any if res.iterations == 0 else
               solver.solve(**data, settings=settings.replace(max_iter=res.iterations)))
        _same_iterate(res, ref)
        assert res.abandoned_at == 0.0 or (res.abandoned_at > limit and res.iterations >= 1)


#: the solver built with a clock that counts its readings, exp(n / 8) - 1 at the n-th (see _stage_ipm.c)
TEST_CLOCK = 8


def _test_clock_solver(N, tmp_path):
    from passivempc._stage_ipm_lib import DEFAULT_FLAGS

    return StageIPMSolver(N, 3, 1, [], flags=(*DEFAULT_FLAGS, f"-DPMPC_TEST_CLOCK={TEST_CLOCK}"),
                          compile=pm.CompileOptions(cache_dir=tmp_path))


@pytest.mark.parametrize("soft", [False, True], ids=["hard", "soft"])
def test_every_point_where_an_iteration_can_be_given_up_leaves_the_iterate_before_it(tmp_path, soft):
    """With the counting clock every reading is a point where a limit can fall: a limit at each of
    them in turn gives up every iteration but the first at every clock check of its four sweeps (the
    factorisation sweep's with the last step's costates half applied), and each result is the solve
    stopped by max_iter after as many iterations; with soft bounds too (their eliminated slacks are
    part of the iterate)."""
    N = 640  # ten clock checks per sweep
    data = _random_qp(np.random.default_rng(4), N=N)
    if soft:  # the bounds of every other variable soft
        nv = data["g"].size
        data.update(soft_linear=np.where(np.arange(nv) % 2 == 0, 0.5, 0.0), soft_quadratic=np.full(nv, 0.1))
    solver = _test_clock_solver(N, tmp_path)
    settings = IPMSettings(tol=1e-8, optimality_tol=1e-8)
    refs = {0: solver.solve(**data, settings=settings.replace(time_limit=1e-300))}
    assert refs[0].status == QPStatus.TIME_LIMIT and refs[0].iterations == 0
    given_up = set()
    for n in range(1, 5000):
        limit = float(np.expm1(n / TEST_CLOCK))
        res = solver.solve(**data, settings=settings.replace(time_limit=limit))
        if res.status == QPStatus.CONVERGED:
            break
        assert res.status == QPStatus.TIME_LIMIT
        k = res.iterations
        if k not in refs:
            refs[k] = solver.solve(**data, settings=settings.replace(max_iter=k))
        _same_iterate(res, refs[k])
        if res.abandoned_at > 0.0:
            assert res.abandoned_at > limit
            given_up.add(k)
    else:
        raise AssertionError("no limit let the QP converge")
    # every iteration but the first (which takes d0 in) and the last (too short a window: it ends
    # within the clock readings after its last check)
    assert res.iterations > 4 and given_up == set(range(1, res.iterations - 1)) | (given_up & {res.iterations - 1})


def test_an_iteration_ahead_past_the_preparation_s_limit_is_given_up(tmp_path):
    """The same for a preparation's iterations ahead, the first too: one given up leaves the
    preparation of as many iterations ahead as it completed, and the feedback finishes both alike."""
    N = 640
    data = _random_qp(np.random.default_rng(3), N=N)
    d0 = data.pop("d0")
    solver = _test_clock_solver(N, tmp_path)
    settings = IPMSettings(tol=1e-8, optimality_tol=1e-8)
    given_up = set()
    for n in range(1, 5000):
        p = solver.prepare(**data, settings=settings, ahead_iterations=50, time_limit=float(np.expm1(n / TEST_CLOCK)))
        ahead, abandoned, converged = p.ahead, p.abandoned_at, p.ahead_converged
        res = solver.solve(**data, d0=d0, settings=settings, prepared=p)
        q = solver.prepare(**data, settings=settings, ahead_iterations=ahead)
        assert q.ahead == ahead and q.abandoned_at == 0.0
        _same_iterate(res, solver.solve(**data, d0=d0, settings=settings, prepared=q))
        if abandoned > 0.0:
            given_up.add(ahead)
        if converged:
            break
    assert ahead > 4 and given_up >= set(range(0, ahead - 1))  # the first iteration ahead too


def test_a_preparation_prices_an_iteration_ahead_at_the_last_feedbacks_iterations(tmp_path):
    """A preparation begins an iteration ahead only if, at the mean time of the last time-limited
    call's iterations, it and the factorisation after it end within its limit; that call may be
    the last feedback. With the counting clock: every limit at which a solver with no such
    measurement begins an iteration ahead and gives it up begins none after a feedback whose
    iterations were measured (the estimate was the last preparation's iterations ahead alone)."""
    N = 640
    data = _random_qp(np.random.default_rng(3), N=N)
    d0 = data.pop("d0")
    settings = IPMSettings(tol=1e-8, optimality_tol=1e-8)
    measured = _test_clock_solver(N, tmp_path)
    given_up = 0
    for n in range(1, 400):
        limit = float(np.expm1(n / TEST_CLOCK))
        fresh = _test_clock_solver(N, tmp_path)  # a new work array: no iteration measured yet
        p = fresh.prepare(**data, settings=settings, ahead_iterations=5, time_limit=limit)
        if not (p.ahead == 0 and p.abandoned_at > 0.0):
            continue
        given_up += 1
        # a preparation without iterations ahead (its factorisation timed), then a time-limited feedback
        q = measured.prepare(**data, settings=settings)
        res = measured.solve(**data, d0=d0, settings=settings, prepared=q, time_limit=1e300)
        assert res.ok and res.iterations >= 2
        r = measured.prepare(**data, settings=settings, ahead_iterations=5, time_limit=limit)
        assert r.ahead == 0 and r.abandoned_at == 0.0, n
        measured.solve(**data, d0=d0, settings=settings, prepared=r)
    assert given_up >= 3

def test_a_centred_first_step_alone_is_not_the_estimate_of_an_iteration(tmp_path):
    """The estimate a preparation prices an iteration ahead at is of Mehrotra's iterations: a
    time-limited feedback whose one iteration was a centred step (two sweeps of the four) leaves it
    as it was. With the counting clock: at every limit, a work array given such a feedback after a
    measured Mehrotra one begins and gives up the same iterations ahead as one given the Mehrotra
    feedback alone, and there are limits at which an estimate from the centred step would differ."""
    N = 640
    data = _random_qp(np.random.default_rng(3), N=N)
    d0 = data.pop("d0")
    settings = IPMSettings(tol=1e-8, optimality_tol=1e-8)
    centred = settings.replace(centred_first=True, max_iter=1)

    def measured(extra):
        solver = _test_clock_solver(N, tmp_path)  # a new work array
        q = solver.prepare(**data, settings=settings)
        assert solver.solve(**data, d0=d0, settings=settings, prepared=q, time_limit=1e300).iterations >= 2
        if extra is not None:
            q = solver.prepare(**data, settings=extra)
            assert solver.solve(**data, d0=d0, settings=extra, prepared=q, time_limit=1e300).iterations == 1
        return solver

    differ = 0
    for n in range(1, 300):
        limit = float(np.expm1(n / TEST_CLOCK))
        decided = []
        for extra in (None, centred, settings.replace(max_iter=1)):
            p = measured(extra).prepare(**data, settings=settings, ahead_iterations=5, time_limit=limit)
            decided.append((p.ahead, p.abandoned_at))
        assert decided[1] == decided[0], n
        differ += decided[2] != decided[0]  # an estimate from one Mehrotra iteration alone moves them
    assert differ >= 1


def test_a_time_limited_qp_keeps_back_the_measured_time_after_its_last_iteration(monkeypatch):
    """StageIPM measures per call the time from the end of its last iteration to its return; a time
    limit passes the C solver the limit less the median of the last 15 (at most half the limit)."""
    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()), deadline="period")
    mpc.step(np.zeros(2))
    qp = mpc.problem.instance.qp_solver
    assert len(qp._tails) >= 1 and min(qp._tails) > 0.0 and qp.time_reserve == qp._tails.median()
    given, passed = [], []
    outer, inner = qp.solve, qp._solver.solve

    def outer_recording(*a, time_limit=None, **k):
        given.append(time_limit)
        return outer(*a, time_limit=time_limit, **k)

    def inner_recording(*a, time_limit=None, **k):
        passed.append(time_limit)
        return inner(*a, time_limit=time_limit, **k)

    monkeypatch.setattr(qp, "solve", outer_recording)
    monkeypatch.setattr(qp._solver, "solve", inner_recording)
    for reserve in (1e-3, 10.0):  # the second: more than the period, so half the limit is left
        qp._tails.clear()
        qp._tails.extend([reserve] * 3)
        mpc.prepare()
        mpc.update_z(supply=0.0)
        mpc.step(np.array(mpc.plan.trajectory.x[mpc.steps_per_sample]))
        assert given[-1] is not None and 0.0 < given[-1] < 0.2
        assert passed[-1] == pytest.approx(given[-1] - min(reserve, 0.5 * given[-1]), rel=0, abs=1e-15)
    assert len(qp._tails) >= 4 and qp._tails[-1] < 1.0  # the last call's own tail joined the record
