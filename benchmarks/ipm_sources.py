"""Two versions of ``_stage_ipm.c`` (or two sets of compiler flags) on the same captured QPs.

The QPs come from ``benchmarks/capture_qp_fixture.py --all PATH`` (every QP of a closed-loop run
with the settings the loop solved it with). Each version is compiled from a git revision's
``src/passivempc/_stage_ipm.c`` and ``_stage_ipm.h`` (``--base REV``, default HEAD), from the
working tree (``--new``, the default ``.``) or from a ``.c`` file (with the working tree's header); ``--base-flags``/``--new-flags`` set their compiler
flags (default ``-O3 -march=native``) and ``--base-threads``/``--new-threads`` their
``IPMSettings.threads`` (default 1; 2: the horizon split between two threads) and ``--base-centred-first``/``--new-centred-first``
(``on``, ``off``; default the capture's) whether each QP's first iteration is a centred step. Every real-time QP is solved by both, the two alternating
solve by solve (``--repeats`` rounds, best time kept), so that a machine's slow and fast minutes
fall on both alike. Printed: per version the total of the best times, its interior-point iterations,
the time per iteration, and the ratio of the totals; and how far apart the results are (status, iterations, the largest
relative difference of step and multipliers), so a faster version is checked to solve the same QPs.

    .venv/bin/python benchmarks/capture_qp_fixture.py --intervals 1750 --sampling-period 0.01 \\
        --duration 1.0 --out '' --all qps1750.npz
    .venv/bin/python benchmarks/ipm_sources.py --qps qps1750.npz --base HEAD --new .
    .venv/bin/python benchmarks/ipm_sources.py --qps qps1750.npz --base HEAD --new HEAD --new-threads 2
"""

from __future__ import annotations

import argparse
import subprocess
import time
from pathlib import Path

import numpy as np

from passivempc._codegen import CompileOptions, compile_library
from passivempc._stage_ipm_lib import DEFAULT_FLAGS, IPMSettings, StageIPMSolver, dims_flags

ROOT = Path(__file__).resolve().parent.parent
FILES = ("src/passivempc/_stage_ipm.c", "src/passivempc/_stage_ipm.h")


def file_at(rev: str, path: str) -> str:
    """The text of the repository's file `path` at git revision `rev`, or in the working tree ('.')."""
    if rev == ".":
        return (ROOT / path).read_text()
    return subprocess.run(["git", "show", f"{rev}:{path}"], cwd=ROOT, check=True, capture_output=True, text=True).stdout


def source_of(rev: str) -> str:
    """The solver's one translation unit (the header inlined) at git revision `rev`, of the working
    tree ('.'), or of a ``.c`` file (with the working tree's header)."""
    if rev.endswith(".c"):
        c, h = Path(rev).read_text(), file_at(".", FILES[1])
    else:
        c, h = (file_at(rev, f) for f in FILES)
    include = '#include "_stage_ipm.h"\n'
    if include not in c:
        raise SystemExit(f"{rev}: _stage_ipm.c does not include _stage_ipm.h")
    return c.replace(include, h, 1)


def load_qps(path: str) -> list[dict]:
    """The real-time QPs of an npz of ``capture_qp_fixture.py``: its ``--all`` file (keys ``<i>/<field>``)
    or the fixture itself (keys ``<name>/<field>``, the names in ``names``)."""
    z = np.load(path)
    prefixes = ([str(n) for n in z["names"]] if "names" in z.files else
                [str(i) for i in range(1 + max(int(k.split("/")[0]) for k in z.files))])
    qps = [{k.split("/", 1)[1]: z[k] for k in z.files if k.startswith(f"{name}/")} for name in prefixes]
    return [q for q in qps if bool(q["real_time"])]


def library_for(source: str, flags: tuple[str, ...], nx: int, nu: int, ne: int) -> Path:
    """The solver's translation unit `source` compiled with `flags` for the shape (nx, nu, ne), as the
    package compiles its own (the -DNX/-DNU/-DNE sizes, -pthread); exits with the compiler's message."""
    rep = compile_library(source, CompileOptions(flags=flags), prefix="pmpc_ipm",
                          extra_flags=(*dims_flags(nx, nu, ne), "-pthread"))
    if not rep.compiled:
        raise SystemExit(rep.message)
    return rep.library


def solver_for(source: str, flags: tuple[str, ...], q: dict) -> StageIPMSolver:
    N, nx, nu = (int(x) for x in q["dims"])
    eidx = [int(i) for i in q["eidx"]]
    return StageIPMSolver.from_library(library_for(source, flags, nx, nu, len(eidx)), N, nx, nu, eidx)


def settings_of(q: dict) -> IPMSettings:
    return IPMSettings(tol=float(q["tol"]), optimality_tol=float(q["optimality_tol"]), max_iter=int(q["max_iter"]),
                       slack_min=float(q["slack_min"]), multiplier_min=float(q["multiplier_min"]),
                       centred_first=bool(q.get("centred_first", False)))  # captures before it: Mehrotra's


