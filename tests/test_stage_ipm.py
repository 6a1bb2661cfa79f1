"""The stage-structured interior-point QP solver against an independent QP solver, and its failure modes."""

import importlib.util
import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import passivempc as pm
from passivempc._stage_ipm_lib import IPMSettings, StageIPMSolver


def _random_qp(rng, N, nx, nu, ne, *, box):
    """A random convex stage QP in the layout of _stage_ipm.c, and the same QP as dense matrices."""
    ns = nx + nu
    nv = N * ns + nx
    Hb, A, B = [], [], []
    for _ in range(N):
        M = rng.standard_normal((ns, ns))
        Hb.append(M @ M.T / ns + 0.1 * np.eye(ns))
        A.append(np.eye(nx) + 0.1 * rng.standard_normal((nx, nx)))
        B.append(rng.standard_normal((nx, nu)))
    M = rng.standard_normal((nx, nx))
    HN = M @ M.T / nx + 0.1 * np.eye(nx)
    g = rng.standard_normal(nv)
    c = 0.1 * rng.standard_normal(N * nx)
    lb, ub = np.full(nv, -np.inf), np.full(nv, np.inf)
    lb[nx:], ub[nx:] = -box, box
    e = 0.1 * rng.standard_normal(ne)
    data = dict(
        H=np.concatenate([h.ravel(order="F") for h in Hb] + [HN.ravel(order="F")]), g=g,
        A=np.concatenate([a.ravel(order="F") for a in A]), B=np.concatenate([b.ravel(order="F") for b in B]),
        c=c, lb=lb, ub=ub, d0=np.zeros(nx), e=e,
    )
    # dense form: min 1/2 v'Hv + g'v, Aeq v = beq, lb <= v <= ub (s_0 = 0 and the terminal entries as equalities)
    H = np.zeros((nv, nv))
    for k in range(N):
        H[k * ns:(k + 1) * ns, k * ns:(k + 1) * ns] = Hb[k]
    H[N * ns:, N * ns:] = HN
    rows, rhs = [], []
    for k in range(N):
        R = np.zeros((nx, nv))
        R[:, k * ns:k * ns + nx] = A[k]
        R[:, k * ns + nx:(k + 1) * ns] = B[k]
        R[:, (k + 1) * ns:(k + 1) * ns + nx] = -np.eye(nx)
        rows.append(R)
        rhs.append(-c[k * nx:(k + 1) * nx])
    R = np.zeros((nx, nv)); R[:, :nx] = np.eye(nx); rows.append(R); rhs.append(np.zeros(nx))
    R = np.zeros((ne, nv)); R[np.arange(ne), N * ns + np.arange(ne)] = 1.0; rows.append(R); rhs.append(e)
    lb_d, ub_d = lb.copy(), ub.copy()
    lb_d[:nx], ub_d[:nx] = -np.inf, np.inf
    lb_d[N * ns:N * ns + ne], ub_d[N * ns:N * ns + ne] = -np.inf, np.inf
    dense = dict(H=H, g=g, Aeq=np.vstack(rows), beq=np.concatenate(rhs), lb=lb_d, ub=ub_d)
    return data, dense


def _reference(dense):
    """The same QP by qpOASES (dense active set, independent of the Riccati recursion)."""
    nv = len(dense["g"])
    qp = ca.conic("ref", "qpoases", {"h": ca.DM(dense["H"]).sparsity(), "a": ca.DM(dense["Aeq"]).sparsity()},
                  {"printLevel": "none", "error_on_fail": True})
    sol = qp(h=dense["H"], g=dense["g"], a=dense["Aeq"], lba=dense["beq"], uba=dense["beq"], lbx=dense["lb"], ubx=dense["ub"])
    return np.asarray(sol["x"]).reshape(nv), float(sol["cost"])


