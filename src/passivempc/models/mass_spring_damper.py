"""A mass-spring-damper chain: masses in a row, springs and dampers between neighbours.

The first mass is driven by a force; the output is its velocity, so the supply rate is power
and the total energy is a storage function (dS/dt = u'y - sum c_i (relative velocity)^2).
Each mass i has parameters m{i}, k{i}, c{i} (spring and damper to its left neighbour, the
wall for i = 1).
"""

from __future__ import annotations

from collections.abc import Mapping

from .._validation import positive_int
from ..model import Model

__all__ = ["mass_spring_damper"]


def mass_spring_damper(masses: int = 1, params: Mapping[str, float] | None = None) -> Model:
    """A chain of `masses` masses as a `Model`; state [p1..pn, v1..vn], input force on mass 1, output v1.

    The total energy is the storage function; parameters m{i} = 1, k{i} = 1, c{i} = 0.2 by default.

    **Parameters**

    - `masses`: the number n of masses, an integer >= 1; default 1.
    - `params`: overrides of the defaults; None (the default): none.

    **Raises**

    - `InvalidArgumentError`: if `masses` is not an integer >= 1, or `params` names an unknown
      parameter or a value is not finite.
    """
    n = positive_int("masses", masses)
    defaults = {}
    for i in range(1, n + 1):
        defaults.update({f"m{i}": 1.0, f"k{i}": 1.0, f"c{i}": 0.2})

    def rhs(x, u, p):
        pos, vel = x[:n], x[n:]
        force = [0] * n
        for i in range(n):
            stretch = pos[i] - (pos[i - 1] if i else 0)
            rate = vel[i] - (vel[i - 1] if i else 0)
            f = p[f"k{i + 1}"] * stretch + p[f"c{i + 1}"] * rate
            force[i] = force[i] - f
            if i:
                force[i - 1] = force[i - 1] + f
        force[0] = force[0] + u[0]
        return [vel] + [force[i] / p[f"m{i + 1}"] for i in range(n)]

    def energy(x, p):
        pos, vel = x[:n], x[n:]
        e = 0
        for i in range(n):
            stretch = pos[i] - (pos[i - 1] if i else 0)
            e += 0.5 * p[f"m{i + 1}"] * vel[i] ** 2 + 0.5 * p[f"k{i + 1}"] * stretch**2
        return e

    model = Model.from_functions(
        rhs,
        lambda x, p: x[n],
        states=[f"p{i}" for i in range(1, n + 1)] + [f"v{i}" for i in range(1, n + 1)],
        inputs=("force",),
        outputs=("v1",),
        params=defaults,
        storage=energy,
        name=f"mass_spring_damper_{n}",
        description=f"chain of {n} masses driven at the first, output its velocity",
    )
    return model if params is None else model.with_params(params)
