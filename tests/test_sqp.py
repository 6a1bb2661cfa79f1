"""The structure-exploiting SQP (HPIPM and StageIPM) against IPOPT: same optimum, same active set, constraints met."""

import dataclasses
import json

import numpy as np
import pytest

import passivempc as pm
from passivempc import cli
from passivempc.models import REAL_PARAMS, flexible_joint_robot, paper_problem
from passivempc.hpipm import Hpipm
from passivempc.sqp import SQP, SQPMemory
from passivempc.stage_ipm import StageIPM

from conftest import msd_problem


def _active(z, beta, tol):
    return set(np.flatnonzero(z >= beta - tol).tolist())


def _cold(ocp, solver):
    nlp, layout = pm.MultipleShooting().transcribe(ocp)
    x0 = np.zeros(ocp.model.n_states)
    p = layout.parameters(x0, 0.0)
    result = solver.build(nlp, layout).solve(p, layout.initial_guess(x0, 0.0))
    return result, layout, p


@pytest.fixture(scope="module")
def arm175_ipopt(arm_ocp):
    return _cold(arm_ocp, pm.Ipopt())


QP_SOLVERS = {"hpipm": Hpipm(), "stage-ipm": StageIPM()}


@pytest.mark.parametrize("qp", sorted(QP_SOLVERS))
@pytest.mark.parametrize("intervals", [100, 175])
def test_converged_sqp_matches_ipopt_on_the_arm(intervals, qp, arm_ocp, arm175_ipopt):
    ocp = arm_ocp if intervals == 175 else paper_problem(intervals=intervals)
    ref, layout, p = arm175_ipopt if intervals == 175 else _cold(ocp, pm.Ipopt())
    res, _, _ = _cold(ocp, SQP(mode="converged", qp=QP_SOLVERS[qp]))
    assert ref.status.ok and res.status is pm.SolveStatus.SUCCESS, res.message
    assert res.cost == pytest.approx(ref.cost, rel=1e-6)
    # all constraints of the NLP met at the SQP's point (gaps, initial state, terminal equality, bounds)
    assert layout.residuals(res.w, p).max_violation <= 1e-6
    beta = ocp.passivity.beta
    z_sqp, z_ip = layout.split(res.w)[0][:, -1], layout.split(ref.w)[0][:, -1]
    active = _active(z_ip, beta, 1e-6 * beta)
    assert active, "the passivity constraint should be active on the arm's first problem"
    assert _active(z_sqp, beta, 1e-6 * beta) == active
    # same trajectories, not only the same value
    assert np.max(np.abs(res.w - ref.w)) <= 1e-3 * np.max(np.abs(ref.w))


@pytest.mark.parametrize("qp", sorted(QP_SOLVERS))
@pytest.mark.parametrize("beta", [0.5, 50.0])
def test_converged_sqp_matches_ipopt_on_the_mass_spring_damper(beta, qp):
    # beta = 0.5: z <= beta active; beta = 50: inactive (the standard MPC's optimum)
    ocp = msd_problem(beta=beta, intervals=60)
    ref, layout, p = _cold(ocp, pm.Ipopt())
    res, _, _ = _cold(ocp, SQP(mode="converged", qp=QP_SOLVERS[qp]))
    assert res.status is pm.SolveStatus.SUCCESS, res.message
    assert res.cost == pytest.approx(ref.cost, rel=1e-6)
    assert layout.residuals(res.w, p).max_violation <= 1e-7
    z_sqp, z_ip = layout.split(res.w)[0][:, -1], layout.split(ref.w)[0][:, -1]
    active = _active(z_ip, beta, 1e-6)
    assert bool(active) == (beta < 1.0)
    assert _active(z_sqp, beta, 1e-6) == active


def test_one_linearisation_can_break_z_le_beta_and_is_then_reported(arm_ocp):
    """The bilinear z-dynamics: one QP from a poor point overshoots beta on the nonlinear z; never passed as ok."""
    nlp, layout = pm.MultipleShooting().transcribe(arm_ocp)
    x0 = np.zeros(8)
    p, guess = layout.parameters(x0, 0.0), layout.initial_guess(x0, 0.0)
    beta = arm_ocp.passivity.beta
    outcomes = {}
    for corrections in (0, 8):
        inst = SQP(max_corrections=corrections).build(nlp, layout)
        # pretend the guess were the previous plan: a real-time step from it
        inst.memory = SQPMemory(w=guess.copy(), lz=np.zeros(layout.N), lower=None, upper=None)
        outcomes[corrections] = inst.solve(p, guess)
    single = outcomes[0]
    z_single = layout.split(single.w)[0][:, -1]
    assert not single.status.ok and "z <= beta" in single.message
    assert z_single.max() > 1.05 * beta  # the plan's own (nonlinear) z says so
    fixed = outcomes[8]
    assert fixed.status.ok, fixed.message
    z_fixed = layout.split(fixed.w)[0][:, -1]
    assert z_fixed.max() <= beta * (1 + 1e-6)