# shapes: NU = 1, 2, 3 (the inverse Cholesky factor of Fuu), no terminal equality (NE = 0) and a
# terminal equality on every state (NE = NX)
@pytest.mark.parametrize("seed,box,shape", [
    (0, np.inf, (3, 2, 2)), (1, 0.3, (3, 2, 2)), (2, 0.2, (3, 2, 2)), (4, 0.3, (4, 1, 0)), (5, 0.5, (4, 3, 4)),
])
def test_stage_ipm_agrees_with_an_active_set_solver(seed, box, shape, tmp_path):
    rng = np.random.default_rng(seed)
    N, (nx, nu, ne) = 12, shape
    data, dense = _random_qp(rng, N, nx, nu, ne, box=box)
    solver = StageIPMSolver(N, nx, nu, np.arange(ne), flags=("-O3", "-march=native"), compile=pm.CompileOptions(cache_dir=tmp_path))
    res = solver.solve(**data, settings=IPMSettings(tol=1e-8, optimality_tol=1e-8, max_iter=100))
    assert res.ok, res.message
    ref, ref_cost = _reference(dense)
    v = res.step
    cost = 0.5 * v @ dense["H"] @ v + dense["g"] @ v
    assert cost == pytest.approx(ref_cost, rel=1e-7)
    # the point to sqrt(complementarity): a weakly active bound (t, lambda both ~0) may be off by ~1e-4
    assert np.max(np.abs(v - ref)) <= 1e-3 * max(1.0, np.max(np.abs(ref)))
    # equalities at every node, bounds everywhere
    assert np.max(np.abs(dense["Aeq"] @ v - dense["beq"])) <= 1e-9
    assert np.all(v >= dense["lb"] - 1e-9) and np.all(v <= dense["ub"] + 1e-9)
    active = np.abs(np.abs(ref[nx:]) - box) < 1e-8
    assert active.any() == np.isfinite(box)  # the boxes of the bounded cases bind
    # the multipliers: nonnegative, and positive exactly where the reference's bounds are active
    nv = len(v)
    lam = res.multipliers[nv:] + res.multipliers[:nv]
    assert np.all(res.multipliers >= 0)
    assert np.all(lam[nx:][np.abs(np.abs(ref[nx:]) - box) > 1e-3] <= 1e-5)
    # the costates and terminal multipliers returned satisfy stationarity with the bound multipliers
    # (s_0 excluded: it is fixed); rows of Aeq: N dynamics blocks, s_0, the terminal equality
    Aeq = dense["Aeq"]
    r = dense["H"] @ v + dense["g"] - res.multipliers[:nv] + res.multipliers[nv:]
    r += Aeq[: N * nx].T @ res.costates.reshape(-1) + Aeq[N * nx + nx:].T @ res.terminal
    assert np.max(np.abs(r[nx:])) <= 1e-7 * max(1.0, np.max(np.abs(dense["g"])))


def test_stage_ipm_optimality_tolerance_leaves_the_equalities_tight(tmp_path):
    """A looser tolerance on complementarity and stationarity alone (the real-time steps' default):
    the equalities and bounds still hold to the tight one, complementarity to the loose one."""
    rng = np.random.default_rng(6)
    N, nx, nu, ne = 12, 3, 2, 2
    data, dense = _random_qp(rng, N, nx, nu, ne, box=0.3)
    solver = StageIPMSolver(N, nx, nu, np.arange(ne), flags=("-O3", "-march=native"), compile=pm.CompileOptions(cache_dir=tmp_path))
    tight = solver.solve(**data, settings=IPMSettings(tol=1e-9, optimality_tol=1e-9, max_iter=100))
    loose = solver.solve(**data, settings=IPMSettings(tol=1e-9, optimality_tol=1e-3, max_iter=100))
    assert tight.ok and loose.ok
    assert loose.iterations < tight.iterations
    assert loose.mu <= 1e-3 and loose.residual <= 1e-9 and tight.mu <= 1e-9
    v = loose.step
    assert np.max(np.abs(dense["Aeq"] @ v - dense["beq"])) <= 1e-9
    assert np.all(v >= dense["lb"] - 1e-9) and np.all(v <= dense["ub"] + 1e-9)
    # near the optimum: the cost within what complementarity 1e-3 allows (ncon * mu)
    cost = lambda w: 0.5 * w @ dense["H"] @ w + dense["g"] @ w
    assert -1e-7 <= cost(v) - cost(tight.step) <= 2 * len(v) * 1e-3


