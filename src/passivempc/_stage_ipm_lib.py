"""ctypes binding of `_stage_ipm.c`: the compiled stage-structured interior point for one problem shape.

`passivempc.stage_ipm` is the QP-solver strategy users configure; this module only builds
the library, loads it and calls it. The C interface is `_stage_ipm.h`: a settings struct
(`IPMSettings` here, with the same defaults, checked against the library's on load), an
info struct and a status enum (`QPStatus`). The raw entry points (`_solve`, `_prepare`,
`_feedback`) take every array through a typed `numpy.ctypeslib.ndpointer` (dtype, one dimension,
the exact length for this solver's shape, C-contiguous, writeable for outputs), so a wrong array
raises `ctypes.ArgumentError` instead of being read or written out of bounds. `StageIPMSolver`'s
own calls pass addresses to the same functions instead, after `_arguments` has made every array
such (converted, flat, its length checked, the argument named) or the binding made it itself:
at N = 1750 a call through the ndpointer types took 80-113 µs of overhead, two calls per
real-time step, and the address of an array costs 1.5 µs, so the caller's arrays that are the
same objects as at the last call (the linearisation's output buffers) are neither converted nor
asked for their address again (BENCHMARKS.md, "The Python around the solver").
"""

from __future__ import annotations

import ctypes
import dataclasses
import enum
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.ctypeslib import ndpointer

from ._codegen import CompileOptions, CompileReport, compile_library
from ._errors import InvalidArgumentError, PassiveMPCError

__all__ = ["IPMSettings", "PreparedQP", "QPStatus", "StageIPMSolver", "StageQPResult", "stage_ipm_source"]

DEFAULT_FLAGS: tuple[str, ...] = ("-O3", "-march=native")


class QPStatus(enum.IntEnum):
    """The outcome of one QP of `StageIPM` (`pmpc_ipm_status` of `_stage_ipm.h`, same codes).

    `message` says it in words. `CONVERGED` is the only success; `TIME_LIMIT` is a QP stopped by a step deadline.
    """

    CONVERGED = 0
    MAX_ITER = 1
    FACTORIZATION_FAILED = 2
    TERMINAL_UNREACHABLE = 3
    NOT_FINITE = 4
    INFEASIBLE = 5
    STALLED = 6
    TIME_LIMIT = 7
    NOT_PREPARED = 8

    @property
    def message(self) -> str:
        """The status in words (e.g. "iteration limit")."""
        return _MESSAGES[self]


_MESSAGES = {
    QPStatus.CONVERGED: "converged",
    QPStatus.MAX_ITER: "iteration limit",
    QPStatus.FACTORIZATION_FAILED: "Riccati factorisation failed (input Hessian not positive definite)",
    QPStatus.TERMINAL_UNREACHABLE: "terminal equality not reachable (Schur complement not positive definite)",
    QPStatus.NOT_FINITE: "not finite",
    QPStatus.INFEASIBLE: "the QP looks infeasible (bound multipliers diverge while the residuals stay)",
    QPStatus.STALLED: "stalled: stall_iterations primal steps below stall_step in a row (5 and 1e-3 by default) with the residuals "
                      "above the tolerance (infeasible or nearly so)",
    QPStatus.TIME_LIMIT: "time limit: stopped before an iteration that would end after it, or in one when it passed",
    QPStatus.NOT_PREPARED: "feedback without a preparation of this solver's work array",
}
# the messages by code (the binding's former table)
_STATUS = {int(s): s.message for s in QPStatus}


