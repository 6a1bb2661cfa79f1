"""C code generation of CasADi functions, compiled once and cached on disk.

The generated source is hashed (with the compiler, flags, CasADi version and the CPU, since the
default flags build for this CPU: `-O3 -march=native`); a library with
that hash in the cache folder is loaded instead of compiling again, so a second construction of
the same problem is instant and a changed problem compiles anew. Where no C compiler exists or
compilation fails (or exceeds `CompileOptions.timeout`), the CasADi functions are used as they
are (its virtual machine, slower) and the report says why (`CompileReport.warning()`).

The cache trusts only what it verified: a build compiles in a temporary folder of the cache,
renames the library into place (atomic), then writes `<library>.sha256` (size and SHA-256);
a library is loaded only when it matches that file, and is rebuilt otherwise. Builds of one
entry by several processes take a lock file; leftovers of killed builds are removed after
`STALE_SECONDS`. The compiler is `$CC` (else `cc`) unless `CompileOptions.compiler` names one.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import json
import math
import os
import platform
import shlex
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from ._errors import InvalidArgumentError

try:
    import fcntl
except ImportError:  # Windows: builds of one entry are not serialised (still safe, see compile_library)
    fcntl = None

__all__ = [
    "CompileOptions", "CompileReport", "NativeFunction", "clean_stale_temporaries", "compile_functions", "compile_library",
    "compile_summary", "default_cache_dir", "direct_callables",
]


def default_cache_dir() -> Path:
    """`$PASSIVEMPC_CACHE` if set, else `~/.cache/passivempc`."""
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
    """The CPU's model name (for reports): `cpu_details()["model_name"]`."""
    return cpu_details()["model_name"]


@functools.lru_cache(maxsize=None)
def cpu_details(cpuinfo: str = "/proc/cpuinfo", caches: str = "/sys/devices/system/cpu/cpu0/cache") -> dict:
    """What a timing depends on beyond the model name, which a VM may report alone ("AMD EPYC" for
    CPUs generations apart): the first processor's model name, family, model and stepping
    numbers, the widest vector extension that `-march=native` code uses (`avx512f`, `avx2` or
    None), and the level-2 and level-3 cache sizes of cpu0 in KiB. None where the system does not
    say (another OS, a container without /sys). `cpuinfo` and `caches`: where to read them."""
    fields = {}
    try:
        with open(cpuinfo) as fh:
            for line in fh:
                if not line.strip():
                    break  # the first processor's block only
                key, _, value = line.partition(":")
                fields[key.strip()] = value.strip()
    except OSError:
        pass
    number = lambda key: int(fields[key]) if fields.get(key, "").isdigit() else None  # noqa: E731
    flags = set(fields.get("flags", "").split())
    vector = next((f for f in ("avx512f", "avx2") if f in flags), None) if flags else None
    sizes = {}
    for index in sorted(Path(caches).glob("index*")):
        try:
            level = int((index / "level").read_text())
            kind = (index / "type").read_text().strip()
            size = (index / "size").read_text().strip()
        except (OSError, ValueError):
            continue
        if kind in ("Unified", "Data") and level in (2, 3) and size[:-1].isdigit():
            sizes[level] = int(size[:-1]) * {"K": 1, "M": 1024}.get(size[-1], 0) or None
    name = fields.get("model name") or platform.processor() or "unknown"
    return {"model_name": name, "family": number("cpu family"), "model": number("model"),
            "stepping": number("stepping"), "vector": vector, "l2_kib": sizes.get(2), "l3_kib": sizes.get(3)}


def describe_cpu(details: dict | None = None) -> str:
    """`cpu_details()` in one line, e.g. "AMD EPYC (family 25, model 1, stepping 1; avx2; L2 512 KiB,
    L3 32768 KiB)"; the parts the system did not give are left out."""
    d = cpu_details() if details is None else details
    ids = ", ".join(f"{k} {d[k]}" for k in ("family", "model", "stepping") if d.get(k) is not None)
    parts = [p for p in (ids, d.get("vector") or ("no avx2" if d.get("family") is not None else ""),
                         ", ".join(f"L{n} {d[k]} KiB" for n, k in ((2, "l2_kib"), (3, "l3_kib")) if d.get(k))) if p]
    return f"{d['model_name']} ({'; '.join(parts)})" if parts else d["model_name"]