def test_sqp_refuses_problems_it_does_not_handle():
    ocp = dataclasses.replace(msd_problem(), passivity=pm.PointwisePassivity(rho=0.0))
    with pytest.raises(pm.InvalidArgumentError, match="PointwisePassivity.*Ipopt"):
        pm.PassiveMPC(ocp, sampling_period=0.1, solver=SQP())


def test_sqp_rejects_bad_options(arm_ocp):
    with pytest.raises(pm.InvalidArgumentError, match="mode='fast'"):
        SQP(mode="fast")
    with pytest.raises(pm.InvalidArgumentError, match="tol"):
        Hpipm(tol=0.0)
    with pytest.raises(pm.UnknownOptionError, match="iter_max"):
        Hpipm(options={"iter_max": 3})
    with pytest.raises(pm.UnknownOptionError, match="mu0"):
        Hpipm(options={"mu0": 100.0})
    with pytest.raises(pm.InvalidArgumentError, match="mu0"):
        Hpipm(mu0=0.0)
    with pytest.raises(pm.UnknownOptionError, match="split_step"):
        nlp, layout = pm.MultipleShooting().transcribe(msd_problem(intervals=10))
        SQP(qp=Hpipm(options={"split_step": 1})).build(nlp, layout)
    assert SQP().name == "sqp-rti" and SQP(rti_iterations=2).name == "sqp-rti2" and SQP(mode="converged").name == "sqp"
    assert SQP(qp=StageIPM()).name == "sqp-ipm-rti" and SQP(mode="converged", qp=StageIPM()).name == "sqp-ipm"
    with pytest.raises(pm.InvalidArgumentError, match="qp='ipm'"):
        SQP(qp="ipm")


def test_compile_cache_is_reused_for_the_same_problem_only(tmp_path):
    opts = pm.CompileOptions(cache_dir=tmp_path)
    reports = []
    for intervals in (30, 30, 31):
        nlp, layout = pm.MultipleShooting().transcribe(paper_problem(intervals=intervals))
        reports.append(SQP(compile=opts).build(nlp, layout).compile_report)
    assert reports[0].compiled and not reports[0].cache_hit
    assert reports[1].cache_hit and reports[1].library == reports[0].library
    assert not reports[2].cache_hit and reports[2].library != reports[0].library


@pytest.fixture(scope="module")
def rti_loops(arm_ocp):
    plant = flexible_joint_robot(REAL_PARAMS)
    runs = {}
    solvers = (
        ("ipopt", pm.Ipopt()), ("rti", SQP()), ("rti2", SQP(rti_iterations=2)), ("rti_mu0", SQP(qp=Hpipm(mu0=100.0))),
        ("ipm_rti", SQP(qp=StageIPM())), ("ipm_rti2", SQP(rti_iterations=2, qp=StageIPM())),
        # StageIPM's real-time QPs to HPIPM's precision (the default, 0.3, stops them on the central path)
        ("ipm_rti_tight", SQP(qp=StageIPM(rti_optimality_tol=1e-3))),
        ("ipm_rti2_tight", SQP(rti_iterations=2, qp=StageIPM(rti_optimality_tol=1e-3))),
    )
    for name, solver in solvers:
        mpc = pm.PassiveMPC(arm_ocp, sampling_period=0.02, solver=solver)
        plans = []
        res = pm.simulate(mpc, plant, np.zeros(8), 1.0, progress=lambda k, K, t, step: plans.append(step.solution))
        runs[name] = (res, plans, mpc.layout)
    return runs


# Accumulated closed-loop cost over the first second of the paper's scenario (N = 175, delta =
# 0.02 s, the transient with z <= beta active) relative to IPOPT's: measured 1.025 with one QP
# per step and 1.009 with two. BENCHMARKS.md has the full-length loops. "rti_mu0": one QP per
# step with HPIPM's initial barrier parameter mu0 = 100 instead of the preset's 10 (fewer
# interior-point iterations at this N, not at N = 1750; BENCHMARKS.md).
COST_BAND = {"rti": 0.04, "rti2": 0.015, "rti_mu0": 0.04, "ipm_rti": 0.04, "ipm_rti2": 0.015}


