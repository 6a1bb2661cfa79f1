"""C code generation of CasADi functions, compiled once and cached on disk.

The generated source is hashed (with the compiler, flags, CasADi version and the CPU, since the
default flags build for this CPU: ``-O3 -march=native``); a library with
that hash in the cache folder is loaded instead of compiling again, so a second construction of
the same problem is instant and a changed problem compiles anew. Where no C compiler exists or
compilation fails, the CasADi functions are used as they are (its virtual machine, slower) and
the report says why.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from ._errors import InvalidArgumentError

__all__ = ["CompileOptions", "CompileReport", "NativeFunction", "compile_functions", "compile_library", "default_cache_dir"]


def default_cache_dir() -> Path:
    """``$PASSIVEMPC_CACHE`` if set, else ``~/.cache/passivempc``."""
    env = os.environ.get("PASSIVEMPC_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "passivempc"


@functools.lru_cache(maxsize=None)
def _cpuinfo() -> dict[str, str]:
    """The first "model name" and "flags" lines of /proc/cpuinfo (empty where there is none)."""
    found = {}
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                key = line.split(":", 1)[0].strip()
                if key in ("model name", "flags") and key not in found:
                    found[key] = line.strip()
                if len(found) == 2:
                    break
    except OSError:
        pass
    return found


def cpu_model() -> str:
    """The CPU's model name (for reports)."""
    line = _cpuinfo().get("model name")
    return line.split(":", 1)[1].strip() if line else platform.processor() or "unknown"


@functools.lru_cache(maxsize=None)
def cpu_signature() -> str:
    """The CPU's model and instruction-set flags: part of every cache key, as code built with
    ``-march=native`` must not be loaded on another CPU (a shared cache, a cluster's workers)."""
    found = _cpuinfo()
    return " | ".join(found.values()) or f"{platform.processor()} {platform.machine()}"


@dataclass(frozen=True)
class CompileOptions:
    """How to compile: the C compiler command, its flags, and the cache folder (None: the default).

    The default flags build for this CPU (``-march=native``): measured on the arm at N = 1750,
    the linearisation of all 1750 intervals takes 1.27 ms instead of 1.84 ms with ``-O2``;
    compiling takes the same time (about 1.5 s). Pass ``flags=("-O2",)`` for a library that
    other CPUs of the same architecture can load.
    """

    compiler: str = "cc"
    flags: tuple[str, ...] = ("-O3", "-march=native")
    cache_dir: Path | None = None

    def __post_init__(self):
        if not isinstance(self.flags, tuple):
            object.__setattr__(self, "flags", tuple(self.flags))
        if not self.compiler:
            raise InvalidArgumentError("compiler='' is empty; name a C compiler command such as 'cc' or 'gcc'")


@dataclass(frozen=True)
class CompileReport:
    """What happened: ``compiled`` (native code in use), ``cache_hit``, the library path, seconds, a message."""

    compiled: bool
    cache_hit: bool
    library: Path | None
    seconds: float
    message: str
    functions: tuple[str, ...] = field(default=())


def compile_library(source: str, options: CompileOptions, *, prefix: str, extra_flags: Sequence[str] = (), names: tuple[str, ...] = ()) -> CompileReport:
    """Compile C ``source`` into a shared library in the cache (keyed by source, compiler, flags, CPU)."""
    t0 = time.perf_counter()
    compiler = shutil.which(options.compiler)
    if compiler is None:
        return CompileReport(
            False, False, None, 0.0,
            f"no C compiler {options.compiler!r} on PATH; install gcc or pass CompileOptions(compiler=...)", names,
        )
    flags = [*options.flags, *extra_flags]
    key = hashlib.sha256("\0".join([source, options.compiler, *flags, ca.__version__, cpu_signature()]).encode()).hexdigest()[:20]
    cache = Path(options.cache_dir) if options.cache_dir is not None else default_cache_dir()
    library = cache / f"{prefix}_{key}.so"
    hit = library.exists()
    if not hit:
        try:
            cache.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=cache) as tmp:
                src = Path(tmp) / f"{prefix}.c"
                src.write_text(source)
                out = Path(tmp) / library.name
                proc = subprocess.run([compiler, *flags, "-fPIC", "-shared", str(src), "-o", str(out), "-lm"], capture_output=True, text=True)
                if proc.returncode != 0:
                    return CompileReport(False, False, None, time.perf_counter() - t0, f"compilation failed ({proc.stderr.strip()[-300:]})", names)
                os.replace(out, library)  # atomic: a concurrent process sees all or nothing
        except OSError as exc:
            return CompileReport(
                False, False, None, time.perf_counter() - t0, f"cannot write the compile cache {cache} ({exc}); set PASSIVEMPC_CACHE", names,
            )
    seconds = time.perf_counter() - t0
    return CompileReport(True, hit, library, seconds, f"{'loaded cached' if hit else 'compiled'} {library.name} in {seconds:.2f} s", names)


