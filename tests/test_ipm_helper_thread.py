"""StageIPM's horizon split on two threads (IPMSettings.threads = 2, StageIPM(threads=2)).

Each sweep's stages [0, m) go to a helper thread, [m, N) stay with the caller, and the halves meet
in a small dense system at s_m (see "The horizon split" in _stage_ipm.c): the same Newton step in
another order, so the results are the one-thread solver's to its tolerances, which these tests
hold it to, and where the helper is busy (another Python thread's solve) the caller sweeps both
halves itself, to the same results to the bit. Also through every path that ends a sweep early (a
failed factorisation in either half, an iteration given up at its limit) and in a forked child
(whose helper is the parent's no longer)."""

from __future__ import annotations

import multiprocessing
import threading
import time

import numpy as np
import pytest

import passivempc as pm
from passivempc._codegen import CompileOptions
from passivempc._errors import InvalidArgumentError
from passivempc._stage_ipm_lib import DEFAULT_FLAGS, IPMSettings, QPStatus, StageIPMSolver

from conftest import msd_problem
from test_stage_ipm_c import QPS, _data, _random_stage_qp

N, NX, NU, NE = 300, 4, 2, 3  # 300 stages: the caller publishes every 8, the helper follows


def _qp(seed, box=1.0, n=N):
    """A random stage QP of n stages whose dynamics contract (the Riccati recursion stays bounded)."""
    rng = np.random.default_rng(seed)
    data = _random_stage_qp(rng, n, NX, NU, NE, box=box)
    A = [0.95 * np.eye(NX) + 0.03 * rng.standard_normal((NX, NX)) for _ in range(n)]
    data["A"] = np.concatenate([a.ravel(order="F") for a in A])
    data["c"] = 0.1 * data["c"]
    return data


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return CompileOptions(cache_dir=tmp_path_factory.mktemp("helper_cache"))


@pytest.fixture(scope="module")
def solver(cache):
    s = StageIPMSolver(N, NX, NU, np.arange(NE), compile=cache)
    if s.max_threads < 2:
        pytest.skip("this build of the solver has no helper thread (no POSIX threads)")
    return s


def _same(a, b, apart=3):
    """The same status, and the same iterates to within the solver's tolerance (1e-8): the split
    computes the Newton step in another order (on the random QPs the steps 1e-15 apart after five
    iterations, on the arm's real-time QPs at N = 1750 1.3e-12). Where that rounding decides a
    convergence test the other way (a QP whose last iterations creep at the stationarity's rounding
    floor), the two stop up to `apart` iterations apart on the same solution: then to 1e-3."""
    assert a.status == b.status
    if a.iterations == b.iterations:
        for name in ("step", "multipliers", "costates", "terminal"):
            x, y = getattr(a, name), getattr(b, name)
            np.testing.assert_allclose(x, y, rtol=1e-8, atol=1e-8 * max(1.0, float(np.max(np.abs(y), initial=0.0))), err_msg=name)
    else:
        assert abs(a.iterations - b.iterations) <= apart and a.status is QPStatus.CONVERGED
        np.testing.assert_allclose(a.step, b.step, rtol=0, atol=1e-3 * max(1.0, float(np.max(np.abs(b.step)))))