@dataclass(frozen=True)
class IPMSettings:
    """The settings of one solve (`pmpc_ipm_settings` of `_stage_ipm.h`; the defaults are
    `pmpc_ipm_default_settings`'s, checked when a library is loaded).

    `tol`: the equality and bound residuals (absolute, max norm). `optimality_tol`:
    complementarity (mean t lambda) and stationarity (relative to max(1, max |g|)).
    `max_iter`: interior-point iterations. `slack_min`, `multiplier_min`: floors of the
    starting slacks (relative to the box width clamped to [`slack_width_min`,
    `slack_width_max`], 1 for a one-sided bound) and of the starting bound multipliers (the
    caller chooses them per QP: a real-time step warm-started from the previous multipliers may
    use smaller ones). `verbose`: one line per iteration on stderr. `split_steps`: separate
    primal and dual step lengths. `infinity`: bounds at or beyond it are absent.
    `divergence_factor`: INFEASIBLE when complementarity exceeds it times max(mu_0,
    `mu_start_min`) with the residuals above `tol`. `stall_step`, `stall_iterations`:
    STALLED after so many primal steps below `stall_step` in a row with the residuals above
    `tol`. `boundary_fraction_min`: the fraction to the boundary is max(it, 1 - mu).
    `centering_exponent`, `centering_max`: sigma = min(centering_max, (mu_aff /
    mu)^centering_exponent). `mu_target_fraction`: the centring target is at least min(mu,
    mu_target_fraction * optimality_tol). `time_limit`: seconds for the solve (0: none);
    before each iteration the solver stops (TIME_LIMIT) if the time so far plus the mean
    iteration time would pass it, and an iteration still running when it passes is given up
    (its sweeps read the clock every 64 stages), the result the iterate before it
    (`StageQPResult.abandoned_at`); not the first iteration of a solve or feedback, the one that
    takes d0 in (a preparation's iterations ahead can all be given up). `ahead_iterations`: for a preparation (`StageIPMSolver.prepare`)
    only, the interior-point iterations it may take at the predicted state d0 = 0 before the
    factorisation it leaves for the feedback (0: none; see `_stage_ipm.h`); they stop early once
    complementarity and the residuals are below the tolerances, or before one that, with the
    factorisation, would pass `time_limit` (the first priced at the mean of the last time-limited
    call's iterations on the solver's work array, its last feedback's included). `threads`: 1, or 2 to split every sweep at m = 0.44 N,
    a helper thread taking the stages before m (the same Newton steps in another order: the
    results agree with one thread's to the tolerances, not to the bit; `StageIPMSolver.max_threads`
    is 1 where the library has no POSIX threads). `centred_first`: the first iteration of a solve,
    of a preparation's iterations ahead and of a feedback is a centred Newton step, one backward and
    one forward sweep towards complementarity max(0.1 mu, min(mu, `mu_target_fraction` *
    `optimality_tol`)) (mu: at the iteration's start), without Mehrotra's affine predictor and
    corrector; the later iterations are Mehrotra's (not with soft bounds: every iteration is). A
    preparation and its feedback use the preparation's. `prepare_limit`: for a preparation only,
    seconds from its call by which it ends (0: none): the factorisation it leaves for the feedback
    is not begun where the clock has passed them, and is given up where it passes them; the
    feedback then does that factorisation itself (`PreparedQP.factorisation_left`), the
    result the same to the bit. The set-up and the iterations ahead (within `time_limit`) are not
    bounded by it.
    """

    tol: float = 1e-8
    optimality_tol: float = 1e-8
    max_iter: int = 100
    slack_min: float = 1e-2
    multiplier_min: float = 1e-2
    verbose: bool = False
    split_steps: bool = True
    infinity: float = 1e20
    divergence_factor: float = 1e12
    stall_step: float = 1e-3
    stall_iterations: int = 5
    boundary_fraction_min: float = 0.9
    slack_width_min: float = 1e-6
    slack_width_max: float = 1e3
    centering_exponent: float = 3.0
    centering_max: float = 1.0
    mu_target_fraction: float = 0.1
    mu_start_min: float = 1.0
    time_limit: float = 0.0
    ahead_iterations: int = 0
    threads: int = 1
    centred_first: bool = False
    prepare_limit: float = 0.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type in ("bool", bool):
                if not isinstance(value, (bool, np.bool_, int, np.integer)):
                    raise InvalidArgumentError(f"IPMSettings({f.name}={value!r}) must be True or False")
                object.__setattr__(self, f.name, bool(value))
            elif f.type in ("int", int):
                minimum = 1 if f.name in ("stall_iterations", "threads") else 0
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
                    raise InvalidArgumentError(f"IPMSettings({f.name}={value!r}) must be an integer >= {minimum}")
                object.__setattr__(self, f.name, int(value))
            else:
                try:
                    v = float(value)
                except (TypeError, ValueError) as exc:
                    raise InvalidArgumentError(f"IPMSettings({f.name}={value!r}) is not a number") from exc
                if f.name in ("time_limit", "prepare_limit") and math.isfinite(v) and v >= 0:
                    object.__setattr__(self, f.name, v)
                    continue
                if not (math.isfinite(v) and v > 0):
                    raise InvalidArgumentError(f"IPMSettings({f.name}={value!r}) must be finite and > 0")
                object.__setattr__(self, f.name, v)
        if self.slack_width_min > self.slack_width_max:
            raise InvalidArgumentError(
                f"IPMSettings(slack_width_min={self.slack_width_min!r}, slack_width_max={self.slack_width_max!r}): the minimum exceeds the maximum"
            )
        if self.threads > 2:
            raise InvalidArgumentError(f"IPMSettings(threads={self.threads!r}): use 1, or 2 (the horizon split between two threads)")
        for name in ("boundary_fraction_min",):
            if not getattr(self, name) < 1.0:
                raise InvalidArgumentError(f"IPMSettings({name}={getattr(self, name)!r}) must be < 1")

    def replace(self, **changes) -> IPMSettings:
        """A copy with some fields changed (`dataclasses.replace`)."""
        return dataclasses.replace(self, **changes)


