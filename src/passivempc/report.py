"""Summaries and files of a closed-loop run of eq. (7): results.csv, summary.json."""

from __future__ import annotations

import csv
import dataclasses
import json
import platform
import sys
from importlib import metadata
from pathlib import Path

import numpy as np

from .ocp import PassiveOCP
from .simulate import ClosedLoopResult

__all__ = ["summarize", "write_csv", "write_summary", "versions", "settle_time"]


def versions(extra: tuple[str, ...] = ()) -> dict[str, str]:
    """The versions of Python, the platform and the packages that made a result, as summary.json records them,
    and the CPU they ran on ("cpu": its model name, family, model and stepping numbers, vector
    extension and cache sizes, which a VM's model name alone does not tell apart).

    **Parameters**

    - `extra`: further package names to report (default none); a package not installed is
      "not installed".
    """
    from ._codegen import describe_cpu

    out = {"python": sys.version.split()[0], "platform": platform.platform(), "cpu": describe_cpu()}
    for pkg in ("passivempc", "casadi", "numpy", "scipy", "matplotlib", *extra):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def settle_time(result: ClosedLoopResult, target: np.ndarray, tolerance: float) -> float | None:
    """The first time after which the plant stays within `tolerance` (max abs) of `target`.

    Measured on the interval grid (`x_fine`).

    **Returns**

    - The time in seconds (0.0 if the run never leaves the band); None if it is outside at the end.
    """
    err = np.max(np.abs(result.x_fine - target), axis=1)
    outside = np.flatnonzero(err > tolerance)
    if outside.size == 0:
        return 0.0
    if outside[-1] == len(err) - 1:
        return None
    return float(result.t_fine[outside[-1] + 1])