@functools.lru_cache(maxsize=None)
def cpu_signature() -> str:
    """The CPU's model and instruction-set flags: part of every cache key, as code built with
    `-march=native` must not be loaded on another CPU (a shared cache, a cluster's workers)."""
    found = _cpuinfo()
    return " | ".join(found.values()) or f"{platform.processor()} {platform.machine()}"


_TMP_PREFIX = ".pmpc-tmp-"  # the temporary folders of builds in progress (or killed) in the cache
STALE_SECONDS = 600.0  # a temporary folder untouched for longer is the leftover of an interrupted build
_LOCKING = fcntl is not None  # builds of one cache entry take a lock file (safety does not depend on it)


@dataclass(frozen=True)
class CompileOptions:
    """How to compile generated C code: the compiler command, its flags, the cache folder and the time limit.

    Taken by `Ipopt(compile=...)`, `MultipleShooting(compile=...)` and the SQP; where no compiler
    works, the functions run in CasADi's virtual machine and the `CompileReport` says why. The
    library is cached on disk under a hash of the source, compiler, flags, CasADi version and CPU.

    The default flags build for this CPU (`-march=native`): measured on the arm at N = 1750,
    the linearisation of all 1750 intervals takes 1.27 ms instead of 1.84 ms with `-O2`;
    compiling takes the same time (about 1.5 s). Pass `flags=("-O2",)` for a library that
    other CPUs of the same architecture can load.

    **Parameters**

    - `compiler`: the C compiler command; None (the default) uses `$CC` where it is set, else `cc`;
      an explicit command (which may carry arguments, e.g. `"ccache gcc"`) wins over `$CC`.
    - `flags`: the compiler flags; default ("-O3", "-march=native").
    - `cache_dir`: the cache folder; None (the default): `$PASSIVEMPC_CACHE` if set, else
      `~/.cache/passivempc`.
    - `timeout`: the compiler's time limit in seconds, finite and > 0; default 300. A compiler that
      runs longer is killed and the build falls back as when compilation fails.

    **Raises**

    - `InvalidArgumentError`: if `compiler` is an empty or non-string command, or `timeout` is not a
      finite number > 0.
    """

    compiler: str | None = None
    flags: tuple[str, ...] = ("-O3", "-march=native")
    cache_dir: Path | None = None
    timeout: float = 300.0

    def __post_init__(self):
        if not isinstance(self.flags, tuple):
            object.__setattr__(self, "flags", tuple(self.flags))
        if self.compiler is not None and (not isinstance(self.compiler, str) or not self.compiler.strip()):
            raise InvalidArgumentError(
                f"compiler={self.compiler!r} is not a C compiler command; name one such as 'cc' or 'gcc', or pass None ($CC, else cc)"
            )
        t = self.timeout
        if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)) or not math.isfinite(t) or t <= 0:
            raise InvalidArgumentError(
                f"CompileOptions(timeout={t!r}) must be a finite number of seconds > 0; pass e.g. timeout=300 (the default)"
            )
        object.__setattr__(self, "timeout", float(t))

    def compiler_command(self) -> tuple[str, str]:
        """The compiler command in use and where it came from: `compiler=`, `$CC` or the default `cc`."""
        if self.compiler is not None:
            return self.compiler.strip(), "compiler="
        env = os.environ.get("CC", "").strip()
        return (env, "$CC") if env else ("cc", "default")


@dataclass(frozen=True)
class CompileReport:
    """What one compilation did: whether native code is in use, from the cache or built, and if not, why.

    Where no compiled code is in use, `reason` says why in a few words and `fallback` is
    `"casadi-vm"` if the functions run in CasADi's virtual machine instead; `warning()` is the
    one-line message to show the user (None when compiled). `OCPSolver.compile_reports` lists a
    problem's reports; summary.json holds their `compile_summary`.

    **Parameters**

    - `compiled`: native code is in use.
    - `cache_hit`: the library came from the cache (not compiled now).
    - `library`: the path of the shared library, or None.
    - `seconds`: the time the compilation (or the cache look-up) took.
    - `message`: one line saying what happened.
    - `functions`: the names of the compiled functions.
    - `reason`, `fallback`: see above (None when compiled).
    - `rebuilt`: a damaged cache entry was rebuilt.
    """

    compiled: bool
    cache_hit: bool
    library: Path | None
    seconds: float
    message: str
    functions: tuple[str, ...] = field(default=())
    reason: str | None = None
    fallback: str | None = None
    rebuilt: bool = False

    def warning(self) -> str | None:
        """One line for the user where compiled code is unavailable (None when it is in use)."""
        if self.compiled:
            return None
        reason = self.reason or self.message
        cache_problem = reason.startswith("cannot write the compile cache")
        head = f"compiled code unavailable ({reason})" if cache_problem else f"no working C compiler ({reason})"
        fix = "set PASSIVEMPC_CACHE to a writable folder" if cache_problem else "install gcc or set CC"
        if self.fallback == "casadi-vm":
            return f"{head}: the solver runs in CasADi's virtual machine, about 3-7x slower; {fix}"
        return f"{head}: no compiled code; {fix}"