_PER_CALL = ("time_limit", "ahead_iterations", "prepare_limit")


def _but_time_limit(settings: IPMSettings) -> dict:
    """The settings' fields but the per-call ones, `time_limit`, `ahead_iterations` and `prepare_limit` (what a
    preparation and its feedback must share)."""
    return {k: v for k, v in vars(settings).items() if k not in _PER_CALL}


def _time_limit(value, name: str = "time_limit") -> float:
    v = float(value)
    if not (math.isfinite(v) and v >= 0):
        raise InvalidArgumentError(f"StageIPMSolver: {name}={value!r} must be finite and >= 0 seconds (0: none)")
    return v


def _ahead(value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise InvalidArgumentError(f"StageIPMSolver.prepare(ahead_iterations={value!r}) must be an integer >= 0 (0: none)")
    return int(value)


def _ctype(f: dataclasses.Field):
    return {"float": ctypes.c_double, "int": ctypes.c_int, "bool": ctypes.c_int}[f.type if isinstance(f.type, str) else f.type.__name__]


class _Settings(ctypes.Structure):
    """Mirror of `pmpc_ipm_settings` (field for field, in the header's order)."""

    _fields_ = [(f.name, _ctype(f)) for f in dataclasses.fields(IPMSettings)]

    @classmethod
    def of(cls, settings: IPMSettings) -> _Settings:
        return cls(*(int(v) if isinstance(v, bool) else v for v in dataclasses.astuple(settings)))

    def to_settings(self) -> IPMSettings:
        return IPMSettings(**{name: getattr(self, name) for name, _ in self._fields_})


class _Info(ctypes.Structure):
    """Mirror of `pmpc_ipm_info`."""

    _fields_ = [
        ("iterations", ctypes.c_int), ("status", ctypes.c_int), ("mu", ctypes.c_double), ("stationarity", ctypes.c_double),
        ("residual", ctypes.c_double), ("gradient_scale", ctypes.c_double), ("constraints", ctypes.c_long),
        ("initial_residual", ctypes.c_double), ("last_iteration_end", ctypes.c_double), ("abandoned_at", ctypes.c_double),
        ("factorisation_left", ctypes.c_int),
    ]


@dataclass
class StageQPResult:
    status: QPStatus
    iterations: int
    step: np.ndarray
    multipliers: np.ndarray  # lower then upper bound multipliers, 2 * nv
    costates: np.ndarray  # multipliers of the N dynamics constraints, N x nx
    terminal: np.ndarray  # multipliers of the terminal equality
    mu: float
    stationarity: float  # -1 where it was not evaluated (a failed factorisation, a divergence)
    residual: float
    message: str = field(default="")
    gradient_scale: float = 1.0  # stationarity is relative to it
    initial_residual: float = float("nan")  # the residual at the start (the zero step)
    last_iteration_end: float = 0.0  # seconds from the C call's start to the end of its last iteration (0: none)
    abandoned_at: float = 0.0  # seconds from the C call's start at which an iteration past the time limit was given up (0: none)
    ahead_iterations: int = 0  # of `iterations`, those its preparation took at the predicted state (d0 = 0)

    @property
    def ok(self) -> bool:
        return self.status == QPStatus.CONVERGED


@dataclass(eq=False)
class PreparedQP:
    """A QP whose set-up and first Riccati factorisation `StageIPMSolver.prepare` has done (all of it
    that does not depend on the initial state d0); `StageIPMSolver.solve(..., prepared=...)` finishes it.

    `status`: None, or the failure the solve will report (found by the factorisation already).
    """

    data: tuple  # the caller's arrays, in the order of StageIPMSolver.solve (d0 excluded)
    arrays: list  # their contiguous copies as passed to C
    soft: list | None
    v: np.ndarray
    lam: np.ndarray
    settings: IPMSettings
    status: QPStatus | None
    used: bool = False
    ahead: int = 0  # the iterations taken at the predicted state d0 = 0 (settings.ahead_iterations)
    ahead_converged: bool = False  # whether they stopped below the tolerances (complementarity, residuals)
    abandoned_at: float = 0.0  # seconds into the preparation at which an iteration ahead past its limit was given up (0: none)
    factorisation_left: bool = False  # whether `prepare_limit` left the first factorisation to the feedback


class _Arrays(list):
    """The nine data arrays of one call as passed to C, with their addresses in `at`."""

    def __init__(self, arrays, at):
        super().__init__(arrays)
        self.at = list(at)


def stage_ipm_source() -> str:
    """The solver's C source with `_stage_ipm.h` inlined: one translation unit (its hash keys the cache)."""
    pkg = resources.files("passivempc")
    header = pkg.joinpath("_stage_ipm.h").read_text()
    source = pkg.joinpath("_stage_ipm.c").read_text()
    include = '#include "_stage_ipm.h"\n'
    if include not in source:
        raise PassiveMPCError("_stage_ipm.c does not include _stage_ipm.h")
    return source.replace(include, header, 1)


def dims_flags(nx: int, nu: int, ne: int) -> tuple[str, str, str]:
    return (f"-DNX={nx}", f"-DNU={nu}", f"-DNE={ne}")


def build_library(nx: int, nu: int, ne: int, *, flags: Sequence[str] = DEFAULT_FLAGS, compile: CompileOptions | None = None) -> CompileReport:
    """Compile (or find in the cache) the library for one shape without loading it."""
    compile = CompileOptions() if compile is None else compile
    opts = CompileOptions(compiler=compile.compiler, flags=tuple(flags), cache_dir=compile.cache_dir, timeout=compile.timeout)
    # -pthread: the horizon split's helper thread (IPMSettings.threads = 2)
    return compile_library(stage_ipm_source(), opts, prefix="pmpc_ipm", extra_flags=(*dims_flags(nx, nu, ne), "-pthread"))


def _load(library: Path | str, nx: int, nu: int, ne: int) -> ctypes.CDLL:
    """Load a compiled library and check that it was built for (nx, nu, ne) and that the structs match."""
    lib = ctypes.CDLL(str(library))
    c_int_p, c_long_p = ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_long)
    try:
        lib.pmpc_ipm_dims.restype = None
        lib.pmpc_ipm_dims.argtypes = [c_int_p] * 3
        lib.pmpc_ipm_struct_sizes.restype = None
        lib.pmpc_ipm_struct_sizes.argtypes = [c_long_p] * 2
        lib.pmpc_ipm_default_settings.restype = None
        lib.pmpc_ipm_default_settings.argtypes = [ctypes.POINTER(_Settings)]
        lib.pmpc_ipm_work_size.restype = ctypes.c_long
        lib.pmpc_ipm_work_size.argtypes = [ctypes.c_long]
        for name in ("pmpc_ipm_solve", "pmpc_ipm_prepare", "pmpc_ipm_feedback"):
            getattr(lib, name).restype = ctypes.c_int
    except AttributeError as exc:
        raise PassiveMPCError(f"{library} is not a StageIPM library of this version ({exc})") from exc
    d = [ctypes.c_int(-1) for _ in range(3)]
    lib.pmpc_ipm_dims(*(ctypes.byref(x) for x in d))
    got = tuple(x.value for x in d)
    if got != (nx, nu, ne):
        raise PassiveMPCError(
            f"{library} was compiled for nx={got[0]}, nu={got[1]}, ne={got[2]}; the problem has nx={nx}, nu={nu}, ne={ne}"
        )
    sizes = [ctypes.c_long(-1) for _ in range(2)]
    lib.pmpc_ipm_struct_sizes(*(ctypes.byref(x) for x in sizes))
    if (sizes[0].value, sizes[1].value) != (ctypes.sizeof(_Settings), ctypes.sizeof(_Info)):
        raise PassiveMPCError(
            f"{library}: pmpc_ipm_settings/pmpc_ipm_info have {sizes[0].value}/{sizes[1].value} bytes, "
            f"the binding's mirrors {ctypes.sizeof(_Settings)}/{ctypes.sizeof(_Info)}"
        )
    return lib


