"""Evidence, on every closed-loop run, that what the theorems promise held.

- Theorem 1 (recursive feasibility): the shifted plan (9)-(10) was feasible for each new problem:
  its constraint residuals (gaps, bounds, terminal) and the relative mismatch of its initial state
  with the measured one (on the nominal plant, the RK4-vs-CVODES error of one period).
- Lyapunov decrease: V(x(t+delta), z(t+delta)) - V(x, z) + int_0^delta l <= 0 per step (the
  integral is the plan's stage cost over the applied intervals). Expected to hold on the nominal
  plant; informative on a mismatched one.
- Theorem 2: the controller's passivity inequality int_0^t (-v'w + gamma v'v) <= beta with v = -u
  and w the plant's measured output, i.e. z0 + int (u'w + gamma u'u) <= beta (in deviations from
  the target, with the supply's phi, psi terms where given: the z rate evaluated at w).
- The plant's dissipation inequality int (u'y - rho y'y) >= S(x(t)) - S(x(0)) on the measured
  data, where the plant model has a storage function.

Everything is computed from per-sampling-instant numbers that `results.csv` also holds, so the
certificate can be recomputed independently from the file.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ._errors import InvalidArgumentError
from .model import Model
from .ocp import PassiveOCP
from .simulate import ClosedLoopResult

__all__ = ["Certificate", "certify", "per_step"]


def _require_steps(result: ClosedLoopResult) -> None:
    """Raise if the run has no completed step (nothing to summarise or certify)."""
    if result.steps == 0:
        raise InvalidArgumentError(
            "the run has no completed step (it stopped during its first step"
            f"{': ' + result.stop_reason if result.stop_reason else ''}); there is nothing to summarise or certify"
        )


def per_step(result: ClosedLoopResult) -> dict[str, np.ndarray]:
    """The integrals over each sampling period of a run: int u'w, int w'w, int u'u, and the measured z increment.

    **Parameters**

    - `result`: a `ClosedLoopResult` with at least one step.

    **Returns**

    - `{"supply", "output_sq", "input_sq", "z_increment"}`, each an array with one entry per
      sampling instant (the z increment is the controller's z rate of eq. (12) with the measured w).
    """
    K = result.steps
    _require_steps(result)
    d = len(result.u_fine) // K
    dt = float(result.t_fine[1] - result.t_fine[0])
    return {
        "supply": result.supply_fine.reshape(K, d).sum(axis=1),
        "output_sq": result.output_sq_fine.reshape(K, d).sum(axis=1),
        "input_sq": (np.sum(result.u_fine**2, axis=1) * dt).reshape(K, d).sum(axis=1),
        "z_increment": result.z_rate_fine.reshape(K, d).sum(axis=1),
    }


@dataclass(frozen=True)
class Certificate:
    """The evidence of one run that the theorems' promises held (module docstring), returned by `certify`.

    `lines()` gives one line per check; `as_dict()` the JSON form summary.json holds.

    **Parameters**

    - `recursive_feasibility`: Theorem 1: `checked_steps`, `feasible_steps` (residual and initial
      mismatch within `tolerance`), `constraints_held_steps` (residual alone), `nominal_plant`
      (None: no plant given), `tolerance`, `worst_residual`, `worst_entry`,
      `worst_initial_mismatch`, `worst_initial_mismatch_time`.
    - `lyapunov`: the decrease V(next) - V + int l <= `tolerance`: `checked_steps`, `violations`,
      `tolerance`, `worst`, `worst_time`.
    - `controller_passivity`: Theorem 2: `beta` (None without the integral constraint), `gamma`,
      `max_integral` of z0 + int (u'w + gamma u'u), `max_integral_time`, `margin` (beta - max),
      `holds`, `max_controller_z`.
    - `plant_dissipation`: int (u'y - rho y'y) >= S(x(t)) - S(x(0)): `rho`, `min_slack`,
      `min_slack_time`, `tolerance`, `holds`, `storage_start`, `storage_end`; None where no plant
      with a storage function was given.
    """

    recursive_feasibility: dict
    lyapunov: dict
    controller_passivity: dict
    plant_dissipation: dict | None

    def as_dict(self) -> dict:
        """The four checks as one dict (JSON-ready but for NaN/inf)."""
        return asdict(self)

    def lines(self) -> list[str]:
        """One line per check, for a terminal or a report (on a mismatched plant Theorem 1's line says
        that only the plan's own constraints are expected to hold)."""
        f, ly, cp, pd = self.recursive_feasibility, self.lyapunov, self.controller_passivity, self.plant_dissipation
        if f.get("nominal_plant") is False:
            # Theorem 1 is a statement about the nominal model: on another plant the measured state
            # leaves the prediction, so only the plan's own constraints are expected to hold
            theorem1 = (
                f"Theorem 1   applies to the nominal model; this plant is mismatched, so the shifted plan starts off the "
                f"measured state (worst relative mismatch {f['worst_initial_mismatch']:.3g}, expected). The plan's own "
                f"constraints (gaps, bounds, terminal) held within {f['tolerance']:.1e} in "
                f"{f['constraints_held_steps']}/{f['checked_steps']} steps; worst residual {f['worst_residual']:.3g} "
                f"({f['worst_entry'] or 'none'}; a real-time solver's plans carry gaps of its QP tolerance)"
            )
        else:
            theorem1 = (
                f"Theorem 1   shifted plan feasible for the next problem in {f['feasible_steps']}/{f['checked_steps']} steps "
                f"(tolerance {f['tolerance']:.1e}); worst residual {f['worst_residual']:.3g} ({f['worst_entry'] or 'none'}), "
                f"worst relative initial mismatch {f['worst_initial_mismatch']:.3g} (the RK4 error of one period on the nominal plant)"
            )
        out = [
            theorem1,
            f"Lyapunov    V(next) - V + int l <= {ly['tolerance']:.3g} in {ly['checked_steps'] - ly['violations']}/{ly['checked_steps']} steps; "
            f"worst {ly['worst']:.3g} at t={ly['worst_time']}",
        ]
        if cp["beta"] is None:
            out.append(f"Theorem 2   no integral passivity constraint: z0 + int(du'dw) reached {cp['max_integral']:.6g} (not bounded)")
        else:
            out.append(
                f"Theorem 2   z0 + int(u'w + gamma u'u) <= beta: max {cp['max_integral']:.6g} of beta {cp['beta']}, "
                f"margin {cp['margin']:.6g} ({'holds' if cp['holds'] else 'VIOLATED'})"
            )
        if pd is None:
            out.append("plant       no storage function: dissipation not checked")
        else:
            out.append(
                f"plant       int(u'y - rho y'y) >= S(x(t)) - S(x(0)) with rho={pd['rho']}: min slack {pd['min_slack']:.3g} "
                f"at t={pd['min_slack_time']:.4g} ({'holds' if pd['holds'] else 'VIOLATED'})"
            )
        return out


def certify(
    result: ClosedLoopResult,
    ocp: PassiveOCP,
    plant: Model | None = None,
    *,
    rho: float = 0.0,
    feasibility_tol: float = 1e-6,
    decrease_tol: float | None = None,
    dissipation_tol: float = 1e-6,
) -> Certificate:
    """The certificate of a run: Theorem 1, the Lyapunov decrease, Theorem 2 and the plant's dissipation (eq. (2)).

    Computed from the per-instant numbers that results.csv also holds (see the module docstring).

    **Parameters**

    - `result`: the `ClosedLoopResult` of `simulate`, with at least one step.
    - `ocp`: the controller's `PassiveOCP` (its beta and gamma).
    - `plant`: the plant `Model` the run used; None (the default): the dissipation is not checked and
      Theorem 1 is not told whether the plant is nominal.
    - `rho`: the plant's output-passivity index in the dissipation inequality; default 0.
    - `feasibility_tol`: the tolerance on the candidate's residuals and initial mismatch; default 1e-6.
    - `decrease_tol`: the tolerance on the Lyapunov decrease; None (the default): 1e-6 |V(x0, z0)|
      (solver accuracy).
    - `dissipation_tol`: the tolerance on the dissipation slack, relative to max(1, max |S|);
      default 1e-6.

    **Returns**

    - A `Certificate`.
    """
    steps = per_step(result)
    # Theorem 1
    res, mis = result.candidate_residual, result.candidate_mismatch
    checked = np.isfinite(res)
    worst_i = int(np.nanargmax(res)) if checked.any() else None
    worst_m = int(np.nanargmax(mis)) if checked.any() else None
    feas = {
        "checked_steps": int(checked.sum()),
        "feasible_steps": int(np.sum((res[checked] <= feasibility_tol) & (mis[checked] <= feasibility_tol))),
        "constraints_held_steps": int(np.sum(res[checked] <= feasibility_tol)),
        "nominal_plant": None if plant is None else bool(plant.same_signals(ocp.model) and dict(plant.params) == dict(ocp.model.params)),
        "tolerance": feasibility_tol,
        "worst_residual": float(res[worst_i]) if worst_i is not None else 0.0,
        "worst_entry": result.candidate_worst[worst_i] if worst_i is not None else "",
        "worst_initial_mismatch": float(mis[worst_m]) if worst_m is not None else 0.0,
        "worst_initial_mismatch_time": float(result.t[worst_m]) if worst_m is not None else None,
    }
    # Lyapunov decrease
    V = result.V
    tol = 1e-6 * abs(V[0]) if decrease_tol is None else decrease_tol
    dec = V[1:] - V[:-1] + result.predicted_cost[:-1]
    ok = np.isfinite(dec)
    worst_j = int(np.nanargmax(dec)) if ok.any() else None
    lyap = {
        "checked_steps": int(ok.sum()),
        "violations": int(np.sum(dec[ok] > tol)),
        "tolerance": float(tol),
        "worst": float(dec[worst_j]) if worst_j is not None else 0.0,
        "worst_time": float(result.t[worst_j]) if worst_j is not None else None,
    }
    # Theorem 2: the measured passivity integral
    gamma = float(ocp.passivity.gamma)
    beta = ocp.passivity.beta
    z0 = float(result.z[0])
    integral = z0 + np.concatenate([[0.0], np.cumsum(steps["z_increment"])])
    top = float(integral.max())
    ctrl = {
        "beta": beta,
        "gamma": gamma,
        "max_integral": top,
        "max_integral_time": float(np.append(result.t, result.t[-1] + result.settings["sampling_period"])[int(np.argmax(integral))]),
        "margin": None if beta is None else float(beta - top),
        "holds": None if beta is None else bool(top <= beta * (1 + 1e-9)),
        "max_controller_z": float(max(result.z.max(), result.z_final)),
    }
    # The plant's dissipation inequality
    dis = None
    if plant is not None and plant.has_storage:
        X = np.vstack([result.x, result.x_final])
        S = np.array([plant.storage(x) for x in X])
        absorbed = np.concatenate([[0.0], np.cumsum(steps["supply"] - rho * steps["output_sq"])])
        slack = absorbed - (S - S[0])
        i = int(np.argmin(slack))
        scale = max(1.0, float(np.max(np.abs(S))))
        dis = {
            "rho": rho,
            "min_slack": float(slack[i]),
            "min_slack_time": float(np.append(result.t, result.t[-1] + result.settings["sampling_period"])[i]),
            "tolerance": dissipation_tol * scale,
            "holds": bool(slack[i] >= -dissipation_tol * scale),
            "storage_start": float(S[0]),
            "storage_end": float(S[-1]),
        }
    return Certificate(feas, lyap, ctrl, dis)
