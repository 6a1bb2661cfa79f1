"""Two controllers' closed loops in lockstep: the cycles of two modes timed side by side, step by step.

The paper's closed loop (the nominal controller on the real arm from rest, N = ``--intervals``,
delta = ``--sampling-period``) runs twice in one process, each mode with its own controller and
plant: at every sampling instant one cycle of each (the controller's ``step`` call, the plant over
the period, the next ``prepare()``), the two in alternating order. A minute in which the machine
is slow then falls on both modes alike, so their times are compared pair by pair: printed per part
of the cycle (the ``step`` call: the latency; ``prepare()``; the two together: the cycle) the
medians, the median of the per-step ratio (second mode over first), the p99, the maximum and the
cycles over the period, over the steps from ``--skip`` on; then the QP iterations of each mode and
how far apart their final states are. A mode is a registered solver name or
``LABEL:key=value,...`` as for ``benchmarks/accuracy_modes.py`` (SQP options, ``qp.key=value``
StageIPM options, over ``sqp-ipm-rti``). Without ``--deadline`` (the default) each mode's loop is
deterministic; with one (``PassiveMPC(deadline=...)``: seconds, ``period`` or ``cycle``) the two
modes' steps stopped by it (truncated, or on the deadline) are counted too, in the same minutes of
the machine.

``--sources REV REV`` gives each mode's StageIPM the solver's C code (``_stage_ipm.c`` with its
header) of a git revision, of a ``.c`` file, or of the working tree (``.``, the default), compiled
with the mode's flags as ``benchmarks/ipm_sources.py`` compiles them: two versions of the solver in
the same closed loop and the same minutes of the machine (its Python binding is the working tree's,
so both versions must keep its C interface). The two controllers' data (each solver's work array is
7.6 MB at N = 1750, the QP's arrays about 3.7 MB) share the caches, so each cycle starts with the
other controller's data in them; both modes pay that alike. ``--out`` records the compiled library
each such mode ran (its name carries the source's hash).

    .venv/bin/python benchmarks/lockstep.py --modes mehrotra:qp.rti_centred_step=false sqp-ipm-rti
    .venv/bin/python benchmarks/lockstep.py --modes sqp-ipm-rti sqp-ipm-rti-threads --steps 500
    .venv/bin/python benchmarks/lockstep.py --modes sqp-ipm-rti sqp-ipm-rti-threads --deadline cycle --skip 0
    .venv/bin/python benchmarks/lockstep.py --modes sqp-ipm-rti-threads sqp-ipm-rti-threads --sources 22c6101 . \
        --deadline cycle --steps 2500 --skip 1
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accuracy_modes import parse_mode  # noqa: E402
from transient_steps import _deadline  # noqa: E402  (PassiveMPC(deadline=...) as the command line reads it)


def use_source(controller, rev: str) -> str:
    """Put the StageIPM of `controller` (a PassiveMPC whose solver is an SQP over StageIPM) on the
    solver's C code at `rev` (see ``ipm_sources.source_of``); returns the compiled library's name."""
    from ipm_sources import library_for, source_of

    from passivempc._stage_ipm_lib import StageIPMSolver
    from passivempc.stage_ipm import StageIPMInstance

    sqp = controller.problem.instance
    qp = getattr(sqp, "qp_solver", None)
    if not isinstance(qp, StageIPMInstance):
        raise SystemExit(f"--sources {rev}: the mode's solver is not an SQP over StageIPM ({type(qp).__name__})")
    old = qp._solver
    try:
        source = source_of(rev)
    except (subprocess.CalledProcessError, OSError) as exc:
        raise SystemExit(f"--sources {rev}: no _stage_ipm.c there ({exc}); give a git revision, a .c file or .")
    try:
        library = library_for(source, qp.options.flags, old.nx, old.nu, old.ne)
    except SystemExit as exc:  # the compiler's message
        raise SystemExit(f"--sources {rev}: {exc}") from None
    qp._solver = StageIPMSolver.from_library(library, old.N, old.nx, old.nu, old.eidx)
    qp.compile_report = qp._solver.compile_report
    # the linearisation shares its loops with the helper thread of the solver it now runs on
    sqp.linearization.share_threads(qp.chunk_runner)
    return library.name


def run(modes: list[tuple[str, object]], *, intervals: int, sampling_period: float, steps: int,
        deadline: float | str | None = None, sources: tuple[str, str] = (".", ".")) -> dict:
    """The lockstep loops: per step and mode the (latency, preparation, cycle) in seconds, the QP
    iterations and the solve's status, and each mode's final state; `sources` the solver's C code of
    each mode (git revisions, ``.c`` files or ``.``; see `use_source`)."""
    import passivempc as pm
    from passivempc.models import REAL_PARAMS, flexible_joint_robot, paper_problem
    from passivempc.simulate import Plant

    ocp = paper_problem(intervals=intervals)
    plant = flexible_joint_robot(REAL_PARAMS)
    ctl = [pm.PassiveMPC(ocp, sampling_period=sampling_period, solver=solver, deadline=deadline) for _, solver in modes]
    libraries = [use_source(c, rev) if rev != "." else None for c, rev in zip(ctl, sources)]
    qp_its = [0] * len(ctl)  # per controller, the inner (QP) iterations of its last solve
    status = [""] * len(ctl)  # per controller, its last solve's status

    def counting(j, solve):
        def wrapped(*a, **kw):
            raw = solve(*a, **kw)
            qp_its[j] = raw.qp_iterations or 0  # None for solvers without QPs (IPOPT)
            status[j] = raw.status.value
            return raw
        return wrapped

    for j, c in enumerate(ctl):
        c.problem.instance.solve = counting(j, c.problem.instance.solve)
    sims = [Plant(plant, ocp.interval, supply_rate=c.supply_rate) for c in ctl]
    x = [np.zeros(plant.n_states) for _ in ctl]
    for c, x0 in zip(ctl, x):
        c.start(x0, 0.0)
    d = ctl[0].steps_per_sample
    times = np.zeros((steps, len(ctl), 3))
    iterations = np.zeros((steps, len(ctl)), dtype=int)
    statuses = np.full((steps, len(ctl)), "", dtype=object)
    frozen = False
    try:
        for k in range(steps):
            if k == 1:  # as simulate does: the objects of the cold solves leave the collector's scans
                gc.collect()
                gc.freeze()
                frozen = True
            for j in (range(len(ctl)) if k % 2 == 0 else reversed(range(len(ctl)))):
                c = ctl[j]
                t0 = time.perf_counter()
                step = c.step(x[j])
                t1 = time.perf_counter()
                supply = 0.0
                for i in range(d):
                    x[j], _, _, rate = sims[j].advance(x[j], step.inputs[i])
                    supply += rate
                t2 = time.perf_counter()
                c.prepare()
                t3 = time.perf_counter()
                c.update_z(supply=supply)
                times[k, j] = (t1 - t0, t3 - t2, (t1 - t0) + (t3 - t2))
                iterations[k, j] = qp_its[j]  # 0 where the step solved nothing (the local feedback)
                qp_its[j] = 0
                statuses[k, j], status[j] = status[j], ""
    finally:
        if frozen:
            gc.unfreeze()
    return {"times": times, "iterations": iterations, "statuses": statuses, "x_final": np.array(x),
            "libraries": libraries}


def summary(labels: list[str], out: dict, *, skip: int, period: float) -> dict:
    """The paired statistics of the two modes over the steps from `skip` on (ms)."""
    t = out["times"][skip:] * 1e3
    rows = {}
    for name, i in (("latency", 0), ("preparation", 1), ("cycle", 2)):
        a, b = t[:, 0, i], t[:, 1, i]
        rows[name] = {
            "median_ms": [float(np.median(a)), float(np.median(b))],
            "paired_ratio_median": float(np.median(b / a)),
            "p99_ms": [float(np.percentile(a, 99)), float(np.percentile(b, 99))],
            "max_ms": [float(a.max()), float(b.max())],
            "over_period": [int(np.sum(a > period * 1e3)), int(np.sum(b > period * 1e3))],
        }
    its, st = out["iterations"], out["statuses"][skip:]
    return {"modes": labels, "steps_compared": int(t.shape[0]), "parts": rows,
            "qp_iterations_mean": [float(its[:, j].mean()) for j in range(its.shape[1])],
            "truncated_steps": [int(np.sum(st[:, j] == "truncated")) for j in range(st.shape[1])],
            "deadline_steps": [int(np.sum(st[:, j] == "deadline")) for j in range(st.shape[1])],
            "final_state_difference": float(np.max(np.abs(out["x_final"][0] - out["x_final"][1])))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--modes", nargs=2, required=True, metavar="MODE", help="the two modes (see above)")
    ap.add_argument("--steps", type=int, default=1000, help="sampling instants (default 1000)")
    ap.add_argument("--skip", type=int, default=50, help="the first steps left out of the statistics (default 50)")
    ap.add_argument("--intervals", type=int, default=1750)
    ap.add_argument("--sampling-period", type=float, default=0.01)
    ap.add_argument("--deadline", type=_deadline, default=None,
                    help="PassiveMPC(deadline=...) for both: seconds, 'period' or 'cycle' (default: none)")
    ap.add_argument("--sources", nargs=2, default=[".", "."], metavar="REV",
                    help="each mode's solver C code: a git revision, a .c file or . (the working tree; default)")
    ap.add_argument("--out", default=None, help="write the statistics as JSON here")
    args = ap.parse_args(argv)
    if not 0 <= args.skip < args.steps:
        ap.error(f"--skip={args.skip}: give 0 <= skip < --steps={args.steps}")
    from passivempc._threads import limit_threads

    limit_threads()
    modes = [parse_mode(m) for m in args.modes]
    out = run(modes, intervals=args.intervals, sampling_period=args.sampling_period, steps=args.steps,
              deadline=args.deadline, sources=tuple(args.sources))
    labels = [label if rev == "." else f"{label}@{rev}" for (label, _), rev in zip(modes, args.sources)]
    res = summary(labels, out, skip=args.skip, period=args.sampling_period)
    print(f"{labels[0]} against {labels[1]}, {res['steps_compared']} steps (from step {args.skip + 1}), N = {args.intervals}")
    for name, r in res["parts"].items():
        (m0, m1), (p0, p1), (x0, x1), (o0, o1) = r["median_ms"], r["p99_ms"], r["max_ms"], r["over_period"]
        print(f"{name:12s} median {m0:.3f} / {m1:.3f} ms, paired ratio {r['paired_ratio_median']:.3f}; "
              f"p99 {p0:.2f} / {p1:.2f}; max {x0:.2f} / {x1:.2f}; over the period {o0} / {o1}")
    i0, i1 = res["qp_iterations_mean"]
    print(f"QP iterations per step {i0:.4f} / {i1:.4f}; final states apart by {res['final_state_difference']:.3g}")
    if args.deadline is not None:
        (t0, t1), (d0, d1) = res["truncated_steps"], res["deadline_steps"]
        print(f"deadline {args.deadline}: truncated {t0} / {t1}, on the deadline {d0} / {d1}")
    if args.out:
        from passivempc.bench import machine

        Path(args.out).write_text(json.dumps({"command": vars(args), "machine": machine(), **res,
                                              "libraries": out["libraries"]}, indent=1))
        print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