def library_default_settings(lib: ctypes.CDLL) -> IPMSettings:
    """`pmpc_ipm_default_settings` of a loaded library, as IPMSettings."""
    st = _Settings()
    lib.pmpc_ipm_default_settings(ctypes.byref(st))
    return st.to_settings()


class StageIPMSolver:
    """The compiled solver for one problem shape: N intervals, nx states (with z), nu inputs, terminal indices.

    `flags`: the compiler flags of the solver's C code (with -DNX/-DNU/-DNE added);
    `compile`: the compiler and cache folder (its flags are not used; None: the defaults).
    """

    def __init__(self, N: int, nx: int, nu: int, terminal_index, *, flags: Sequence[str] = DEFAULT_FLAGS,
                 compile: CompileOptions | None = None):
        self._shape(N, nx, nu, terminal_index)
        self.flags = tuple(flags)
        self.compile_report: CompileReport = build_library(self.nx, self.nu, self.ne, flags=self.flags, compile=compile)
        if not self.compile_report.compiled:
            raise PassiveMPCError(
                f"StageIPM needs a C compiler: {self.compile_report.message}. Use SQP() with HPIPM (qp=None) instead"
            )
        self._setup(_load(self.compile_report.library, self.nx, self.nu, self.ne))

    @classmethod
    def from_library(cls, library: Path | str, N: int, nx: int, nu: int, terminal_index) -> StageIPMSolver:
        """A solver on an already compiled library (its sizes are checked against the shape)."""
        self = cls.__new__(cls)
        self._shape(N, nx, nu, terminal_index)
        self.flags = ()
        self.compile_report = CompileReport(True, True, Path(library), 0.0, f"loaded {Path(library).name}")
        self._setup(_load(library, self.nx, self.nu, self.ne))
        return self

    def _shape(self, N, nx, nu, terminal_index):
        for name, value, minimum in (("N", N, 1), ("nx", nx, 1), ("nu", nu, 1)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
                raise InvalidArgumentError(f"StageIPMSolver({name}={value!r}) must be an integer >= {minimum}")
        self.N, self.nx, self.nu = int(N), int(nx), int(nu)
        idx = np.asarray(terminal_index)
        if idx.ndim != 1 or (idx.size and not np.issubdtype(idx.dtype, np.integer)):
            raise InvalidArgumentError(f"StageIPMSolver(terminal_index={terminal_index!r}) must be a 1-D sequence of integers")
        if idx.size and (idx.min() < 0 or idx.max() >= self.nx or len(np.unique(idx)) != idx.size):
            raise InvalidArgumentError(
                f"StageIPMSolver(terminal_index={idx.tolist()!r}) must be distinct state indices in 0..{self.nx - 1}"
            )
        self.eidx = np.ascontiguousarray(idx, dtype=np.intc)
        self.ne = len(self.eidx)
        self.nv = self.N * (self.nx + self.nu) + self.nx

    def _setup(self, lib: ctypes.CDLL):
        N, nx, nu, ne, nv = self.N, self.nx, self.nu, self.ne, self.nv
        self._lib = lib
        self.default_settings = library_default_settings(lib)
        self._sizes = {
            "H": N * (nx + nu) ** 2 + nx * nx, "g": nv, "A": N * nx * nx, "B": N * nx * nu, "c": N * nx,
            "lb": nv, "ub": nv, "d0": nx, "e": ne,
        }
        work = int(lib.pmpc_ipm_work_size(N))

        def arr(n, dtype=np.float64, out=False):
            return ndpointer(dtype=dtype, ndim=1, shape=(n,), flags=("C_CONTIGUOUS", "WRITEABLE") if out else "C_CONTIGUOUS")

        # the work and output arrays are the solver's own; an empty terminal equality still passes one entry
        self._ne1 = max(ne, 1)
        argtypes = [
            ctypes.c_long, *(arr(self._sizes[n]) for n in ("H", "g", "A", "B", "c", "lb", "ub")),
            ctypes.c_void_p, ctypes.c_void_p, arr(self._sizes["d0"]),
            arr(self._ne1, np.intc), arr(self._ne1),
            arr(nv, out=True), arr(2 * nv, out=True), arr(N * nx, out=True), arr(self._ne1, out=True),
            ctypes.POINTER(_Settings), ctypes.POINTER(_Info), arr(work, out=True),
        ]
        for name in ("pmpc_ipm_solve", "pmpc_ipm_prepare", "pmpc_ipm_feedback"):
            getattr(lib, name).argtypes = argtypes
        self._solve, self._prepare, self._feedback = lib.pmpc_ipm_solve, lib.pmpc_ipm_prepare, lib.pmpc_ipm_feedback
        # the same three functions called with addresses (`_call`: the arrays are checked before)
        by_address = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_long, *[ctypes.c_void_p] * (len(argtypes) - 1))
        self._by_address = {f.__name__: ctypes.cast(f, by_address) for f in (self._solve, self._prepare, self._feedback)}
        self._zero_d0 = np.zeros(nx)
        lib.pmpc_ipm_max_threads.restype = ctypes.c_int
        lib.pmpc_ipm_max_threads.argtypes = []
        self.max_threads = int(lib.pmpc_ipm_max_threads())  # the largest IPMSettings.threads this library uses
        # the C address of pmpc_ipm_run_chunks (a loop over the horizon on the caller and the helper
        # thread; see _stage_ipm.h), for the SQP's linearisation and step; None without a helper (or in
        # an older version's source, which benchmarks/ipm_sources.py compiles with this binding)
        has_runner = self.max_threads > 1 and hasattr(lib, "pmpc_ipm_run_chunks")
        self.chunk_runner: int | None = ctypes.cast(lib.pmpc_ipm_run_chunks, ctypes.c_void_p).value if has_runner else None
        self._prepared: PreparedQP | None = None  # the preparation the work array holds
        self._work = np.zeros(work)
        self._eidx1 = np.zeros(self._ne1, dtype=np.intc)
        self._eidx1[:ne] = self.eidx
        self._pi = np.zeros(N * nx)
        self._nu = np.zeros(self._ne1)
        self._c_settings: tuple[IPMSettings, _Settings] | None = None
        self._soft_checked: tuple | None = None
        # per data argument (H, g, A, B, c, lb, ub, d0, e): the caller's array last seen there, its flat
        # float64 form passed to C (the caller's own memory) and that form's address; None: not kept
        self._seen: list[tuple | None] = [None] * 9
        # the addresses of the binding's own arrays, taken once
        self._own_at = (self._eidx1.ctypes.data, self._pi.ctypes.data, self._nu.ctypes.data, self._work.ctypes.data)

    def prepare(self, H, g, A, B, c, lb, ub, e, *, multipliers0=None, settings: IPMSettings | None = None,
                soft_linear=None, soft_quadratic=None, time_limit: float | None = None,
                ahead_iterations: int | None = None, prepare_limit: float | None = None, d0=None,
                copy_multipliers0: bool = True) -> PreparedQP:
        """The part of a solve that does not need the initial state d0: the set-up and the first
        interior-point iteration's Riccati factorisation (arguments as for `solve`). The work array
        holds it until the next call of this solver; `solve(..., prepared=...)` with the same
        arrays and d0 finishes it, with a result identical to a solve in one call. `time_limit`,
        `ahead_iterations` and `prepare_limit` (None: the settings') override those settings for this call: with
        `ahead_iterations` > 0 the preparation first iterates at the predicted state d0 = 0 (see
        `IPMSettings`), and the solve that finishes it then solves the same QP to the same tolerances
        rather than to the bit. `d0`: the predicted initial state those iterations take (None: zeros);
        a preparation without them does not read it. `copy_multipliers0`: as for `solve`."""
        t_enter = time.perf_counter()  # prepare_limit counts from here, not from the C call after the checks
        d0 = self._zero_d0 if d0 is None else d0
        settings, arrays, soft, v, lam = self._arguments(H, g, A, B, c, lb, ub, d0, e, multipliers0, settings,
                                                         soft_linear, soft_quadratic, copy_multipliers0)
        info = _Info()
        if prepare_limit is not None:  # 0: none
            limit = _time_limit(prepare_limit, "prepare_limit")
            prepare_limit = max(limit - (time.perf_counter() - t_enter), 1e-9) if limit > 0.0 else 0.0
        code = self._call(self._prepare, arrays, soft, v, lam, settings, info, time_limit, ahead_iterations, prepare_limit)
        ahead = int(info.iterations)
        self._prepared = PreparedQP(
            data=(H, g, A, B, c, lb, ub, e, soft_linear, soft_quadratic), arrays=arrays, soft=soft, v=v, lam=lam,
            settings=settings, status=None if code == 0 else QPStatus(code), ahead=ahead,
            ahead_converged=ahead > 0 and code == 0 and info.mu <= settings.optimality_tol and info.residual <= settings.tol,
            abandoned_at=float(info.abandoned_at), factorisation_left=bool(info.factorisation_left),
        )
        return self._prepared

    def solve(self, H, g, A, B, c, lb, ub, d0, e, *, multipliers0=None, settings: IPMSettings | None = None,
              soft_linear=None, soft_quadratic=None, prepared: PreparedQP | None = None,
              time_limit: float | None = None, copy_multipliers0: bool = True) -> StageQPResult:
        """Solve the QP (data as described in _stage_ipm.h, column-major blocks stacked), from the zero
        step and the bound multipliers `multipliers0` (2 nv, lower then upper; None: zeros, i.e.
        the floor `settings.multiplier_min`). `settings`: None for `IPMSettings`'s defaults.
        `soft_linear`/`soft_quadratic` (nv each, or None: every bound hard): the weights of the
        entries whose bounds are soft (linear > 0). `prepared`: this solver's last `prepare` of the
        same arrays (the very objects; only d0 is new, and `settings` may differ in `time_limit`
        alone); `multipliers0` is then not read again. `time_limit` (None: the settings') overrides
        `settings.time_limit` for this call without building new settings. `copy_multipliers0`: False
        lets the solver take `multipliers0` as the array it iterates on and returns as the result's
        `multipliers` (a float64 array of 2 nv entries, C-contiguous, that the caller built for
        this call and does not read again; otherwise it is copied as with True)."""
        if prepared is not None:
            return self._finish(prepared, H, g, A, B, c, lb, ub, d0, e, settings, soft_linear, soft_quadratic, time_limit)
        settings, arrays, soft, v, lam = self._arguments(H, g, A, B, c, lb, ub, d0, e, multipliers0, settings,
                                                         soft_linear, soft_quadratic, copy_multipliers0)
        self._prepared = None  # the solve overwrites the work array
        info = _Info()
        code = self._call(self._solve, arrays, soft, v, lam, settings, info, time_limit)
        return self._result(code, info, v, lam)

    def _finish(self, prepared, H, g, A, B, c, lb, ub, d0, e, settings, soft_linear, soft_quadratic, time_limit) -> StageQPResult:
        if prepared is not self._prepared or prepared.used:
            raise InvalidArgumentError(
                "StageIPMSolver.solve(prepared=...) is not this solver's last preparation, or it was used; prepare again"
            )
        data = (H, g, A, B, c, lb, ub, e, soft_linear, soft_quadratic)
        if any(a is not b for a, b in zip(data, prepared.data)):
            raise InvalidArgumentError("StageIPMSolver.solve(prepared=...) was given other QP data than the preparation's; "
                                       "pass the same arrays (only d0 may change)")
        settings = prepared.settings if settings is None else settings
        if settings is not prepared.settings and _but_time_limit(settings) != _but_time_limit(prepared.settings):
            raise InvalidArgumentError("StageIPMSolver.solve(prepared=...): the settings differ from the preparation's "
                                       "in more than time_limit and ahead_iterations")
        d0 = np.ascontiguousarray(d0, dtype=float).reshape(-1)
        if d0.size != self._sizes["d0"]:
            raise InvalidArgumentError(f"StageIPMSolver.solve(d0=...) has {d0.size} entries; expected {self._sizes['d0']}")
        prepared.used = True
        self._prepared = None
        arrays = _Arrays([*prepared.arrays[:7], d0, prepared.arrays[8]],
                         [*prepared.arrays.at[:7], d0.ctypes.data, prepared.arrays.at[8]])
        info = _Info()
        code = self._call(self._feedback, arrays, prepared.soft, prepared.v, prepared.lam, settings, info, time_limit, 0)
        res = self._result(code, info, prepared.v, prepared.lam)
        if prepared.ahead:
            res = dataclasses.replace(res, iterations=res.iterations + prepared.ahead, ahead_iterations=prepared.ahead)
        return res

    def _call(self, fn, arrays, soft, v, lam, settings: IPMSettings, info: _Info, time_limit=None, ahead=None,
              prepare_limit=None) -> int:
        """Call entry point `fn` (`_solve`, `_prepare` or `_feedback`) by addresses: `arrays` the nine
        data arrays as `_arguments` returns them (flat float64, C-contiguous, of this solver's
        lengths; an `_Arrays` carries their addresses), `soft` None or its two checked arrays, `v` and
        `lam` of nv and 2 nv entries."""
        if self._c_settings is None or self._c_settings[0] is not settings:
            self._c_settings = (settings, _Settings.of(settings))
        mirror = self._c_settings[1]  # the per-call fields are set on it (no new mirror per call)
        mirror.time_limit = settings.time_limit if time_limit is None else _time_limit(time_limit)
        mirror.ahead_iterations = settings.ahead_iterations if ahead is None else _ahead(ahead)
        mirror.prepare_limit = settings.prepare_limit if prepare_limit is None else _time_limit(prepare_limit, "prepare_limit")
        at = arrays.at if isinstance(arrays, _Arrays) else [a.ctypes.data for a in arrays]
        if soft is None:
            soft_at = (None, None)
        else:
            soft_at = self._soft_checked[3] if self._soft_checked is not None and self._soft_checked[2] is soft else (
                soft[0].ctypes.data, soft[1].ctypes.data)
        eidx_at, pi_at, nu_at, work_at = self._own_at
        return self._by_address[fn.__name__](
            self.N, *at[:7], *soft_at, at[7], eidx_at, at[8], v.ctypes.data, lam.ctypes.data, pi_at, nu_at,
            ctypes.byref(mirror), ctypes.byref(info), work_at,
        )

    def _flat(self, i: int, name: str, a) -> tuple[np.ndarray, int]:
        """Data argument i (`name`) as the flat float64 C-contiguous array passed to C, and its address.
        The caller's array seen at this position at the last call is not converted or checked again
        if it was passed without a copy then (its flat form is a view of its memory, so a later call
        reads what it holds at that time: the linearisation's output buffers, rewritten for every
        QP of a loop); a converted copy is made again at every call."""
        seen = self._seen[i]
        if seen is not None and seen[0] is a:
            return seen[1], seen[2]
        flat = np.ascontiguousarray(a, dtype=float).reshape(-1)
        if flat.size != self._sizes[name]:
            raise InvalidArgumentError(f"StageIPMSolver.solve({name}=...) has {flat.size} entries; expected {self._sizes[name]}")
        at = flat.ctypes.data
        own = isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous and a.ctypes.data == at
        self._seen[i] = (a, flat, at) if own else None
        return flat, at

    def _result(self, code: int, info: _Info, v, lam) -> StageQPResult:
        status = QPStatus(code)
        return StageQPResult(
            status=status, iterations=int(info.iterations), step=v, multipliers=lam,
            costates=self._pi.reshape(self.N, self.nx).copy(), terminal=self._nu[: self.ne].copy(),
            mu=float(info.mu), stationarity=float(info.stationarity), residual=float(info.residual),
            message=status.message, gradient_scale=float(info.gradient_scale), initial_residual=float(info.initial_residual),
            last_iteration_end=float(info.last_iteration_end), abandoned_at=float(info.abandoned_at),
        )

    def _arguments(self, H, g, A, B, c, lb, ub, d0, e, multipliers0, settings, soft_linear, soft_quadratic,
                   copy_multipliers0: bool = True):
        """The checked, contiguous arguments of one solve or preparation: (settings, arrays, soft, v, lam).
        `lam` is a copy of `multipliers0` unless `copy_multipliers0` is False and it is a flat C-contiguous
        float64 array already (the caller's warm start built for this call: a copy of 2 nv entries, 0.3 MB
        at N = 1750, saved)."""
        if settings is None:
            settings = IPMSettings()
        elif not isinstance(settings, IPMSettings):
            raise InvalidArgumentError(f"StageIPMSolver.solve(settings={settings!r}) must be an IPMSettings")
        if settings.threads > self.max_threads:
            raise InvalidArgumentError(
                f"IPMSettings(threads={settings.threads}): this library has no helper thread "
                "(it was built without POSIX threads); use threads=1")
        nv = self.nv
        names = ("H", "g", "A", "B", "c", "lb", "ub", "d0", "e")
        flats = [self._flat(i, name, a) for i, (name, a) in enumerate(zip(names, (H, g, A, B, c, lb, ub, d0, e)))]
        arrays = _Arrays([f for f, _ in flats], [at for _, at in flats])
        if self.ne == 0:
            arrays[8] = np.zeros(1)
            arrays.at[8] = arrays[8].ctypes.data
        soft = None
        if (soft_linear is None) != (soft_quadratic is None):
            raise InvalidArgumentError("StageIPMSolver.solve(): give both soft_linear and soft_quadratic, or neither")
        if soft_linear is not None:
            checked = self._soft_checked
            if checked is None or checked[0] is not soft_linear or checked[1] is not soft_quadratic:
                soft = [np.ascontiguousarray(a, dtype=float).reshape(-1) for a in (soft_linear, soft_quadratic)]
                for name, a in zip(("soft_linear", "soft_quadratic"), soft):
                    if a.size != nv or not np.all(np.isfinite(a)) or np.any(a < 0):
                        raise InvalidArgumentError(
                            f"StageIPMSolver.solve({name}=...) must have {nv} finite entries >= 0; got {a.size}"
                        )
                # the caller's arrays, their checked copies and those copies' addresses: the same arrays
                # again (every QP of a loop) are neither converted nor checked again
                self._soft_checked = checked = (soft_linear, soft_quadratic, soft, (soft[0].ctypes.data, soft[1].ctypes.data))
            soft = checked[2]
        v = np.zeros(nv)  # the primal start: the zero step
        if multipliers0 is None:
            lam = np.zeros(2 * nv)
        elif (not copy_multipliers0 and isinstance(multipliers0, np.ndarray) and multipliers0.dtype == np.float64
              and multipliers0.ndim == 1 and multipliers0.flags.c_contiguous and multipliers0.flags.writeable):
            lam = multipliers0
        else:
            lam = np.array(multipliers0, dtype=float).reshape(-1)
        if lam.size != 2 * nv:
            raise InvalidArgumentError(f"StageIPMSolver.solve(multipliers0=...) has {lam.size} entries; expected {2 * nv}")
        return settings, arrays, soft, v, lam
