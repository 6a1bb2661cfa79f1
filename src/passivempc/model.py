"""The plant of eq. (1): continuous-time models x' = f(x, u; p), y = h(x; p) with named signals and parameters.

A nominal model and a mismatched "real" plant are the same `Model` with other parameter
values (`Model.with_params`). The output has as many entries as the input, so that the
supply rate u'y of the passivity constraint is defined.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from types import MappingProxyType

import casadi as ca
import numpy as np

from ._errors import DimensionError, InvalidArgumentError
from ._validation import names_tuple, vector

__all__ = ["Model"]


def _check_params(params: Mapping[str, float], where: str) -> dict[str, float]:
    out = {}
    for key, val in params.items():
        try:
            v = float(val)
        except (TypeError, ValueError) as exc:
            raise InvalidArgumentError(f"{where}: parameter {key}={val!r} is not a number") from exc
        if not math.isfinite(v):
            raise InvalidArgumentError(f"{where}: parameter {key}={val!r} is NaN or inf; pass a finite value")
        out[str(key)] = v
    return out


@dataclass(frozen=True, eq=False)
class Model:
    """A continuous-time input-output model x' = f(x, u; p), y = h(x; p): the system (1) of the paper.

    Build one with `Model.from_functions` (Python functions of CasADi symbols) or
    `Model.from_expressions` (CasADi expressions); the constructor takes the CasADi functions
    themselves. The output has as many entries as the input (the supply rate u'y of eq. (5) needs
    it). A mismatched plant (eq. (14)) is the same model with other parameter values
    (`Model.with_params`).

    **Parameters**

    - `name`: the model's name, used in messages and reports.
    - `states`, `inputs`, `outputs`: the signal names, unique within each; as many outputs as inputs.
    - `params`: parameter name -> finite value; the parameter vector `p` follows this order.
    - `f`: a CasADi function `(x, u, p) -> x'` of sizes (n, m, len(params)) -> n.
    - `h`: a CasADi function `(x, p) -> y` of sizes (n, len(params)) -> m.
    - `storage_function`: a CasADi function `(x, p) -> S(x)` (scalar), the storage function of
      Definition 1, or None (the default) where the model has none.
    - `description`: one line for reports; default "".

    **Raises**

    - `DimensionError`: if the number of outputs differs from the number of inputs, or `f`, `h` or
      `storage_function` has other sizes than above.
    - `InvalidArgumentError`: if a name list is a single string or repeats a name, or a parameter
      value is not a finite number.
    """

    name: str
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    params: Mapping[str, float]
    f: ca.Function
    h: ca.Function
    storage_function: ca.Function | None = None
    description: str = ""
    _param_values: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "states", names_tuple("states", self.states))
        object.__setattr__(self, "inputs", names_tuple("inputs", self.inputs))
        object.__setattr__(self, "outputs", names_tuple("outputs", self.outputs))
        params = _check_params(self.params, f"model {self.name!r}")
        object.__setattr__(self, "params", MappingProxyType(params))
        object.__setattr__(self, "_param_values", np.array(list(params.values()), dtype=float))
        n, m = len(self.states), len(self.inputs)
        if len(self.outputs) != m:
            raise DimensionError(
                f"model {self.name!r} has {m} inputs {self.inputs} but {len(self.outputs)} outputs "
                f"{self.outputs}; the supply rate u'y needs as many outputs as inputs"
            )
        np_ = len(params)
        expect = {
            "f": (self.f, [(n, 1), (m, 1), (np_, 1)], (n, 1)),
            "h": (self.h, [(n, 1), (np_, 1)], (m, 1)),
        }
        if self.storage_function is not None:
            expect["storage"] = (self.storage_function, [(n, 1), (np_, 1)], (1, 1))
        for label, (fun, ins, out) in expect.items():
            got_in = [tuple(fun.size_in(i)) for i in range(fun.n_in())]
            got_out = tuple(fun.size_out(0)) if fun.n_out() == 1 else None
            if got_in != ins or got_out != out:
                raise DimensionError(
                    f"model {self.name!r}: {label} maps inputs {got_in} to {got_out}, expected {ins} -> {out}"
                )

    # ---------------------------------------------------------------- construction
    @classmethod
    def from_functions(
        cls,
        rhs: Callable,
        output: Callable,
        *,
        states,
        inputs,
        outputs,
        params: Mapping[str, float] | None = None,
        storage: Callable | None = None,
        name: str = "model",
        description: str = "",
    ) -> Model:
        """Build a model from Python functions of CasADi symbols.

        **Parameters**

        - `rhs`: `rhs(x, u, p)` returns x' (a CasADi expression or a list of them); `x` and `u` are
          CasADi column vectors, `p` maps each parameter name to its symbol.
        - `output`: `output(x, p)` returns y (as many entries as inputs).
        - `states`, `inputs`, `outputs`: the signal names (sequences of unique strings).
        - `params`: parameter name -> nominal value; None (the default): no parameters.
        - `storage`: `storage(x, p)` returns the storage function S(x) (for passivity checks:
          `check_passivity`, `certify`); None (the default): none.
        - `name`: the model's name; default "model".
        - `description`: one line for reports; default "".

        **Returns**

        - The `Model`.

        **Raises**

        - `InvalidArgumentError`: if a function returns something other than CasADi expressions (or
          numbers), a name list is a single string or repeats a name, or a parameter is not finite.
        - `DimensionError`: if the sizes do not fit (see `Model`).
        """
        states = names_tuple("states", states)
        inputs = names_tuple("inputs", inputs)
        outputs = names_tuple("outputs", outputs)
        params = dict(params or {})
        x = ca.SX.sym("x", len(states))
        u = ca.SX.sym("u", len(inputs))
        p = ca.SX.sym("p", len(params))
        pmap = {k: p[i] for i, k in enumerate(params)}
        xdot = ca.vertcat(*_as_list(rhs(x, u, pmap), "rhs"))
        y = ca.vertcat(*_as_list(output(x, pmap), "output"))
        S = None if storage is None else ca.Function("S", [x, p], [ca.vertcat(*_as_list(storage(x, pmap), "storage"))])
        return cls(
            name=name,
            states=states,
            inputs=inputs,
            outputs=outputs,
            params=params,
            f=ca.Function("f", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"]),
            h=ca.Function("h", [x, p], [y], ["x", "p"], ["y"]),
            storage_function=S,
            description=description,
        )

    @classmethod
    def from_expressions(
        cls,
        *,
        x: ca.SX,
        u: ca.SX,
        rhs: ca.SX,
        output: ca.SX,
        states,
        inputs,
        outputs,
        p: ca.SX | None = None,
        params: Mapping[str, float] | None = None,
        storage: ca.SX | None = None,
        name: str = "model",
        description: str = "",
    ) -> Model:
        """Build a model from CasADi expressions in the symbols `x`, `u` and `p`.

        **Parameters**

        - `x`, `u`: the CasADi symbols (column vectors) of the state and the input.
        - `rhs`: x' as an expression in `x`, `u`, `p`.
        - `output`: y as an expression in `x`, `p`.
        - `states`, `inputs`, `outputs`: the signal names.
        - `p`: the parameter symbols, one per entry of `params` in its order; None (the default): no
          parameters.
        - `params`: parameter name -> nominal value; None (the default): none.
        - `storage`: the storage function S(x) as an expression in `x`, `p`; None (the default): none.
        - `name`: the model's name; default "model".
        - `description`: one line for reports; default "".

        **Returns**

        - The `Model`.

        **Raises**

        - `DimensionError`: if `p` and `params` differ in length, or the sizes do not fit (see `Model`).
        - `InvalidArgumentError`: as for `Model`.
        """
        params = dict(params or {})
        if p is None:
            p = ca.SX.sym("p", 0)
        if p.numel() != len(params):
            raise DimensionError(f"p has {p.numel()} entries but params names {len(params)}; pass one value per symbol")
        S = None if storage is None else ca.Function("S", [x, p], [storage])
        return cls(
            name=name,
            states=states,
            inputs=inputs,
            outputs=outputs,
            params=params,
            f=ca.Function("f", [x, u, p], [rhs], ["x", "u", "p"], ["xdot"]),
            h=ca.Function("h", [x, p], [output], ["x", "p"], ["y"]),
            storage_function=S,
            description=description,
        )

    def with_params(self, params: Mapping[str, float] | None = None, /, **changes: float) -> Model:
        """The same model with some parameter values changed (e.g. the mismatched real plant, eq. (14)).

        **Parameters**

        - `params`: a mapping name -> new value (positional only); None: none.
        - `**changes`: further name=value pairs (they win over `params`).

        **Returns**

        - A new `Model`; `self` is unchanged.

        **Raises**

        - `InvalidArgumentError`: if a name is not a parameter of the model, or a value is not finite.
        """
        changes = {**(params or {}), **changes}
        unknown = sorted(set(changes) - set(self.params))
        if unknown:
            raise InvalidArgumentError(
                f"unknown parameter(s) {unknown} for model {self.name!r}; known: {sorted(self.params)}"
            )
        new = {**self.params, **_check_params(changes, f"model {self.name!r}")}
        return Model(
            name=self.name, states=self.states, inputs=self.inputs, outputs=self.outputs, params=new,
            f=self.f, h=self.h, storage_function=self.storage_function, description=self.description,
        )

    # ---------------------------------------------------------------- sizes
    @property
    def n_states(self) -> int:
        """The number n of states."""
        return len(self.states)

    @property
    def n_inputs(self) -> int:
        """The number m of inputs (and outputs)."""
        return len(self.inputs)

    @property
    def param_values(self) -> np.ndarray:
        """The parameter vector p in the order of `params` (a copy)."""
        return self._param_values.copy()

    @property
    def has_storage(self) -> bool:
        """Whether the model has a storage function."""
        return self.storage_function is not None

    # ---------------------------------------------------------------- symbolic, parameters bound
    @cached_property
    def dynamics(self) -> ca.Function:
        """CasADi function (x, u) -> x' with this model's parameter values."""
        x = ca.SX.sym("x", self.n_states)
        u = ca.SX.sym("u", self.n_inputs)
        return ca.Function("f", [x, u], [self.f(x, u, self._param_values)], ["x", "u"], ["xdot"])

    @cached_property
    def output_map(self) -> ca.Function:
        """CasADi function x -> y with this model's parameter values."""
        x = ca.SX.sym("x", self.n_states)
        return ca.Function("h", [x], [self.h(x, self._param_values)], ["x"], ["y"])

    @cached_property
    def storage_map(self) -> ca.Function:
        """CasADi function x -> S(x) with this model's parameter values.

        **Raises**

        - `InvalidArgumentError`: if the model has no storage function.
        """
        if self.storage_function is None:
            raise InvalidArgumentError(f"model {self.name!r} has no storage function; pass storage= when building it")
        x = ca.SX.sym("x", self.n_states)
        return ca.Function("S", [x], [self.storage_function(x, self._param_values)], ["x"], ["S"])

    # ---------------------------------------------------------------- numeric
    def rhs(self, x, u) -> np.ndarray:
        """x' = f(x, u) as a numpy array.

        **Raises**

        - `DimensionError`: if `x` or `u` has the wrong length.
        - `InvalidArgumentError`: if an entry is not finite.
        """
        x = vector("x", x, self.n_states, names=self.states)
        u = vector("u", u, self.n_inputs, names=self.inputs)
        return np.asarray(self.dynamics(x, u), dtype=float).reshape(-1)

    def output(self, x) -> np.ndarray:
        """y = h(x) as a numpy array (raises as `Model.rhs` does)."""
        x = vector("x", x, self.n_states, names=self.states)
        return np.asarray(self.output_map(x), dtype=float).reshape(-1)

    def storage(self, x) -> float:
        """The storage function S(x) (energy), where the model provides one.

        **Raises**

        - `InvalidArgumentError`: if the model has no storage function, or `x` is not finite.
        - `DimensionError`: if `x` has the wrong length.
        """
        x = vector("x", x, self.n_states, names=self.states)
        return float(self.storage_map(x))

    def supply(self, x, u) -> float:
        """The supply rate u'y of eq. (2) at (x, u) (raw, not in deviations from a target)."""
        return float(np.dot(vector("u", u, self.n_inputs, names=self.inputs), self.output(x)))

    def same_signals(self, other: Model) -> bool:
        """Whether `other` has as many states and inputs (the names are not compared)."""
        return (self.n_states, self.n_inputs) == (other.n_states, other.n_inputs)


def _as_list(expr, what: str) -> list:
    if isinstance(expr, (ca.SX, ca.MX, ca.DM)):
        return [expr]
    if isinstance(expr, (list, tuple)):
        return list(expr)
    if isinstance(expr, (int, float)):
        return [ca.SX(expr)]
    raise InvalidArgumentError(f"{what} returned {type(expr).__name__}; return a CasADi expression or a list of them")
