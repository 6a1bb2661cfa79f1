"""The gallery: passive systems with a nominal model and a mismatched plant, ready to run.

`EXAMPLES[name]` gives the problem builder (keywords `intervals`, `horizon` and `passivity`:
a constraint object, None for the standard MPC, or the example's own when omitted: "paper" for
`robot`, "default" for the others), the plant, the initial state and the run settings;
`passivempc run NAME` runs one from the command line.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .model import Model
from .models import REAL_PARAMS, flexible_joint_robot, mass_spring_damper, paper_problem
from .models.dc_motor import dc_motor
from .ocp import Box, Equilibrium, PassiveOCP, Passivity, QuadraticCost

__all__ = ["Example", "EXAMPLES", "msd_chain_problem", "dc_motor_problem"]


@dataclass(frozen=True)
class Example:
    """A gallery example: a P(x, z) of eq. (6), its mismatched plant (eq. (14)) and the run's settings.

    **Parameters**

    - `name`: the gallery name (the key in `EXAMPLES`).
    - `description`: one line.
    - `problem`: the builder of the `PassiveOCP` (keywords `intervals`, `horizon`, `passivity`).
    - `plant`: the builder of the mismatched plant `Model`.
    - `x0`: the initial state.
    - `sampling_period`: delta in seconds.
    - `duration`: the run's length in seconds.
    - `intervals`: the example's N.
    """

    name: str
    description: str
    problem: Callable[..., PassiveOCP]
    plant: Callable[[], Model]
    x0: tuple[float, ...]
    sampling_period: float
    duration: float
    intervals: int


def msd_chain_problem(*, intervals: int = 40, horizon: float = 8.0, passivity="default", masses: int = 3) -> PassiveOCP:
    """P(x, z) for a chain of masses (force on the first, output its velocity) moved by 0.5 and held there.

    At the target every spring between masses is relaxed and the wall spring holds the chain:
    u_bar = k1 * 0.5. The supply is in deviations from (u_bar, y_bar = 0). Cost weights 10 on the
    positions, 1 on the velocities, 0.1 on the force; |p| <= 2, |v| <= 3, |u| <= 4.

    **Parameters**

    - `intervals`: N; default 40.
    - `horizon`: T in seconds; default 8.0.
    - `passivity`: "default" (`Passivity(beta=3.0, gamma=0.05)`), None (the standard MPC) or a
      constraint object.
    - `masses`: the number of masses, an integer >= 1; default 3.

    **Returns**

    - The `PassiveOCP`.
    """
    model = mass_spring_damper(masses)
    a = 0.5
    xbar = np.concatenate([np.full(masses, a), np.zeros(masses)])
    ubar = np.array([model.params["k1"] * a])
    w = np.concatenate([np.full(masses, 10.0), np.ones(masses)])
    return PassiveOCP(
        model=model,
        stage_cost=QuadraticCost(state_weight=w, input_weight=[0.1], state_ref=xbar, input_ref=ubar),
        horizon=horizon, intervals=intervals,
        state_bounds=Box.symmetric([2.0] * masses + [3.0] * masses), input_bounds=Box([-4.0], [4.0]),
        equilibrium=Equilibrium(xbar, ubar),
        passivity=Passivity(beta=3.0, gamma=0.05) if passivity == "default" else passivity,
    )


def msd_chain_plant(masses: int = 3) -> Model:
    """The mismatched chain: heavier last mass, softer and less damped couplings.

    m_n = 1.5, k2 = 0.7, c2 = 0.1, c_n = 0.05 (n = `masses`), the rest as `mass_spring_damper`'s defaults.
    """
    return mass_spring_damper(masses).with_params({f"m{masses}": 1.5, "k2": 0.7, "c2": 0.1, f"c{masses}": 0.05})


def dc_motor_problem(*, intervals: int = 40, horizon: float = 2.0, passivity="default", angle: float = 3.0) -> PassiveOCP:
    """P(x, z) for turning the motor shaft by `angle` rad and stopping there.

    With |u| <= 24 V, |i| <= 10 A, |w| <= 50 rad/s; cost weights 0.1 (current, speed), 100 (angle),
    0.01 (voltage).

    **Parameters**

    - `intervals`: N; default 40.
    - `horizon`: T in seconds; default 2.0.
    - `passivity`: "default" (`Passivity(beta=20.0, gamma=0.01)`), None (the standard MPC) or a
      constraint object.
    - `angle`: the target angle in rad, within |phi| <= 10; default 3.0.

    **Returns**

    - The `PassiveOCP`.
    """
    model = dc_motor()
    xbar = np.array([0.0, 0.0, angle])
    return PassiveOCP(
        model=model,
        stage_cost=QuadraticCost(state_weight=[0.1, 0.1, 100.0], input_weight=[0.01], state_ref=xbar, input_ref=[0.0]),
        horizon=horizon, intervals=intervals,
        state_bounds=Box([-10.0, -50.0, -10.0], [10.0, 50.0, 10.0]), input_bounds=Box([-24.0], [24.0]),
        equilibrium=Equilibrium(xbar, [0.0]),
        passivity=Passivity(beta=20.0, gamma=0.01) if passivity == "default" else passivity,
    )


def dc_motor_plant() -> Model:
    """The mismatched motor: warmer winding (higher R), heavier load, more friction (R = 1.3, J = 0.03, b = 0.02)."""
    return dc_motor({"R": 1.3, "J": 0.03, "b": 0.02})


EXAMPLES: dict[str, Example] = {
    "robot": Example(
        "robot", "the paper's flexible-joint arm against its 'real' parameters (section 5)",
        lambda **kw: paper_problem(**kw), lambda: flexible_joint_robot(REAL_PARAMS), (0.0,) * 8, 0.01, 25.0, 1750,
    ),
    "msd-chain": Example(
        "msd-chain", "a linear chain of three masses, springs and dampers, moved by 0.5",
        msd_chain_problem, msd_chain_plant, (0.0,) * 6, 0.2, 20.0, 40,
    ),
    "dc-motor": Example(
        "dc-motor", "a DC motor's shaft turned by 3 rad (electric drive, supply = electrical power)",
        dc_motor_problem, dc_motor_plant, (0.0, 0.0, 0.0), 0.05, 4.0, 40,
    ),
}