def test_qp_mu0_changes_the_real_time_qps_only(arm_ocp, rti_loops):
    """qp_mu0 is a different interior-point start of the same QPs: the closed loop stays within 0.5 % of the default's.

    The one-iteration QPs of mu0 = 100 sit at HPIPM's tolerance, so rounding decides whether one of
    them takes a second iteration: with QP data that differ in the last bit (the linearisation
    evaluated one interval per call, or 8 per call through passivempc._simd) the QP of step 17 takes 2
    iterations instead of 1 and the loop's cost moves from +6.3e-5 to -1.57e-3 relative to the
    default's, its joint angles at 1 s from 1.9e-5 to 1.6e-3 apart."""
    res, _, _ = rti_loops["rti_mu0"]
    ref, _, _ = rti_loops["rti"]
    assert res.fallbacks == ref.fallbacks == 0
    assert abs(res.applied_cost / ref.applied_cost - 1) <= 5e-3
    # as between the two QP solvers below: the joint rates drift apart on the oscillating arm. The
    # size of that drift is set by rounding: measured 1.1e-2 after 1 s with HPIPM's data built by a
    # library of its own, 5.5e-2 since both QP solvers take their data from one compiled
    # linearisation (the same loops agree to the bit in CasADi's virtual machine, compile=None)
    assert np.max(np.abs(res.x_final - ref.x_final)[:2]) <= 5e-3
    assert np.max(np.abs(res.x_final - ref.x_final)) <= 1e-1


def test_both_qp_solvers_give_the_same_real_time_loop(rti_loops):
    """StageIPM and HPIPM solve the same QPs: the closed loops agree (to the QP tolerance's effect), with
    StageIPM's real-time QPs solved to a comparable optimality tolerance (1e-3: its default of 0.3 stops
    them earlier, by design)."""
    for a, b in (("rti", "ipm_rti_tight"), ("rti2", "ipm_rti2_tight")):
        ra, rb = rti_loops[a][0], rti_loops[b][0]
        assert abs(rb.applied_cost / ra.applied_cost - 1) <= 1e-3
        # QP solutions that differ within the QP tolerance (1e-6) drift apart on the oscillating
        # mismatched arm: measured 2.6e-2 in a joint rate (of up to 2 rad/s) after 1 s
        assert np.max(np.abs(rb.x_final - ra.x_final)[:2]) <= 1e-3
        assert np.max(np.abs(rb.x_final - ra.x_final)) <= 5e-2


@pytest.mark.parametrize("name", ["rti", "rti2", "rti_mu0", "ipm_rti", "ipm_rti2"])
def test_real_time_iteration_closed_loop(name, arm_ocp, rti_loops):
    res, plans, layout = rti_loops[name]
    ref = rti_loops["ipopt"][0]
    beta = arm_ocp.passivity.beta
    assert res.fallbacks == 0
    assert abs(res.applied_cost / ref.applied_cost - 1) <= COST_BAND[name]
    # inputs never leave U on the plant; the plant's z (measured output) stays at beta up to mismatch
    assert np.max(arm_ocp.input_bounds.violation(res.u_fine)) == 0.0
    assert max(res.z.max(), res.z_final) <= beta * (1 + 1e-3)
    assert max(ref.z.max(), ref.z_final) >= 0.99 * beta  # the constraint matters in this window
    for sol in plans:
        S, U = layout.split(sol.w)
        # every plan: bounds at every node, and z <= beta with the plan's own nonlinear z (z-gaps zero)
        assert np.max(arm_ocp.state_bounds.violation(S[1:, :-1])) <= 1e-9
        assert np.max(arm_ocp.input_bounds.violation(U)) == 0.0
        assert S[1:, -1].max() <= beta * (1 + 1e-6)
        F = np.asarray(layout.step.map(layout.N)(S[:-1].T, U.T)[0]).T
        assert np.max(np.abs(F[:, -1] - S[1:, -1])) <= 1e-6 * beta


def test_bench_command_writes_the_comparison(tmp_path, capsys):
    out = tmp_path / "bench.json"
    code = cli.main(["bench", "--intervals", "175", "--sampling-period", "0.02", "--steps", "4", "--ipopt-steps", "3",
                     "--solvers", "ipopt,sqp-rti", "--out", str(out), "--no-progress"])
    assert code == 0
    data = json.loads(out.read_text())
    rows = {r["solver"]: r for r in data["closed_loop"]}
    assert set(rows) == {"ipopt", "sqp-rti"}
    assert rows["ipopt"]["steps"] == 3 and rows["sqp-rti"]["steps"] == 4
    assert rows["ipopt"]["cost_ratio_to_ipopt"] == pytest.approx(1.0)
    rti = rows["sqp-rti"]
    for key in ("median", "p95", "p99", "max"):
        assert rti["solve_time_s"][key] > 0
    assert rti["qp_iterations"]["median"] >= 1 and rows["ipopt"]["qp_iterations"] is None
    assert rti["preparation_time_s"]["median"] > 0 and rti["feedback_time_s"]["median"] > 0
    assert rti["compared_steps"] == 3 and rti["fallbacks"] == 0 and rti["max_z_over_beta"] > 0
    # the periods over the period: none exactly when the longest cycle fits; held off: some of them
    over, held = rti["cycles_over_period"], rti["cycles_over_period_held_off"]
    assert (over == 0) == (rti["cycle_time_s"]["max"] <= 0.02) and 0 <= held <= over <= 3
    assert rti["preparations_cut"] == 0  # without deadline="cycle" no preparation ends early
    assert data["machine"]["nproc"] >= 1 and data["machine"]["versions"]["casadi"].startswith("3.")
    assert data["machine"]["cpu_details"]["model_name"] == data["machine"]["cpu"]
    printed = capsys.readouterr().out
    assert "sqp-rti" in printed and f"machine: {data['machine']['versions']['cpu']}, " in printed


