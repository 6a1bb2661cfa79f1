"""The closed loop of eq. (7) and Proposition 1: the passive controller driving a (mismatched) plant model.

The plant (any `Model` with the controller's dimensions, e.g. the mismatched arm) is
integrated by CVODES with tight tolerances under the piecewise-constant inputs the controller
applies. Along with the state, the integrator accumulates the measured supply int u'w and
int w'w, with w the plant's output, which give z in the `measured` mode (eq. 12) and the
dissipation check.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ._errors import DimensionError, InvalidArgumentError
from ._validation import positive, vector
from .controller import ControlStep, PassiveMPC
from .model import Model

__all__ = ["Plant", "ClosedLoopResult", "simulate"]


class Plant:
    """A plant model (eq. (14)) integrated over one shooting interval with a constant input (CVODES).

    Along with the state it integrates the measured supply int u'w, int w'w and the controller's z
    rate with the plant's output w in place of y (the increment of z in eq. (12)).

    **Parameters**

    - `model`: the plant, a `Model` (e.g. the nominal model `with_params(...)` changed).
    - `interval`: the integration time in seconds (the problem's T/N), > 0.
    - `supply_rate`: the controller's z rate as a CasADi function of (u, w) (`PassiveMPC.supply_rate`);
      None (the default): u'w.
    - `rtol`, `atol`: CVODES' relative and absolute tolerances, > 0; default 1e-10 each.

    **Raises**

    - `InvalidArgumentError`: if `interval`, `rtol` or `atol` is not finite and > 0.
    """

    def __init__(self, model: Model, interval: float, *, supply_rate: ca.Function | None = None, rtol: float = 1e-10, atol: float = 1e-10):
        self.model = model
        self.interval = positive("interval", interval)
        rtol = positive("rtol", rtol, fix="CVODES' relative tolerance, such as 1e-10")
        atol = positive("atol", atol, fix="CVODES' absolute tolerance, such as 1e-10")
        x = ca.SX.sym("x", model.n_states)
        u = ca.SX.sym("u", model.n_inputs)
        w = model.output_map(x)
        rate = ca.dot(u, w) if supply_rate is None else supply_rate(u, w)
        dae = {"x": x, "p": u, "ode": model.dynamics(x, u), "quad": ca.vertcat(ca.dot(u, w), ca.dot(w, w), rate)}
        self._F = ca.integrator("plant", "cvodes", dae, 0.0, self.interval, {"reltol": rtol, "abstol": atol})

    def advance(self, x, u) -> tuple[np.ndarray, float, float, float]:
        """Integrate one interval from state `x` under the constant input `u`.

        **Returns**

        - (x at the end of the interval, int u'w, int w'w, int of the controller's z rate), the
          integrals over the interval.
        """
        r = self._F(x0=x, p=u)
        q = np.asarray(r["qf"], dtype=float).reshape(-1)
        return np.asarray(r["xf"], dtype=float).reshape(-1), float(q[0]), float(q[1]), float(q[2])


@dataclass(frozen=True)
class ClosedLoopResult:
    """The log of a closed-loop run of eq. (7) (Proposition 1's loop on a plant model), returned by `simulate`.

    Per sampling instant k (K of them): `t, x, y, z` at the instant, the first applied input
    `u`, the value `V` of P(x, z), solver `status`/`iterations`/`solve_time` and
    whether a `fallback` was applied, the plan's `z_predicted` = z0(delta), the plan's cost of
    the applied intervals `predicted_cost` and Theorem 1's check of the shifted candidate for the
    next problem: `candidate_mismatch` (relative distance of its initial state from the measured
    one) and `candidate_residual` (worst other constraint, named in `candidate_worst`).
    `x_final`, `z_final` close the run. The interval grid (`t_fine`, `x_fine`, `u_fine`)
    holds every applied input, with the measured integrals over each interval of u'w
    (`supply_fine`), w'w (`output_sq_fine`) and the controller's z rate with w in place of y
    (`z_rate_fine`).

    The other fields: `plan_exhausted` (per instant: the last resort was applied),
    `applied_cost` (the stage cost integrated on the plant trajectory by the trapezoidal rule),
    `events` (one line per fallback, recovery, switch to the local feedback or early stop),
    `state_names`/`input_names`, `settings` (the run's settings, as summary.json records them),
    `plan_state_violation` (per instant: how far the followed plan leaves a soft X), `latency`,
    `preparation_time` and `preparation_after` (per instant: the controller's `step` call from the
    measurement to the inputs, its `prepare` call before it and the one after it, in the same
    period, in seconds; `ControlStep.latency`, `.preparation` and `PassiveMPC.last_preparation`;
    0 where no call prepared anything),
    `completed` (False: the run stopped early, an interrupt or a plant or solver failure) and
    `stop_reason` (why it stopped early: the time, the state and the cause). Shapes: K instants,
    d intervals per period, n states, m inputs; `x` (K, n), `u` (K, m), `x_fine` (K d + 1, n),
    `u_fine` and the `*_fine` integrals K d entries.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    u: np.ndarray
    V: np.ndarray
    status: list[str]
    iterations: np.ndarray
    solve_time: np.ndarray
    fallback: np.ndarray
    plan_exhausted: np.ndarray
    z_predicted: np.ndarray
    predicted_cost: np.ndarray
    candidate_mismatch: np.ndarray
    candidate_residual: np.ndarray
    candidate_worst: list[str]
    x_final: np.ndarray
    z_final: float
    t_fine: np.ndarray
    x_fine: np.ndarray
    u_fine: np.ndarray
    supply_fine: np.ndarray
    output_sq_fine: np.ndarray
    z_rate_fine: np.ndarray
    applied_cost: float
    events: list[str]
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    settings: dict = field(default_factory=dict)
    plan_state_violation: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per instant: how far the followed plan leaves a soft X
    latency: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per instant: ControlStep.latency (the step call to its return)
    preparation_time: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per instant: ControlStep.preparation
    preparation_after: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per instant: the prepare() after the step
    completed: bool = True  # False: the run stopped early (an interrupt, a plant or solver failure)
    stop_reason: str = ""  # why it stopped early: the time, the state and the cause

    @property
    def steps(self) -> int:
        """The number K of completed sampling instants."""
        return len(self.t)

    @property
    def fallbacks(self) -> int:
        """The number of instants whose inputs came from an earlier plan or the last resort."""
        return int(np.sum(self.fallback))


def simulate(
    controller: PassiveMPC,
    plant: Model,
    x0,
    duration: float,
    *,
    z0: float = 0.0,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    progress: Callable[[int, int, float, ControlStep], None] | None = None,
    check_candidates: bool = True,
) -> ClosedLoopResult:
    """Run the closed loop of eq. (7) and Proposition 1 for `duration` seconds from (x0, z0) on `plant`.

    The controller is started afresh (`PassiveMPC.start`); at every sampling instant it solves
    P(x, z) (`PassiveMPC.step`), the plant (CVODES, `Plant`) receives the inputs of the period, the
    controller prepares the next step and carries z (`PassiveMPC.update_z`: eq. (12) with the
    measured supply, or the prediction). With `check_candidates` the shifted plan (Theorem 1's
    candidate) is checked against each new problem P(x(t+delta), z(t+delta)) and its worst residual
    logged (`candidate_residual`). A failed solve inside the loop falls back (see `PassiveMPC`) and
    is logged in `status`, `fallback` and `events`; only the first problem may raise
    (`InfeasibleProblemError`).

    Nothing is lost when a run stops early (an interrupt, a plant whose integration fails, a
    solver that raises, ...): the exception is re-raised with `exc.partial_result`, a
    `ClosedLoopResult` of every completed step with `completed=False` and `stop_reason` naming the
    time, the state and the cause.

    The loop runs as a real-time one: after the first (cold) solve, the objects made so far are moved
    out of the garbage collector's scans (`gc.freeze()`, undone at the end), so that a full
    collection does not pause a step (on the arm at N = 1750 one took 14 ms, 1.4 times the period).
    It changes no result, only when memory is scanned.

    **Parameters**

    - `controller`: the `PassiveMPC` to run (its earlier run, if any, is forgotten).
    - `plant`: the plant `Model`, with the controller model's numbers of states and inputs (e.g. the
      nominal model `with_params(...)` changed).
    - `x0`: the initial state, inside X unless X is soft.
    - `duration`: the simulated time in seconds, > 0, a whole number K of sampling periods.
    - `z0`: the initial passivity state, <= beta; default 0.
    - `rtol`, `atol`: CVODES' tolerances for the plant, > 0; default 1e-10 each.
    - `progress`: `progress(k, K, t, step)`, called after every sampling instant k (t: the time at
      its end, `step`: its `ControlStep`) once the instant is complete; an exception it raises stops
      the run like any other, with that instant in `partial_result`. None (the default): nothing.
    - `check_candidates`: check Theorem 1's candidate at every instant (default True).

    **Returns**

    - The `ClosedLoopResult`.

    **Raises**

    - `InfeasibleProblemError`: if the first problem P(x0, z0) cannot be solved.
    - `InvalidArgumentError`: if `plant` is not a `Model`, `duration` is not a positive whole number
      of sampling periods, `x0` is outside a hard X, `z0` is above beta, or a tolerance is not > 0.
    - `DimensionError`: if `plant` does not match the controller's model, or `x0` has the wrong
      length.
    - Any exception of the run itself (e.g. `KeyboardInterrupt`), with `exc.partial_result`.
    """
    ocp = controller.ocp
    if not isinstance(plant, Model):
        raise InvalidArgumentError(f"plant must be a Model, got {type(plant).__name__}")
    if not plant.same_signals(ocp.model):
        raise DimensionError(
            f"plant {plant.name!r} has {plant.n_states} states and {plant.n_inputs} inputs; the controller's model "
            f"has {ocp.model.n_states} and {ocp.model.n_inputs}"
        )
    delta = controller.sampling_period
    duration = positive("duration", duration, fix="the simulated time in seconds")
    K = round(duration / delta)
    if K < 1 or not math.isclose(K * delta, duration, rel_tol=1e-9, abs_tol=1e-12):
        raise InvalidArgumentError(
            f"duration={duration} is not a whole number of sampling periods ({delta} s); use a multiple of {delta}"
        )
    x = ocp.check_initial_state(x0)
    z = float(vector("z0", z0, 1)[0])
    d = controller.steps_per_sample
    dt = ocp.interval
    sim = Plant(plant, dt, supply_rate=controller.supply_rate, rtol=rtol, atol=atol)
    controller.start(x, z)  # a run always starts afresh: no plan, z or warm start of an earlier run
    n, m = plant.n_states, plant.n_inputs

    T = np.arange(K) * delta
    X = np.empty((K, n))
    Y = np.empty((K, m))
    Z = np.empty(K)
    U = np.empty((K, m))
    V = np.empty(K)
    status: list[str] = []
    iters = np.zeros(K, dtype=int)
    stime = np.zeros(K)
    fb = np.zeros(K, dtype=bool)
    exhausted = np.zeros(K, dtype=bool)
    plan_viol = np.zeros(K)
    latency, prep_time, prep_after = np.zeros(K), np.zeros(K), np.zeros(K)
    zpred = np.empty(K)
    pcost = np.empty(K)
    cand_mismatch = np.full(K, np.nan)
    cand_res = np.full(K, np.nan)
    cand_worst: list[str] = [""] * K
    Xf = np.empty((K * d + 1, n))
    Uf = np.empty((K * d, m))
    supply = np.empty(K * d)
    wsq = np.empty(K * d)
    zrate = np.empty(K * d)
    events: list[str] = []
    applied_cost = 0.0
    stage_cost = ocp.stage_cost_function
    Xf[0] = x
    wall = time.perf_counter()
    done, x_done, z_done, cost_done = 0, x.copy(), z, 0.0  # the state after the last completed period
    stop: BaseException | None = None
    frozen = False
    try:
        for k in range(K):
            if k == 1:
                # the objects made so far (the controller, its compiled code, the first plan) leave the
                # garbage collector's scans, whose full passes paused a step of the arm at N = 1750 by
                # 13-14 ms (BENCHMARKS.md "Deadlines", "The deadline settings in a fast sitting")
                gc.collect()
                gc.freeze()
                frozen = True
            step = controller.step(x)
            sol = step.solution
            X[k], Z[k], Y[k] = x, z, plant.output(x)
            if sol is None:  # the terminal set's local feedback
                V[k] = np.nan
                status.append("local")
                if k == 0 or status[k - 1] != "local":
                    events.append(f"t={T[k]:.4f}: state in the terminal set; switched to its local feedback")
            else:
                V[k] = sol.value if sol.ok else np.nan
                status.append(sol.status.value)
                iters[k], stime[k] = sol.iterations, sol.solve_time
            fb[k], exhausted[k], plan_viol[k] = step.fallback, step.plan_exhausted, step.plan_state_violation
            latency[k], prep_time[k] = step.latency, step.preparation
            zpred[k], pcost[k] = step.z_predicted, step.predicted_cost
            U[k] = step.inputs[0]
            if step.fallback:
                what = f"{step.last_resort} (plan exhausted)" if step.last_resort else "the shifted previous plan"
                retry = f"cold re-try {step.recovery}: " if step.recovery else ""
                events.append(f"t={T[k]:.4f}: {retry}solve failed ({sol.message}); applied {what}")
            elif step.recovery:
                events.append(f"t={T[k]:.4f}: P(x, z) solved again cold {step.recovery}; back to the MPC")
            dz = 0.0
            for j in range(d):
                u = step.inputs[j]
                i = k * d + j
                # the applied cost, integrated on the plant trajectory by the trapezoidal rule
                c0 = float(stage_cost(x, u))
                x, supply[i], wsq[i], zrate[i] = sim.advance(x, u)
                applied_cost += 0.5 * dt * (c0 + float(stage_cost(x, u)))
                Uf[i], Xf[i + 1] = u, x
                dz += zrate[i]
            controller.prepare()  # the next step's preparation, "while the plant runs"
            prep_after[k] = controller.last_preparation
            z = controller.update_z(supply=dz)  # eq. (12), or the prediction: the controller's choice
            if check_candidates and (check := controller.candidate_check(x, z)) is not None:
                cand_mismatch[k], cand_res[k], cand_worst[k] = check
            done, x_done, z_done, cost_done = k + 1, x.copy(), z, applied_cost
            if progress is not None:  # after the step is complete: a progress that raises stops the run there
                progress(k, K, (k + 1) * delta, step)
    except BaseException as exc:  # every failure: recorded with the completed steps, then re-raised
        stop = exc
    finally:
        if frozen:
            gc.unfreeze()
    settings = {
        "duration": duration, "sampling_period": delta, "horizon": ocp.horizon, "intervals": ocp.intervals,
        "z_update": controller.z_update, "plant": plant.name, "plant_params": dict(plant.params),
        "model_params": dict(ocp.model.params), "beta": ocp.passivity.beta,
        "soft_state_bounds": None if ocp.soft_state_bounds is None else {
            "linear": ocp.soft_state_bounds.linear.tolist(), "quadratic": ocp.soft_state_bounds.quadratic.tolist()},
        "gamma": ocp.passivity.gamma, "passivity": ocp.passivity.settings(), "last_resort": controller.last_resort.name,
        "compile": controller.problem.compile_summary, "rtol": rtol, "atol": atol, "wall_time_s": time.perf_counter() - wall,
    }
    reason = ""
    if stop is not None:
        cause = f"{type(stop).__name__}: {stop}".rstrip(": ") if str(stop) else type(stop).__name__
        reason = (f"stopped at t={done * delta:.4f} s after {done} of {K} steps, state "
                  f"{np.array2string(x_done, precision=4, separator=', ')}, z={z_done:.6g}: {cause}")
        events.append(reason)
    n_fine = done * d
    result = ClosedLoopResult(
        t=T[:done], x=X[:done], y=Y[:done], z=Z[:done], u=U[:done], V=V[:done], status=status[:done], iterations=iters[:done],
        solve_time=stime[:done], fallback=fb[:done], plan_exhausted=exhausted[:done], z_predicted=zpred[:done],
        predicted_cost=pcost[:done], candidate_mismatch=cand_mismatch[:done], candidate_residual=cand_res[:done],
        candidate_worst=cand_worst[:done], x_final=x_done, z_final=z_done, plan_state_violation=plan_viol[:done],
        latency=latency[:done], preparation_time=prep_time[:done], preparation_after=prep_after[:done],
        t_fine=np.arange(n_fine + 1) * dt, x_fine=Xf[: n_fine + 1], u_fine=Uf[:n_fine], supply_fine=supply[:n_fine],
        output_sq_fine=wsq[:n_fine], z_rate_fine=zrate[:n_fine], applied_cost=cost_done, events=events,
        state_names=plant.states, input_names=plant.inputs, settings=settings, completed=stop is None, stop_reason=reason,
    )
    if stop is not None:
        # the same exception, carrying the log of every completed step and saying where it stopped
        stop.partial_result = result
        stop.add_note(f"passivempc.simulate: {reason}; the completed steps are in exc.partial_result")
        raise stop
    return result
