"""A permanent-magnet DC motor (an electric drive), voltage in, current out.

    L di/dt = u - R i - k w
    J dw/dt = k i - b w
    dphi/dt = w

State [i, w, phi] (current, speed, shaft angle), input the voltage u, output the current i, so
u'y = u i is the electrical power. The storage S = L i^2/2 + J w^2/2 (magnetic plus kinetic
energy) gives dS/dt = u i - R i^2 - b w^2: strictly output passive with rho = R.
Passivity-based control of drives (Ortega et al.) uses exactly this port. Every angle at rest
with zero current is an equilibrium with zero voltage, so a position target needs u_bar = 0.
"""

from __future__ import annotations

from collections.abc import Mapping

from ..model import Model

__all__ = ["DC_MOTOR_PARAMS", "dc_motor"]

#: Nominal parameters of a small servo motor (SI units).
DC_MOTOR_PARAMS: Mapping[str, float] = {"L": 0.5, "R": 1.0, "k": 0.5, "J": 0.02, "b": 0.01}


def dc_motor(params: Mapping[str, float] | None = None) -> Model:
    """The DC motor as a `Model`, with S = L i^2/2 + J w^2/2 as the storage function.

    **Parameters**

    - `params`: overrides entries of `DC_MOTOR_PARAMS`; None (the default): the nominal motor.

    **Raises**

    - `InvalidArgumentError`: if `params` names an unknown parameter or a value is not finite.
    """
    model = Model.from_functions(
        lambda x, u, p: [(u[0] - p["R"] * x[0] - p["k"] * x[1]) / p["L"], (p["k"] * x[0] - p["b"] * x[1]) / p["J"], x[1]],
        lambda x, p: x[0],
        states=("current", "speed", "angle"),
        inputs=("voltage",),
        outputs=("current",),
        params=DC_MOTOR_PARAMS,
        storage=lambda x, p: 0.5 * p["L"] * x[0] ** 2 + 0.5 * p["J"] * x[1] ** 2,
        name="dc_motor",
        description="permanent-magnet DC motor, voltage in, current out",
    )
    return model if params is None else model.with_params(params)