def test_bench_rejects_unknown_solver(tmp_path, capsys):
    code = cli.main(["bench", "--solvers", "ipopt,acados", "--out", str(tmp_path / "b.json")])
    assert code == 2
    assert "acados" in capsys.readouterr().err


@pytest.mark.slow
def test_two_iterations_per_step_hold_the_cost_band_to_the_end(arm_ocp):
    """The whole 24 s scenario (N = 175): sqp-rti2 within 1 % of IPOPT's cost, settling as well as IPOPT."""
    plant = flexible_joint_robot(REAL_PARAMS)
    runs = {}
    solvers = (("ipopt", pm.Ipopt()), ("rti2", SQP(rti_iterations=2)), ("ipm_rti2", SQP(rti_iterations=2, qp=StageIPM())))
    for name, solver in solvers:
        mpc = pm.PassiveMPC(arm_ocp, sampling_period=0.02, solver=solver)
        runs[name] = pm.simulate(mpc, plant, np.zeros(8), 24.0)
    ref = runs["ipopt"]
    target = arm_ocp.equilibrium.state
    for name in ("rti2", "ipm_rti2"):
        res = runs[name]
        assert res.fallbacks == 0
        assert abs(res.applied_cost / ref.applied_cost - 1) <= 0.01  # measured +0.38 % (HPIPM)
        err, err_ref = np.abs(res.x_final - target).max(), np.abs(ref.x_final - target).max()
        assert err <= 1.05 * err_ref  # measured 8.15e-3 against IPOPT's 8.13e-3 (HPIPM)
        assert np.max(arm_ocp.input_bounds.violation(res.u_fine)) == 0.0
        assert np.max(arm_ocp.state_bounds.violation(res.x_fine)) <= 2 * max(np.max(arm_ocp.state_bounds.violation(ref.x_fine)), 1e-6)


def test_without_a_compiler_the_solver_says_so_and_still_agrees(tmp_path):
    ocp = msd_problem(beta=0.5, intervals=30)
    ref, layout, p = _cold(ocp, SQP(mode="converged", compile=pm.CompileOptions(cache_dir=tmp_path)))
    nlp, _ = pm.MultipleShooting().transcribe(ocp)
    inst = SQP(mode="converged", compile=pm.CompileOptions(compiler="no-such-cc", cache_dir=tmp_path)).build(nlp, layout)
    assert not inst.compile_report.compiled and "no C compiler 'no-such-cc'" in inst.compile_report.message
    res = inst.solve(p, layout.initial_guess(np.zeros(2), 0.0))
    assert res.status.ok and res.cost == pytest.approx(ref.cost, rel=1e-9)


def test_a_standalone_solve_leaves_the_real_time_loop_alone(arm_ocp):
    """solve() neither uses nor changes the SQP's warm-start memory; a closed loop after it is the same loop."""
    plant = flexible_joint_robot(REAL_PARAMS)
    runs = []
    for probe in (False, True):
        mpc = pm.PassiveMPC(arm_ocp, sampling_period=0.02, solver=SQP(qp=StageIPM()))
        if probe:
            other = mpc.solve(np.full(8, 0.05), 0.0)  # some other problem first
            assert other.ok
        runs.append(pm.simulate(mpc, plant, np.zeros(8), 0.3))
        if probe:
            again = mpc.solve(np.full(8, 0.05), 0.0)  # and a standalone solve after a loop: cold, same answer
            assert again.value == pytest.approx(other.value, rel=1e-9)
    assert runs[1].fallbacks == runs[0].fallbacks == 0
    assert runs[1].applied_cost == pytest.approx(runs[0].applied_cost, rel=1e-12)