def statistics(values, percentiles: tuple[int, ...] = (95, 99)) -> dict[str, float | None]:
    """The median, the `percentiles` (keys p95, p99, ...), max and mean of the finite values.

    Each is None where there are no finite values.
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"median": None, **{f"p{q}": None for q in percentiles}, "max": None, "mean": None}
    return {
        "median": float(np.median(v)), **{f"p{q}": float(np.percentile(v, q)) for q in percentiles},
        "max": float(np.max(v)), "mean": float(np.mean(v)),
    }


def cycle_times(result: ClosedLoopResult) -> np.ndarray:
    """The controller's computing time in each sampling period, in seconds: the period's `step` call
    (from the measurement to the inputs) and the `prepare()` call after it (for the next
    measurement), which must both end before the next measurement arrives: `latency[k]` +
    `preparation_after[k]` for the periods k = 1 .. steps - 1 (the first, the cold solve, is left
    out). A step paired with the preparation before it (`ControlStep.preparation`) straddles two
    periods: that sum is bounded by no sampling instant."""
    return result.latency[1:] + result.preparation_after[1:]


def _cycles(result: ClosedLoopResult) -> dict:
    """`cycle_time_s` (statistics of `cycle_times`, None without a period after the cold one or
    without the calls' times, as in a result made by hand) and `cycles_over_period` (how many took
    longer than the sampling period)."""
    if result.preparation_after.size != result.latency.size or result.latency.size < 2:
        return {"cycle_time_s": None, "cycles_over_period": None}
    cycle = cycle_times(result)
    period = result.settings.get("sampling_period")
    return {"cycle_time_s": statistics(cycle),
            "cycles_over_period": None if period is None else int(np.sum(cycle > period))}


def summarize(
    result: ClosedLoopResult, ocp: PassiveOCP, *, solver=None, tolerance: float = 1e-2, certificate=None, extra: dict | None = None
) -> dict:
    """The headline numbers of a closed-loop run of eq. (7), as written to summary.json.

    `converged` means the final state is within `tolerance` (max abs) of the target.
    Solve-time statistics exclude the first (cold) solve, reported on its own. Also: the settle
    time, the first and the applied cost, max z/beta (None without the integral constraint), the
    largest state and input violations on the interval grid, failed solves, deadline steps,
    fallbacks, exhausted plans, soft-bound steps, the events, the solver's options, the run's
    settings and the versions.

    **Parameters**

    - `result`: the `ClosedLoopResult`, with at least one step.
    - `ocp`: the controller's `PassiveOCP` (target, X, U, beta).
    - `solver`: the solver strategy, recorded by name and (a dataclass) options; None (the default):
      not recorded.
    - `tolerance`: the max abs distance to the target counted as converged; default 1e-2.
    - `certificate`: a `Certificate` to include (`certify`); None (the default): none.
    - `extra`: further entries, merged in last; None (the default): none.

    **Returns**

    - A dict of JSON-ready numbers, strings, lists and dicts (`write_summary` writes it).
    """
    from .certificates import _require_steps

    _require_steps(result)
    target = ocp.equilibrium.state
    final_error = float(np.max(np.abs(result.x_final - target)))
    beta = ocp.passivity.beta
    z_all = np.append(result.z, result.z_final)
    solver_info = {}
    if solver is not None:
        solver_info = {"name": solver.name}
        if dataclasses.is_dataclass(solver):
            solver_info["options"] = {f.name: _jsonable(getattr(solver, f.name)) for f in dataclasses.fields(solver)}
    summary = {
        "converged": bool(final_error <= tolerance),
        "tolerance": tolerance,
        "final_error": final_error,
        "final_state": dict(zip(result.state_names, map(float, result.x_final))),
        "final_z": float(result.z_final),
        "settle_time_s": settle_time(result, target, tolerance),
        "first_cost": float(result.V[0]),
        "applied_cost": float(result.applied_cost),
        "max_z_over_beta": None if beta is None else float(np.max(z_all) / beta),
        "max_state_violation": float(np.max(ocp.state_bounds.violation(result.x_fine))),
        "max_input_violation": float(np.max(ocp.input_bounds.violation(result.u_fine))),
        "first_solve_time_s": float(result.solve_time[0]),
        "first_solve_iterations": int(result.iterations[0]),
        "solve_time_s": statistics(result.solve_time[1:]),
        # the controller's step call (measurement to inputs) and its prepare call before it
        "latency_s": statistics(result.latency[1:]) if result.latency.size else None,
        "preparation_time_s": statistics(result.preparation_time[1:]) if result.preparation_time.size else None,
        # the controller's computing time per period (step() and the prepare() after it, report.cycle_times) and
        # the periods it took longer than the sampling period: what a hard real-time loop must keep at 0
        **_cycles(result),
        "iterations": statistics(result.iterations[1:]),
        "steps": int(result.steps),
        "failed_solves": int(sum(s not in ("success", "acceptable", "local", "deadline", "truncated") for s in result.status)),
        "deadline_steps": int(sum(s == "deadline" for s in result.status)),
        # the deadline stopped the QP at a feasible point and its plan was applied (SQP(truncated_tol=...))
        "truncated_steps": int(sum(s == "truncated" for s in result.status)),
        "local_feedback_steps": int(sum(s == "local" for s in result.status)),
        "fallbacks": int(result.fallbacks),
        "plan_exhausted_steps": int(np.sum(result.plan_exhausted)),
        # soft X: the instants whose followed plan leaves X, and by how much at most (0 with hard X)
        "soft_bound_steps": soft_bound_steps(result, ocp),
        "max_plan_state_violation": float(np.max(result.plan_state_violation, initial=0.0)),
        "events": list(result.events),
        "solver": solver_info,
        "settings": {k: _jsonable(v) for k, v in result.settings.items()},
        "versions": versions(),
    }
    if certificate is not None:
        summary["certificate"] = certificate.as_dict()
    if extra:
        summary.update(extra)
    return summary


def soft_bound_steps(result: ClosedLoopResult, ocp: PassiveOCP) -> int:
    """The number of instants whose followed plan leaves a soft X by more than its tolerance (0 with hard X)."""
    if ocp.soft_state_bounds is None:
        return 0
    return int(np.sum(result.plan_state_violation > ocp.soft_state_bounds.tolerance))


def _jsonable(v):
    if isinstance(v, dict) or hasattr(v, "items"):
        return {str(k): _jsonable(x) for k, x in dict(v).items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return _jsonable(v.item())
    if isinstance(v, float) and not np.isfinite(v):
        return str(v)
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    return repr(v)


def write_csv(result: ClosedLoopResult, path: str | Path) -> Path:
    """Write results.csv: one row per sampling instant of a closed-loop run (eq. (7)); returns the path.

    Besides the state, the first applied input, z, V and the solver's report, each row holds what
    the certificate needs over the period that starts there: the plan's cost of the applied
    intervals (`stage_cost_applied`), the measured integrals `supply` = int u'w,
    `output_sq` = int w'w, `input_sq` = int u'u and `z_increment` (the z rate integrated
    with the measured output w), and the residual of the shifted candidate
    for the next problem (`candidate_mismatch`, `candidate_residual`). Floats are written with
    `repr` (exact), so `certify`'s numbers can be recomputed from the file.

    **Parameters**

    - `result`: the `ClosedLoopResult`, with at least one step.
    - `path`: the file to write (overwritten).

    **Returns**

    - `path` as a `Path`.
    """
    from .certificates import per_step

    path = Path(path)
    steps = per_step(result)
    cols = [
        "t", *result.state_names, *result.input_names, "z", "V", "solve_time_s", "latency_s", "preparation_s", "preparation_after_s", "iterations", "status",
        "fallback",
        "stage_cost_applied", "supply", "output_sq", "input_sq", "z_increment", "candidate_mismatch", "candidate_residual",
    ]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for k in range(result.steps):
            w.writerow(
                [f"{result.t[k]:.6f}", *(repr(float(v)) for v in result.x[k]), *(repr(float(v)) for v in result.u[k]),
                 repr(float(result.z[k])), repr(float(result.V[k])), f"{result.solve_time[k]:.6f}",
                 f"{result.latency[k]:.6f}" if result.latency.size else "",
                 f"{result.preparation_time[k]:.6f}" if result.preparation_time.size else "",
                 f"{result.preparation_after[k]:.6f}" if result.preparation_after.size else "",
                 int(result.iterations[k]), result.status[k], int(result.fallback[k]),
                 repr(float(result.predicted_cost[k])), repr(float(steps["supply"][k])), repr(float(steps["output_sq"][k])),
                 repr(float(steps["input_sq"][k])), repr(float(steps["z_increment"][k])), repr(float(result.candidate_mismatch[k])),
                 repr(float(result.candidate_residual[k]))]
            )
    return path


def write_summary(summary: dict, path: str | Path) -> Path:
    """Write `summary` (e.g. of `summarize`) as JSON to `path` (non-finite floats as strings); returns the path."""
    path = Path(path)
    path.write_text(json.dumps(_jsonable(summary), indent=2, allow_nan=False) + "\n")
    return path