def compile_summary(reports: Iterable[CompileReport | None]) -> dict:
    """For summary.json: `{"compiled": bool, "message": str, "libraries": [...], "cache_hits": int,
    "seconds": float}`; `compiled` is True when every report (None entries are skipped) compiled,
    and `message` is the warning (each distinct one once) or a line saying what was compiled."""
    given = [r for r in reports if r is not None]
    libraries = [str(r.library) for r in given if r.compiled and r.library is not None]
    hits = sum(1 for r in given if r.compiled and r.cache_hit)
    seconds = round(sum(r.seconds for r in given), 3)
    if not given:
        return {"compiled": False, "message": "no compiled code: compilation not used (compile=None)",
                "libraries": [], "cache_hits": 0, "seconds": 0.0}
    warnings = list(dict.fromkeys(w for w in (r.warning() for r in given) if w is not None))
    if warnings:
        return {"compiled": False, "message": " | ".join(warnings), "libraries": libraries, "cache_hits": hits, "seconds": seconds}
    rebuilt = sum(1 for r in given if r.rebuilt)
    msg = f"compiled: {len(given)} librar{'y' if len(given) == 1 else 'ies'} ({hits} from the cache"
    msg += f", {rebuilt} damaged cache entr{'y' if rebuilt == 1 else 'ies'} rebuilt)" if rebuilt else ")"
    return {"compiled": True, "message": msg, "libraries": libraries, "cache_hits": hits, "seconds": seconds}


# ---------------------------------------------------------------- the cache: verified entries only
def _manifest_path(library: Path) -> Path:
    return library.with_name(library.name + ".sha256")


def _digest(path: Path) -> tuple[int, str]:
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            h.update(chunk)
            size += len(chunk)
    return size, h.hexdigest()