def test_the_real_time_qp_starts_from_the_last_multipliers_shifted_with_the_tail_repeated(arm_ocp):
    """The warm start of a real-time QP: the last QP's bound multipliers shifted by the plan's d
    intervals, the d appended intervals taking those of the last QP's last d intervals (the tail
    before the terminal constraint), the terminal node's kept."""
    nlp, layout = pm.MultipleShooting().transcribe(arm_ocp)
    inst = SQP(qp=StageIPM()).build(nlp, layout)
    x0 = np.zeros(8)
    first = inst.solve(layout.parameters(x0, 0.0), layout.initial_guess(x0, 0.0))
    assert first.status.ok
    mem = inst.memory
    lower, upper = mem.lower.copy(), mem.upper.copy()
    assert lower[: layout.N * layout.stage].any()  # something to shift
    warm_starts = []
    solve_qp = inst.qp_solver.solve
    inst.qp_solver.solve = lambda qp, warm, **kw: (warm_starts.append(warm), solve_qp(qp, warm, **kw))[1]
    d, ns, N = 3, layout.stage, layout.N
    w0 = layout.shift(mem.w, d)
    S = layout.split(mem.w)[0]
    inst.solve(layout.parameters(S[d, : layout.n], S[d, layout.n]), w0)
    warm = warm_starts[0]
    for got, last in ((warm.lower, lower), (warm.upper, upper)):
        np.testing.assert_array_equal(got[: (N - d) * ns], last[d * ns : N * ns])
        np.testing.assert_array_equal(got[(N - d) * ns : N * ns], last[(N - d) * ns : N * ns])
        np.testing.assert_array_equal(got[N * ns :], last[N * ns :])


def test_every_solver_name_of_the_command_line_is_a_strategy_of_that_name():
    for name in pm.SOLVER_NAMES:
        solver = pm.solver_from_name(name)
        assert solver.name == name
    with pytest.raises(pm.InvalidArgumentError, match="'fastest' is not known; use one of ipopt"):
        pm.solver_from_name("fastest")


def test_stage_ipm_with_the_linearisation_in_casadis_virtual_machine_agrees():
    """SQP(compile=None): the QP data come from CasADi's virtual machine instead of compiled code; same optimum."""
    ocp = msd_problem(beta=0.5, intervals=30)
    values = []
    for compile_options in (None, pm.CompileOptions()):
        res, _, _ = _cold(ocp, SQP(mode="converged", qp=StageIPM(), compile=compile_options))
        assert res.status.ok, res.message
        values.append(res.cost)
    assert values[0] == pytest.approx(values[1], rel=1e-12)


def test_the_compiled_linearisation_driver_gives_the_mapped_functions_qp_data(arm_ocp, tmp_path):
    """The compiled path linearises interval by interval straight into the QP's arrays (_linearize.c);
    the horizon's mapped CasADi function (the virtual machine's path, and the compiled one before the
    driver) gives the same QP data: to the last bit or two compiled (FMA contraction differs with the
    inlining), to 1e-12 in the virtual machine. At a perturbed plan with z-multipliers of both signs
    and a regularisation, so that every output (c from the gaps, the lz-curvature, reg on the
    diagonals, the bounds) is exercised."""
    from passivempc._codegen import NativeFunction, compile_functions

    nlp, layout = pm.MultipleShooting().transcribe(arm_ocp)
    inst = SQP(qp=StageIPM(), regularization=1e-6).build(nlp, layout)
    lin = inst.linearization
    assert type(lin._prep).__name__ == "CompiledLinearization"
    _, _, dense, _ = lin._build()
    _, report = compile_functions([dense], pm.CompileOptions(cache_dir=tmp_path), prefix="pmpc_mapped")
    mapped = NativeFunction(dense, report.library)
    rng = np.random.default_rng(3)
    w = layout.initial_guess(np.zeros(8), 0.0) + 0.05 * rng.standard_normal(layout.size)
    lz = rng.uniform(-0.5, 1.0, (1, layout.N))
    ours = [o.copy() for o in lin._prep(w, lz)]
    names = ("H", "g", "A", "B", "c", "lb", "ub", "f")
    for reference, tol in ((mapped(w, lz), 4e-16), ([np.asarray(o) for o in dense(w, lz)], 1e-12)):
        for name, a, b in zip(names, ours, reference):
            assert a.shape == b.shape, name
            finite = np.isfinite(b)
            assert np.array_equal(finite, np.isfinite(a)) and np.array_equal(a[~finite], b[~finite]), name
            scale = max(1.0, float(np.max(np.abs(b[finite]))))
            assert np.max(np.abs(a[finite] - b[finite])) <= tol * scale, name
    assert np.any(ours[4] != 0.0) and np.max(np.abs(ours[4])) > 1e-3  # the plan has gaps: c is not trivially zero
    with pytest.raises(pm.InvalidArgumentError, match="lz has 3 entries; expected 175"):
        lin._prep(w, np.zeros(3))