def test_stage_ipm_reports_an_unreachable_terminal_state(tmp_path):
    rng = np.random.default_rng(3)
    N, nx, nu, ne = 6, 3, 1, 3
    data, _ = _random_qp(rng, N, nx, nu, ne, box=np.inf)
    data["B"] = np.zeros_like(data["B"])  # the inputs cannot move the state: x_N is fixed by x_0
    solver = StageIPMSolver(N, nx, nu, np.arange(ne), flags=("-O3", "-march=native"), compile=pm.CompileOptions(cache_dir=tmp_path))
    res = solver.solve(**data, settings=IPMSettings(tol=1e-8, optimality_tol=1e-8, max_iter=30))
    assert not res.ok and res.status == 3 and "terminal equality not reachable" in res.message


def test_stage_ipm_reports_an_infeasible_qp(tmp_path):
    rng = np.random.default_rng(4)
    N, nx, nu, ne = 8, 3, 1, 2
    data, _ = _random_qp(rng, N, nx, nu, ne, box=1e-3)
    data["c"] = np.full_like(data["c"], 0.5)  # every interval pushes the state 0.5 out of a box of 1e-3
    solver = StageIPMSolver(N, nx, nu, np.arange(ne), flags=("-O3", "-march=native"), compile=pm.CompileOptions(cache_dir=tmp_path))
    res = solver.solve(**data, settings=IPMSettings(tol=1e-8, optimality_tol=1e-8, max_iter=200))
    assert not res.ok and res.status in (5, 6) and "infeasible" in res.message


def test_stage_ipm_checks_its_data_and_needs_a_compiler(tmp_path):
    solver = StageIPMSolver(4, 2, 1, [0], flags=("-O3", "-march=native"), compile=pm.CompileOptions(cache_dir=tmp_path))
    with pytest.raises(pm.InvalidArgumentError, match=r"H=.*expected"):
        solver.solve(np.zeros(3), *[np.zeros(1)] * 8, settings=IPMSettings(tol=1e-8, optimality_tol=1e-8, max_iter=5))
    with pytest.raises(pm.PassiveMPCError, match="needs a C compiler.*no-such-cc"):
        StageIPMSolver(4, 2, 1, [0], flags=("-O3", "-march=native"), compile=pm.CompileOptions(compiler="no-such-cc", cache_dir=tmp_path))
    with pytest.raises(pm.InvalidArgumentError, match="slack_min"):
        pm.StageIPM(slack_min=0.0)


def test_stage_ipm_library_is_cached_per_problem_shape(tmp_path):
    opts = pm.CompileOptions(cache_dir=tmp_path)
    reports = [StageIPMSolver(N, nx, nu, np.arange(ne), compile=opts).compile_report
               for N, nx, nu, ne in ((5, 3, 1, 2), (9, 3, 1, 2), (5, 4, 1, 2))]
    assert reports[0].compiled and not reports[0].cache_hit
    assert reports[1].cache_hit and reports[1].library == reports[0].library  # N is a run-time size
    assert not reports[2].cache_hit and reports[2].library != reports[0].library  # nx is compiled in


