"""The compile cache (passivempc._codegen): it trusts only verified entries, cleans the leftovers
of interrupted builds, honours $CC, kills a hanging compiler, tells the user when compiled code is
unavailable, and is safe when several processes build one entry at once.

Every test uses its own cache folder (``CompileOptions(cache_dir=tmp_path)``). Libraries that get
damaged are built and loaded in subprocesses only: damaging a library that this process has
mapped would crash it.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import casadi as ca
import pytest

import passivempc as pm
from passivempc import _codegen
from passivempc._codegen import (
    STALE_SECONDS,
    CompileOptions,
    CompileReport,
    clean_stale_temporaries,
    compile_functions,
    compile_library,
    compile_summary,
)

SOURCE = "int pmpc_answer(void) { return ANSWER_VALUE; }\n"
ANSWER = ["-DANSWER_VALUE=42"]

# Run in a subprocess: build (or load) one entry, load it, call it, print the report as JSON.
# argv: mode ("lib": compile_library, "casadi": compile_functions), cache folder, [go file, locking].
_SCRIPT = textwrap.dedent(
    """
    import ctypes, json, os, sys, time
    from pathlib import Path
    import casadi as ca
    from passivempc import _codegen
    from passivempc._codegen import CompileOptions, compile_functions, compile_library

    mode, cache = sys.argv[1], Path(sys.argv[2])
    if len(sys.argv) > 3:  # a start line: every process waits for the go file, then builds at once
        go, _codegen._LOCKING = Path(sys.argv[3]), sys.argv[4] == "1"
        Path(str(go) + "." + str(os.getpid())).touch()
        while not go.exists():
            time.sleep(0.005)
    opts = CompileOptions(cache_dir=cache)
    if mode == "lib":
        source = Path(os.environ["PMPC_TEST_SOURCE"]).read_text()
        r = compile_library(source, opts, prefix="t", extra_flags=["-DANSWER_VALUE=42"])
        value = ctypes.CDLL(str(r.library)).pmpc_answer() if r.compiled else None
    else:
        x = ca.SX.sym("x")
        (g,), r = compile_functions([ca.Function("pmpc_sq", [x], [x * x + 1])], opts, prefix="t")
        value = float(g(3.0))
    print(json.dumps({"compiled": r.compiled, "hit": r.cache_hit, "library": str(r.library),
                      "message": r.message, "rebuilt": r.rebuilt, "value": value}))
    """
)
_EXPECTED = {"lib": 42, "casadi": 10.0}


@pytest.fixture(autouse=True)
def _no_cc(monkeypatch):
    """The tests choose the compiler; the user's $CC must not change them."""
    monkeypatch.delenv("CC", raising=False)


def _source_file(folder: Path, source: str) -> str:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "source.c.txt"
    path.write_text(source)
    return str(path)


def _run(mode: str, cache: Path) -> dict:
    proc = subprocess.run([sys.executable, "-c", _SCRIPT, mode, str(cache)], capture_output=True, text=True,
                          env={**os.environ, "PMPC_TEST_SOURCE": _source_file(cache, SOURCE)}, timeout=300)
    assert proc.returncode == 0, f"the subprocess died (return code {proc.returncode}): {proc.stderr[-2000:]}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _temporaries(cache: Path) -> list[str]:
    return [p.name for p in cache.iterdir() if p.name.startswith(_codegen._TMP_PREFIX)]