@pytest.mark.parametrize("soft", [False, True], ids=["hard X", "soft X"])
def test_the_compiled_post_step_gives_the_mapped_functions_plan_and_report(arm_ocp, soft):
    """The step after a QP (_linearize.c's pmpc_post, interval by interval) against the mapped CasADi
    function in the virtual machine (its definition): a step large enough to push entries past their
    bounds (the projection), states past X (the soft penalties), the nonlinear z~ replacing z, the
    gaps, the bound violation, the z excess, the cost and the step length. The plan agrees to 1e-14,
    the report to 1e-12 (relative), the z-multipliers exactly; a NaN in the step reaches the report."""
    ocp = dataclasses.replace(arm_ocp, soft_state_bounds=pm.SoftBounds(1e3, quadratic=10.0)) if soft else arm_ocp
    nlp, layout = pm.MultipleShooting().transcribe(ocp)
    assert layout.soft is soft
    compiled = SQP(qp=StageIPM()).build(nlp, layout).linearization
    in_vm = SQP(qp=StageIPM(), compile=None).build(nlp, layout).linearization
    assert type(compiled._post).__name__ == "CompiledPost"
    rng = np.random.default_rng(11)
    w = layout.initial_guess(np.zeros(8), 0.0) + 0.05 * rng.standard_normal(layout.size)
    # a step of about twice each entry's bound (or 2), so that the projection is exercised
    dw = 2.0 * rng.standard_normal(layout.size) * np.maximum(1.0, np.where(np.isfinite(nlp.ubw), np.abs(nlp.ubw), 1.0))
    lam = rng.standard_normal(layout.nx * layout.N)
    p = layout.parameters(0.01 * rng.standard_normal(8), 0.3)
    ours, ref = compiled.post(w, dw, lam, p), in_vm.post(w, dw, lam, p)
    clipped = (w + dw < nlp.lbw) | (w + dw > nlp.ubw)
    assert clipped.sum() > 100  # the projection is exercised
    assert np.max(np.abs(ours[0] - ref[0])) <= 1e-14 * max(1.0, np.max(np.abs(ref[0])))
    assert np.array_equal(ours[1], ref[1])
    assert np.all(np.abs(ours[2] - ref[2]) <= 1e-12 * np.maximum(1.0, np.abs(ref[2])))
    assert ref[2][0] > 1e-3 and ref[2][4] > 1e-3  # gaps and a step to compare
    # the stage costs of the new plan: the layout's own evaluation (which decoding would otherwise
    # do), both ways, and they sum to the reported cost
    own = layout.decode(ours[0]).stage_costs
    for costs in (ours[3], ref[3]):
        assert costs.shape == (layout.N,)
        assert np.max(np.abs(costs - own)) <= 1e-12 * max(1.0, np.max(np.abs(own)))
    assert abs(ours[3].sum() - ref[2][3]) <= 1e-12 * max(1.0, abs(ref[2][3]))
    if soft:
        assert layout.soft_violation(ours[0]) > 1e-3  # the plan leaves X: its penalty is in the cost
        hard_costs = pm.MultipleShooting().transcribe(arm_ocp)[1].decode(ours[0]).stage_costs
        assert np.sum(ours[3] - hard_costs) > 1e-3  # the penalties are in the stage costs, interval by interval
    dw[layout.stage * 7 + 2] = np.nan
    assert np.isnan(compiled.post(w, dw, lam, p)[2]).any()
    with pytest.raises(pm.InvalidArgumentError, match="lam has 3 entries"):
        compiled.post(w, dw, np.zeros(3), p)


def test_measuring_a_plan_gives_the_same_report_compiled_and_in_the_virtual_machine():
    """SQPInstance.measure (the report on a plan when no QP step is taken, e.g. after a failed QP):
    StageIPM's path calls the compiled function directly, HPIPM's and the uncompiled one go through
    CasADi; the nonlinear z~ and the gaps, bound violation, z excess and cost agree."""
    ocp = msd_problem(beta=0.5, intervals=30)
    nlp, layout = pm.MultipleShooting().transcribe(ocp)
    x0 = np.zeros(ocp.model.n_states)
    p = layout.parameters(x0, 0.0)
    w = layout.initial_guess(x0, 0.0) + 1e-2 * np.random.default_rng(7).standard_normal(layout.size)
    reports = [solver.build(nlp, layout).measure(w, p) for solver in (SQP(qp=StageIPM()), SQP(qp=StageIPM(), compile=None), SQP(qp=Hpipm()))]
    w0, s0 = reports[0]
    assert s0[0] > 1e-4  # the perturbed plan has gaps: the report is not trivially zero
    for w_next, stats in reports[1:]:
        assert np.max(np.abs(w_next - w0)) <= 1e-12 * max(1.0, np.max(np.abs(w0)))
        assert np.allclose(stats, s0, rtol=1e-12, atol=1e-14)