def _bitwise(a, b):
    """The same result to the bit (status, iterations, iterate, multipliers, costates)."""
    assert (a.status, a.iterations) == (b.status, b.iterations)
    for name in ("step", "multipliers", "costates", "terminal"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_two_threads_solve_the_random_qps_as_one(solver):
    for seed in range(5):
        for box in (0.2, 1.0):
            data = _qp(seed, box)
            one = solver.solve(**data, settings=IPMSettings())
            two = solver.solve(**data, settings=IPMSettings(threads=2))
            assert one.status is QPStatus.CONVERGED and one.iterations > 3
            _same(two, one)


def test_two_threads_solve_the_arm_s_qps_as_one(cache):
    q = QPS["cold"]
    n, nx, nu = (int(x) for x in q["dims"])
    arm = StageIPMSolver(n, nx, nu, q["eidx"], compile=cache)
    if arm.max_threads < 2:
        pytest.skip("no helper thread in this build")
    for name, q in QPS.items():
        # "transient15" ends with its stationarity at a rounding floor near 5e-9 of its gradient
        # scale (2-4e-5 at an active bound of stage 64, either way), so at 5e-9 it converges by
        # luck: one thread after 13 iterations, the split after 24-48 (with the rounding of the
        # build); at 1e-8 10 against 12-15; from 2e-8 both after 10
        settings = IPMSettings(tol=1e-9, optimality_tol=2e-8 if name == "transient15" else 5e-9, max_iter=100)
        _same(arm.solve(*_data(q), settings=settings.replace(threads=2)), arm.solve(*_data(q), settings=settings))


def test_a_preparation_and_its_feedback_with_two_threads(solver):
    """Also where the preparation's end has passed before its factorisation (`prepare_limit`), which
    the feedback then does on both threads."""
    data = _qp(7)
    d0 = data.pop("d0") + 0.01
    for ahead in (0, 2):
        results = []
        for threads, limit in ((1, None), (2, None), (2, 1e-9)):
            st = IPMSettings(threads=threads)
            p = solver.prepare(**data, settings=st, ahead_iterations=ahead, prepare_limit=limit)
            assert p.factorisation_left == (limit is not None)
            results.append(solver.solve(**data, d0=d0, settings=st, prepared=p))
        _same(results[1], results[0])
        _same(results[2], results[1])


def test_soft_bounds_with_two_threads(solver):
    """The passes split with the sweeps (the update, the residuals, the stationarity) over soft
    bounds, whose slacks are eliminated per entry: the same solution as one thread's."""
    nv = N * (NX + NU) + NX
    idx = np.arange(nv)
    for seed in range(3):
        data = _qp(20 + seed, box=0.3)
        data["soft_linear"] = np.where(idx % 3 == 0, 2.0, 0.0)
        data["soft_quadratic"] = np.full(nv, 0.5)
        one = solver.solve(**data, settings=IPMSettings())
        assert one.status is QPStatus.CONVERGED and one.iterations > 3
        _same(solver.solve(**data, settings=IPMSettings(threads=2)), one)


@pytest.mark.parametrize("part", ["helper", "caller"])
def test_soft_bounds_and_a_fixed_input_in_one_part_only(solver, part):
    """The set-up splits at m too: soft bounds and a zero-width box found by one part only are the
    whole QP's (the flags of both parts joined), with the solution of one thread."""
    ns, nv = NX + NU, N * (NX + NU) + NX
    m = N * 44 // 100
    stages = np.arange(1, m - 1) if part == "helper" else np.arange(m + 1, N)
    data = _qp(40, box=0.3)
    soft = stages[::3] * ns  # the first state of every third stage of that part
    data["soft_linear"] = np.zeros(nv)
    data["soft_linear"][soft] = 2.0
    data["soft_quadratic"] = np.full(nv, 0.5)
    fixed = stages[len(stages) // 2] * ns + NX  # an input with lb = ub
    data["lb"][fixed] = data["ub"][fixed] = 0.05
    one = solver.solve(**data, settings=IPMSettings())
    assert one.status is QPStatus.CONVERGED and one.iterations > 3
    assert np.any(np.abs(one.step[soft] - np.clip(one.step[soft], data["lb"][soft], data["ub"][soft])) > 1e-6)  # a soft bound is violated
    two = solver.solve(**data, settings=IPMSettings(threads=2))
    _same(two, one)
    np.testing.assert_allclose(two.multipliers[[fixed, nv + fixed]], one.multipliers[[fixed, nv + fixed]], rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("k", [N // 3, 2 * N // 3], ids=["helper-half", "caller-half"])
def test_a_failed_factorisation_stops_the_helper_and_the_next_solve_uses_it_again(solver, k):
    data = _qp(0)
    ns = NX + NU
    H = data["H"].copy()
    block = H[k * ns * ns:(k + 1) * ns * ns].reshape(ns, ns, order="F")
    block[NX:, NX:] -= 50.0 * np.eye(NU)
    H[k * ns * ns:(k + 1) * ns * ns] = block.ravel(order="F")
    failed = solver.solve(**dict(data, H=H), settings=IPMSettings(threads=2))
    assert failed.status is QPStatus.FACTORIZATION_FAILED
    _same(solver.solve(**data, settings=IPMSettings(threads=2)), solver.solve(**data, settings=IPMSettings()))


def test_iterations_given_up_at_every_clock_check_with_the_helper(cache):
    """The counting clock of tests/test_deadline.py (read by the caller only, in its half): limits
    at every reading in turn give up each sweep at each of its checks, the helper's half with it
    (which then applies its share of the last step's costates); each result is the solve with two
    threads stopped by max_iter after as many iterations, the iterate and multipliers to the bit."""
    clocked = StageIPMSolver(640, NX, NU, np.arange(NE), flags=(*DEFAULT_FLAGS, "-DPMPC_TEST_CLOCK=8"), compile=cache)
    if clocked.max_threads < 2:
        pytest.skip("no helper thread in this build")
    data = _qp(5, n=640)
    st = IPMSettings(threads=2)
    refs = {}
    given_up = 0
    for n in range(1, 5000):
        two = clocked.solve(**data, settings=st.replace(time_limit=float(np.expm1(n / 8))))
        if two.status is QPStatus.CONVERGED:
            break
        assert two.status is QPStatus.TIME_LIMIT
        k = two.iterations
        if k not in refs:
            refs[k] = clocked.solve(**data, settings=st.replace(max_iter=k))
        for name in ("step", "multipliers"):
            np.testing.assert_array_equal(getattr(two, name), getattr(refs[k], name), err_msg=name)
        for name in ("costates", "terminal"):
            np.testing.assert_allclose(getattr(two, name), getattr(refs[k], name), rtol=1e-13, atol=1e-15, err_msg=name)
        given_up += two.abandoned_at > 0.0
    assert two.status is QPStatus.CONVERGED and given_up > 0
    _same(two, clocked.solve(**data, settings=IPMSettings()))


def test_two_python_threads_solving_at_once_get_the_same_results(solver, cache):
    """The helper serves one solve at a time; a solve that finds it busy sweeps both halves itself,
    with the same results to the bit."""
    qps = [_qp(seed) for seed in range(4)]
    expected = [solver.solve(**q, settings=IPMSettings(threads=2)) for q in qps]
    solvers = [solver, StageIPMSolver(N, NX, NU, np.arange(NE), compile=cache)]
    errors = []

    def work(s):
        try:
            for _ in range(3):
                for q, e in zip(qps, expected):
                    _bitwise(s.solve(**q, settings=IPMSettings(threads=2)), e)
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(s,)) for s in solvers]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not any(t.is_alive() for t in threads) and not errors, errors


def _child(queue, cache_dir):
    s = StageIPMSolver(N, NX, NU, np.arange(NE), compile=CompileOptions(cache_dir=cache_dir))
    r = s.solve(**_qp(3), settings=IPMSettings(threads=2))
    queue.put((int(r.status), r.iterations, r.step.tobytes()))


def test_a_forked_child_starts_its_own_helper(solver, cache):
    """The parent's helper thread is not in a forked child: the child's first helped sweep starts its own."""
    parent = solver.solve(**_qp(3), settings=IPMSettings(threads=2))  # the parent's helper is running
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(queue, cache.cache_dir))
    proc.start()
    proc.join(timeout=120)
    if proc.is_alive():
        proc.kill()
        pytest.fail("the forked child's solve with threads=2 did not return")
    status, iterations, step = queue.get(timeout=10)
    assert (status, iterations) == (int(parent.status), parent.iterations)
    np.testing.assert_array_equal(np.frombuffer(step), parent.step)  # the same build, the same helper code


def test_threads_are_validated(cache):
    with pytest.raises(InvalidArgumentError, match="threads=3"):
        IPMSettings(threads=3)
    with pytest.raises(InvalidArgumentError, match="threads=0"):
        IPMSettings(threads=0)
    with pytest.raises(InvalidArgumentError, match=r"StageIPM\(threads=4\)"):
        pm.StageIPM(threads=4)


def test_without_a_terminal_equality_the_split_solves_as_one_thread(cache):
    """NE = 0 (a terminal set instead of x(T) = x_bar): the halves meet in s_m alone."""
    no_terminal = StageIPMSolver(200, 3, 1, [], compile=cache)
    if no_terminal.max_threads < 2:
        pytest.skip("no helper thread in this build")
    for seed in range(3):
        data = _random_stage_qp(np.random.default_rng(seed), 200, 3, 1, 0, box=0.5)
        one = no_terminal.solve(**data, settings=IPMSettings())
        assert one.status is QPStatus.CONVERGED and one.iterations > 3
        _same(no_terminal.solve(**data, settings=IPMSettings(threads=2)), one)


def test_the_closed_loop_with_stage_ipm_threads_2_is_the_one_thread_loop():
    """The same closed loop to rounding (its QPs solved to their tolerances either way)."""
    ocp = msd_problem()
    runs = []
    for threads in (1, 2):
        mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM(threads=threads)))
        runs.append(pm.simulate(mpc, ocp.model, [0.0, 0.0], 2.0))
    assert runs[0].steps == runs[1].steps == 10
    assert runs[1].applied_cost == pytest.approx(runs[0].applied_cost, rel=1e-9)
    np.testing.assert_allclose(runs[1].u_fine, runs[0].u_fine, rtol=0, atol=1e-7)


