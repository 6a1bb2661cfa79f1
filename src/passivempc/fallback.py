"""The controller's last resort when P(x, z) (eq. 6) has failed for longer than the last plan lasts.

The receding-horizon controller falls back first on the shifted plan of eqs. (9)-(10) (Theorem 1's
candidate). Once that plan has run out, applying the constant u_bar would stop controlling: on a
strongly mismatched arm the arm keeps spinning. A passive output-feedback law keeps the
interconnection with a passive plant passive, hence stable (the argument of Remark 1 and of
Proposition 1): `DampingInjection` u = u_bar - K (y - y_bar) with K positive definite, or
the local law of a terminal set (Remark 1's u = u_bar - g(y - y_bar)). The law is saturated to U
(a saturated static passive feedback is still passive: its graph stays in the sector [0, inf) of
y - y_bar against u_bar - u). The applied inputs are in the step's `inputs` and the run's log.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from typing import TYPE_CHECKING

from ._errors import DimensionError, InvalidArgumentError

if TYPE_CHECKING:
    from .ocp import PassiveOCP

__all__ = ["DampingInjection", "HoldInput", "LastResort", "LocalLaw", "default_last_resort"]


class LastResort:
    """The protocol of a last resort: a law u = law(x) applied while no plan of P(x, z) (eq. (6)) is left.

    `build(ocp)` gives the function of x; `name` is what a `ControlStep` and the run's events record.
    Implemented by `DampingInjection`, `LocalLaw` and `HoldInput`; pass one as
    `PassiveOCP(last_resort=...)` or `PassiveMPC(last_resort=...)`.
    """

    name: str = ""

    def build(self, ocp: PassiveOCP):
        """The law for `ocp`: a function of the state x (a numpy vector) returning u (a numpy vector)."""
        raise NotImplementedError


@dataclass(frozen=True)
class HoldInput(LastResort):
    """The last resort u = u_bar (no control): the behaviour of a plain MPC whose plan has run out.

    The default where the problem names no law and has no terminal set. Takes no arguments.
    """

    name = "u_bar"

    def build(self, ocp: PassiveOCP):
        ubar = np.asarray(ocp.equilibrium.input, dtype=float)
        return lambda x: ubar.copy()


@dataclass(frozen=True, eq=False)
class DampingInjection(LastResort):
    """The last resort u = sat_U(u_bar - K (h(x) - y_bar)): damping injected at the passive output.

    A passive static output feedback for K > 0, so its interconnection with a passive plant stays
    passive (Proposition 1's argument); saturating it to U keeps it passive (module docstring).

    **Parameters**

    - `gain`: K: a positive number (K = gain I), m positive diagonal entries, or an m x m positive
      definite matrix (its symmetric part is tested); default 1.0.

    **Raises**

    - `DimensionError`: if `gain` is not a number, a vector or a square matrix of finite entries;
      when built for a problem, if its size is not the number of inputs.
    - `InvalidArgumentError`: if `gain` is not positive definite.
    """

    gain: object = 1.0
    name = "damping injection"

    def __post_init__(self):
        K = np.asarray(self.gain, dtype=float)
        if K.ndim == 0:
            K = np.array([[float(K)]])
        elif K.ndim == 1:
            K = np.diag(K)
        if K.ndim != 2 or K.shape[0] != K.shape[1] or not np.all(np.isfinite(K)):
            raise DimensionError(f"DampingInjection(gain={self.gain!r}); pass a number, m diagonal entries or an m x m matrix")
        if np.any(np.linalg.eigvalsh(0.5 * (K + K.T)) <= 0):
            raise InvalidArgumentError(
                f"DampingInjection(gain={self.gain!r}) is not positive definite; the law is passive only for K > 0"
            )
        object.__setattr__(self, "gain", K)

    def build(self, ocp: PassiveOCP):
        m = ocp.model.n_inputs
        K = self.gain if self.gain.shape != (1, 1) else self.gain[0, 0] * np.eye(m)
        if K.shape != (m, m):
            raise DimensionError(f"DampingInjection gain is {K.shape[0]}x{K.shape[1]}; the model has {m} inputs")
        ubar = np.asarray(ocp.equilibrium.input, dtype=float)
        ybar = np.asarray(ocp.output_target, dtype=float)
        lo, hi = ocp.input_bounds.lower, ocp.input_bounds.upper
        model = ocp.model

        def law(x):
            return np.clip(ubar - K @ (np.asarray(model.output(x), dtype=float) - ybar), lo, hi)

        return law


@dataclass(frozen=True, eq=False)
class LocalLaw(LastResort):
    """The last resort u = sat_U(kappa(x)): the local feedback of the problem's terminal set (Remark 1).

    The default where the problem has a `TerminalSet` and names no other law. Takes no arguments.

    **Raises**

    - `InvalidArgumentError`: when built for a problem without a terminal set.
    """

    name = "the terminal set's local feedback"

    def build(self, ocp: PassiveOCP):
        ts = ocp.terminal_set
        if ts is None:
            raise InvalidArgumentError("LocalLaw() needs a terminal set; use DampingInjection(gain=...) instead")
        lo, hi = ocp.input_bounds.lower, ocp.input_bounds.upper
        return lambda x: np.clip(ts.tail_input(x), lo, hi)


def default_last_resort(ocp: PassiveOCP) -> LastResort:
    """The problem's own last resort: the law it names (`PassiveOCP.last_resort`, e.g. a
    `DampingInjection`), else its terminal set's local feedback (`LocalLaw`), else u_bar (`HoldInput`)."""
    if ocp.last_resort is not None:
        return ocp.last_resort
    if ocp.terminal_set is not None:
        return LocalLaw()
    return HoldInput()