# ---------------------------------------------------------------- adaptive real-time iteration (rti_gap_tol)
def _recorded_loop(arm_ocp, solver, duration):
    """A closed loop on the real arm (N = 175) recording, per SQP call, the largest dynamics gap the
    plan has after each of its QPs and the call's result."""
    mpc = pm.PassiveMPC(arm_ocp, sampling_period=0.02, solver=solver)
    inst = mpc.problem.instance
    post, calls, current = inst.linearization.post, [], []

    def recording_post(*args):
        out = post(*args)
        current.append(out[2].copy())  # [max gap, max bound violation, z excess, cost, step]
        return out

    inst.linearization.post = recording_post
    solve = inst.solve

    def recording_solve(*args, **kwargs):
        current.clear()
        r = solve(*args, **kwargs)
        calls.append((r, list(current)))
        return r

    inst.solve = recording_solve
    res = pm.simulate(mpc, flexible_joint_robot(REAL_PARAMS), np.zeros(8), duration)
    return res, calls


def test_a_real_time_plans_stage_costs_are_its_own(arm_ocp):
    """The plan's stage costs come from the SQP's step after its last QP (decoding does not integrate
    the horizon again): in closed loops with one QP per call and with two QPs per call under a tight
    deadline (which stops some QPs in the transient, how many depends on the machine's speed; the
    paths that return the first QP's plan are checked deterministically in test_deadline.py's
    test_a_second_qp_without_time_leaves_the_first_qps_plan and
    test_a_truncated_second_qp_whose_plan_breaks_z_leaves_the_first_qps_plan), every applied plan's stage costs are
    the layout's evaluation of its w, and each step's predicted cost is their sum over the applied
    intervals."""
    for solver, deadline in ((SQP(qp=StageIPM()), None), (SQP(qp=StageIPM(), rti_iterations=2), 0.001)):
        mpc = pm.PassiveMPC(arm_ocp, sampling_period=0.02, solver=solver, deadline=deadline)
        layout, d = mpc.problem.layout, mpc.steps_per_sample
        steps, step = [], mpc.step

        def recording_step(*args, **kwargs):
            steps.append(step(*args, **kwargs))
            return steps[-1]

        mpc.step = recording_step
        pm.simulate(mpc, flexible_joint_robot(REAL_PARAMS), np.zeros(8), 0.6)
        applied = [s for s in steps if not s.fallback and not s.local]
        assert len(applied) >= 15
        for s in applied:  # a fresh plan: the step applies its first d intervals
            own = layout.decode(s.solution.w).stage_costs
            assert np.max(np.abs(s.solution.trajectory.stage_costs - own)) <= 1e-12 * max(1.0, np.max(np.abs(own)))
            assert s.predicted_cost == pytest.approx(float(np.sum(own[:d])), rel=1e-12, abs=1e-14)


def test_adaptive_real_time_iteration_takes_a_second_qp_exactly_when_the_gap_says(arm_ocp):
    """rti_gap_tol: a call stops after the first QP whose plan's largest dynamics gap is below the
    tolerance (with z <= beta held), and takes at most rti_iterations QPs."""
    tol = 3e-4  # about the median gap after one QP in this loop's first second (N = 175, delta = 0.02 s)
    res, calls = _recorded_loop(arm_ocp, SQP(qp=StageIPM(), rti_iterations=2, rti_gap_tol=tol), 1.0)
    assert res.fallbacks == 0
    counts = {1: 0, 2: 0}
    for r, stats in calls[1:]:  # the first call converges from scratch
        assert r.status.ok and r.iterations == len(stats) in counts, r.message
        gap1, z_excess1 = stats[0][0], stats[0][2]
        one_is_enough = gap1 < tol and z_excess1 <= 1e-6
        assert r.iterations == (1 if one_is_enough else 2)
        counts[r.iterations] += 1
    # the criterion is exercised both ways in the transient
    assert counts[1] >= 5 and counts[2] >= 5, counts


def test_adaptive_real_time_iteration_at_its_limits_is_the_fixed_mode(arm_ocp, rti_loops):
    """rti_gap_tol = inf: one QP per call, the loop of rti_iterations = 1 to the bit; rti_gap_tol = 0:
    the loop of rti_iterations = 2 to the bit."""
    for tol, ref in ((float("inf"), "ipm_rti"), (0.0, "ipm_rti2")):
        res, calls = _recorded_loop(arm_ocp, SQP(qp=StageIPM(), rti_iterations=2, rti_gap_tol=tol), 1.0)
        expected = rti_loops[ref][0]
        assert np.array_equal(res.u_fine, expected.u_fine) and np.array_equal(res.x_fine, expected.x_fine)
        assert res.applied_cost == expected.applied_cost
        assert {r.iterations for r, _ in calls[1:]} == ({1} if tol == float("inf") else {2})