@pytest.mark.parametrize("n, grain", [(0, 16), (1, 16), (16, 16), (17, 16), (1750, 16), (100, 7)])
def test_run_chunks_does_each_item_once_on_the_two_threads(solver, n, grain):
    """`pmpc_ipm_run_chunks` (_stage_ipm.h): the helper (part 0) takes chunks of `grain` from the
    front and the caller (part 1) from the back, one claim at a time, until each item is done once."""
    import ctypes

    calls = []
    fn_type = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_long, ctypes.c_long)
    record = fn_type(lambda ctx, part, lo, hi: calls.append((part, lo, hi)))
    run = ctypes.cast(solver.chunk_runner, ctypes.CFUNCTYPE(ctypes.c_int, fn_type, ctypes.c_void_p, ctypes.c_long, ctypes.c_long))
    helped = run(record, None, n, grain)
    chunks = -(-n // grain)
    assert helped == (chunks > 1)  # the helper is free here (no other solve holds it)
    assert sorted((lo, hi) for _, lo, hi in calls) == [(lo, min(lo + grain, n)) for lo in range(0, n, grain)]
    front = sorted(lo for part, lo, _ in calls if part == 0)
    back = sorted((lo for part, lo, _ in calls if part == 1), reverse=True)
    assert front == list(range(0, grain * len(front), grain))
    assert back == [grain * (chunks - 1 - i) for i in range(len(back))]


def test_run_chunks_while_another_thread_solves_does_every_item_itself(solver):
    """Where another Python thread's solve holds the helper, `pmpc_ipm_run_chunks` finds it taken and
    the caller does every chunk (each item once); the solve's results are those of a lone solve."""
    import ctypes

    fn_type = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_long, ctypes.c_long)
    run = ctypes.cast(solver.chunk_runner, ctypes.CFUNCTYPE(ctypes.c_int, fn_type, ctypes.c_void_p, ctypes.c_long, ctypes.c_long))
    q = _qp(7)
    expected = solver.solve(**q, settings=IPMSettings(threads=2))
    stop, started, errors = threading.Event(), threading.Event(), []

    def solve_on():
        try:
            while not stop.is_set():
                _bitwise(solver.solve(**q, settings=IPMSettings(threads=2)), expected)
                started.set()
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)
            started.set()

    worker = threading.Thread(target=solve_on)
    worker.start()
    started.wait(60)
    taken, until = 0, time.monotonic() + 60  # the worker holds the helper during most of its time
    try:
        while time.monotonic() < until:
            calls = []
            record = fn_type(lambda ctx, part, lo, hi: calls.append((part, lo, hi)))
            helped = run(record, None, 100, 8)
            assert sorted((lo, hi) for _, lo, hi in calls) == [(lo, min(lo + 8, 100)) for lo in range(0, 100, 8)]
            if not helped:
                taken += 1
                assert {part for part, _, _ in calls} == {1}
            if taken >= 3:
                break
    finally:
        stop.set()
        worker.join(120)
    assert not errors, errors
    assert taken >= 3  # the solves held the helper at some of the calls


