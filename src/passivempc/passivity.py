"""Numeric passivity analysis of a model (eqs. 2-3, Proposition 1's hypothesis): is dS/dt <= u'y - rho y'y on X x U?

`check_passivity` tests the dissipation inequality pointwise at sampled (x, u) and along
simulated trajectories with random piecewise-constant inputs, reports the worst point found
(a counter-example when the verdict is "not passive") and estimates the largest rho for which
the inequality holds at the samples (the output-feedback passivity index). Sampling can find a
counter-example but never prove passivity: a "passive" verdict means "no violation found".
For linear models `lti_cross_check` asks python-control (optional extra `control`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ._errors import DimensionError, InvalidArgumentError
from ._validation import positive, positive_int
from .model import Model
from .ocp import Box

__all__ = ["PassivityReport", "check_passivity", "linearize", "lti_cross_check"]


@dataclass(frozen=True)
class PassivityReport:
    """The verdict of `check_passivity` on the dissipation inequality dS/dt <= u'y - rho y'y (eqs. (2)-(3)).

    `passive`: no violation of dS/dt <= u'y - rho y'y (beyond `tolerance`) was found.
    `worst_state`/`worst_input`/`worst_value`: where dS/dt - u'y + rho y'y was largest.
    `rho_estimate`: the largest rho satisfying the inequality at every sample (-inf if even
    rho = -inf fails, i.e. energy is created where y = 0); an upper estimate of the true index for
    this storage function, which is the infimum over all of X x U. `trajectory_worst`: the most
    negative slack of the integral inequality along the simulations (inf without simulations).
    `rho`, `tolerance`, `samples`, `trajectories`: the settings checked; `message`: the
    verdict in one line, with the counter-example when not passive.
    """

    passive: bool
    rho: float
    tolerance: float
    worst_value: float
    worst_state: np.ndarray
    worst_input: np.ndarray
    rho_estimate: float
    samples: int
    trajectories: int
    trajectory_worst: float
    message: str


def _sample_box(box: Box, count: int, rng, scale: float) -> np.ndarray:
    lo = np.where(np.isfinite(box.lower), box.lower, -scale)
    hi = np.where(np.isfinite(box.upper), box.upper, scale)
    return rng.uniform(lo, hi, size=(count, box.size))


def check_passivity(
    model: Model,
    storage=None,
    *,
    state_bounds: Box,
    input_bounds: Box,
    rho: float = 0.0,
    samples: int = 2000,
    trajectories: int = 10,
    duration: float = 2.0,
    intervals: int = 20,
    seed: int = 0,
    tolerance: float = 1e-9,
    scale: float = 10.0,
) -> PassivityReport:
    """Test the dissipation inequality dS/dt <= u'y - rho y'y of `model` on X x U (eq. (2), Proposition 1's hypothesis).

    Pointwise at `samples` uniform draws of (x, u), and along `trajectories` CVODES simulations
    with random piecewise-constant inputs (int (u'y - rho y'y) >= S(x(t)) - S(x(0)); a simulation
    stops once it leaves X). Sampling finds counter-examples but never proves passivity.

    **Parameters**

    - `model`: the `Model` to test (raw u'y, not in deviations from a target).
    - `storage`: S(x), a function of a CasADi symbol x; None (the default): the model's own storage
      function.
    - `state_bounds`, `input_bounds`: X and U (`Box`) to sample from; infinite bounds are sampled
      within +-`scale`.
    - `rho`: the output-passivity index tested, finite; default 0 (passivity).
    - `samples`: pointwise samples, an integer >= 1; default 2000.
    - `trajectories`: simulations, an integer >= 0; default 10.
    - `duration`: the length of each simulation in seconds, > 0; default 2.0.
    - `intervals`: constant-input intervals per simulation, an integer >= 1; default 20.
    - `seed`: every draw comes from it; default 0.
    - `tolerance`: the violation tolerated pointwise (and, at least 1e-7, on the integral slack);
      default 1e-9.
    - `scale`: the half-width used for infinite bounds, > 0; default 10.

    **Returns**

    - A `PassivityReport`.

    **Raises**

    - `DimensionError`: if the boxes do not match the model's numbers of states and inputs.
    - `InvalidArgumentError`: if an option is out of range or `rho` is not finite, or `storage` is
      None and the model has no storage function.
    """
    n, m = model.n_states, model.n_inputs
    if state_bounds.size != n or input_bounds.size != m:
        raise DimensionError(f"state_bounds/input_bounds must have sizes {n} and {m} for model {model.name!r}")
    samples = positive_int("samples", samples)
    positive("duration", duration)
    intervals = positive_int("intervals", intervals)
    trajectories = positive_int("trajectories", trajectories, minimum=0)
    positive("scale", scale)
    try:
        rho = float(rho)
    except (TypeError, ValueError):
        raise InvalidArgumentError(f"rho={rho!r} is not a number; give the output-passivity index to test, such as 0.0") from None
    if not np.isfinite(rho):
        raise InvalidArgumentError(f"rho={rho} must be finite")
    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u", m)
    if storage is None:
        S = model.storage_map(x)
    else:
        S = storage(x)
    y = model.output_map(x)
    dS = ca.jtimes(S, x, model.dynamics(x, u))
    parts = ca.Function("parts", [x, u], [dS, ca.dot(u, y), ca.dot(y, y), S])
    rng = np.random.default_rng(seed)
    X = _sample_box(state_bounds, samples, rng, scale)
    U = _sample_box(input_bounds, samples, rng, scale)
    F = parts.map(samples)
    dSv, uy, yy, _ = (np.asarray(v, dtype=float).reshape(-1) for v in F(X.T, U.T))
    excess = dSv - uy + rho * yy
    i = int(np.argmax(excess))
    # Largest rho with dS <= u'y - rho y'y at every sample.
    has_y = yy > 1e-12
    if np.any(~has_y & (dSv - uy > tolerance)):
        rho_est = -np.inf
    else:
        rho_est = float(np.min((uy[has_y] - dSv[has_y]) / yy[has_y])) if has_y.any() else np.inf
    worst = float(excess[i])
    worst_x, worst_u = X[i], U[i]

    # Along simulated trajectories: int (u'y - rho y'y) >= S(x(t)) - S(x(0)).
    traj_worst = np.inf
    if trajectories:
        dt = duration / intervals
        p = ca.SX.sym("p", m)
        dae = {"x": x, "p": p, "ode": model.dynamics(x, p), "quad": ca.dot(p, model.output_map(x)) - rho * ca.dot(model.output_map(x), model.output_map(x))}
        step = ca.integrator("sim", "cvodes", dae, 0.0, dt, {"reltol": 1e-10, "abstol": 1e-10})
        S_f = ca.Function("S", [x], [S])
        x0s = _sample_box(state_bounds, trajectories, rng, scale)
        for j in range(trajectories):
            xs, absorbed, S0 = x0s[j], 0.0, float(S_f(x0s[j]))
            for _ in range(intervals):
                uj = _sample_box(input_bounds, 1, rng, scale)[0]
                r = step(x0=xs, p=uj)
                xs = np.asarray(r["xf"], dtype=float).reshape(-1)
                absorbed += float(r["qf"])
                slack = absorbed - (float(S_f(xs)) - S0)
                if slack < traj_worst:
                    traj_worst = slack
                if not state_bounds.contains(xs):
                    break
    passive = worst <= tolerance and (traj_worst >= -max(tolerance, 1e-7))
    if passive:
        msg = f"passive with rho={rho}: no violation found at {samples} samples and {trajectories} trajectories"
    else:
        msg = (
            f"not passive with rho={rho}: dS/dt - u'y + rho y'y = {worst:.3g} > 0 at x={np.array2string(worst_x, precision=4)}, "
            f"u={np.array2string(worst_u, precision=4)}"
            + (f"; integral slack {traj_worst:.3g} along a trajectory" if traj_worst < -max(tolerance, 1e-7) else "")
        )
    return PassivityReport(
        passive=bool(passive), rho=rho, tolerance=tolerance, worst_value=worst, worst_state=worst_x, worst_input=worst_u,
        rho_estimate=rho_est, samples=samples, trajectories=trajectories, trajectory_worst=float(traj_worst), message=msg,
    )


def linearize(model: Model, x=None, u=None, *, check_linear: bool = True) -> tuple[np.ndarray, ...]:
    """The state-space matrices (A, B, C, D) of `model` linearised at (x, u).

    **Parameters**

    - `model`: the `Model`.
    - `x`, `u`: the point; None (the default): 0.
    - `check_linear`: raise if the Jacobians differ at a random second point (default True).

    **Returns**

    - (A, B, C, D) as numpy arrays.

    **Raises**

    - `InvalidArgumentError`: if `check_linear` and the model is not linear.
    """
    n, m = model.n_states, model.n_inputs
    xs, us = ca.SX.sym("x", n), ca.SX.sym("u", m)
    f, h = model.dynamics(xs, us), model.output_map(xs)
    jac = ca.Function("J", [xs, us], [ca.jacobian(f, xs), ca.jacobian(f, us), ca.jacobian(h, xs), ca.jacobian(h, us)])
    x = np.zeros(n) if x is None else np.asarray(x, dtype=float)
    u = np.zeros(m) if u is None else np.asarray(u, dtype=float)
    A, B, C, D = (np.asarray(v, dtype=float) for v in jac(x, u))
    if check_linear:
        rng = np.random.default_rng(1)
        A2, B2, C2, D2 = (np.asarray(v, dtype=float) for v in jac(rng.normal(size=n), rng.normal(size=m)))
        if not all(np.allclose(a, b) for a, b in ((A, A2), (B, B2), (C, C2), (D, D2))):
            raise InvalidArgumentError(f"model {model.name!r} is not linear (its Jacobians vary); pass check_linear=False to linearise")
    return A, B, C, D


def lti_cross_check(model: Model) -> dict:
    """python-control's verdicts for a linear model (a cross-check of `check_passivity`): passive, and its index.

    `control.ispassive` and `control.get_output_fb_index` of the model's (A, B, C, D).

    **Returns**

    - `{"passive": bool, "output_fb_index": float}`.

    **Raises**

    - `ImportError`: if python-control is not installed (`pip install 'passivempc[control]'`).
    - `InvalidArgumentError`: if the model is not linear.
    """
    try:
        import control
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("lti_cross_check needs python-control: pip install 'passivempc[control]'") from exc
    A, B, C, D = linearize(model)
    sys = control.ss(A, B, C, D)
    return {"passive": bool(control.ispassive(sys)), "output_fb_index": float(control.get_output_fb_index(sys))}
