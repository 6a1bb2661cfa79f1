"""The controller's last resort when P(x, z) (eq. 6) has failed for longer than the last plan lasts.

The receding-horizon controller falls back first on the shifted plan of eqs. (9)-(10) (Theorem 1's
candidate). Once that plan has run out, applying the constant u_bar would stop controlling: on a
strongly mismatched arm the arm keeps spinning. A passive output-feedback law keeps the
interconnection with a passive plant passive, hence stable (the argument of Remark 1 and of
Proposition 1): :class:`DampingInjection` u = u_bar - K (y - y_bar) with K positive definite, or
the local law of a terminal set (Remark 1's u = u_bar - g(y - y_bar)). The law is saturated to U
(a saturated static passive feedback is still passive: its graph stays in the sector [0, inf) of
y - y_bar against u_bar - u), and the saturation is reported in the step.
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
    """A law u = law(x) applied while no plan is left; ``build(ocp)`` gives the function of x."""

    name: str = ""

    def build(self, ocp: PassiveOCP):
        raise NotImplementedError


@dataclass(frozen=True)
class HoldInput(LastResort):
    """Apply u_bar (no control): the behaviour of a plain MPC whose plan has run out."""

    name = "u_bar"

    def build(self, ocp: PassiveOCP):
        ubar = np.asarray(ocp.equilibrium.input, dtype=float)
        return lambda x: ubar.copy()


@dataclass(frozen=True, eq=False)
class DampingInjection(LastResort):
    """u = sat_U(u_bar - K (h(x) - y_bar)): damping injected at the passive output.

    ``gain``: a positive number, m positive diagonal entries, or an m x m positive definite matrix.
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
    """The local feedback of the problem's terminal set (Remark 1), saturated to U."""

    name = "the terminal set's local feedback"

    def build(self, ocp: PassiveOCP):
        ts = ocp.terminal_set
        if ts is None:
            raise InvalidArgumentError("LocalLaw() needs a terminal set; use DampingInjection(gain=...) instead")
        lo, hi = ocp.input_bounds.lower, ocp.input_bounds.upper
        return lambda x: np.clip(ts.tail_input(x), lo, hi)


def default_last_resort(ocp: PassiveOCP) -> LastResort:
    """The problem's own passive law where it provides one: the terminal set's local feedback,
    else the damping injection the problem names (``PassiveOCP.last_resort``), else u_bar."""
    if ocp.last_resort is not None:
        return ocp.last_resort
    if ocp.terminal_set is not None:
        return LocalLaw()
    return HoldInput()
