"""C code generation of CasADi functions, compiled once and cached on disk.

The generated source is hashed (with the compiler, flags and CasADi version); a library with
that hash in the cache folder is loaded instead of compiling again, so a second construction of
the same problem is instant and a changed problem compiles anew. Where no C compiler exists or
compilation fails, the CasADi functions are used as they are (its virtual machine, slower) and
the report says why.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca

from ._errors import InvalidArgumentError

__all__ = ["CompileOptions", "CompileReport", "compile_functions", "default_cache_dir"]


def default_cache_dir() -> Path:
    """``$PASSIVEMPC_CACHE`` if set, else ``~/.cache/passivempc``."""
    env = os.environ.get("PASSIVEMPC_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "passivempc"


@dataclass(frozen=True)
class CompileOptions:
    """How to compile: the C compiler command, its flags, and the cache folder (None: the default)."""

    compiler: str = "cc"
    flags: tuple[str, ...] = ("-O2",)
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


def compile_functions(functions: Sequence[ca.Function], options: CompileOptions, *, prefix: str = "pmpc") -> tuple[list[ca.Function], CompileReport]:
    """Compile ``functions`` into one shared library (cached) and return them loaded from it."""
    t0 = time.perf_counter()
    names = tuple(f.name() for f in functions)
    compiler = shutil.which(options.compiler)
    if compiler is None:
        return list(functions), CompileReport(
            False, False, None, 0.0,
            f"no C compiler {options.compiler!r} on PATH: using CasADi's virtual machine (slower); install gcc or pass CompileOptions(compiler=...)",
            names,
        )
    gen = ca.CodeGenerator(f"{prefix}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    source = gen.dump()
    key = hashlib.sha256("\0".join([source, options.compiler, *options.flags, ca.__version__]).encode()).hexdigest()[:20]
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
                proc = subprocess.run(
                    [compiler, *options.flags, "-fPIC", "-shared", str(src), "-o", str(out), "-lm"],
                    capture_output=True, text=True,
                )
                if proc.returncode != 0:
                    return list(functions), CompileReport(
                        False, False, None, time.perf_counter() - t0,
                        f"compilation failed ({proc.stderr.strip()[-300:]}): using CasADi's virtual machine (slower)", names,
                    )
                os.replace(out, library)  # atomic: a concurrent process sees all or nothing
        except OSError as exc:
            return list(functions), CompileReport(
                False, False, None, time.perf_counter() - t0,
                f"cannot write the compile cache {cache} ({exc}): using CasADi's virtual machine (slower); set PASSIVEMPC_CACHE",
                names,
            )
    loaded = [ca.external(name, str(library)) for name in names]
    seconds = time.perf_counter() - t0
    msg = f"{'loaded cached' if hit else 'compiled'} {library.name} in {seconds:.2f} s"
    return loaded, CompileReport(True, hit, library, seconds, msg, names)