def solve(solver: StageIPMSolver, q: dict, settings: IPMSettings):
    m0 = q["multipliers0"] if q["multipliers0"].size else None
    t0 = time.perf_counter()
    res = solver.solve(q["H"], q["g"], q["A"], q["B"], q["c"], q["lb"], q["ub"], q["d0"], q["e"],
                       multipliers0=m0, settings=settings)
    return time.perf_counter() - t0, res


def rel(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


def compare(qps: list[dict], versions, repeats: int, threads=(1, 1), centred=(None, None)):
    """Solve every QP with each version ((source text, flags) pairs; `threads` their IPMSettings.threads,
    `centred` their IPMSettings.centred_first, None: the capture's), alternating, `repeats` rounds:
    (best times, 2 x len(qps) in seconds; per version and QP (status, iterations, step, multipliers,
    costates))."""
    solvers = [solver_for(source, flags, qps[0]) for source, flags in versions]
    best = np.full((2, len(qps)), np.inf)
    results: list[list] = [[None] * len(qps), [None] * len(qps)]
    for r in range(repeats):
        for i, q in enumerate(qps):
            st = settings_of(q)
            for j in ((0, 1) if (r + i) % 2 == 0 else (1, 0)):
                sj = st.replace(threads=threads[j], centred_first=st.centred_first if centred[j] is None else centred[j])
                t, res = solve(solvers[j], q, sj)
                best[j, i] = min(best[j, i], t)
                if r == 0:
                    results[j][i] = (res.status, res.iterations, res.step.copy(), res.multipliers.copy(), res.costates.copy())
    return best, results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--qps", required=True, help="an npz of capture_qp_fixture.py (its --all file or the fixture)")
    ap.add_argument("--base", default="HEAD", help="git revision of the first version ('.': the working tree)")
    ap.add_argument("--new", default=".", help="git revision of the second version ('.': the working tree)")
    ap.add_argument("--base-flags", default=" ".join(DEFAULT_FLAGS))
    ap.add_argument("--new-flags", default=" ".join(DEFAULT_FLAGS))
    ap.add_argument("--base-threads", type=int, default=1, help="IPMSettings.threads of the first version (1 or 2)")
    ap.add_argument("--new-threads", type=int, default=1, help="IPMSettings.threads of the second version (1 or 2)")
    for which in ("base", "new"):
        ap.add_argument(f"--{which}-centred-first", choices=("capture", "on", "off"), default="capture",
                        help=f"IPMSettings.centred_first of the {'first' if which == 'base' else 'second'} version's solves: "
                             "the capture's (default), or on or off for every QP (its first iteration a centred step)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--limit", type=int, default=0, help="only the first so many real-time QPs (0: all)")
    args = ap.parse_args(argv)
    qps = load_qps(args.qps)
    if args.limit:
        qps = qps[: args.limit]
    if not qps:
        raise SystemExit(f"{args.qps} has no real-time QPs")
    if args.repeats < 1:
        ap.error(f"--repeats={args.repeats}: give at least 1")
    versions = [(args.base, tuple(args.base_flags.split())), (args.new, tuple(args.new_flags.split()))]
    threads = (args.base_threads, args.new_threads)
    centred = tuple({"capture": None, "on": True, "off": False}[c] for c in (args.base_centred_first, args.new_centred_first))
    best, results = compare(qps, [(source_of(rev), flags) for rev, flags in versions], args.repeats, threads, centred)
    its = np.array([results[0][i][1] for i in range(len(qps))])
    for j, (rev, flags) in enumerate(versions):
        own = np.array([results[j][i][1] for i in range(len(qps))])  # this version's iterations
        per = best[j].sum() / max(1, own.sum()) * 1e3
        print(f"{rev:>12} {' '.join(flags):<28} threads {threads[j]}  total {best[j].sum() * 1e3:9.1f} ms, {own.sum()} iterations, "
              f"{per:.3f} ms per iteration (median per QP {np.median(best[j] / np.maximum(1, own)) * 1e3:.3f})")
    print(f"ratio new/base: total {best[1].sum() / best[0].sum():.3f}, median per QP {np.median(best[1] / best[0]):.3f}")
    status = sum(results[0][i][0] != results[1][i][0] for i in range(len(qps)))
    iters = sum(results[0][i][1] != results[1][i][1] for i in range(len(qps)))
    dstep = max(rel(results[1][i][2], results[0][i][2]) for i in range(len(qps)))
    dlam = max(rel(results[1][i][3], results[0][i][3]) for i in range(len(qps)))
    dpi = max(rel(results[1][i][4], results[0][i][4]) for i in range(len(qps)))
    print(f"{len(qps)} QPs, {its.sum()} iterations; results differ: status {status}, iterations {iters}, "
          f"step {dstep:.2e}, multipliers {dlam:.2e}, costates {dpi:.2e} (max relative to max(1, |base|))")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
