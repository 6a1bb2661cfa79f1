"""Small argument checks shared by the public constructors."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ._errors import DimensionError, InvalidArgumentError


def vector(name: str, value, size: int | None = None, *, allow_inf: bool = False, names: Sequence[str] | None = None) -> np.ndarray:
    """Return `value` as a 1-D float array of length `size`, or raise naming `name`."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(f"{name}={value!r} is not numeric; pass a sequence of numbers") from exc
    if arr.ndim == 0 and size == 1:
        arr = arr.reshape(1)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)
    if arr.ndim != 1 or (size is not None and arr.shape[0] != size):
        what = f" ({', '.join(names)})" if names else ""
        raise DimensionError(
            f"{name} has shape {np.shape(value)}, expected ({size},){what}; pass one value per entry"
        )
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        label = names[i] if names is not None and i < len(names) else str(i)
        kind = "NaN" if allow_inf else "NaN or inf"
        raise InvalidArgumentError(f"{name}[{label}] = {arr[i]} is {kind}; pass finite numbers")
    return arr


def positive(name: str, value, *, strict: bool = True, fix: str = "") -> float:
    """Return `value` as a finite float that is > 0 (or >= 0 when `strict` is False)."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(f"{name}={value!r} is not a number{'; ' + fix if fix else ''}") from exc
    if not math.isfinite(v) or (v <= 0 if strict else v < 0):
        need = "> 0" if strict else ">= 0"
        raise InvalidArgumentError(f"{name}={value!r} must be finite and {need}{'; ' + fix if fix else ''}")
    return v


def positive_int(name: str, value, *, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise InvalidArgumentError(f"{name}={value!r} must be an integer >= {minimum}")
    return int(value)


def names_tuple(name: str, value, size: int | None = None) -> tuple[str, ...]:
    if isinstance(value, str):
        raise InvalidArgumentError(f"{name}={value!r} must be a sequence of names, not a single string")
    out = tuple(str(v) for v in value)
    if size is not None and len(out) != size:
        raise DimensionError(f"{name} has {len(out)} names, expected {size}")
    if len(set(out)) != len(out):
        raise InvalidArgumentError(f"{name}={out!r} has repeated names; give each signal its own name")
    return out