# ---------------------------------------------------------------- 1. damaged entries are rebuilt
@pytest.mark.parametrize("mode", ["lib", "casadi"])
def test_a_truncated_or_garbage_library_is_rebuilt_not_loaded(tmp_path, mode):
    first = _run(mode, tmp_path)
    assert first["compiled"] and not first["hit"] and first["value"] == _EXPECTED[mode]
    library = Path(first["library"])
    size = library.stat().st_size

    os.truncate(library, size // 3)  # in place, as a full disk or a killed copy leaves it: SIGBUS if loaded
    again = _run(mode, tmp_path)
    assert again["compiled"] and not again["hit"] and again["rebuilt"], again
    assert "rebuilt a damaged cache entry" in again["message"] and again["value"] == _EXPECTED[mode]
    assert again["library"] == first["library"] and library.stat().st_size == size

    with open(library, "r+b") as fh:  # garbage of the right size: only the checksum can tell
        fh.write(b"\xde\xad\xbe\xef" * (size // 4))
    assert library.stat().st_size == size
    again = _run(mode, tmp_path)
    assert again["compiled"] and again["rebuilt"] and "rebuilt a damaged cache entry" in again["message"], again
    assert again["value"] == _EXPECTED[mode]

    hit = _run(mode, tmp_path)  # the rebuilt entry is verified and trusted
    assert hit["compiled"] and hit["hit"] and not hit["rebuilt"] and hit["value"] == _EXPECTED[mode]


def test_an_entry_without_its_checksum_file_is_rebuilt(tmp_path):
    """A build killed between renaming the library into place and writing its checksum file (or a
    cache of an older version) leaves a library nobody verified: it is rebuilt, not trusted."""
    opts = CompileOptions(cache_dir=tmp_path)
    report = compile_library(SOURCE, opts, prefix="t", extra_flags=ANSWER)
    assert report.compiled and not report.cache_hit and not report.rebuilt
    manifest = report.library.with_name(report.library.name + ".sha256")
    manifest.unlink()
    again = compile_library(SOURCE, opts, prefix="t", extra_flags=ANSWER)
    assert again.compiled and not again.cache_hit and again.rebuilt and "no checksum file" in again.message
    report.library.unlink()  # the checksum file without its library
    again = compile_library(SOURCE, opts, prefix="t", extra_flags=ANSWER)
    assert again.compiled and again.rebuilt and "library is missing" in again.message
    manifest.write_text("not json")
    again = compile_library(SOURCE, opts, prefix="t", extra_flags=ANSWER)
    assert again.compiled and again.rebuilt and "unreadable checksum file" in again.message
    assert compile_library(SOURCE, opts, prefix="t", extra_flags=ANSWER).cache_hit
    import ctypes
    assert ctypes.CDLL(str(again.library)).pmpc_answer() == 42


# ---------------------------------------------------------------- 2. leftovers of interrupted builds
def _old(path: Path, seconds: float) -> Path:
    t = time.time() - seconds
    os.utime(path, (t, t))
    return path


def test_stale_temporaries_are_removed_on_a_build_and_fresh_ones_kept(tmp_path):
    stale = tmp_path / f"{_codegen._TMP_PREFIX}t_0123.so-abcd1234"  # a build killed mid-way
    stale.mkdir()
    (stale / "t.c").write_text(SOURCE)
    (stale / "t_0123.so").write_bytes(b"\x7fELF half")
    _old(stale, STALE_SECONDS + 60)
    legacy = tmp_path / "tmpq1w2e3r4"  # the temporary folder of a killed build of an older version
    legacy.mkdir()
    (legacy / "pmpc.c").write_text(SOURCE)
    _old(legacy, STALE_SECONDS + 60)
    fresh = tmp_path / f"{_codegen._TMP_PREFIX}t_4567.so-efgh5678"  # a build running now
    fresh.mkdir()
    stray = tmp_path / f"{_codegen._TMP_PREFIX}file"  # a temporary file
    stray.write_bytes(b"x")
    _old(stray, STALE_SECONDS + 60)
    notes = tmp_path / "notes.txt"  # not ours: never removed, however old
    notes.write_text("keep")
    _old(notes, 10 * STALE_SECONDS)
    user_tmp = tmp_path / "tmp_results"  # a tmp* folder holding other files: not ours
    user_tmp.mkdir()
    (user_tmp / "data.csv").write_text("1,2")
    _old(user_tmp, 10 * STALE_SECONDS)

    report = compile_library(SOURCE, CompileOptions(cache_dir=tmp_path), prefix="t", extra_flags=ANSWER)
    assert report.compiled and not report.cache_hit
    assert not stale.exists() and not legacy.exists() and not stray.exists()
    assert fresh.exists() and notes.exists() and user_tmp.exists()
    assert _temporaries(tmp_path) == [fresh.name]


def test_an_old_temporary_of_a_running_build_is_kept(tmp_path):
    """A build holding its entry's lock (a long timeout) keeps its temporary folder, however old."""
    running = tmp_path / f"{_codegen._TMP_PREFIX}t_89ab.so-ijkl9012"
    running.mkdir()
    _old(running, STALE_SECONDS + 60)
    with open(tmp_path / ".t_89ab.so.lock", "a+b") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        assert clean_stale_temporaries(tmp_path) == [] and running.exists()
        fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
    assert clean_stale_temporaries(tmp_path) == [running] and not running.exists()


# ---------------------------------------------------------------- 3. $CC
@pytest.fixture
def gcc():
    path = shutil.which("gcc")
    if path is None:
        pytest.skip("gcc is not installed")
    return path


def _script(path: Path, body: str) -> Path:
    path.write_text("#!/bin/sh\n" + body)
    path.chmod(0o755)
    return path


def test_cc_is_used_when_the_compiler_is_left_at_its_default(tmp_path, monkeypatch, gcc):
    import ctypes

    log = tmp_path / "cc.log"
    wrapper = _script(tmp_path / "mycc", f'echo "$@" >> "{log}"\nexec "{gcc}" "$@"\n')
    cache = tmp_path / "cache"
    assert CompileOptions().compiler_command() == ("cc", "default")
    monkeypatch.setenv("CC", str(wrapper))
    assert CompileOptions().compiler_command() == (str(wrapper), "$CC")
    via_cc = compile_library(SOURCE, CompileOptions(cache_dir=cache), prefix="t", extra_flags=ANSWER)
    assert via_cc.compiled and not via_cc.cache_hit
    assert len(log.read_text().splitlines()) == 1 and "-shared" in log.read_text()
    assert ctypes.CDLL(str(via_cc.library)).pmpc_answer() == 42

    explicit = compile_library(SOURCE, CompileOptions(compiler=gcc, cache_dir=cache), prefix="t", extra_flags=ANSWER)
    assert explicit.compiled and not explicit.cache_hit  # the compiler is in the cache key
    assert explicit.library != via_cc.library and len(log.read_text().splitlines()) == 1  # compiler= wins over $CC

    monkeypatch.setenv("CC", f"{wrapper} -DANSWER_VALUE=7")  # a command with arguments, as make accepts
    with_args = compile_library(SOURCE, CompileOptions(cache_dir=cache), prefix="t")
    assert with_args.compiled and ctypes.CDLL(str(with_args.library)).pmpc_answer() == 7
    assert len(log.read_text().splitlines()) == 2

    monkeypatch.setenv("CC", "no-such-cc-from-env")
    missing = compile_library(SOURCE, CompileOptions(cache_dir=cache), prefix="t", extra_flags=ANSWER)
    assert not missing.compiled and "no C compiler 'no-such-cc-from-env' (from $CC)" in missing.message


# ---------------------------------------------------------------- 4. timeout
def _dead(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state in ("Z", "X")  # a zombie waiting for a reaper runs no more


def test_a_hanging_compiler_is_killed_and_the_functions_fall_back(tmp_path, monkeypatch):
    pids = tmp_path / "pids"
    sleeper = _script(tmp_path / "slowcc", f'echo $$ >> "{pids}"\nsleep 120 &\necho $! >> "{pids}"\nwait\n')
    cache = tmp_path / "cache"
    report = compile_library(SOURCE, CompileOptions(compiler=str(sleeper), cache_dir=cache, timeout=1), prefix="t")
    assert not report.compiled and report.library is None
    assert "did not finish within 1 s (CompileOptions(timeout=1)) and was killed" in report.message
    started = [int(p) for p in pids.read_text().split()]
    assert len(started) == 2  # the script and its child
    deadline = time.monotonic() + 20
    while not all(_dead(p) for p in started) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert all(_dead(p) for p in started), "the compiler's process group survived"
    assert _temporaries(cache) == [] and not list(cache.glob("*.so"))

    monkeypatch.setenv("CC", str(sleeper))  # the same through $CC, for CasADi functions: the VM
    x = ca.SX.sym("x")
    f = ca.Function("pmpc_sq", [x], [x * x + 1])
    (g,), report = compile_functions([f], CompileOptions(cache_dir=cache, timeout=1), prefix="t")
    assert not report.compiled and report.fallback == "casadi-vm" and g is f and float(g(3.0)) == 10.0
    assert "timeout=1" in report.message and "virtual machine" in report.message
    assert "timeout=1" in report.warning() and "virtual machine" in report.warning()
    assert _temporaries(cache) == []


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), "300", True, None])
def test_the_timeout_is_checked(bad):
    with pytest.raises(pm.InvalidArgumentError, match=r"CompileOptions\(timeout=.*\) must be a finite number of seconds > 0.*timeout=300"):
        CompileOptions(timeout=bad)
    with pytest.raises(pm.InvalidArgumentError, match="compiler=''"):
        CompileOptions(compiler="")
    assert CompileOptions(timeout=2).timeout == 2.0


# ---------------------------------------------------------------- 5. telling the user
def test_the_warning_and_the_summary_say_when_compiled_code_is_unavailable(tmp_path):
    x = ca.SX.sym("x")
    f = ca.Function("pmpc_sq", [x], [x * x + 1])
    (_,), ok = compile_functions([f], CompileOptions(cache_dir=tmp_path), prefix="t")
    assert ok.compiled and ok.warning() is None
    summary = compile_summary([ok, None])
    assert summary["compiled"] is True and summary["message"].startswith("compiled: 1 library (0 from the cache")
    assert summary["libraries"] == [str(ok.library)]

    (g,), vm = compile_functions([f], CompileOptions(compiler="no-such-cc", cache_dir=tmp_path), prefix="t")
    assert g is f and not vm.compiled
    assert vm.warning() == (
        "no working C compiler (no C compiler 'no-such-cc' on PATH): the solver runs in CasADi's virtual machine, "
        "about 3-7x slower; install gcc or set CC"
    )
    summary = compile_summary([ok, vm, vm, None])
    assert summary["compiled"] is False and summary["message"] == vm.warning()  # told once
    json.dumps(summary)

    lib_only = compile_library(SOURCE, CompileOptions(compiler="no-such-cc", cache_dir=tmp_path), prefix="t")
    assert "virtual machine" not in lib_only.warning() and "install gcc or set CC" in lib_only.warning()
    assert compile_summary([])["compiled"] is False
    unwritable = CompileReport(False, False, None, 0.0, "x", reason="cannot write the compile cache /ro (denied)", fallback="casadi-vm")
    assert "PASSIVEMPC_CACHE" in unwritable.warning() and "compiler" not in unwritable.warning()


# ---------------------------------------------------------------- 6. concurrent builds
# A source that takes gcc a moment, so that the processes overlap while compiling.
BIG_SOURCE = "".join(f"double pmpc_f{i}(double x) {{ return x * {i}.5 + {i}; }}\n" for i in range(1000)) + SOURCE


@pytest.mark.parametrize("locking", [True, False], ids=["locked", "lock-free"])
def test_processes_building_one_entry_at_once_all_get_a_valid_library(tmp_path, locking):
    for round_ in range(2):
        cache = tmp_path / f"cache{round_}"
        go = tmp_path / f"go{round_}"
        env = {**os.environ, "PMPC_TEST_SOURCE": _source_file(tmp_path, BIG_SOURCE)}
        procs = [subprocess.Popen([sys.executable, "-c", _SCRIPT, "lib", str(cache), str(go), "1" if locking else "0"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  env=env) for _ in range(4)]
        deadline = time.monotonic() + 120
        while len(list(tmp_path.glob(f"go{round_}.*"))) < len(procs) and time.monotonic() < deadline:
            if any(p.poll() is not None for p in procs):
                break  # one died before the start line: its error is reported below
            time.sleep(0.01)
        go.touch()
        results = []
        for p in procs:
            out, err = p.communicate(timeout=300)
            assert p.returncode == 0, f"a builder died (return code {p.returncode}): {err[-2000:]}"
            results.append(json.loads(out.strip().splitlines()[-1]))
        assert all(r["compiled"] and r["value"] == 42 for r in results), results
        assert len({r["library"] for r in results}) == 1
        built = sum(not r["hit"] for r in results)
        if locking:
            assert built == 1, results  # the others waited for the lock and found the entry built
        else:
            assert built >= 1, results
        library = Path(results[0]["library"])
        assert _codegen._verify(library) == ("ok", "")
        assert _temporaries(cache) == []


def test_without_a_compiler_the_run_says_so_in_its_settings_and_on_the_command_line(tmp_path, capsys, monkeypatch):
    """The virtual-machine fallback is never silent: ClosedLoopResult.settings["compile"], the CLI's
    stderr (once) and summary.json say that compiled code is unavailable, and why."""
    import json

    import passivempc as pm
    from passivempc import cli

    from conftest import msd_problem

    ocp = msd_problem()
    no_cc = pm.CompileOptions(compiler="no-such-cc", cache_dir=tmp_path)
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.Ipopt(compile=no_cc),
                        transcription=pm.MultipleShooting(compile=no_cc))
    res = pm.simulate(mpc, ocp.model, [0.0, 0.0], 0.4)
    info = res.settings["compile"]
    assert info["compiled"] is False and "no-such-cc" in info["message"] and "slower" in info["message"]
    out = tmp_path / "run"
    monkeypatch.setenv("CC", "no-such-cc")
    monkeypatch.setenv("PASSIVEMPC_CACHE", str(tmp_path / "cache"))
    code = cli.main(["run", "dc-motor", "--duration", "0.2", "--out", str(out), "--no-progress"])
    assert code == 0
    err = capsys.readouterr().err
    assert err.count("passivempc: warning:") == 1 and "virtual machine" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["compile"]["compiled"] is False


def test_the_cpu_is_described_by_more_than_its_model_name(tmp_path):
    """A VM may report the same model name for CPUs generations apart ("AMD EPYC"), whose timings
    differ by 2x: the description takes the first processor's family, model and stepping, its
    widest vector extension and the L2 and L3 sizes, and leaves out what the system does not say."""
    info = tmp_path / "cpuinfo"
    block = "processor\t: {n}\nmodel name\t: AMD EPYC\ncpu family\t: {family}\nmodel\t\t: 1\nstepping\t: 1\nflags\t\t: fpu {flags}\n\n"
    info.write_text(block.format(n=0, family=25, flags="sse2 avx avx2 fma") + block.format(n=1, family=26, flags="avx2 avx512f"))
    caches = tmp_path / "cache"
    for i, (level, kind, size) in enumerate([(1, "Data", "32K"), (1, "Instruction", "32K"), (2, "Unified", "512K"), (3, "Unified", "32M")]):
        (caches / f"index{i}").mkdir(parents=True)
        for name, value in (("level", level), ("type", kind), ("size", size)):
            (caches / f"index{i}" / name).write_text(f"{value}\n")
    d = _codegen.cpu_details(str(info), str(caches))
    assert d == {"model_name": "AMD EPYC", "family": 25, "model": 1, "stepping": 1, "vector": "avx2", "l2_kib": 512, "l3_kib": 32768}
    assert _codegen.describe_cpu(d) == "AMD EPYC (family 25, model 1, stepping 1; avx2; L2 512 KiB, L3 32768 KiB)"
    wide, old = tmp_path / "cpuinfo-wide", tmp_path / "cpuinfo-old"  # other files: cpu_details is cached per path
    wide.write_text(block.format(n=0, family=26, flags="avx2 avx512f"))
    assert _codegen.cpu_details(str(wide), str(tmp_path / "none"))["vector"] == "avx512f"
    old.write_text(block.format(n=0, family=6, flags="sse2"))
    bare = _codegen.cpu_details(str(old), str(tmp_path / "none"))
    assert (bare["vector"], bare["l2_kib"], bare["l3_kib"]) == (None, None, None)
    assert _codegen.describe_cpu(bare) == "AMD EPYC (family 6, model 1, stepping 1; no avx2)"
    nothing = _codegen.cpu_details(str(tmp_path / "none"), str(tmp_path / "none"))
    assert {k: v for k, v in nothing.items() if k != "model_name"} == dict.fromkeys(("family", "model", "stepping", "vector", "l2_kib", "l3_kib"))
    # every run's versions (summary.json, campaign.json) and every benchmark's machine record it
    from passivempc.bench import machine

    assert machine()["cpu_details"] == _codegen.cpu_details()
    assert pm.report.versions()["cpu"] == _codegen.describe_cpu()
