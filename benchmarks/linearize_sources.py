"""Two versions of ``_linearize.c`` (the linearisation driver) timed alternately on the same plan.

Each version is taken from a git revision (``--base REV``, default HEAD), the working tree (``.``,
the default ``--new``) or a ``.c`` file, compiled into its own controller for the paper's problem
(``paper_problem(intervals=--intervals)``, ``SQP(qp=StageIPM())``), and the two controllers'
linearisations (``SQPLinearization._prep``, all intervals into the QP's arrays) are called
``--calls`` times each at the plan of the first solve, alternating. Printed: the largest difference
of their outputs, and per version the median and best time.

    .venv/bin/python benchmarks/linearize_sources.py --base HEAD --new .
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import passivempc as pm
import passivempc.linearization as lin
from passivempc.models import paper_problem

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ipm_sources import file_at  # noqa: E402  (a repository file at a revision, shared with ipm_sources.py)

FILE = "src/passivempc/_linearize.c"


def source_of(rev: str) -> str:
    """The driver's source at git revision `rev`, in the working tree ('.') or in a ``.c`` file."""
    return Path(rev).read_text() if rev.endswith(".c") else file_at(rev, FILE)


def controller(source: str, intervals: int) -> pm.PassiveMPC:
    """A controller whose linearisation driver is compiled from `source`, after its first solve."""
    original = lin.linearize_source
    lin.linearize_source = lambda: source
    try:
        mpc = pm.PassiveMPC(paper_problem(intervals=intervals), sampling_period=0.01, solver=pm.SQP(qp=pm.StageIPM()))
        mpc.start(np.zeros(8))
        mpc.step(np.zeros(8))
    finally:
        lin.linearize_source = original
    return mpc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", default="HEAD")
    ap.add_argument("--new", default=".")
    ap.add_argument("--intervals", type=int, default=1750)
    ap.add_argument("--calls", type=int, default=400)
    args = ap.parse_args(argv)
    if args.calls < 1:
        ap.error(f"--calls={args.calls}: give at least 1")
    revs = (args.base, args.new)
    controllers = [controller(source_of(r), args.intervals) for r in revs]
    preps = [c.problem.instance.linearization._prep for c in controllers]
    w = np.asarray(controllers[0].warm_start, dtype=float)
    lz = np.zeros(args.intervals)
    outs = [[o.copy() for o in p(w, lz)] for p in preps]
    print(f"largest output difference {max(float(np.max(np.abs(a - b))) for a, b in zip(*outs)):.3g}")
    times: list[list[float]] = [[], []]
    for r in range(args.calls):
        for j in ((0, 1) if r % 2 == 0 else (1, 0)):
            t0 = time.perf_counter()
            preps[j](w, lz)
            times[j].append(time.perf_counter() - t0)
    for rev, t in zip(revs, times):
        print(f"{rev:>12}  median {np.median(t) * 1e3:.3f} ms  best {min(t) * 1e3:.3f} ms")
    print(f"ratio new/base: median {np.median(times[1]) / np.median(times[0]):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
