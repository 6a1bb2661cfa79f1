"""The SIMD form of SX functions (passivempc._simd): several intervals per evaluation, the scalar code's numbers."""

from __future__ import annotations

import ctypes

import casadi as ca
import numpy as np
import pytest

import passivempc as pm
from passivempc import _simd
from passivempc._codegen import compile_library
from passivempc.linearization import _stage_functions
from passivempc.sqp import SQP
from passivempc.stage_ipm import StageIPM

# a driver over n points: input i of point k at in_i + k * stride_i, the emitted function called per block
_DRIVER = """
int width(void) { return PMPC_SIMD_WIDTH; }
void drive(long n, int block, const double *x, const double *y, double *o1, double *o2)
{
    for (long k0 = 0; k0 < n; k0 += block) {
        const int lanes = (int)(n - k0 < block ? n - k0 : block);
        const double *arg[2] = {x + 3 * k0, y + k0};
        double *res[2] = {o1 + 4 * k0, o2 + 2 * k0};
        if (block == PMPC_SIMD_WIDTH)
            pmpc_simd_probe_lanes(arg, res, lanes);
        else  /* block 1: every point through the tail */
            pmpc_simd_probe_tail(arg, res, lanes);
    }
}
"""


def _probe() -> ca.Function:
    """Every kind of instruction the emitter writes: inputs, constants (-0.0 and inf among them),
    the vector arithmetic, the lane-wise C functions and C's comparisons."""
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y")
    a = ca.sin(x[0]) * ca.cos(x[1]) + x[2] / (1.5 + x[0] ** 2) - 2 * y
    b = ca.fmax(x[0], -0.0) + ca.fmin(x[1], ca.inf) + ca.sqrt(ca.fabs(x[2])) + ca.atan2(x[0], x[1])
    c = ca.if_else(x[0] < x[1], ca.exp(0.1 * x[2]), -ca.log1p(x[2] ** 2)) + ca.sign(y) + ca.power(ca.fabs(y) + 1, 1.7)
    d = ca.tanh(x[0] * y) - 1 / (2 + ca.cos(y)) * ca.sin(y) + ca.logic_and(x[0] > 0, y <= 0.5)  # sin and cos of y: one sincos
    return ca.Function("probe", [x, y], [ca.vertcat(a, b, c, d), ca.vertcat(a * b - c, ca.floor(3 * y))])


@pytest.fixture(scope="module", params=[None, _simd.WIDE, _simd.NARROW], ids=["native", "wide", "narrow"])
def probe_library(tmp_path_factory, request):
    """The probe compiled with the width the compiler picks for this CPU, and with each width forced
    (-DPMPC_SIMD_WIDTH), so that both forms are checked on any machine."""
    f = _probe()
    assert _simd.supported(f)
    source = _simd.simd_source(f, (3, 1), (4, 2)) + _DRIVER
    extra = () if request.param is None else (f"-DPMPC_SIMD_WIDTH={request.param}",)
    report = compile_library(source, pm.CompileOptions(cache_dir=tmp_path_factory.mktemp("simd")), prefix="pmpc_simd_probe",
                             extra_flags=extra)
    assert report.compiled, report.message
    lib = ctypes.CDLL(str(report.library))
    lib.drive.argtypes = [ctypes.c_long, ctypes.c_int] + [ctypes.c_void_p] * 4
    assert lib.width() == (_simd.native_width() if request.param is None else request.param)
    return f, lib


@pytest.mark.parametrize("n", [1, 5, 8, 13, 64])
def test_several_points_per_evaluation_give_the_scalar_functions_values(probe_library, n):
    """Each lane computes what CasADi's function computes at its point (to 1e-14 relative: the
    compiler may fuse multiply-adds differently); full blocks and a last partial one, and the
    entries past the last point are not written."""
    f, lib = probe_library
    rng = np.random.default_rng(n)
    x = rng.uniform(-2, 2, (n, 3))
    y = rng.uniform(-1, 1, n)
    y[0] = 0.0  # sign(0), the comparison's both sides
    o1 = np.full((n + 1, 4), 7.0)
    o2 = np.full((n + 1, 2), 7.0)
    for block in (lib.width(), 1):  # blocks of the width (a partial last one), and one point per tail call
        o1[:] = 7.0
        o2[:] = 7.0
        lib.drive(n, block, x.ctypes.data, y.ctypes.data, o1.ctypes.data, o2.ctypes.data)
        for k in range(n):
            r1, r2 = (np.asarray(v, dtype=float).ravel() for v in f(x[k], y[k]))
            assert np.allclose(o1[k], r1, rtol=1e-14, atol=1e-15), (block, k)
            assert np.allclose(o2[k], r2, rtol=1e-14, atol=1e-15), (block, k)
        assert np.all(o1[n] == 7.0) and np.all(o2[n] == 7.0)