@pytest.mark.parametrize("emit", [True, False], ids=["simd", "scalar"])
def test_the_linearisation_and_the_step_on_two_threads_are_the_one_thread_ones_to_the_bit(arm_ocp, monkeypatch, emit):
    """With StageIPM(threads=2) the SQP's compiled linearisation and step after a QP share their loops
    over the intervals with the solver's helper (`chunk_runner`): each chunk's intervals are
    computed as by one thread and the sums over the horizon after the loop, so every array is the
    same to the bit, a NaN in the step too (the SIMD drivers, and the scalar ones of a model without
    a SIMD form; the arm's 175 intervals end in a partial chunk)."""
    import passivempc.linearization as linearization

    if not emit:
        monkeypatch.setattr(linearization, "simd_source", lambda *args, **kwargs: "")
    nlp, layout = pm.MultipleShooting().transcribe(arm_ocp)
    rng = np.random.default_rng(11)
    w = layout.initial_guess(np.zeros(8), 0.0) + 0.05 * rng.standard_normal(layout.size)
    lz = rng.uniform(-0.5, 1.0, layout.N)
    lam = rng.standard_normal(layout.nx * layout.N)
    p = layout.parameters(0.01 * rng.standard_normal(8), 0.3)
    steps = [0.1 * rng.standard_normal(layout.size) for _ in range(2)]
    steps[1][layout.size // 3] = np.nan
    results = {}
    for threads in (1, 2):
        lin = pm.SQP(qp=pm.StageIPM(threads=threads)).build(nlp, layout).linearization
        if threads == 2 and lin.threads == 1:
            pytest.skip("no helper thread in this build")
        assert lin.threads == threads
        results[threads] = [o.copy() for o in lin._prep(w, lz)] + [np.asarray(o) for dw in steps for o in lin.post(w, dw, lam, p)]
    assert not np.isfinite(results[1][-2][0])  # the NaN reached the step's report
    for a, b in zip(results[1], results[2]):
        np.testing.assert_array_equal(a, b)
