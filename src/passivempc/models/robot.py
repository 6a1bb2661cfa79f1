"""The flexible-joint two-link arm of the paper's section 5 (eq. 18).

    M(q) q'' + C(q, q') q' + F(q') = K (theta - q)
    J theta'' + K (theta - q) = u

State order [theta1, theta2, dtheta1, dtheta2, q1, q2, dq1, dq2]; input u = motor torques;
output y = theta' (the motor velocities), so the supply rate is theta'u, the arm's passive port.
The storage function is the total energy H = q'M(q)q'/2 + theta''J theta'/2 + (theta-q)'K(theta-q)/2,
for which dH/dt = theta''u - q''F(q').
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import casadi as ca
import numpy as np

from ..model import Model
from ..fallback import DampingInjection
from ..ocp import Box, Equilibrium, PassiveOCP, Passivity, QuadraticCost

__all__ = [
    "NOMINAL_PARAMS", "REAL_PARAMS", "PAPER_SETTINGS", "TARGET_ANGLES", "flexible_joint_robot", "paper_problem",
    "paper_figures", "robot_matrices", "robot_target", "robot_terminal_set",
]

#: The paper's nominal parameters (de = delta_e, b1, b2 the friction coefficients beta1, beta2).
NOMINAL_PARAMS: Mapping[str, float] = {
    "m1": 1.0, "l1": 1.0, "me": 2.0, "de": math.pi / 6, "I1": 0.12, "lc1": 0.5, "Ie": 0.25,
    "lce": 0.6, "J1": 0.6, "J2": 0.5, "k1": 1.0, "k2": 1.5, "b1": 0.01, "b2": 0.05,
}

#: The paper's "real" arm: other load, stiffness and friction; the rest as nominal.
REAL_PARAMS: Mapping[str, float] = {
    **NOMINAL_PARAMS,
    "me": 1.0, "de": math.pi / 12, "Ie": 0.25, "lce": 1.0, "k1": 0.4, "k2": 0.6, "b1": 1e-5, "b2": 1e-6,
}

#: The paper's target q = theta = (pi/3, pi/2).
TARGET_ANGLES = (math.pi / 3, math.pi / 2)

STATES = ("theta1", "theta2", "dtheta1", "dtheta2", "q1", "q2", "dq1", "dq2")


def robot_matrices(q, dq, p):
    """M(q), C(q, dq) and F(dq) of eq. (18), as printed in section 5.

    **Parameters**

    - `q`, `dq`: the link angles and velocities (CasADi or numbers, 2 entries each).
    - `p`: parameter names (as in `NOMINAL_PARAMS`) -> values or symbols.

    **Returns**

    - (M, C, F) as CasADi expressions.
    """
    a1 = p["I1"] + p["m1"] * p["lc1"] ** 2 + p["Ie"] + p["me"] * p["lce"] ** 2 + p["me"] * p["l1"] ** 2
    a2 = p["Ie"] + p["me"] * p["lce"] ** 2
    a3 = p["me"] * p["l1"] * p["lce"] * ca.cos(p["de"])
    a4 = p["me"] * p["l1"] * p["lce"] * ca.sin(p["de"])
    c2, s2 = ca.cos(q[1]), ca.sin(q[1])
    m11 = a1 + 2 * a3 * c2 + 2 * a4 * s2
    m12 = a2 + a3 * c2 + a4 * s2
    M = ca.vertcat(ca.horzcat(m11, m12), ca.horzcat(m12, a2))
    hq = a3 * s2 - a4 * c2
    C = ca.vertcat(
        ca.horzcat(-hq * dq[1], -hq * (dq[0] + dq[1])),
        ca.horzcat(hq * dq[0], 0),
    )
    F = ca.vertcat(p["b1"] * dq[0], p["b2"] * dq[1])
    return M, C, F


def _rhs(x, u, p):
    theta, dtheta, q, dq = x[0:2], x[2:4], x[4:6], x[6:8]
    M, C, F = robot_matrices(q, dq, p)
    K = ca.diag(ca.vertcat(p["k1"], p["k2"]))
    J = ca.vertcat(p["J1"], p["J2"])
    spring = K @ (theta - q)
    ddtheta = (u - spring) / J
    ddq = ca.solve(M, spring - C @ dq - F)
    return [dtheta, ddtheta, dq, ddq]


def _energy(x, p):
    theta, dtheta, q, dq = x[0:2], x[2:4], x[4:6], x[6:8]
    M, _, _ = robot_matrices(q, dq, p)
    d = theta - q
    return (
        0.5 * ca.dot(dq, M @ dq)
        + 0.5 * (p["J1"] * dtheta[0] ** 2 + p["J2"] * dtheta[1] ** 2)
        + 0.5 * (p["k1"] * d[0] ** 2 + p["k2"] * d[1] ** 2)
    )


def flexible_joint_robot(params: Mapping[str, float] | None = None) -> Model:
    """The paper's flexible-joint arm of eq. (18) as a `Model`, with its energy as the storage function.

    **Parameters**

    - `params`: overrides entries of `NOMINAL_PARAMS`; pass `REAL_PARAMS` for the paper's
      mismatched plant. None (the default): the nominal arm.

    **Raises**

    - `InvalidArgumentError`: if `params` names an unknown parameter or a value is not finite.
    """
    base = Model.from_functions(
        _rhs,
        lambda x, p: x[2:4],
        states=STATES,
        inputs=("u1", "u2"),
        outputs=("dtheta1", "dtheta2"),
        params=NOMINAL_PARAMS,
        storage=_energy,
        name="flexible_joint_robot",
        description="flexible-joint two-link arm, section 5 of the paper",
    )
    return base if params is None else base.with_params(params)


#: The paper's section-5 settings.
PAPER_SETTINGS: Mapping[str, float] = {
    "horizon": 3.5, "intervals": 1750, "sampling_period": 0.01, "beta": 1000.0, "gamma": 0.01,
    "angle_weight": 5000.0, "input_weight": 0.01, "angle_bound": 5 * math.pi / 6, "rate_bound": 50.0,
    "torque_bound": 1000.0,
}


def robot_target() -> np.ndarray:
    """x_bar = [pi/3, pi/2, 0, 0, pi/3, pi/2, 0, 0]: at rest with q = theta on target."""
    a, b = TARGET_ANGLES
    return np.array([a, b, 0.0, 0.0, a, b, 0.0, 0.0])


def paper_problem(
    model: Model | None = None,
    *,
    horizon: float = PAPER_SETTINGS["horizon"],
    intervals: int = int(PAPER_SETTINGS["intervals"]),
    passivity: Passivity | None | str = "paper",
) -> PassiveOCP:
    """P(x, z) of eq. (6) for the arm with the paper's cost, sets, target and beta = 1000, gamma = 0.01 (section 5).

    l = 5000 |q - q_bar|^2 + 5000 |theta - theta_bar|^2 + 0.01 |u|^2; |theta_i|, |q_i| <= 5 pi/6,
    rates <= 50, |u_i| <= 1000; x(T) = `robot_target()`; last resort `DampingInjection(gain=20.0)`.

    **Parameters**

    - `model`: the controller's model; None (the default): the nominal `flexible_joint_robot()`.
    - `horizon`: T in seconds; default 3.5 (the paper's).
    - `intervals`: N; default 1750 (the paper's, 2 ms per interval).
    - `passivity`: "paper" (the default: `Passivity(beta=1000, gamma=0.01)`), None (drops the
      passivity constraint: standard MPC) or a constraint object.

    **Returns**

    - The `PassiveOCP`.
    """
    model = flexible_joint_robot() if model is None else model
    s = PAPER_SETTINGS
    xbar = robot_target()
    angle, rate = s["angle_bound"], s["rate_bound"]
    X = Box.symmetric([angle, angle, rate, rate, angle, angle, rate, rate])
    U = Box.symmetric([s["torque_bound"]] * 2)
    weights = [s["angle_weight"]] * 2 + [0.0] * 2 + [s["angle_weight"]] * 2 + [0.0] * 2
    cost = QuadraticCost(state_weight=weights, input_weight=[s["input_weight"]] * 2, state_ref=xbar, input_ref=[0.0, 0.0])
    if passivity == "paper":
        passivity = Passivity(beta=s["beta"], gamma=s["gamma"])
    return PassiveOCP(
        model=model, stage_cost=cost, horizon=horizon, intervals=intervals, state_bounds=X, input_bounds=U,
        equilibrium=Equilibrium(state=xbar, input=np.zeros(2)), passivity=passivity,
        # the last resort once no plan is left: damping injected at the motor velocities (the passive
        # output), with the gain of the terminal set's motor-side PD law
        last_resort=DampingInjection(gain=20.0),
    )


def paper_figures(result, ocp: PassiveOCP) -> dict:
    """The paper's Figs. 3-8 for a run of the arm, keyed by file name ("fig3_q.png", ...; Fig. 7 only with beta)."""
    from ..plots import plot_signals, plot_z_over_beta

    figs = {
        "fig3_q.png": plot_signals(result, ["q1", "q2"], ocp=ocp, title="Fig. 3: q (q1 dashed, q2 solid)", ylabel="rad"),
        "fig4_theta.png": plot_signals(result, ["theta1", "theta2"], ocp=ocp, title="Fig. 4: theta", ylabel="rad"),
        "fig5_dq.png": plot_signals(result, ["dq1", "dq2"], ocp=ocp, title="Fig. 5: dq", ylabel="rad/s"),
        "fig6_dtheta.png": plot_signals(result, ["dtheta1", "dtheta2"], ocp=ocp, title="Fig. 6: dtheta", ylabel="rad/s"),
        "fig8_u.png": plot_signals(result, ["u1", "u2"], ocp=ocp, title="Fig. 8: u (u1 dashed, u2 solid)", ylabel="N m", zoom=0.2),
    }
    if ocp.passivity.beta is not None:
        figs["fig7_z_over_beta.png"] = plot_z_over_beta(result, ocp.passivity.beta, title="Fig. 7: z(t)/beta")
    return dict(sorted(figs.items()))


def robot_terminal_set(model: Model | None = None, *, kp: float = 50.0, kd: float = 20.0, **options):
    """A terminal set X_f for the arm (Remark 1): the motor-side PD law u = -kp (theta - theta_bar) - kd theta'.

    W = H(x) + kp |theta - theta_bar|^2 / 2 with H the arm's energy written about the target; along
    the closed loop dW/dt = -kd |theta'|^2 - q'F(q') <= 0 (no gravity: the arm moves in the
    horizontal plane). The level is computed and checked by `passivempc.terminal_set`.

    **Parameters**

    - `model`: the arm; None (the default): the nominal `flexible_joint_robot()`.
    - `kp`, `kd`: the PD gains, default 50 and 20.
    - `**options`: passed to `terminal_set` (`samples`, `spread`, `margin`, ...).

    **Returns**

    - The `TerminalSet`.

    **Raises**

    - `InvalidArgumentError`: as `terminal_set` (e.g. if invariance fails).
    """
    from ..terminal import terminal_set

    model = flexible_joint_robot() if model is None else model
    p = dict(model.params)
    xbar = robot_target()
    tbar = ca.DM(xbar[:2])

    def W(x):
        theta, dtheta, q, dq = x[0:2], x[2:4], x[4:6], x[6:8]
        M, _, _ = robot_matrices(q, dq, p)
        d = theta - q
        e = theta - tbar
        return (0.5 * ca.dot(dq, M @ dq) + 0.5 * (p["J1"] * dtheta[0] ** 2 + p["J2"] * dtheta[1] ** 2)
                + 0.5 * (p["k1"] * d[0] ** 2 + p["k2"] * d[1] ** 2) + 0.5 * kp * ca.dot(e, e))

    def feedback(x):
        return -kp * (x[0:2] - tbar) - kd * x[2:4]

    s = PAPER_SETTINGS
    angle, rate = s["angle_bound"], s["rate_bound"]
    return terminal_set(
        model, feedback=feedback, lyapunov=W, state_bounds=Box.symmetric([angle, angle, rate, rate, angle, angle, rate, rate]),
        input_bounds=Box.symmetric([s["torque_bound"]] * 2), target=xbar, **options,
    )