def compile_functions(functions: Sequence[ca.Function], options: CompileOptions, *, prefix: str = "pmpc") -> tuple[list[ca.Function], CompileReport]:
    """Compile ``functions`` into one shared library (cached) and return them loaded from it.

    Where compilation is impossible the functions come back as they are (CasADi's virtual
    machine, slower) and the report says why.
    """
    names = tuple(f.name() for f in functions)
    gen = ca.CodeGenerator(f"{prefix}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    report = compile_library(gen.dump(), options, prefix=prefix, names=names)
    if not report.compiled:
        msg = f"{report.message}: using CasADi's virtual machine (slower)"
        return list(functions), CompileReport(False, False, None, report.seconds, msg, names)
    return [ca.external(name, str(report.library)) for name in names], report


class NativeFunction:
    """Call one function of a CasADi-generated library directly (ctypes), on numpy buffers.

    Dense inputs and outputs only; the output arrays are allocated once and overwritten by each
    call (copy them to keep a result). This skips CasADi's per-call conversions, which cost
    milliseconds for the megabytes of QP data of a long horizon.
    """

    def __init__(self, function: ca.Function, library: Path):
        self.name = function.name()
        for i in range(function.n_in()):
            if not function.sparsity_in(i).is_dense():
                raise InvalidArgumentError(f"NativeFunction({self.name!r}): input {i} is sparse; densify it")
        for i in range(function.n_out()):
            if not function.sparsity_out(i).is_dense():
                raise InvalidArgumentError(f"NativeFunction({self.name!r}): output {i} is sparse; densify it")
        self._lib = ctypes.CDLL(str(library))
        fn = getattr(self._lib, self.name)
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        self._fn = fn
        sz = [ctypes.c_longlong() for _ in range(4)]
        getattr(self._lib, f"{self.name}_work")(*[ctypes.byref(s) for s in sz])
        n_arg, n_res, n_iw, n_w = (max(int(s.value), 1) for s in sz)
        self._in_sizes = [function.numel_in(i) for i in range(function.n_in())]
        self.outputs = [np.zeros(function.size_out(i), order="F") for i in range(function.n_out())]
        self._arg = (ctypes.c_void_p * n_arg)()
        self._res = (ctypes.c_void_p * n_res)()
        for i, out in enumerate(self.outputs):
            self._res[i] = out.ctypes.data
        self._iw = np.zeros(n_iw, dtype=np.int64)
        self._w = np.zeros(n_w)

    def __call__(self, *inputs: np.ndarray) -> list[np.ndarray]:
        keep = []  # the contiguous copies must live until the call returns
        for i, (x, size) in enumerate(zip(inputs, self._in_sizes)):
            a = np.ascontiguousarray(x, dtype=float)
            if a.size != size:
                raise InvalidArgumentError(f"{self.name}: input {i} has {a.size} entries; expected {size}")
            keep.append(a)
            self._arg[i] = a.ctypes.data
        if self._fn(self._arg, self._res, self._iw.ctypes.data, self._w.ctypes.data, 0) != 0:
            raise RuntimeError(f"{self.name}: the compiled function reported an error")
        return self.outputs
