"""The plant of eq. (1): continuous-time models x' = f(x, u; p), y = h(x; p) with named signals and parameters.

A nominal model and a mismatched "real" plant are the same :class:`Model` with other parameter
values (:meth:`Model.with_params`). The output has as many entries as the input, so that the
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
    """A continuous-time input-output model.

    Build one with :meth:`from_functions` (Python functions of CasADi symbols) or
    :meth:`from_expressions` (CasADi expressions). ``f``, ``h`` and ``storage`` are CasADi
    functions of ``(x, u, p)``, ``(x, p)`` and ``(x, p)``; the parameter vector ``p`` follows
    the order of ``params``.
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

        ``rhs(x, u, p)`` returns x', ``output(x, p)`` returns y and the optional
        ``storage(x, p)`` returns the storage function S(x) (for passivity checks). ``x`` and
        ``u`` are CasADi column vectors; ``p`` maps each parameter name to its symbol.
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
        """Build a model from CasADi expressions in the symbols ``x``, ``u`` and ``p``."""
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
        """The same model with some parameter values changed (e.g. the mismatched real plant)."""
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
        return len(self.states)

    @property
    def n_inputs(self) -> int:
        return len(self.inputs)

    @property
    def param_values(self) -> np.ndarray:
        return self._param_values.copy()

    @property
    def has_storage(self) -> bool:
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
        if self.storage_function is None:
            raise InvalidArgumentError(f"model {self.name!r} has no storage function; pass storage= when building it")
        x = ca.SX.sym("x", self.n_states)
        return ca.Function("S", [x], [self.storage_function(x, self._param_values)], ["x"], ["S"])

    # ---------------------------------------------------------------- numeric
    def rhs(self, x, u) -> np.ndarray:
        """x' = f(x, u) as a numpy array."""
        x = vector("x", x, self.n_states, names=self.states)
        u = vector("u", u, self.n_inputs, names=self.inputs)
        return np.asarray(self.dynamics(x, u), dtype=float).reshape(-1)

    def output(self, x) -> np.ndarray:
        """y = h(x) as a numpy array."""
        x = vector("x", x, self.n_states, names=self.states)
        return np.asarray(self.output_map(x), dtype=float).reshape(-1)

    def storage(self, x) -> float:
        """The storage function S(x) (energy), where the model provides one."""
        x = vector("x", x, self.n_states, names=self.states)
        return float(self.storage_map(x))

    def supply(self, x, u) -> float:
        """The supply rate u'y at (x, u)."""
        return float(np.dot(vector("u", u, self.n_inputs, names=self.inputs), self.output(x)))

    def same_signals(self, other: Model) -> bool:
        return (self.n_states, self.n_inputs) == (other.n_states, other.n_inputs)


def _as_list(expr, what: str) -> list:
    if isinstance(expr, (ca.SX, ca.MX, ca.DM)):
        return [expr]
    if isinstance(expr, (list, tuple)):
        return list(expr)
    if isinstance(expr, (int, float)):
        return [ca.SX(expr)]
    raise InvalidArgumentError(f"{what} returned {type(expr).__name__}; return a CasADi expression or a list of them")