def test_adaptive_real_time_iteration_still_corrects_z_le_beta(arm_ocp):
    """A small gap does not end a call whose plan breaks z <= beta with the nonlinear z: the
    corrections of max_corrections still follow (rti_gap_tol = inf, from the poor interpolated guess)."""
    nlp, layout = pm.MultipleShooting().transcribe(arm_ocp)
    x0 = np.zeros(8)
    p, guess = layout.parameters(x0, 0.0), layout.initial_guess(x0, 0.0)
    out = {}
    for corrections in (0, 8):
        inst = SQP(max_corrections=corrections, rti_gap_tol=float("inf"), qp=StageIPM()).build(nlp, layout)
        inst.memory = SQPMemory(w=guess.copy(), lz=np.zeros(layout.N), lower=None, upper=None)
        out[corrections] = inst.solve(p, guess)
    assert not out[0].status.ok and "z <= beta" in out[0].message
    assert out[8].status.ok and out[8].iterations > 1, out[8].message
    assert layout.split(out[8].w)[0][:, -1].max() <= arm_ocp.passivity.beta * (1 + 1e-6)


def test_adaptive_real_time_iteration_options_are_checked_and_named():
    for bad in (-1e-6, float("nan"), "5e-6", True):
        with pytest.raises(pm.InvalidArgumentError, match="rti_gap_tol"):
            SQP(rti_gap_tol=bad)
    assert SQP(rti_gap_tol=0).rti_gap_tol == 0.0 and SQP().rti_gap_tol is None
    adaptive = SQP(rti_iterations=2, rti_gap_tol=5e-6, qp=StageIPM(rti_optimality_tol=1e-3))
    assert adaptive.name == "sqp-ipm-rti-adaptive" and pm.solver_from_name("sqp-ipm-rti-adaptive") == adaptive
    assert SQP(rti_iterations=2, rti_gap_tol=5e-6, qp=StageIPM()).name == "sqp[stage-ipm]-rti2-gap5e-06"
    # other settings are not that name, and say so
    assert SQP(rti_iterations=3, rti_gap_tol=1e-5, qp=StageIPM()).name == "sqp[stage-ipm]-rti3-gap1e-05"
    assert SQP(rti_iterations=2, qp=StageIPM()).name == "sqp-ipm-rti2"


def test_converged_sqp_multipliers_are_ipopts_and_real_time_steps_build_none():
    """A converging SQP's NLP multipliers (from its last QP: the initial condition, the gaps, the
    terminal rows and the bounds) are IPOPT's at the same optimum; a real-time step builds none
    (nothing warm-starts an SQP from them)."""
    ocp = msd_problem()
    x0 = np.zeros(ocp.model.n_states)
    raw = {}
    for name, solver in (("ipopt", pm.Ipopt()), ("sqp", SQP(mode="converged", qp=StageIPM()))):
        s = pm.OCPSolver(ocp, solver=solver)
        raw[name] = s.instance.solve(s.layout.parameters(x0, 0.0), s.layout.initial_guess(x0, 0.0))
        assert raw[name].status.ok
    ip, sq = raw["ipopt"], raw["sqp"]
    assert sq.lam_g.shape == ip.lam_g.shape and sq.lam_w.shape == ip.lam_w.shape
    scale = np.abs(ip.lam_g).max()  # measured: 11.4; the two apart by 2.8e-6
    np.testing.assert_allclose(sq.lam_g, ip.lam_g, rtol=0, atol=1e-5 * scale)
    np.testing.assert_allclose(sq.lam_w, ip.lam_w, rtol=0, atol=1e-5 * scale)
    lay = pm.OCPSolver(ocp).layout
    assert np.all(sq.lam_w[lay.initial_index] == 0.0) and np.all(sq.lam_w[lay.terminal_index] == 0.0)  # fixed by rows
    # the real-time loop: the first (converging) solve builds them, the real-time steps do not
    rec = []
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=SQP(qp=StageIPM()))
    inner = mpc.problem.instance
    solve = inner.solve
    inner.solve = lambda *a, **kw: rec.append(solve(*a, **kw)) or rec[-1]
    pm.simulate(mpc, ocp.model, x0, 0.6)
    assert rec[0].lam_g is not None and rec[0].lam_w is not None
    assert len(rec) == 3 and all(r.lam_g is None and r.lam_w is None and r.status.ok for r in rec[1:])