def test_replaying_the_closed_loops_qps_gives_the_same_iterations(tmp_path):
    """benchmarks/replay_qps.py: a QP captured in the closed loop, solved again and again by the same
    compiled solver, takes the iterations it took in the loop (no state leaks between solves)."""
    spec = importlib.util.spec_from_file_location("replay_qps", Path(__file__).parents[1] / "benchmarks" / "replay_qps.py")
    replay = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(replay)
    out = tmp_path / "replay.json"
    assert replay.main(["--intervals", "175", "--sampling-period", "0.02", "--steps", "1,3,4", "--repeats", "2", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["qps"]
    assert [r["step"] for r in rows] == [1, 3, 4]
    for r in rows:
        assert r["status"] == "converged" and r["iterations"] == r["loop_iterations"] >= 1
        assert 0 < r["per_iteration_s"] <= r["best_s"]


def test_transient_steps_reports_each_steps_cycle_and_qp(tmp_path):
    """benchmarks/transient_steps.py: one row per sampling instant after the cold one, whose cycle is
    its step call plus the preparation after it (`ClosedLoopResult.preparation_after`: the next row's
    preparation, and after the last row the one its period made), with the QP's iterations (those ahead among them) and its
    residual where it stopped, and the QP solver's preparation; the summary groups every row once."""
    spec = importlib.util.spec_from_file_location("transient_steps", Path(__file__).parents[1] / "benchmarks" / "transient_steps.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    out = tmp_path / "transient.json"
    args = ["--intervals", "175", "--sampling-period", "0.02", "--duration", "0.2", "--deadline", "none", "--quiet", "--out", str(out)]
    assert script.main(args) == 0
    data = json.loads(out.read_text())
    rows = data["steps"]
    assert [r["step"] for r in rows] == list(range(1, 10))
    for r, following in zip(rows, rows[1:]):
        assert r["cycle_ms"] == pytest.approx(r["latency_ms"] + following["preparation_ms"])
    assert rows[-1]["cycle_ms"] > rows[-1]["latency_ms"] and data["summary"]
    for r in rows:
        assert r["status"] == "success" and r["qps"] == 1
        assert 0 <= r["ahead_iterations"] < r["qp_iterations"]
        assert r["qp_time_limit_ms"] is None  # no deadline
        assert r["qp_residual"] <= 1e-4  # converged to StageIPM's rti_tol
        # the QP solver's preparation: inside the controller's, as many iterations ahead as it was
        # asked for at most, none given up without a limit
        assert 0 < r["qp_prepare_ms"] <= r["preparation_ms"]
        assert 0 <= r["ahead_iterations"] <= r["ahead_asked"] and r["ahead_given_up_ms"] == 0.0
        assert r["prepare_time_limit_ms"] is None
    assert sum(g["steps"] for g in data["summary"]) == len(rows)
    with pytest.raises(SystemExit):
        script.main(["--deadline", "-1"])


def test_lockstep_times_two_controllers_pair_by_pair(tmp_path):
    """benchmarks/lockstep.py: two controllers of the same mode in lockstep share nothing (their loops
    end in the same state, to the bit, with the same QP iterations); two modes are timed per part of
    the cycle, whose parts add up, over the steps after those skipped; with --deadline the steps it
    stopped are counted per mode."""
    spec = importlib.util.spec_from_file_location("lockstep", Path(__file__).parents[1] / "benchmarks" / "lockstep.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    small = ["--intervals", "175", "--sampling-period", "0.02", "--steps", "30", "--skip", "5"]
    out = tmp_path / "same.json"
    assert script.main([*small, "--modes", "sqp-ipm-rti", "sqp-ipm-rti", "--out", str(out)]) == 0
    same = json.loads(out.read_text())
    assert same["final_state_difference"] == 0.0 and same["qp_iterations_mean"][0] == same["qp_iterations_mean"][1]
    assert same["steps_compared"] == 25 and same["machine"]["cpu_details"] is not None
    assert same["truncated_steps"] == [0, 0] and same["deadline_steps"] == [0, 0]  # no deadline
    # a deadline that no QP iteration fits: every step compared is stopped by it (its plan truncated,
    # or the shifted plan), in both modes
    out = tmp_path / "deadline.json"
    assert script.main([*small, "--modes", "sqp-ipm-rti", "sqp-ipm-rti", "--deadline", "1e-6", "--out", str(out)]) == 0
    stopped = json.loads(out.read_text())
    for j in (0, 1):
        assert stopped["truncated_steps"][j] + stopped["deadline_steps"][j] == stopped["steps_compared"] == 25
    out = tmp_path / "two.json"
    # 80 steps: the first one-iteration QP (after which the default's first steps are centred) is the 56th
    longer = [*small[:4], "--steps", "80", "--skip", "5"]
    assert script.main([*longer, "--modes", "mehrotra:qp.rti_centred_step=false", "sqp-ipm-rti", "--out", str(out)]) == 0
    two = json.loads(out.read_text())
    assert two["modes"] == ["mehrotra", "sqp-ipm-rti"]
    parts = two["parts"]
    for j in (0, 1):
        assert 0 < parts["latency"]["median_ms"][j] <= parts["cycle"]["max_ms"][j]
        assert parts["cycle"]["max_ms"][j] <= parts["latency"]["max_ms"][j] + parts["preparation"]["max_ms"][j] + 1e-9
    assert 0 < two["final_state_difference"] < 1e-2  # other first steps, the same loop to their tolerances
    with pytest.raises(SystemExit):
        script.main([*small, "--modes", "sqp-ipm-rti", "sqp-ipm-rti", "--skip", "30"])
    # --sources: the first mode on an edited copy of the solver's C code (another fraction to the
    # boundary), compiled beside the installed one: the same mode's loops part (by 0.015 here: the
    # real-time QPs stop after an iteration or two, at other points)
    c = (Path(__file__).parents[1] / "src" / "passivempc" / "_stage_ipm.c").read_text()
    line = "const double tau = dmax(settings->boundary_fraction_min, 1.0 - mu);"
    assert line in c
    edited = tmp_path / "edited.c"
    edited.write_text(c.replace(line, line.replace("1.0 - mu", "1.0 - 0.5 * mu")))
    out = tmp_path / "sources.json"
    assert script.main([*small, "--modes", "sqp-ipm-rti", "sqp-ipm-rti", "--sources", str(edited), ".", "--out", str(out)]) == 0
    versions = json.loads(out.read_text())
    assert versions["modes"] == [f"sqp-ipm-rti@{edited}", "sqp-ipm-rti"]
    assert versions["libraries"][0].startswith("pmpc_ipm") and versions["libraries"][1] is None
    assert 0 < versions["final_state_difference"] < 0.1
    with pytest.raises(SystemExit, match="no _stage_ipm.c"):
        script.main([*small, "--modes", "sqp-ipm-rti", "sqp-ipm-rti", "--sources", "no-such-revision", "."])
    with pytest.raises(SystemExit, match="not an SQP over StageIPM"):
        script.main([*small, "--modes", "sqp-rti", "sqp-ipm-rti", "--sources", str(edited), "."])


def test_slack_floor_sweep_counts_each_runs_qp_iterations(tmp_path):
    """benchmarks/slack_floor_sweep.py: one row per floor and plant (the real arm and the drawn ones,
    each drawn parameter within the spread of the nominal), the real-time QPs' iterations counted
    after the cold solve; a floor's change reaches the QPs (a floor of 0.5 of the box width makes the
    real arm's QPs take other iterations than 1e-4)."""
    spec = importlib.util.spec_from_file_location("slack_floor_sweep", Path(__file__).parents[1] / "benchmarks" / "slack_floor_sweep.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    out = tmp_path / "sweep.json"
    args = ["--floors", "1e-4,0.5", "--plants", "1", "--spread", "0.3", "--intervals", "175", "--sampling-period", "0.02",
            "--duration", "0.3", "--out", str(out)]
    assert script.main(args) == 0
    data = json.loads(out.read_text())
    runs = data["runs"]
    assert [(r["floor"], r["plant"]) for r in runs] == [(1e-4, "real"), (1e-4, "drawn 1"), (0.5, "real"), (0.5, "drawn 1")]
    for r in runs:
        assert r["qp_iterations"] >= 14 and 1 <= r["max_iterations"] and r["fallbacks"] == 0  # 14 real-time steps
    drawn = dict(data["plants"])["drawn 1"]
    nominal = pm.models.NOMINAL_PARAMS
    assert all(abs(drawn[p] / nominal[p] - 1) <= 0.3 for p in ("me", "de", "lce", "k1", "k2", "b1", "b2"))
    assert runs[0]["qp_iterations"] != runs[2]["qp_iterations"]
    with pytest.raises(SystemExit):
        script.main(["--floors", "0"])


def test_zero_width_input_box_converges(tmp_path):
    """An input fixed by lb = ub is an equality: the interior point converges (it used to run to the
    iteration limit while the two multipliers drifted apart), agrees with qpOASES, and reports the
    fixed entries' multipliers from their stationarity rows (one of the pair zero)."""
    rng = np.random.default_rng(1)
    N, nx, nu, ne = 12, 2, 2, 2
    data, dense = _random_qp(rng, N, nx, nu, ne, box=0.3)
    ns = nx + nu
    fixed = np.array([k * ns + nx for k in range(N)])
    for d in (data, dense):
        d["lb"][fixed] = d["ub"][fixed] = 0.1
    solver = StageIPMSolver(N, nx, nu, np.arange(ne), compile=pm.CompileOptions(cache_dir=tmp_path))
    res = solver.solve(**data, settings=IPMSettings(tol=1e-9, optimality_tol=1e-9, max_iter=100))
    assert res.ok and res.iterations < 40, res.message
    ref, _ = _reference(dense)
    assert np.max(np.abs(res.step - ref)) < 1e-6
    nv = N * ns + nx
    ll, lu = res.multipliers[:nv], res.multipliers[nv:]
    assert np.all(np.minimum(ll[fixed], lu[fixed]) == 0.0)
    qp = ca.conic("ref_lam", "qpoases", {"h": ca.DM(dense["H"]).sparsity(), "a": ca.DM(dense["Aeq"]).sparsity()},
                  {"printLevel": "none", "error_on_fail": True})
    sol = qp(h=dense["H"], g=dense["g"], a=dense["Aeq"], lba=dense["beq"], uba=dense["beq"], lbx=dense["lb"], ubx=dense["ub"])
    lam_ref = np.asarray(sol["lam_x"]).reshape(-1)
    assert np.max(np.abs((lu - ll)[fixed] - lam_ref[fixed])) < 1e-5 * max(1.0, np.abs(lam_ref[fixed]).max())


def test_a_fixed_input_in_the_ocp_converged_sqp_matches_ipopt():
    """Two damped masses, the second one's force fixed by U = [-1, 1] x [0, 0] (and at rest): the
    converged SQP on StageIPM and IPOPT give the same value, with the fixed input exactly 0."""

    def rhs(x, u, p):
        return ca.vertcat(x[2], x[3], u[0] - 0.5 * x[2], u[1] - 0.5 * x[3])

    model = pm.Model.from_functions(rhs, lambda x, p: x[2:], states=["p1", "p2", "v1", "v2"], inputs=["f1", "f2"],
                                    outputs=["v1", "v2"], storage=lambda x, p: 0.5 * (x[2] ** 2 + x[3] ** 2))
    ocp = pm.PassiveOCP(
        model=model, stage_cost=pm.QuadraticCost(np.ones(4), np.full(2, 0.1), np.zeros(4), np.zeros(2)),
        horizon=4.0, intervals=40, state_bounds=pm.Box.symmetric([2.0] * 4), input_bounds=pm.Box([-1.0, 0.0], [1.0, 0.0]),
        equilibrium=pm.Equilibrium(np.zeros(4), np.zeros(2)), passivity=pm.Passivity(beta=10.0, gamma=0.01),
    )
    x0 = np.array([0.5, 0.0, 0.0, 0.0])
    a = pm.OCPSolver(ocp).solve(x0)
    b = pm.OCPSolver(ocp, solver=pm.SQP(mode="converged", qp=pm.StageIPM())).solve(x0)
    assert a.ok and b.ok, b.message
    # to the QPs' tolerance (StageIPM(tol=1e-6)): with the second force free the values differ as much
    assert abs(a.value - b.value) <= 2e-6 * abs(a.value)
    assert np.all(b.trajectory.u[:, 1] == 0.0)


@pytest.mark.parametrize("total, ahead, converged, timed_out, expected", [
    (1, 0, False, False, 0),  # after the transient: one iteration, none ahead
    (4, 0, False, False, 3),  # a hard QP solved after the measurement: three of its four ahead next time
    (4, 2, False, False, 3),  # not enough ahead (the budget ran out): the feedback's extra one too
    (4, 3, True, False, 3),  # converged ahead in three: the same again
    (2, 1, True, False, 0),  # one ahead, one after: a single iteration may now take both (a probe)
    (3, 1, True, False, 1),  # one ahead, but two after: the measured state needs them, keep one ahead
    (1, 0, False, True, 1),  # the feedback's deadline stopped it: it needed more, take them all ahead
    (3, 2, True, True, 3),
])
def test_the_iterations_ahead_follow_the_last_qp(total, ahead, converged, timed_out, expected):
    """StageIPM(iterate_ahead=True): the next preparation's iterations ahead, from the last real-time QP."""
    from passivempc.stage_ipm import AheadPolicy

    assert AheadPolicy().next(total, ahead, converged, timed_out) == expected


def test_failed_probes_for_one_iteration_qps_wait_longer_each_time():
    """After a QP of one iteration ahead and one after, the next goes without (a probe for the end of the
    transient); a probe that needs more makes the next probe wait 2, 4, 8, then 16 such QPs, and a probe
    that converges in one iteration ends the waiting."""
    from passivempc.stage_ipm import AheadPolicy

    p = AheadPolicy()

    def waits_until_probe():
        """Such QPs (one ahead to convergence, one after) until the policy probes (returns 0)."""
        for n in range(100):
            if p.next(2, 1, True) == 0:
                return n
        raise AssertionError("no probe in 100 QPs")

    assert waits_until_probe() == 0
    waits = []
    for _ in range(6):
        assert p.next(3, 0, False) == 2  # the probe needed three: two ahead next time
        assert p.next(3, 2, True) == 2   # converged in two ahead: the same (no probe counted)
        waits.append(waits_until_probe())
    assert waits == [2, 4, 8, 16, 16, 16]
    # a probe stopped by its deadline failed too
    assert p.next(1, 0, False, True) == 1
    # a probe that converges in one iteration: none ahead, and the next probe does not wait
    assert waits_until_probe() == 16
    assert p.next(1, 0, False) == 0
    assert p.next(2, 0, False) == 1
    assert waits_until_probe() == 0


def test_iterate_ahead_is_checked_and_off_for_converging_qps():
    with pytest.raises(pm.InvalidArgumentError, match="iterate_ahead"):
        pm.StageIPM(iterate_ahead="yes")


def test_iterating_ahead_moves_the_transients_iterations_before_the_measurement():
    """The arm's transient at N = 175 (delta = 0.02 s) on the real arm: with StageIPM(iterate_ahead=True)
    (the default) the preparation iterates at the predicted state after hard QPs, so that fewer
    iterations are left after the measurement, in all and at the hard steps; the loop applies the
    solutions of the same QPs (to the real-time tolerances), so its cost and final state stay."""
    from passivempc.bench import _Recorder
    from passivempc.models import REAL_PARAMS, flexible_joint_robot, paper_problem

    ocp = paper_problem(intervals=175)
    runs = {}
    for ahead in (False, True):
        mpc = pm.PassiveMPC(ocp, sampling_period=0.02, solver=_Recorder(pm.SQP(qp=pm.StageIPM(iterate_ahead=ahead))))
        res = pm.simulate(mpc, flexible_joint_robot(REAL_PARAMS), np.zeros(8), 0.6)
        steps = mpc.solver.results[1:]  # the real-time steps (the first solve converges cold)
        assert all(r.status.ok for r in steps)
        runs[ahead] = (res, [r.qp_iterations - r.qp_iterations_ahead for r in steps], [r.qp_iterations_ahead for r in steps])
    (plain, plain_left, plain_moved), (ahead, left, moved) = runs[False], runs[True]
    assert sum(plain_moved) == 0 and max(plain_left) >= 3  # the transient's QPs are hard
    assert sum(moved) > 0 and min(left) >= 1
    assert sum(left) < 0.75 * sum(plain_left)
    hard = lambda its: sum(n >= 3 for n in its)  # steps that keep the plant waiting three iterations or more
    assert hard(left) < 0.5 * hard(plain_left)
    assert ahead.applied_cost == pytest.approx(plain.applied_cost, rel=1e-2)  # measured: -0.46 %
    # mid-transient (the arm moving fast) the two trajectories are apart by 2 % (measured)
    assert np.linalg.norm(ahead.x_final - plain.x_final) <= 0.05 * np.linalg.norm(plain.x_final)


def test_a_centred_first_step_follows_a_one_iteration_qp():
    """StageIPM(rti_centred_step=True), the default: a real-time QP's first iteration is a centred step
    exactly when the QP before it was a real-time one that converged in one iteration (not after a
    converging SQP's QPs: the run's cold solve, a cold re-try), unless a centred step that needed more
    iterations makes it wait; on the arm at N = 175 over 6 s (the
    transient, the infeasible states near t = 2 s with their fallbacks, the approach to x_bar) most
    real-time QPs are such, each again in one iteration, and the loop keeps the fallbacks, the cost
    and the final state of Mehrotra's first steps."""
    from passivempc.models import REAL_PARAMS, flexible_joint_robot, paper_problem

    ocp = paper_problem(intervals=175)
    runs = {}
    for centred in (False, True):
        mpc = pm.PassiveMPC(ocp, sampling_period=0.02, solver=pm.SQP(qp=pm.StageIPM(rti_centred_step=centred)))
        ipm = mpc.problem.instance.qp_solver
        log = []  # (converge, centred first, converged, iterations) per QP
        solve = ipm.solve

        def recording(qp, warm=None, *, converge, _solve=solve, _ipm=ipm, _log=log, **kw):
            first = _ipm.centred_next and not converge  # a converging SQP's QP is always Mehrotra's
            res = _solve(qp, warm, converge=converge, **kw)
            _log.append((converge, first, res.ok, res.iterations))
            return res

        ipm.solve = recording
        runs[centred] = (pm.simulate(mpc, flexible_joint_robot(REAL_PARAMS), np.zeros(8), 6.0), log)
    (plain, plain_log), (res, log) = runs[False], runs[True]
    assert not any(first for _, first, _, _ in plain_log)
    assert log[0][0] and not log[0][1]  # the cold solve's first QP
    # centred exactly after a real-time QP that converged in one iteration, but for the QPs a failed
    # centred step makes wait (one that needed more iterations: the next such 2, 4, 8, then 16 wait)
    gap = wait = 0
    failures = 0
    for (converge_before, first_before, ok_before, its_before), (converge, first, _, _) in zip(log, log[1:]):
        if first_before:
            if ok_before and its_before == 1:
                gap = wait = 0
            else:
                failures += 1
                gap = min(max(2 * gap, 2), 16)
                wait = gap
        eligible = not converge and not converge_before and ok_before and its_before == 1
        if eligible and wait > 0:
            wait -= 1
            eligible = False
        assert first == eligible
    assert failures >= 1  # the waiting is exercised (measured: 2 centred steps needed two iterations)
    real_time = [its for converge, _, _, its in log if not converge]
    centred_qps = [its for _, first, _, its in log if first]
    assert len(centred_qps) >= 0.5 * len(real_time) and sum(its == 1 for its in centred_qps) >= 0.9 * len(centred_qps)
    assert res.fallbacks == plain.fallbacks  # measured: 10 in both, at the infeasible states
    assert res.applied_cost == pytest.approx(plain.applied_cost, rel=2e-3)  # measured: +8e-5
    assert np.linalg.norm(res.x_final - plain.x_final) <= 0.05 * np.linalg.norm(plain.x_final)
    with pytest.raises(pm.InvalidArgumentError, match="rti_centred_step"):
        pm.StageIPM(rti_centred_step=1)
    with pytest.raises(pm.InvalidArgumentError, match="centred_next"):
        ipm.centred_next = "yes"