def test_a_function_without_a_simd_form_gets_none():
    """An MX function, a sparse output or an instruction the emitter does not know: no SIMD code
    (the driver then evaluates interval by interval with the scalar generated code)."""
    x = ca.SX.sym("x", 2)
    mx = ca.MX.sym("x", 2)
    unsupported = [
        ca.Function("m", [mx], [ca.sin(mx)]),
        ca.Function("s", [x], [ca.diag(x)]),
        ca.Function("r", [x], [ca.remainder(x[0], x[1])]),
    ]
    for f in unsupported:
        assert not _simd.supported(f) and _simd.simd_source(f, (1,), (1,)) == "", f.name()
    f = _probe()
    with pytest.raises(ValueError, match="give a positive stride for each of its 2 inputs and 2 outputs"):
        _simd.simd_source(f, (3,), (4, 2))
    with pytest.raises(ValueError, match="must not overlap"):
        _simd.simd_source(f, (3, 1), (3, 2))


def test_the_arms_linearisation_runs_several_intervals_per_evaluation(arm_ocp):
    """The paper's arm compiles to the SIMD drivers (GCC and Clang have the vector extension), and
    the QP data they give agree with the scalar generated code's, interval by interval (the
    horizon of 175 intervals ends in a partial block), checked here against CasADi's own
    evaluation of one interval."""
    nlp, layout = pm.MultipleShooting().transcribe(arm_ocp)
    lin = SQP(qp=StageIPM()).build(nlp, layout).linearization
    lanes = _simd.native_width()
    assert lin._prep.lanes == lin.lanes == lanes
    assert layout.N % lanes != 0
    # what summary.json and the benchmarks record
    assert pm.PassiveMPC(arm_ocp, sampling_period=0.02, solver=SQP(qp=StageIPM())).problem.compile_summary["linearisation_lanes"] == lanes
    assert "linearisation_lanes" not in pm.PassiveMPC(arm_ocp, sampling_period=0.02, solver=pm.Ipopt()).problem.compile_summary
    assert SQP(qp=StageIPM(), compile=None).build(nlp, layout).linearization.lanes is None
    one, _ = _stage_functions(layout)
    rng = np.random.default_rng(5)
    w = layout.initial_guess(np.zeros(8), 0.0) + 0.05 * rng.standard_normal(layout.size)
    lz = rng.uniform(-0.5, 1.0, layout.N)
    H, g, A, B, c, *_ = lin._prep(w, lz)
    nx, nu, ns = layout.nx, layout.m, layout.nx + layout.m
    for k in (0, 7, 8, layout.N - 1):
        s, u = w[k * ns:k * ns + nx], w[k * ns + nx:(k + 1) * ns]
        F, _, Ak, Bk, Hk, gk = (np.asarray(v, dtype=float) for v in one(s, u, lz[k]))
        for ours, ref in ((A[k * nx * nx:(k + 1) * nx * nx, 0], Ak.ravel(order="F")),
                          (B[k * nx * nu:(k + 1) * nx * nu, 0], Bk.ravel(order="F")),
                          (g[k * ns:(k + 1) * ns, 0], gk.ravel()),
                          (c[k * nx:(k + 1) * nx, 0], F.ravel() - w[(k + 1) * ns:(k + 1) * ns + nx])):
            assert np.max(np.abs(ours - ref)) <= 1e-13 * max(1.0, np.max(np.abs(ref))), k
        Hours = H[k * ns * ns:(k + 1) * ns * ns, 0].reshape(ns, ns, order="F") - lin.regularization * np.eye(ns)
        assert np.max(np.abs(Hours - Hk)) <= 1e-13 * max(1.0, np.max(np.abs(Hk))), k


def test_without_a_simd_form_the_driver_evaluates_interval_by_interval(arm_ocp, monkeypatch):
    """A model whose stage functions have no SIMD form (here: none emitted) compiles the scalar
    drivers (`lanes` 1), which give the SIMD drivers' QP data and post step to the last bit or two."""
    import passivempc.linearization as linearization

    nlp, layout = pm.MultipleShooting().transcribe(arm_ocp)
    rng = np.random.default_rng(9)
    w = layout.initial_guess(np.zeros(8), 0.0) + 0.05 * rng.standard_normal(layout.size)
    lz = rng.uniform(-0.5, 1.0, layout.N)
    dw = 0.1 * rng.standard_normal(layout.size)
    lam = rng.standard_normal(layout.nx * layout.N)
    p = layout.parameters(0.01 * rng.standard_normal(8), 0.3)
    results = []
    for emit in (True, False):
        if not emit:
            monkeypatch.setattr(linearization, "simd_source", lambda *args, **kwargs: "")
        lin = SQP(qp=StageIPM()).build(nlp, layout).linearization
        assert lin._prep.lanes == (_simd.native_width() if emit else 1)
        results.append(([o.copy() for o in lin._prep(w, lz)], lin.post(w, dw, lam, p)))
    (qp_simd, post_simd), (qp_scalar, post_scalar) = results
    for a, b in zip(qp_simd + list(post_simd), qp_scalar + list(post_scalar)):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        finite = np.isfinite(b)
        assert np.array_equal(finite, np.isfinite(a))
        assert np.max(np.abs(a[finite] - b[finite]), initial=0.0) <= 1e-13 * max(1.0, np.max(np.abs(b[finite]), initial=0.0))