def _verify(library: Path) -> tuple[str, str]:
    """("ok" | "missing" | "damaged", why): an entry is trusted only if its checksum file (written
    after the library) gives the library's size and SHA-256."""
    manifest = _manifest_path(library)
    has_lib, has_manifest = library.exists(), manifest.exists()
    if not has_lib and not has_manifest:
        return "missing", "not in the cache"
    if not has_lib:
        return "damaged", "the library is missing, its checksum file is there"
    if not has_manifest:
        return "damaged", "no checksum file: an interrupted build or an older cache"
    try:
        data = json.loads(manifest.read_text())
        size, digest = int(data["size"]), str(data["sha256"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return "damaged", f"unreadable checksum file ({exc})"
    try:
        got_size, got_digest = _digest(library)
    except OSError as exc:
        return "damaged", f"unreadable library ({exc})"
    if got_size != size:
        return "damaged", f"{got_size} bytes, the checksum file says {size}"
    if got_digest != digest:
        return "damaged", "its SHA-256 differs from the checksum file"
    return "ok", ""


@contextlib.contextmanager
def _entry_lock(library: Path, wait: float):
    """A lock file per cache entry, so concurrent builds of one entry compile it once. Where
    locking is unavailable or the holder takes longer than `wait` seconds, the build proceeds
    without it: correctness rests on the atomic renames and the checksums, not on the lock."""
    if not _LOCKING:
        yield False
        return
    try:
        fh = open(library.with_name(f".{library.name}.lock"), "a+b")
    except OSError:
        yield False
        return
    locked = False
    try:
        deadline = time.monotonic() + wait
        while True:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                locked = True
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    break
                time.sleep(0.05)
            except OSError:  # a file system without locks
                break
        yield locked
    finally:
        if locked:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
        fh.close()


def _lock_is_free(lock: Path) -> bool:
    """True where nobody holds `lock` (or it does not exist, or locking is unavailable)."""
    if not _LOCKING or not lock.exists():
        return True
    try:
        with open(lock, "a+b") as fh:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
        return True
    except OSError:
        return False


def clean_stale_temporaries(cache: Path, *, older_than: float = STALE_SECONDS) -> list[Path]:
    """Remove the leftovers of interrupted builds in `cache`: temporary folders and files
    (`.pmpc-tmp-*`, and the `tmp*` folders of older versions holding only .c/.so files) not
    modified for `older_than` seconds and whose entry no running build holds. Returns what was removed."""
    removed = []
    now = time.time()
    try:
        entries = list(os.scandir(cache))
    except OSError:
        return removed
    for entry in entries:
        name = entry.name
        try:
            if now - entry.stat(follow_symlinks=False).st_mtime <= older_than:
                continue
            if name.startswith(_TMP_PREFIX):
                library = name[len(_TMP_PREFIX):].rsplit("-", 1)[0]
                if library and not _lock_is_free(cache / f".{library}.lock"):
                    continue  # a build of that entry is running (a long timeout)
            elif not (name.startswith("tmp") and entry.is_dir(follow_symlinks=False)
                      and all(Path(f).suffix in (".c", ".so") for f in os.listdir(entry.path))):
                continue
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)
            removed.append(Path(entry.path))
        except OSError:  # another process removed it first, or it is not ours to remove
            continue
    return removed


def _run_compiler(argv: list[str], timeout: float) -> tuple[int | None, str]:
    """(return code, stderr); None for a compiler killed after `timeout` seconds. The compiler runs
    in its own process group, so its children (cc1, as, ld, or a wrapper's) are killed with it."""
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _, err = proc.communicate(timeout=timeout)
        return proc.returncode, err
    except BaseException as exc:
        if hasattr(os, "killpg"):
            with contextlib.suppress(OSError):
                os.killpg(proc.pid, signal.SIGKILL)
        with contextlib.suppress(OSError):
            proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.communicate(timeout=10)
        if isinstance(exc, subprocess.TimeoutExpired):
            return None, ""
        raise


def compile_library(source: str, options: CompileOptions, *, prefix: str, extra_flags: Sequence[str] = (), names: tuple[str, ...] = ()) -> CompileReport:
    """Compile C `source` into a shared library in the cache (keyed by source, compiler, flags, CPU).

    A cached library is used only after its size and SHA-256 match its checksum file; a damaged
    or unverifiable entry is rebuilt. A build compiles in a temporary folder of the cache, renames
    the library into place (atomic) and then writes the checksum file, so a reader never trusts a
    half-written file, and concurrent builds of one entry (several processes) are safe.
    """
    t0 = time.perf_counter()
    command, origin = options.compiler_command()
    try:
        argv0 = shlex.split(command)
    except ValueError as exc:
        reason = f"C compiler command {command!r} ({origin}) cannot be parsed: {exc}"
        return CompileReport(False, False, None, 0.0, f"{reason}; fix the quoting", names, reason=reason)
    exe = shutil.which(argv0[0]) if argv0 else None
    if exe is None:
        where = " (from $CC)" if origin == "$CC" else ""
        reason = f"no C compiler {command!r}{where} on PATH"
        return CompileReport(
            False, False, None, 0.0, f"{reason}; install gcc, set CC or pass CompileOptions(compiler=...)", names, reason=reason,
        )
    flags = [*options.flags, *extra_flags]
    key = hashlib.sha256("\0".join([source, command, exe, *flags, ca.__version__, cpu_signature()]).encode()).hexdigest()[:20]
    cache = Path(options.cache_dir) if options.cache_dir is not None else default_cache_dir()
    library = cache / f"{prefix}_{key}.so"

    def done(hit: bool, damaged: str | None) -> CompileReport:
        s = time.perf_counter() - t0
        if hit:
            msg = f"loaded cached {library.name} in {s:.2f} s"
        elif damaged:
            msg = f"rebuilt a damaged cache entry {library.name} ({damaged}): compiled in {s:.2f} s"
        else:
            msg = f"compiled {library.name} in {s:.2f} s"
        return CompileReport(True, hit, library, s, msg, names, rebuilt=bool(damaged) and not hit)

    def failed(reason: str, fix: str) -> CompileReport:
        return CompileReport(False, False, None, time.perf_counter() - t0, f"{reason}; {fix}", names, reason=reason)

    state, why = _verify(library)
    if state == "ok":
        return done(True, None)
    damaged = why if state == "damaged" else None
    try:
        cache.mkdir(parents=True, exist_ok=True)
        clean_stale_temporaries(cache)
        with _entry_lock(library, wait=options.timeout + 60.0):
            state, why = _verify(library)  # another process may have built it while this one waited
            if state == "ok":
                return done(True, None)
            if state == "damaged" and damaged is None:
                damaged = why
            with tempfile.TemporaryDirectory(prefix=f"{_TMP_PREFIX}{library.name}-", dir=cache) as tmp:
                src = Path(tmp) / f"{prefix}.c"
                src.write_text(source)
                out = Path(tmp) / library.name
                code, err = _run_compiler([exe, *argv0[1:], *flags, "-fPIC", "-shared", str(src), "-o", str(out), "-lm"], options.timeout)
                if code is None:
                    return failed(
                        f"the C compiler {command!r} did not finish within {options.timeout:g} s (CompileOptions(timeout={options.timeout:g})) and was killed",
                        "pass a larger timeout, or check the compiler (set CC or compiler=)",
                    )
                if code != 0:
                    return failed(f"compilation failed with {command!r} ({err.strip()[-300:]})", "check the compiler (set CC or compiler=)")
                size, digest = _digest(out)
                manifest_tmp = Path(tmp) / "manifest"
                manifest_tmp.write_text(json.dumps({"library": library.name, "size": size, "sha256": digest}) + "\n")
                _manifest_path(library).unlink(missing_ok=True)  # no reader trusts the old checksum with the new file
                os.replace(out, library)  # atomic: a concurrent process sees all or nothing
                os.replace(manifest_tmp, _manifest_path(library))  # last: the entry is trusted from now on
    except OSError as exc:
        return failed(f"cannot write the compile cache {cache} ({exc})", "set PASSIVEMPC_CACHE to a writable folder")
    return done(False, damaged)


def compile_functions(functions: Sequence[ca.Function], options: CompileOptions, *, prefix: str = "pmpc",
                      extra_source: str = "") -> tuple[list[ca.Function], CompileReport]:
    """Compile `functions` into one shared library (cached) and return them loaded from it.

    `extra_source`: C code appended to the generated code, in the same translation unit (it may
    call the generated functions; its own exported functions are loaded with ctypes from
    `report.library`). Where compilation is impossible the functions come back as they are
    (CasADi's virtual machine, slower) and the report says why (`report.warning()` is the line for
    the user).
    """
    names = tuple(f.name() for f in functions)
    gen = ca.CodeGenerator(f"{prefix}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    source = gen.dump() + ("\n" + extra_source if extra_source else "")
    report = compile_library(source, options, prefix=prefix, names=names)
    if not report.compiled:
        msg = f"{report.message}: using CasADi's virtual machine (slower)"
        return list(functions), CompileReport(False, False, None, report.seconds, msg, names, reason=report.reason, fallback="casadi-vm")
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
        # their addresses taken once (a.ctypes.data costs about a microsecond per array and call)
        self._iw_at, self._w_at = self._iw.ctypes.data, self._w.ctypes.data

    def __call__(self, *inputs: np.ndarray) -> list[np.ndarray]:
        keep = []  # the contiguous copies must live until the call returns
        for i, (x, size) in enumerate(zip(inputs, self._in_sizes)):
            a = np.ascontiguousarray(x, dtype=float)
            if a.size != size:
                raise InvalidArgumentError(f"{self.name}: input {i} has {a.size} entries; expected {size}")
            keep.append(a)
            self._arg[i] = a.ctypes.data
        if self._fn(self._arg, self._res, self._iw_at, self._w_at, 0) != 0:
            raise RuntimeError(f"{self.name}: the compiled function reported an error")
        return self.outputs


def direct_callables(functions: Sequence[ca.Function], report: CompileReport | None) -> list:
    """`functions` with `NativeFunction`'s calling convention (inputs as flat arrays in CasADi's
    column-major order, a list of arrays out): called directly in `report`'s library where it
    compiled (`compile_functions` put them there), else evaluated in CasADi's virtual machine."""
    if report is not None and report.compiled:
        return [NativeFunction(f, report.library) for f in functions]

    def in_vm(f: ca.Function):
        def call(*inputs):
            args = [np.asarray(x, dtype=float).reshape(f.size_in(i), order="F") for i, x in enumerate(inputs)]
            return [np.asarray(o) for o in f.call(args)]
        return call

    return [in_vm(f) for f in functions]
