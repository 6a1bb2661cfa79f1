"""Robustness campaigns: the passive MPC (and its rivals) on thousands of mismatched plants, on Dask.

A campaign draws plants around a gallery example's nominal parameters, runs every *variant* of
the controller (the passive MPC with measured z, eq. 12; the standard MPC, `passivity=None`;
the pointwise-passivity MPC; any other settings named) on each of them, and checks Proposition 1
empirically: every drawn plant also gets the numeric passivity analysis
(`passivempc.passivity.check_passivity`).

The distribution (`ParameterDistribution`), documented and configurable:

- `spread`: parameter name -> relative spread s. `kind="uniform"`: p = p0 (1 + s U(-1, 1))
  (s < 1, so no parameter changes sign); `kind="lognormal"`: p = p0 exp(s N(0, 1)).
  Parameters not named keep their nominal value p0. Default: the parameters the example's own
  mismatched plant changes (robot: me, de, lce, k1, k2, b1, b2), each with s = 0.3.
- Sample 0 is the example's own mismatched plant (the paper's "real" arm for `robot`) unless
  `include_reference=False`; it also keeps the example's initial state.
- `parameter_sets`: explicit parameter sets (`load_parameter_sets` reads a CSV or JSON
  file) instead of random draws; each set overrides the nominal values it names.
- `CampaignSpec.initial_state`: a `Box` the initial state is drawn from (uniformly).

Every random draw of sample i comes from its own `numpy.random.SeedSequence(seed, spawn_key=(i, 0))`
(the parameters, then x0; `spawn_key=(i, 1)` seeds its passivity analysis), so a sample is the
same whatever the campaign's size, the number of workers or the order in which they run.

Storage (`out_dir`): `campaign.json` (the settings, the seed, the versions),
`samples/<variant>/<index>.parquet` (one row per sample and variant) and
`plants/<index>.parquet` (the plant's passivity analysis), each written atomically (a temporary
file, then a rename) as soon as it arrives, so a campaign stopped at any point continues with
`resume=True` and neither loses nor repeats a sample. `runs.jsonl` logs each invocation.
`build_report` writes `report.md`, `summary.json`, `samples.csv` and the figures from
the stored samples alone.

Execution: `run_campaign` starts a Dask `LocalCluster` (one single-threaded worker
process per core, the scheduler on 127.0.0.1) unless a `client` or `scheduler` address is
given; `workers=0` runs serially in this process (no Dask). Each worker process builds each
variant's controller once and reuses it (`_CONTROLLERS`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import socket
import sys
import time
import threading
import traceback
import uuid
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._errors import InvalidArgumentError
from .registry import SOLVER_NAMES, solver_from_name
from .sets import Box

__all__ = [
    "ParameterDistribution", "Variant", "CampaignSpec", "PlantSample", "CampaignResult", "DEFAULT_VARIANTS",
    "DEFAULT_SPREAD", "RESULT_COLUMNS", "draw_sample", "draw_samples", "run_sample", "analyse_plant",
    "run_campaign", "build_report", "load_records", "load_parameter_sets", "parse_variant",
]

DEFAULT_SPREAD = 0.3  # relative spread of each parameter the example's own mismatch changes
PLANT_TASK = "_plant"  # the task that runs the passivity analysis of a sample's plant
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")

# The outcome of a run: equal between a serial and a distributed campaign (timings and the
# worker's name are not).
RESULT_COLUMNS = (
    "index", "variant", "example", "reference", "plant_digest", "mismatch", "duration", "x0", "params", "status",
    "error", "completed", "steps", "converged", "settle_time_s", "final_error", "applied_cost",
    "max_state_violation", "max_input_violation", "max_z_over_beta", "failed_solves", "fallbacks",
    "plan_exhausted_steps", "theorem1", "theorem1_feasible_fraction", "lyapunov", "lyapunov_violations",
    "theorem2", "theorem2_margin", "plant_dissipation",
)
PLANT_COLUMNS = (
    "index", "plant_digest", "passive", "rho_estimate", "strictly_output_passive", "passivity_message",
    "worst_value", "worst_state", "worst_input", "trajectory_worst", "error",
)


# ------------------------------------------------------------------ settings


@dataclass(frozen=True)
class ParameterDistribution:
    """The plants of a campaign around the nominal parameters: the mismatched systems (14) of Proposition 1.

    See the module docstring for the draws.

    **Parameters**

    - `spread`: name -> relative spread s, finite and >= 0 (< 1 for "uniform"); None (the default):
      the parameters the example's mismatched plant changes, each `DEFAULT_SPREAD` (0.3).
    - `kind`: "uniform" (the default: p = p0 (1 + s U(-1, 1))) or "lognormal" (p = p0 exp(s N(0, 1))).
    - `parameter_sets`: explicit sets (name -> value) instead of draws; None (the default): draws.
    - `include_reference`: sample 0 is the example's own mismatched plant (default True).

    **Raises**

    - `InvalidArgumentError`: if `kind` is unknown, a spread is not a finite number >= 0 (or is at
      least 1 with "uniform"), or `parameter_sets` is empty.
    """

    spread: Mapping[str, float] | None = None
    kind: str = "uniform"
    parameter_sets: tuple[Mapping[str, float], ...] | None = None
    include_reference: bool = True

    def __post_init__(self):
        if self.kind not in ("uniform", "lognormal"):
            raise InvalidArgumentError(f"ParameterDistribution kind={self.kind!r}; use 'uniform' or 'lognormal'")
        if self.spread is not None:
            spread = {}
            for k, s in dict(self.spread).items():
                try:
                    s = float(s)
                except (TypeError, ValueError):
                    raise InvalidArgumentError(f"spread[{k!r}]={s!r} is not a number; give a relative spread such as 0.3") from None
                if not math.isfinite(s) or s < 0:
                    raise InvalidArgumentError(f"spread[{k!r}]={s}; give a finite relative spread >= 0, such as 0.3")
                if self.kind == "uniform" and s >= 1:
                    raise InvalidArgumentError(
                        f"spread[{k!r}]={s} with kind='uniform' lets the parameter reach 0 or change sign; "
                        "use a spread below 1 or kind='lognormal'"
                    )
                spread[str(k)] = s
            object.__setattr__(self, "spread", spread)
        if self.parameter_sets is not None:
            sets = tuple(dict(p) for p in self.parameter_sets)
            if not sets:
                raise InvalidArgumentError("parameter_sets is empty; give at least one parameter set or None to draw")
            object.__setattr__(self, "parameter_sets", sets)
        object.__setattr__(self, "include_reference", bool(self.include_reference))

    def settings(self) -> dict:
        return {"spread": self.spread, "kind": self.kind, "include_reference": self.include_reference,
                "parameter_sets": None if self.parameter_sets is None else [dict(p) for p in self.parameter_sets]}


@dataclass(frozen=True)
class Variant:
    """One controller of a campaign's comparison: a name, the passivity constraint and the solver.

    **Parameters**

    - `name`: letters, digits, "_", "." and "-", starting with a letter or digit (it names a
      folder); not "_plant".
    - `passivity`: "default" (the example's own constraint), None (the standard MPC) or a
      constraint object (`pm.Passivity(beta=..., gamma=...)`, `pm.PointwisePassivity(rho)`).
    - `solver`: a registered name (`pm.SOLVER_NAMES`); default "ipopt".
    - `z_update`: "measured" (the default; eq. (12)) or "predicted".
    - `soft_state_bounds`: a `pm.SoftBounds` that softens X for this variant; None (the default):
      the example's hard X.

    **Raises**

    - `InvalidArgumentError`: if any of them is not of these forms.
    """

    name: str
    passivity: object = "default"
    solver: str = "ipopt"
    z_update: str = "measured"
    soft_state_bounds: object | None = None

    def __post_init__(self):
        from .ocp import PassivityConstraint
        from .sets import SoftBounds

        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise InvalidArgumentError(
                f"Variant name={self.name!r}; use letters, digits, '_', '.', '-' (it names a folder), such as 'passive'"
            )
        if self.name == PLANT_TASK:
            raise InvalidArgumentError(f"Variant name={self.name!r} is reserved; choose another name")
        p = self.passivity
        if not (p is None or p == "default" or isinstance(p, PassivityConstraint)):
            raise InvalidArgumentError(
                f"Variant {self.name!r}: passivity={p!r}; use 'default', None (standard MPC) or a constraint such as "
                "pm.Passivity(beta=..., gamma=...) or pm.PointwisePassivity(rho=0.0)"
            )
        if self.solver not in SOLVER_NAMES:
            raise InvalidArgumentError(f"Variant {self.name!r}: solver={self.solver!r}; use one of {', '.join(SOLVER_NAMES)}")
        if self.z_update not in ("measured", "predicted"):
            raise InvalidArgumentError(f"Variant {self.name!r}: z_update={self.z_update!r}; use 'measured' or 'predicted'")
        if self.soft_state_bounds is not None and not isinstance(self.soft_state_bounds, SoftBounds):
            raise InvalidArgumentError(
                f"Variant {self.name!r}: soft_state_bounds={self.soft_state_bounds!r}; use pm.SoftBounds(linear=...) or None"
            )

    def settings(self) -> dict:
        p = self.passivity
        kind = "default" if isinstance(p, str) else ({"kind": "none"} if p is None else p.settings())
        out = {"name": self.name, "passivity": kind, "solver": self.solver, "z_update": self.z_update}
        if self.soft_state_bounds is not None:  # absent for hard X, so that existing records keep their keys
            sb = self.soft_state_bounds
            out["soft_state_bounds"] = {"linear": sb.linear.tolist(), "quadratic": sb.quadratic.tolist(), "tolerance": sb.tolerance}
        return out


def _default_variants() -> tuple[Variant, ...]:
    from .ocp import PointwisePassivity

    return (Variant("passive"), Variant("standard", passivity=None), Variant("pointwise", passivity=PointwisePassivity(rho=0.0)))


DEFAULT_VARIANTS: tuple[Variant, ...] = _default_variants()


@dataclass(frozen=True)
class CampaignSpec:
    """Everything a campaign's result depends on (stored in campaign.json; a resumed campaign must match).

    **Parameters**

    - `example`: a gallery name (`passivempc.examples.EXAMPLES`).
    - `samples`: the number of plants including sample 0, an integer >= 1 (None: 100, or the number
      of explicit parameter sets, which it must then equal).
    - `seed`: the campaign's seed, an integer >= 0; default 0.
    - `distribution`: the `ParameterDistribution`; default `ParameterDistribution()`.
    - `variants`: the `Variant`s, names unique; default `DEFAULT_VARIANTS` (passive, standard,
      pointwise).
    - `initial_state`: a bounded `Box` to draw x0 from, uniformly (None: the example's x0); sample 0
      of a campaign with the reference plant keeps the example's x0.
    - `duration`, `intervals`, `horizon`, `sampling_period`: > 0 (`intervals` an integer >= 1), or
      None for the example's own.
    - `tolerance`: the max abs state error counted as converged, > 0; default 1e-2.
    - `passivity_samples`, `passivity_trajectories`: the plant analysis's effort (`check_passivity`'s
      `samples` and `trajectories`); default 2000 and 10.
    - `strict_rho_min`: the estimated output-passivity index rho a plant needs to count as
      strictly output passive, > 0; default 1e-3 (a plant with no dissipation on the output side
      has a sampled estimate that tends to 0, far below this).

    **Raises**

    - `InvalidArgumentError`: if the example is not in the gallery, or an entry is out of range
      or of the wrong type.
    """

    example: str
    samples: int | None = None
    seed: int = 0
    distribution: ParameterDistribution = field(default_factory=ParameterDistribution)
    variants: tuple[Variant, ...] = DEFAULT_VARIANTS
    initial_state: Box | None = None
    duration: float | None = None
    intervals: int | None = None
    horizon: float | None = None
    sampling_period: float | None = None
    tolerance: float = 1e-2
    passivity_samples: int = 2000
    passivity_trajectories: int = 10
    strict_rho_min: float = 1e-3

    def __post_init__(self):
        from .examples import EXAMPLES

        if self.example not in EXAMPLES:
            raise InvalidArgumentError(f"example={self.example!r} is not in the gallery; use one of {', '.join(EXAMPLES)}")
        if not isinstance(self.distribution, ParameterDistribution):
            raise InvalidArgumentError(f"distribution={self.distribution!r}; pass a ParameterDistribution(...)")
        sets = self.distribution.parameter_sets
        fixed = None if sets is None else len(sets) + int(self.distribution.include_reference)
        n = self.samples
        if n is None:
            n = 100 if fixed is None else fixed
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise InvalidArgumentError(f"samples={self.samples!r}; give the number of plants, an integer >= 1")
        if fixed is not None and n != fixed:
            raise InvalidArgumentError(
                f"samples={n} but the {len(sets)} explicit parameter sets give {fixed} samples "
                f"({'with' if self.distribution.include_reference else 'without'} the reference plant); omit samples"
            )
        object.__setattr__(self, "samples", int(n))
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise InvalidArgumentError(f"seed={self.seed!r}; give an integer >= 0")
        object.__setattr__(self, "seed", int(self.seed))
        variants = tuple(self.variants)
        if not variants or not all(isinstance(v, Variant) for v in variants):
            raise InvalidArgumentError(f"variants={self.variants!r}; give one or more Variant(name, passivity=..., solver=...)")
        names = [v.name for v in variants]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InvalidArgumentError(f"variants: the name(s) {dup} are used twice; give each variant its own name")
        object.__setattr__(self, "variants", variants)
        if self.initial_state is not None and not isinstance(self.initial_state, Box):
            raise InvalidArgumentError(f"initial_state={self.initial_state!r}; pass a pm.Box(lower, upper) or None")
        if self.initial_state is not None and not (np.all(np.isfinite(self.initial_state.lower)) and np.all(np.isfinite(self.initial_state.upper))):
            raise InvalidArgumentError("initial_state: the box to draw x0 from must be bounded; give finite lower and upper bounds")
        for name in ("duration", "horizon", "sampling_period"):
            v = getattr(self, name)
            if v is not None and (not math.isfinite(float(v)) or float(v) <= 0):
                raise InvalidArgumentError(f"{name}={v!r}; give a positive number of seconds or None for the example's own")
        if self.intervals is not None and (not isinstance(self.intervals, (int, np.integer)) or self.intervals < 1):
            raise InvalidArgumentError(f"intervals={self.intervals!r}; give an integer >= 1 or None for the example's own")
        if not (math.isfinite(self.tolerance) and self.tolerance > 0):
            raise InvalidArgumentError(f"tolerance={self.tolerance!r}; give a positive distance to the target, such as 0.01")
        if not (math.isfinite(self.strict_rho_min) and self.strict_rho_min > 0):
            raise InvalidArgumentError(f"strict_rho_min={self.strict_rho_min!r}; give a positive index, such as 1e-3")

    # the example's settings with the overrides applied
    @property
    def example_(self):
        from .examples import EXAMPLES

        return EXAMPLES[self.example]

    def problem_sizes(self) -> dict:
        """The builder's keywords: `intervals` (the spec's or the example's) and `horizon` if given."""
        ex = self.example_
        sizes = {"intervals": ex.intervals if self.intervals is None else int(self.intervals)}
        if self.horizon is not None:
            sizes["horizon"] = float(self.horizon)
        return sizes

    @property
    def run_duration(self) -> float:
        """The length of each run in seconds (the spec's or the example's)."""
        return float(self.example_.duration if self.duration is None else self.duration)

    @property
    def run_sampling_period(self) -> float:
        """delta in seconds (the spec's or the example's)."""
        return float(self.example_.sampling_period if self.sampling_period is None else self.sampling_period)

    def variant(self, name) -> Variant:
        """The `Variant` called `name` (a `Variant` is returned as it is).

        **Raises**

        - `InvalidArgumentError`: if the campaign has no such variant.
        """
        if isinstance(name, Variant):
            return name
        for v in self.variants:
            if v.name == name:
                return v
        raise InvalidArgumentError(f"variant={name!r} is not in this campaign; use one of {[v.name for v in self.variants]}")

    def settings(self) -> dict:
        """The JSON form (campaign.json): a resumed campaign must have the same."""
        box = self.initial_state
        return {
            "example": self.example, "samples": self.samples, "seed": self.seed,
            "distribution": self.distribution.settings(), "variants": [v.settings() for v in self.variants],
            "initial_state": None if box is None else {"lower": box.lower.tolist(), "upper": box.upper.tolist()},
            "duration": self.run_duration, "sampling_period": self.run_sampling_period, **self.problem_sizes(),
            "horizon_s": self.horizon, "tolerance": self.tolerance, "passivity_samples": self.passivity_samples,
            "passivity_trajectories": self.passivity_trajectories, "strict_rho_min": self.strict_rho_min,
        }


# ------------------------------------------------------------------ draws

_PROBLEMS: dict[str, object] = {}  # per process: the nominal problem of each (example, sizes, passivity)
_CONTROLLERS: dict[str, tuple[object, object, float]] = {}  # per worker process: (ocp, mpc, build time) per variant


def _problem(spec: CampaignSpec, passivity="default"):
    key = json.dumps([spec.example, spec.problem_sizes(), Variant("k", passivity=passivity).settings()["passivity"]], sort_keys=True, default=repr)
    if key not in _PROBLEMS:
        kw = dict(spec.problem_sizes())
        if passivity != "default":
            kw["passivity"] = passivity
        _PROBLEMS[key] = spec.example_.problem(**kw)
    return _PROBLEMS[key]


def nominal_params(spec: CampaignSpec) -> dict[str, float]:
    """The nominal parameters of the campaign's controller model (the drawn plants vary around them)."""
    return dict(_problem(spec).model.params)


def default_spread(example: str) -> dict[str, float]:
    """The parameters the example's own mismatched plant changes, each with `DEFAULT_SPREAD`."""
    from .examples import EXAMPLES

    ex = EXAMPLES[example]
    nominal = dict(ex.problem().model.params) if example != "robot" else _robot_nominal()
    real = dict(ex.plant().params)
    return {k: DEFAULT_SPREAD for k in sorted(nominal) if real.get(k) != nominal[k]}


def _robot_nominal():
    from .models import NOMINAL_PARAMS

    return dict(NOMINAL_PARAMS)


@dataclass(frozen=True)
class PlantSample:
    """One drawn plant of a campaign: every parameter, the initial state and the duration of its runs.

    **Parameters**

    - `index`: the sample's index (0: the reference plant where the distribution includes it).
    - `params`: every parameter of the plant.
    - `x0`: the initial state.
    - `duration`: the length of its runs in seconds.
    - `reference`: whether it is the example's own mismatched plant.
    - `mismatch`: max over parameters of |p / p_nominal - 1|.
    - `passivity_seed`: the seed of its passivity analysis.
    """

    index: int
    params: dict
    x0: tuple
    duration: float
    reference: bool
    mismatch: float  # max over parameters of |p / p_nominal - 1|
    passivity_seed: int

    @property
    def digest(self) -> str:
        """16 hex digits of SHA-256 over the parameters, x0 and the duration (identifies the plant)."""
        text = json.dumps([sorted(self.params.items()), list(self.x0), self.duration], default=float)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _seed_sequence(spec: CampaignSpec, index: int, stream: int = 0) -> np.random.SeedSequence:
    return np.random.SeedSequence(spec.seed, spawn_key=(int(index), stream))


def draw_sample(spec: CampaignSpec, index: int) -> PlantSample:
    """Sample `index` of the campaign (its own seed: the same whoever draws it, whenever).

    **Returns**

    - The `PlantSample`.

    **Raises**

    - `InvalidArgumentError`: if `index` is not in 0..samples-1, a parameter set or the spread names
      an unknown parameter, or `initial_state` does not have one entry per state.
    """
    if not 0 <= int(index) < spec.samples:
        raise InvalidArgumentError(f"index={index} is outside the campaign's samples 0..{spec.samples - 1}")
    index = int(index)
    ex = spec.example_
    nominal = nominal_params(spec)
    dist = spec.distribution
    rng = np.random.default_rng(_seed_sequence(spec, index, 0))
    x0 = np.array(ex.x0, dtype=float)
    reference = dist.include_reference and index == 0
    if reference:
        params = {**nominal, **dict(ex.plant().params)}
    elif dist.parameter_sets is not None:
        chosen = dist.parameter_sets[index - int(dist.include_reference)]
        unknown = sorted(set(chosen) - set(nominal))
        if unknown:
            raise InvalidArgumentError(
                f"parameter set {index - int(dist.include_reference)} names {unknown}, not parameters of {spec.example!r}; "
                f"known: {sorted(nominal)}"
            )
        params = {**nominal, **{k: float(v) for k, v in chosen.items()}}
    else:
        spread = default_spread(spec.example) if dist.spread is None else dist.spread
        unknown = sorted(set(spread) - set(nominal))
        if unknown:
            raise InvalidArgumentError(f"spread names {unknown}, not parameters of {spec.example!r}; known: {sorted(nominal)}")
        params = dict(nominal)
        for k in sorted(spread):
            s = spread[k]
            if dist.kind == "uniform":
                params[k] = nominal[k] * (1.0 + s * rng.uniform(-1.0, 1.0))
            else:
                params[k] = nominal[k] * math.exp(s * rng.standard_normal())
    if spec.initial_state is not None and not reference:
        box = spec.initial_state
        if box.size != len(x0):
            raise InvalidArgumentError(f"initial_state has {box.size} entries; {spec.example!r} has {len(x0)} states")
        x0 = rng.uniform(box.lower, box.upper)
    rel = [abs(params[k] / nominal[k] - 1.0) for k in nominal if nominal[k] != 0]
    pseed = int(_seed_sequence(spec, index, 1).generate_state(1)[0])
    return PlantSample(index, params, tuple(float(v) for v in x0), spec.run_duration, reference, float(max(rel, default=0.0)), pseed)


def draw_samples(spec: CampaignSpec) -> list[PlantSample]:
    """Every plant of the campaign, in index order."""
    return [draw_sample(spec, i) for i in range(spec.samples)]


def load_parameter_sets(path: str | Path) -> tuple[dict[str, float], ...]:
    """Explicit parameter sets from a CSV file (a header of parameter names, one set a row) or a JSON
    file (a list of {name: value} objects, or {"parameter_sets": [...]}), for `ParameterDistribution`.

    Empty CSV cells leave the parameter at its nominal value.

    **Returns**

    - A tuple of dicts name -> float, one per set.

    **Raises**

    - `InvalidArgumentError`: if the file does not exist, is neither .csv nor .json, has the wrong
      structure or a value that is not a number, or holds no set.
    """
    path = Path(path)
    if not path.is_file():
        raise InvalidArgumentError(f"parameter file {str(path)!r} does not exist; give a CSV or JSON file of parameter sets")
    if path.suffix.lower() == ".json":
        data = json.loads(path.read_text())
        if isinstance(data, dict):
            data = data.get("parameter_sets")
        if not isinstance(data, list) or not all(isinstance(d, dict) for d in data):
            raise InvalidArgumentError(f"{path}: expected a list of {{name: value}} objects (or {{\"parameter_sets\": [...]}})")
        rows = data
    elif path.suffix.lower() == ".csv":
        import csv

        with path.open(newline="") as fh:
            rows = [{k.strip(): v for k, v in row.items() if v not in (None, "")} for row in csv.DictReader(fh)]
    else:
        raise InvalidArgumentError(f"parameter file {str(path)!r}: use a .csv or .json file")
    out = []
    for i, row in enumerate(rows):
        try:
            out.append({str(k): float(v) for k, v in row.items()})
        except (TypeError, ValueError):
            raise InvalidArgumentError(f"{path}: set {i} has a value that is not a number: {row}") from None
    if not out:
        raise InvalidArgumentError(f"{path}: no parameter sets found")
    return tuple(out)


def parse_variant(text: str, example: str, default_solver: str = "ipopt") -> Variant:
    """A `Variant` from `NAME:key=value,...` (the command line's `--variant`).

    Keys: kind (passive, standard, pointwise; default pointwise where rho is given, else passive),
    beta, gamma (beta or gamma not given: the example's), rho, solver, z_update, soft (the linear
    weight of `SoftBounds` on X) and soft_quadratic. E.g. `beta500:beta=500`,
    `rti:solver=sqp-ipm-rti`, `soft:solver=sqp-ipm-rti,soft=1e5`.

    **Parameters**

    - `text`: the specification.
    - `example`: the gallery example (for its default beta and gamma).
    - `default_solver`: the solver where `solver` is not given; default "ipopt".

    **Raises**

    - `InvalidArgumentError`: if an item is not key=value, a key or kind is unknown, a number does
      not parse, or the `Variant` is invalid.
    """
    from .examples import EXAMPLES
    from .ocp import Passivity, PointwisePassivity

    name, _, rest = text.partition(":")
    opts = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, value = item.partition("=")
        if not eq:
            raise InvalidArgumentError(f"--variant {text!r}: {item!r} is not key=value; e.g. 'beta500:beta=500,solver=ipopt'")
        opts[key.strip()] = value.strip()
    keys = ("kind", "beta", "gamma", "rho", "solver", "z_update", "soft", "soft_quadratic")
    unknown = sorted(set(opts) - set(keys))
    if unknown:
        raise InvalidArgumentError(f"--variant {text!r}: unknown key(s) {unknown}; use {', '.join(keys)}")
    kind = opts.pop("kind", "pointwise" if "rho" in opts else "passive")

    def num(key):
        try:
            return float(opts[key])
        except ValueError:
            raise InvalidArgumentError(f"--variant {text!r}: {key}={opts[key]!r} is not a number") from None

    if kind == "standard":
        passivity = None
    elif kind == "pointwise":
        passivity = PointwisePassivity(rho=num("rho") if "rho" in opts else 0.0)
    elif kind == "passive":
        if "beta" in opts or "gamma" in opts:
            default = EXAMPLES[example].problem().passivity
            passivity = Passivity(beta=num("beta") if "beta" in opts else default.beta,
                                  gamma=num("gamma") if "gamma" in opts else default.gamma)
        else:
            passivity = "default"
    else:
        raise InvalidArgumentError(f"--variant {text!r}: kind={kind!r}; use passive, standard or pointwise")
    soft = None
    if "soft" in opts:
        from .sets import SoftBounds

        soft = SoftBounds(num("soft"), num("soft_quadratic") if "soft_quadratic" in opts else 0.0)
    elif "soft_quadratic" in opts:
        raise InvalidArgumentError(f"--variant {text!r}: soft_quadratic needs soft=<linear weight> too")
    return Variant(name, passivity=passivity, solver=opts.get("solver", default_solver), z_update=opts.get("z_update", "measured"),
                   soft_state_bounds=soft)


# ------------------------------------------------------------------ one sample


def _controller(spec: CampaignSpec, variant: Variant):
    """This process's controller for `variant` (built once, reused across samples)."""
    from .controller import PassiveMPC

    # one controller per thread: a worker with several threads never shares a controller's loop state
    key = json.dumps([threading.get_ident(), spec.example, spec.problem_sizes(), spec.run_sampling_period, variant.settings()],
                     sort_keys=True, default=repr)
    if key in _CONTROLLERS:
        ocp, mpc, _ = _CONTROLLERS[key]
        return ocp, mpc, 0.0
    t0 = time.perf_counter()
    ocp = _problem(spec, variant.passivity)
    if variant.soft_state_bounds is not None:
        ocp = dataclasses.replace(ocp, soft_state_bounds=variant.soft_state_bounds)
    mpc = PassiveMPC(ocp, sampling_period=spec.run_sampling_period, solver=solver_from_name(variant.solver), z_update=variant.z_update)
    build = time.perf_counter() - t0
    _CONTROLLERS[key] = (ocp, mpc, build)
    return ocp, mpc, build


def _worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _nan(v):
    return float("nan") if v is None else float(v)


def _verdict(v) -> str:
    return "n/a" if v is None else ("holds" if v else "violated")


def _base_record(spec: CampaignSpec, sample: PlantSample) -> dict:
    rec = {
        "index": sample.index, "example": spec.example, "reference": sample.reference, "plant_digest": sample.digest,
        "mismatch": sample.mismatch, "duration": sample.duration, "x0": json.dumps(list(sample.x0)),
        "params": json.dumps(sample.params, sort_keys=True),
    }
    rec.update({f"param_{k}": float(v) for k, v in sorted(sample.params.items())})
    return rec


def run_sample(spec: CampaignSpec, index: int, variant) -> dict:
    """Run one variant (a `Variant` or its name) on sample `index`: a flat record of scalars (see `RESULT_COLUMNS`).

    Never raises for a failure of the run itself: a run that raises is recorded with
    `status="stopped"` and the summary of its completed steps (`exc.partial_result`), or
    `status="error"` if nothing ran; `error` holds the exception's text.
    """
    from ._threads import limit_threads
    from .simulate import simulate

    limit_threads()
    variant = spec.variant(variant)
    wall, cpu = time.perf_counter(), time.process_time()
    sample = draw_sample(spec, index)
    rec = _base_record(spec, sample)
    rec.update({"variant": variant.name, "status": "error", "error": "", "completed": False, "steps": 0, "worker": _worker_name()})
    result, ocp, build, sim_time = None, None, 0.0, 0.0
    try:
        ocp, mpc, build = _controller(spec, variant)
        plant = ocp.model.with_params(sample.params)
        t0 = time.perf_counter()
        try:
            result = simulate(mpc, plant, np.array(sample.x0), sample.duration)
        except Exception as exc:
            result = getattr(exc, "partial_result", None)
            rec["error"] = "".join(traceback.format_exception_only(exc)).strip()
            if result is None or result.steps == 0:
                result = None
                raise
        finally:
            sim_time = time.perf_counter() - t0
        rec["status"] = "ok" if result.completed else "stopped"
    except Exception as exc:
        if not rec["error"]:
            rec["error"] = "".join(traceback.format_exception_only(exc)).strip()
    t1 = time.perf_counter()
    rec.update(_outcome(result, ocp, plant if result is not None else None, spec.tolerance))
    controller_time = float(np.sum(result.solve_time)) if result is not None else 0.0
    rec.update({
        "build_time_s": build, "controller_time_s": controller_time, "plant_time_s": max(sim_time - controller_time, 0.0),
        "analysis_time_s": time.perf_counter() - t1, "wall_time_s": time.perf_counter() - wall,
        "cpu_time_s": time.process_time() - cpu,  # below wall_time_s: the worker waited for a core (a shared machine)
    })
    return rec


def _outcome(result, ocp, plant, tolerance) -> dict:
    keys_float = ("settle_time_s", "final_error", "applied_cost", "max_state_violation", "max_input_violation",
                  "max_z_over_beta", "failed_solves", "fallbacks", "plan_exhausted_steps", "deadline_steps", "theorem1_feasible_fraction",
                  "lyapunov_violations", "theorem2_margin")
    out = {k: float("nan") for k in keys_float}
    out.update({"converged": False, "theorem1": "n/a", "lyapunov": "n/a", "theorem2": "n/a", "plant_dissipation": "n/a"})
    if result is None:
        return out
    from .certificates import certify
    from .report import summarize

    cert = certify(result, ocp, plant)
    s = summarize(result, ocp, tolerance=tolerance, certificate=cert)
    f, ly, cp, pd = cert.recursive_feasibility, cert.lyapunov, cert.controller_passivity, cert.plant_dissipation
    out.update({
        "completed": bool(result.completed), "steps": int(result.steps),
        "converged": bool(s["converged"] and result.completed), "settle_time_s": _nan(s["settle_time_s"]),
        "final_error": s["final_error"], "applied_cost": s["applied_cost"], "max_state_violation": s["max_state_violation"],
        "max_input_violation": s["max_input_violation"], "max_z_over_beta": _nan(s["max_z_over_beta"]),
        "failed_solves": float(s["failed_solves"]), "fallbacks": float(s["fallbacks"]),
        "plan_exhausted_steps": float(s["plan_exhausted_steps"]),
        "deadline_steps": _nan(s.get("deadline_steps")),  # campaigns set no deadline: results do not depend on speed
        # Theorem 1 on a mismatched plant: the plan's own constraints (its initial state is off by the mismatch)
        "theorem1": _verdict(f["constraints_held_steps"] == f["checked_steps"]) if f["checked_steps"] else "n/a",
        "theorem1_feasible_fraction": f["feasible_steps"] / f["checked_steps"] if f["checked_steps"] else float("nan"),
        "lyapunov": _verdict(ly["violations"] == 0) if ly["checked_steps"] else "n/a",
        "lyapunov_violations": float(ly["violations"]),
        "theorem2": _verdict(cp["holds"]), "theorem2_margin": _nan(cp["margin"]),
        "plant_dissipation": "n/a" if pd is None else _verdict(pd["holds"]),
    })
    return out


def analyse_plant(spec: CampaignSpec, index: int) -> dict:
    """Proposition 1's hypothesis for sample `index`: `check_passivity` on the drawn plant.

    With rho = 0 on the problem's X and U: its verdict, rho estimate and counter-example; strictly
    output passive if also rho_estimate >= `spec.strict_rho_min`. Never raises for a failure of the
    analysis: `error` holds the exception's text.

    **Returns**

    - A flat record (the columns of the plants table).
    """
    from .passivity import check_passivity

    wall = time.perf_counter()
    sample = draw_sample(spec, index)
    rec = {"index": sample.index, "plant_digest": sample.digest, "passive": False, "rho_estimate": float("nan"),
           "strictly_output_passive": False, "passivity_message": "", "worst_value": float("nan"), "worst_state": "[]",
           "worst_input": "[]", "trajectory_worst": float("nan"), "error": "", "worker": _worker_name()}
    try:
        ocp = _problem(spec)
        plant = ocp.model.with_params(sample.params)
        rep = check_passivity(plant, state_bounds=ocp.state_bounds, input_bounds=ocp.input_bounds, rho=0.0,
                              samples=spec.passivity_samples, trajectories=spec.passivity_trajectories, seed=sample.passivity_seed)
        rec.update({
            "passive": bool(rep.passive), "rho_estimate": float(rep.rho_estimate),
            "strictly_output_passive": bool(rep.passive and rep.rho_estimate >= spec.strict_rho_min),
            "passivity_message": rep.message, "worst_value": float(rep.worst_value),
            "worst_state": json.dumps(rep.worst_state.tolist()), "worst_input": json.dumps(rep.worst_input.tolist()),
            "trajectory_worst": float(rep.trajectory_worst),
        })
    except Exception as exc:
        rec["error"] = "".join(traceback.format_exception_only(exc)).strip()
    rec["wall_time_s"] = time.perf_counter() - wall
    return rec


def _task(spec: CampaignSpec, index: int, what: str) -> dict:
    return analyse_plant(spec, index) if what == PLANT_TASK else run_sample(spec, index, what)


# ------------------------------------------------------------------ storage


def _record_path(out: Path, index: int, what: str) -> Path:
    if what == PLANT_TASK:
        return out / "plants" / f"{index:06d}.parquet"
    return out / "samples" / what / f"{index:06d}.parquet"


def _write_record(out: Path, what: str, record: dict) -> Path:
    """One record as a Parquet file, atomically (a temporary file in the same folder, then a rename)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = _record_path(out, int(record["index"]), what)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    pq.write_table(pa.Table.from_pylist([record]), tmp)  # pandas reads it back (load_records)
    os.replace(tmp, path)
    return path


def _stored(out: Path, spec: CampaignSpec) -> set[tuple[int, str]]:
    done = set()
    for what in [v.name for v in spec.variants] + [PLANT_TASK]:
        folder = _record_path(out, 0, what).parent
        if folder.is_dir():
            for p in folder.glob("*.parquet"):
                if p.stem.isdigit() and int(p.stem) < spec.samples:
                    done.add((int(p.stem), what))
    return done


def load_records(out_dir: str | Path):
    """(samples, plants): every stored record of a campaign in `out_dir` as two pandas DataFrames, sorted.

    `samples` has one row per sample and variant (by index, then variant), `plants` one per plant
    (by index); empty frames with the columns where nothing is stored.
    """
    import pandas as pd

    out = Path(out_dir)
    frames = [pd.read_parquet(p) for p in sorted((out / "samples").glob("*/*.parquet"))]
    plants = [pd.read_parquet(p) for p in sorted((out / "plants").glob("*.parquet"))]
    samples = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=list(RESULT_COLUMNS))
    plants = pd.concat(plants, ignore_index=True) if plants else pd.DataFrame(columns=list(PLANT_COLUMNS))
    samples = samples.sort_values(["index", "variant"], kind="stable").reset_index(drop=True) if len(samples) else samples
    plants = plants.sort_values("index", kind="stable").reset_index(drop=True) if len(plants) else plants
    return samples, plants


def _versions() -> dict:
    from .report import versions

    return versions(extra=("dask", "distributed", "pandas", "pyarrow"))


def _prepare(out: Path, spec: CampaignSpec, resume: bool, *, write: bool = True) -> None:
    """Check that `out` can take (or continue) this campaign; with `write`, write campaign.json."""
    if out.exists() and not out.is_dir():
        raise InvalidArgumentError(f"out_dir={str(out)!r} is a file; name a folder (it is created if missing)")
    meta = out / "campaign.json"
    settings = json.loads(json.dumps(spec.settings(), default=float))
    if meta.exists():
        old = json.loads(meta.read_text())
        if not resume:
            raise InvalidArgumentError(
                f"out_dir={str(out)!r} already holds a campaign ({len(_stored(out, spec))} records); pass resume=True "
                "(--resume) to continue it, or name an empty folder"
            )
        if old.get("spec") != settings:
            diff = sorted(k for k in set(old.get("spec", {})) | set(settings) if old.get("spec", {}).get(k) != settings.get(k))
            raise InvalidArgumentError(
                f"resume: the campaign in {str(out)!r} was started with other settings ({', '.join(diff)} differ); "
                "resume with the same settings or name another folder"
            )
    else:
        if (out / "samples").exists():
            raise InvalidArgumentError(f"out_dir={str(out)!r} has samples but no campaign.json; name an empty folder")
        if not write:
            return
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InvalidArgumentError(f"out_dir={str(out)!r}: cannot create it ({exc.strerror}); name a writable folder") from None
        tmp = meta.with_name(".campaign.json.tmp")
        tmp.write_text(json.dumps({"spec": settings, "versions": _versions(), "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}, indent=2) + "\n")
        os.replace(tmp, meta)
    for stale in list(out.glob("samples/*/.*.tmp")) + list(out.glob("plants/.*.tmp")):
        stale.unlink(missing_ok=True)  # the remains of a write that was killed: that record is re-run


# ------------------------------------------------------------------ progress


class CampaignProgress:
    """A live progress line for `run_campaign`: done, failed, rate, ETA (a line every 5 % when not on a terminal).

    **Parameters**

    - `total`: the number of runs.
    - `already`: runs already stored (not counted in the rate); default 0.
    - `stream`: where to write; None (the default): stderr.
    """

    def __init__(self, total: int, already: int = 0, stream=None):
        self.total, self.already = total, already
        self.stream = sys.stderr if stream is None else stream
        self.tty = self.stream.isatty()
        self.start = time.perf_counter()
        self._last = -1

    def __call__(self, done: int, total: int, failed: int, record: dict) -> None:
        elapsed = time.perf_counter() - self.start
        new = done - self.already
        rate = 60.0 * new / elapsed if elapsed > 0 else 0.0
        eta = (total - done) / (rate / 60.0) if rate > 0 else float("inf")
        eta_text = "?" if not math.isfinite(eta) else time.strftime("%H:%M:%S", time.gmtime(eta))
        line = f"campaign {done}/{total} done, {failed} failed, {rate:.1f} samples/min, eta {eta_text}"
        pct = int(100 * done / total) if total else 100
        if self.tty:
            self.stream.write("\r" + line + ("\n" if done == total else ""))
            self.stream.flush()
        elif pct // 5 != self._last // 5 or done == total:
            self.stream.write(line + "\n")
            self.stream.flush()
        self._last = pct


# ------------------------------------------------------------------ the campaign


@dataclass(frozen=True)
class CampaignResult:
    """What `run_campaign` returns: the folder, the stored records, the report's summary and this invocation's timings.

    **Parameters**

    - `out_dir`: the campaign's folder.
    - `samples`: a pandas DataFrame, one row per sample and variant (`load_records`).
    - `plants`: a pandas DataFrame, one row per plant (passivity analysis).
    - `summary`: `build_report`'s summary ({} with `report=False`).
    - `timings`: this invocation: elapsed, cluster start, writing, tasks run.
    """

    out_dir: Path
    samples: object  # pandas DataFrame, one row per sample and variant
    plants: object  # pandas DataFrame, one row per plant (passivity analysis)
    summary: dict
    timings: dict  # this invocation: elapsed, cluster start, writing, tasks run


def _local_cluster(workers: int):
    from distributed import LocalCluster

    # no dashboard; the scheduler's HTTP server (health, metrics) still starts, on a free loopback port:
    # its default, 8787, is taken whenever another Dask cluster or campaign runs on the machine
    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                        dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}, silence_logs=40)


def run_campaign(
    spec: CampaignSpec,
    out_dir: str | Path,
    *,
    client=None,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    progress: bool | Callable = True,
    retries: int = 2,
    report: bool = True,
    preflight: bool = True,
) -> CampaignResult:
    """Run every (sample, variant) of `spec` not yet stored in `out_dir`; write each as it arrives.

    Every plant also gets its passivity analysis (`analyse_plant`), so that the report can check
    Proposition 1 empirically. Every draw and the folder are checked before any work is sent out.

    **Parameters**

    - `spec`: the `CampaignSpec`.
    - `out_dir`: the campaign's folder (created if missing; it must not hold another campaign).
    - `client`: a `distributed.Client` to submit to; None (the default): see `scheduler`.
    - `scheduler`: the address of an existing cluster (`tcp://HOST:PORT`); otherwise a LocalCluster
      of `workers` single-threaded processes on 127.0.0.1, closed at the end.
    - `workers`: the LocalCluster's processes, an integer >= 0 (None, the default: one per core);
      `workers=0`: serially in this process (no Dask).
    - `resume`: continue a campaign stored in `out_dir` (with the same spec); default False.
    - `progress`: True (the default) for the progress line, False for none, or
      `progress(done, total, failed, record)`.
    - `retries`: Dask's retries of a task that raised on the cluster; default 2. A task whose worker
      died is re-run elsewhere by the scheduler (up to `distributed.scheduler.allowed-failures`
      times, then it is recorded as failed with the error).
    - `report`: build the report at the end (`build_report`); default True.
    - `preflight`: build every variant's controller here first (default True), so a variant that
      cannot be built (a solver that does not take its constraint, ...) fails at once with the
      reason instead of once per sample; it also fills the compiled-code cache the workers load.

    **Returns**

    - A `CampaignResult`.

    **Raises**

    - `InvalidArgumentError`: if `spec` is not a `CampaignSpec`; `workers` is not an integer >= 0 or
      is combined with `client`/`scheduler`; both `client` and `scheduler` are given; a draw fails;
      `out_dir` is a file, already holds a campaign without `resume`, holds one with other settings,
      or cannot be created; or a variant cannot be built (`preflight`).
    - `KeyboardInterrupt`: re-raised after the stored records and runs.jsonl are written.
    """
    from ._threads import limit_threads

    limit_threads()
    if not isinstance(spec, CampaignSpec):
        raise InvalidArgumentError(f"spec={spec!r}; pass a CampaignSpec(example, samples=..., seed=...)")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
        raise InvalidArgumentError(f"workers={workers!r}; give the number of local worker processes (>= 1), or 0 to run serially")
    if sum(x is not None for x in (client, scheduler)) > 1:
        raise InvalidArgumentError("give client or scheduler, not both")
    if workers is not None and (client is not None or scheduler is not None):
        raise InvalidArgumentError(f"workers={workers} sizes a local cluster; it cannot be combined with client/scheduler")
    out = Path(out_dir)
    import pyarrow as pa
    import pyarrow.parquet  # noqa: F401

    pa.Table.from_pylist([{"warm-up": 0.0}])  # its first call loads its converters (0.4 s): not a cost of the first sample

    # every draw and the folder are checked here, before any work is sent out (a bad parameter set costs nothing)
    draw_samples(spec)
    _prepare(out, spec, resume, write=False)
    t_pre = time.perf_counter()
    if preflight:
        from ._errors import PassiveMPCError

        for v in spec.variants:
            try:
                _controller(spec, v)
            except PassiveMPCError as exc:
                raise InvalidArgumentError(
                    f"variant {v.name!r} ({json.dumps(v.settings())}) cannot be built: {exc}. Change its solver or "
                    "passivity, or leave it out (--variants / --variant)"
                ) from exc
    preflight_s = time.perf_counter() - t_pre
    threaded = sorted({v.name for v in spec.variants if getattr(getattr(solver_from_name(v.solver), "qp", None), "threads", 1) > 1})
    if threaded and workers != 0:
        warnings.warn(
            f"variants {', '.join(threaded)} solve with a helper thread (StageIPM(threads=2)) in every worker: with one "
            "worker per core the helpers take the cores of other workers (the campaign runs slower, not faster); use "
            "sqp-ipm-rti for a campaign, or workers = half the cores", RuntimeWarning, stacklevel=2)
    _prepare(out, spec, resume)
    stored = _stored(out, spec)
    names = [v.name for v in spec.variants]
    todo = [(i, w) for i in range(spec.samples) for w in [PLANT_TASK, *names] if (i, w) not in stored]
    total = spec.samples * len(names)
    done = sum(1 for _, w in stored if w != PLANT_TASK)
    failed = _count_failed(out, spec) if done else 0
    show = progress if callable(progress) else (CampaignProgress(total, done) if progress else None)
    timings = {"tasks": len(todo), "write_s": 0.0, "preflight_s": preflight_s, "cluster_start_s": 0.0, "workers": workers}
    t_start = time.perf_counter()

    def arrived(what, rec):
        nonlocal done, failed
        t = time.perf_counter()
        _write_record(out, what, rec)
        timings["write_s"] += time.perf_counter() - t
        if what != PLANT_TASK:
            done += 1
            failed += rec["status"] != "ok"
            if show is not None:
                show(done, total, failed, rec)

    own_cluster = own_client = None
    interrupted = None
    try:
        if todo and workers == 0:
            for i, what in todo:
                arrived(what, _task(spec, i, what))
        elif todo:
            from distributed import Client, as_completed

            t = time.perf_counter()
            if client is None:
                if scheduler is not None:
                    client = own_client = Client(scheduler)
                else:
                    n = workers or os.cpu_count() or 1
                    timings["workers"] = n
                    own_cluster = _local_cluster(n)
                    client = own_client = Client(own_cluster)
            timings["cluster_start_s"] = time.perf_counter() - t
            futures = {}
            token = uuid.uuid4().hex[:10]  # this invocation's keys (a resumed campaign may reuse the cluster)
            for i, what in todo:
                fut = client.submit(_task, spec, i, what, key=f"campaign-{what}-{i:06d}-{token}",
                                    retries=retries, pure=False, priority=-i)
                futures[fut] = (i, what)
            try:
                for fut in as_completed(futures):
                    i, what = futures[fut]
                    try:
                        rec = fut.result()
                    except Exception as exc:  # the task itself failed (e.g. its worker died too often): record it
                        rec = _failed_task_record(spec, i, what, exc)
                    fut.release()
                    arrived(what, rec)
            except BaseException:
                client.cancel(list(futures))
                raise
    except KeyboardInterrupt as exc:
        interrupted = exc
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()
        timings["elapsed_s"] = time.perf_counter() - t_start
        timings["interrupted"] = interrupted is not None
        with (out / "runs.jsonl").open("a") as fh:
            fh.write(json.dumps({"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "resume": resume, "scheduler": scheduler,
                                 **timings}) + "\n")
    if interrupted is not None:
        raise interrupted
    summary = build_report(out) if report else {}
    samples, plants = load_records(out)
    return CampaignResult(out, samples, plants, summary, timings)


def _count_failed(out: Path, spec: CampaignSpec) -> int:
    samples, _ = load_records(out)
    return int((samples["status"] != "ok").sum()) if len(samples) else 0


def _failed_task_record(spec: CampaignSpec, index: int, what: str, exc: BaseException) -> dict:
    sample = draw_sample(spec, index)
    text = "".join(traceback.format_exception_only(exc)).strip()
    if what == PLANT_TASK:
        return {"index": index, "plant_digest": sample.digest, "passive": False, "rho_estimate": float("nan"),
                "strictly_output_passive": False, "passivity_message": "", "error": text}
    rec = _base_record(spec, sample)
    rec.update({"variant": what, "status": "error", "error": f"the task failed on the cluster: {text}", "completed": False, "steps": 0})
    rec.update(_outcome(None, None, None, spec.tolerance))
    return rec


# ------------------------------------------------------------------ the report


def _stats(values) -> dict:
    from .report import statistics

    finite = np.isfinite(np.asarray(values, dtype=float))
    return {**statistics(values, percentiles=(10, 90)), "count": int(finite.sum())}


def _fmt(v, spec=".3g") -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def build_report(out_dir: str | Path) -> dict:
    """Write report.md, summary.json, samples.csv and the figures of the campaign in `out_dir`, from its records alone.

    Per variant: convergence, settle time, cost, violations, max z/beta, fallbacks and the
    certificates' verdicts; each variant against the first on the same plants; Proposition 1
    (which plants were passive, and how the variants did on them).

    **Returns**

    - The summary (as written to summary.json).

    **Raises**

    - `InvalidArgumentError`: if `out_dir` holds no campaign (no campaign.json).
    """
    out = Path(out_dir)
    meta_path = out / "campaign.json"
    if not meta_path.is_file():
        raise InvalidArgumentError(f"{str(out)!r} holds no campaign (no campaign.json); give the folder a campaign wrote")
    meta = json.loads(meta_path.read_text())
    settings = meta["spec"]
    samples, plants = load_records(out)
    variants = [v["name"] for v in settings["variants"]]
    n = settings["samples"]
    per_variant = {}
    for name in variants:
        rows = samples[samples["variant"] == name] if len(samples) else samples
        ok = rows[rows["status"] == "ok"] if len(rows) else rows
        conv = rows[rows["converged"].astype(bool)] if len(rows) else rows
        per_variant[name] = {
            "stored": int(len(rows)), "ok": int(len(ok)), "stopped": int((rows["status"] == "stopped").sum()) if len(rows) else 0,
            "error": int((rows["status"] == "error").sum()) if len(rows) else 0,
            "converged": int(len(conv)), "convergence_rate": float(len(conv) / len(rows)) if len(rows) else None,
            "settle_time_s": _stats(conv["settle_time_s"]) if len(conv) else _stats([]),
            "applied_cost": _stats(rows["applied_cost"]) if len(rows) else _stats([]),
            "max_state_violation": _stats(rows["max_state_violation"]) if len(rows) else _stats([]),
            "max_input_violation": _stats(rows["max_input_violation"]) if len(rows) else _stats([]),
            "max_z_over_beta": _stats(rows["max_z_over_beta"]) if len(rows) else _stats([]),
            "failed_solves": float(np.nansum(rows["failed_solves"])) if len(rows) else 0.0,
            "fallbacks": float(np.nansum(rows["fallbacks"])) if len(rows) else 0.0,
            "samples_with_fallbacks": int((rows["fallbacks"] > 0).sum()) if len(rows) else 0,
            "plan_exhausted_samples": int((rows["plan_exhausted_steps"] > 0).sum()) if len(rows) else 0,
            "theorem1_holds": int((rows["theorem1"] == "holds").sum()) if len(rows) else 0,
            "lyapunov_holds": int((rows["lyapunov"] == "holds").sum()) if len(rows) else 0,
            "theorem2_holds": int((rows["theorem2"] == "holds").sum()) if len(rows) else 0,
            "theorem2_violated": int((rows["theorem2"] == "violated").sum()) if len(rows) else 0,
            "wall_time_s": _stats(rows["wall_time_s"]) if len(rows) and "wall_time_s" in rows else _stats([]),
        }
    prop1 = _proposition1(settings, samples, plants)
    paired = _paired(samples, variants)
    summary = {
        "example": settings["example"], "samples": n, "seed": settings["seed"],
        "complete": bool(len(samples) == n * len(variants) and len(plants) == n),
        "stored_records": int(len(samples)), "stored_plants": int(len(plants)),
        "variants": per_variant, "paired": paired, "proposition1": prop1, "settings": settings,
        "versions": meta.get("versions", {}), "report_versions": _versions(),
    }
    figures = _figures(out, samples, variants, settings["tolerance"])
    summary["figures"] = figures
    from .report import write_summary

    write_summary(summary, out / "summary.json")
    if len(samples):
        samples.to_csv(out / "samples.csv", index=False)
    (out / "report.md").write_text(_markdown(summary, samples, plants))
    return summary


def _paired(samples, variants) -> dict:
    """Each variant against the first on the same plants: who converged, and the cost ratio."""
    if not len(samples) or len(variants) < 2:
        return {}
    table = samples.pivot(index="index", columns="variant", values=["converged", "applied_cost"])
    base = variants[0]
    out = {}
    for v in variants[1:]:
        if ("converged", v) not in table or ("converged", base) not in table:
            continue
        both = table[[("converged", base), ("converged", v)]].dropna()
        a, b = both[("converged", base)].astype(bool), both[("converged", v)].astype(bool)
        ratio = (table[("applied_cost", v)] / table[("applied_cost", base)]).to_numpy(dtype=float)
        out[v] = {"against": base, "samples": int(len(both)), "both_converged": int((a & b).sum()),
                  f"only_{base}": int((a & ~b).sum()), f"only_{v}": int((~a & b).sum()), "neither": int((~a & ~b).sum()),
                  "cost_ratio": _stats(ratio)}
    return out


def _proposition1(settings: dict, samples, plants) -> dict:
    """Plants passive (and strictly output passive), P kept feasible: did the passive MPC converge?"""
    strict_min = settings["strict_rho_min"]
    if not len(plants):
        return {"plants": 0}
    pl = plants.set_index("index")
    out = {
        "plants": int(len(plants)), "passive": int(pl["passive"].astype(bool).sum()),
        "strictly_output_passive": int(pl["strictly_output_passive"].astype(bool).sum()),
        "not_passive": int((~pl["passive"].astype(bool)).sum()), "strict_rho_min": strict_min,
        "rho_estimate": _stats(pl["rho_estimate"]), "variants": {},
    }
    integral = [v["name"] for v in settings["variants"]
                if (v["passivity"] == "default" or v["passivity"].get("kind") == "integral") and v["z_update"] == "measured"]
    out["integral_variants"] = integral
    for name in integral:
        rows = samples[samples["variant"] == name] if len(samples) else samples
        if not len(rows):
            continue
        rows = rows.join(pl[["passive", "strictly_output_passive", "rho_estimate"]], on="index")
        feasible = (rows["status"] == "ok") & (rows["failed_solves"] == 0) & (rows["fallbacks"] == 0)
        hyp = rows["strictly_output_passive"].astype(bool) & feasible
        conv = rows["converged"].astype(bool)
        contra = rows[hyp & ~conv]
        out["variants"][name] = {
            "hypotheses_hold": int(hyp.sum()),
            "converged_given_hypotheses": int((hyp & conv).sum()),
            "convergence_rate_given_hypotheses": float((hyp & conv).sum() / hyp.sum()) if hyp.sum() else None,
            "passive_not_strict": int((rows["passive"].astype(bool) & ~rows["strictly_output_passive"].astype(bool)).sum()),
            "not_passive": int((~rows["passive"].astype(bool)).sum()),
            "P_not_kept_feasible": int((~feasible).sum()),
            "converged_without_hypotheses": int((~hyp & conv).sum()),
            "contradictions": [
                {"index": int(r["index"]), "final_error": float(r["final_error"]), "rho_estimate": float(r["rho_estimate"]),
                 "params": json.loads(r["params"]), "x0": json.loads(r["x0"])}
                for _, r in contra.iterrows()
            ],
        }
    return out


def _figures(out: Path, samples, variants, tolerance: float) -> list[str]:
    if not len(samples):
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(name)

    by = {v: samples[samples["variant"] == v] for v in variants}
    fig, ax = plt.subplots(figsize=(6, 3.5))
    rates = [float(r["converged"].astype(bool).mean()) if len(r) else 0.0 for r in by.values()]
    ax.bar(list(by), rates, color="tab:blue")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("converged fraction")
    ax.set_title("convergence rate per variant")
    save(fig, "convergence_rate.png")

    def hist(column, name, xlabel, log=False, only_converged=False):
        fig, ax = plt.subplots(figsize=(6, 3.5))
        for v, r in by.items():
            if only_converged:
                r = r[r["converged"].astype(bool)]
            x = np.asarray(r[column], dtype=float)
            x = x[np.isfinite(x)]
            if log:
                x = np.log10(np.maximum(x, 1e-16))
            if x.size:
                ax.hist(x, bins=min(30, max(5, x.size // 3)), histtype="step", label=f"{v} ({x.size})")
        ax.set_xlabel(f"log10 {xlabel}" if log else xlabel)
        ax.set_ylabel("samples")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
        save(fig, name)

    hist("settle_time_s", "settle_time.png", "settle time [s] (converged samples)", only_converged=True)
    hist("applied_cost", "cost.png", "applied closed-loop cost", log=True)
    hist("max_state_violation", "state_violation.png", "max state violation (1e-16 = none)", log=True)
    hist("max_input_violation", "input_violation.png", "max input violation (1e-16 = none)", log=True)
    fig, ax = plt.subplots(figsize=(6, 4))
    markers = "os^vD<>p*h"
    # each variant its colour and marker: filled where converged, hollow (same colour, black rim) where not;
    # the colours skip red so that no variant reads as a failure
    colours = [c for c in plt.rcParams["axes.prop_cycle"].by_key()["color"] if c not in ("#d62728",)]
    for j, (v, r) in enumerate(by.items()):
        c = r["converged"].astype(bool)
        err = np.maximum(np.asarray(r["final_error"], dtype=float), 1e-16)
        err = np.where(np.isfinite(err), err, 1e3)
        colour, marker = colours[j % len(colours)], markers[j % len(markers)]
        ax.scatter(r["mismatch"][c], err[c.to_numpy()], marker=marker, s=18, color=colour, label=f"{v} converged", alpha=0.7)
        if (~c).any():  # only variants with failures get a legend entry for them
            ax.scatter(r["mismatch"][~c], err[~c.to_numpy()], marker=marker, s=36, facecolors="none", edgecolors=colour,
                       linewidths=1.5, label=f"{v} not converged (hollow)")
    ax.axhline(tolerance, color="0.5", linestyle="--", linewidth=0.8, label=f"tolerance {tolerance:g}")
    ax.set_yscale("log")
    ax.set_xlabel("mismatch: max |p / p_nominal - 1|")
    ax.set_ylabel("final error (1e3 = run failed)")
    ax.legend(fontsize=7)
    save(fig, "mismatch_outcome.png")
    return files


def _markdown(summary: dict, samples, plants) -> str:
    s = summary["settings"]
    lines = [
        f"# Robustness campaign: {summary['example']}", "",
        f"{summary['samples']} plants (seed {summary['seed']}), {len(summary['variants'])} variants, "
        f"duration {s['duration']} s, sampling period {s['sampling_period']} s, N = {s['intervals']}; "
        f"converged means a final max abs state error <= {s['tolerance']}.",
        f"Stored: {summary['stored_records']} of {summary['samples'] * len(summary['variants'])} runs, "
        f"{summary['stored_plants']} of {summary['samples']} plant analyses"
        + ("" if summary["complete"] else " (INCOMPLETE: continue with --resume)") + ".", "",
        "Plants: " + _distribution_text(s), "",
        "## Variants", "",
        "| variant | settings | runs | converged | settle time median / p90 [s] | applied cost median | max state viol. | "
        "samples with fallbacks | Theorem 1 | Lyapunov | Theorem 2 holds / violated | failed runs |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    vs = {v["name"]: v for v in s["variants"]}
    for name, r in summary["variants"].items():
        v = vs[name]
        st = r["settle_time_s"]
        rate = "—" if r["convergence_rate"] is None else f"{r['converged']} ({100 * r['convergence_rate']:.1f} %)"
        lines.append(
            f"| {name} | {json.dumps(v['passivity'])}, {v['solver']}, z {v['z_update']} | {r['stored']} | {rate} | "
            f"{_fmt(st['median'])} / {_fmt(st['p90'])} | {_fmt(r['applied_cost']['median'], '.4g')} | "
            f"{_fmt(r['max_state_violation']['max'])} | {r['samples_with_fallbacks']} | {r['theorem1_holds']} | "
            f"{r['lyapunov_holds']} | {r['theorem2_holds']} / {r['theorem2_violated']} | {r['stopped']} stopped, {r['error']} errors |"
        )
    if summary["paired"]:
        lines += ["", "Side by side on the same plants (each sample's plant, initial state and duration are identical in every variant):", "",
                  "| variant | against | samples | both converged | only the first | only this one | neither | applied cost ratio median (p10-p90) |",
                  "|---|---|---|---|---|---|---|---|"]
        for v, q in summary["paired"].items():
            c = q["cost_ratio"]
            lines.append(f"| {v} | {q['against']} | {q['samples']} | {q['both_converged']} | {q['only_' + q['against']]} | "
                         f"{q['only_' + v]} | {q['neither']} | {_fmt(c['median'], '.4g')} ({_fmt(c['p10'], '.4g')}-{_fmt(c['p90'], '.4g')}) |")
    lines += ["", "Theorem 1 counts runs whose shifted plans kept their own constraints (on a mismatched plant the "
              "plan's initial state is off by the mismatch, as expected); Lyapunov counts runs with no decrease violation "
              "(informative on a mismatched plant); Theorem 2 counts runs whose measured passivity integral stayed <= beta.", ""]
    p = summary["proposition1"]
    lines += ["## Proposition 1, checked empirically", ""]
    if p.get("plants"):
        lines += [
            f"Every plant was analysed by `check_passivity` (dS/dt <= u'y - rho y'y at {s['passivity_samples']} sampled points "
            f"and along {s['passivity_trajectories']} simulated trajectories, rho = 0). Of {p['plants']} plants, {p['passive']} "
            f"showed no violation (passive), {p['not_passive']} had a counter-example, and {p['strictly_output_passive']} "
            f"are strictly output passive (estimated index rho >= {p['strict_rho_min']}; rho estimate median "
            f"{_fmt(p['rho_estimate']['median'])}, range {_fmt(p['rho_estimate']['p10'])} (p10) to {_fmt(p['rho_estimate']['max'])}).",
            "The analysis samples the model's storage function in absolute coordinates; the controller's supply is in deviations "
            "from the target (Remark 2), which is the same for linear plants and for a target with u_bar = 0, y_bar = 0.", "",
        ]
        if p["passive"] > p["strictly_output_passive"]:
            lines += [
                f"**Where the hypotheses do not hold:** {p['passive'] - p['strictly_output_passive']} plants are passive but not "
                "strictly output passive: their estimated index is (near) zero, i.e. no dissipation acts on the output. "
                + ("For the arm the friction acts on the links while the output is the motor velocity; Proposition 1 does not "
                   "apply to these plants, and their outcomes below are not evidence for or against it."
                   if summary["example"] == "robot" else "Proposition 1 does not apply to these plants."), "",
            ]
        if p["not_passive"]:
            bad = plants[~plants["passive"].astype(bool)]
            lines += [f"**Not passive** ({p['not_passive']} plants; the counter-examples):", ""]
            lines += [f"- sample {int(r['index'])}: {r['passivity_message'] or r['error']}" for _, r in bad.head(20).iterrows()]
            lines.append("")
        for name, q in p["variants"].items():
            rate = "—" if q["convergence_rate_given_hypotheses"] is None else f"{100 * q['convergence_rate_given_hypotheses']:.1f} %"
            lines += [
                f"### {name}", "",
                f"- hypotheses hold (strictly output passive plant, P kept feasible: no failed solve, no fallback, the run "
                f"completed): {q['hypotheses_hold']} samples; converged {q['converged_given_hypotheses']} ({rate})",
                f"- hypotheses fail: {q['passive_not_strict']} passive but not strictly output passive, {q['not_passive']} not "
                f"passive, {q['P_not_kept_feasible']} runs where P was not kept feasible; {q['converged_without_hypotheses']} "
                "of all runs outside the hypotheses converged anyway",
            ]
            if q["contradictions"]:
                lines += [f"- **{len(q['contradictions'])} samples contradict the proposition** (hypotheses hold, not "
                          f"converged within {s['duration']} s; asymptotic stability promises convergence, not a settle time, "
                          "so a longer run may settle):", ""]
                lines += [f"  - sample {c['index']}: final error {c['final_error']:.3g}, rho {c['rho_estimate']:.3g}, "
                          f"params {json.dumps(c['params'])}, x0 {c['x0']}" for c in q["contradictions"]]
            else:
                lines.append("- no sample contradicts the proposition")
            lines.append("")
    else:
        lines += ["No plant analysis stored.", ""]
    failed = samples[samples["status"] != "ok"] if len(samples) else samples
    lines += ["## Failed runs", ""]
    if len(failed):
        lines += [f"- sample {int(r['index'])}, {r['variant']} ({r['status']}, {int(r['steps'])} steps): "
                  f"{str(r['error']).splitlines()[0] if r['error'] else ''}" for _, r in failed.iterrows()]
    else:
        lines.append("none")
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in summary["figures"]]
    vers = summary["versions"]
    lines += ["", "## Versions", "", ", ".join(f"{k} {v}" for k, v in vers.items()), "",
              "Every setting is in summary.json and campaign.json; every run in samples.csv and samples/.", ""]
    return "\n".join(lines)


def _distribution_text(s: dict) -> str:
    d = s["distribution"]
    ref = "sample 0 is the example's own mismatched plant; " if d["include_reference"] else ""
    if d["parameter_sets"] is not None:
        what = f"{len(d['parameter_sets'])} explicit parameter sets"
    else:
        spread = d["spread"] if d["spread"] is not None else default_spread(s["example"])
        law = "p0 (1 + s U(-1, 1))" if d["kind"] == "uniform" else "p0 exp(s N(0, 1))"
        what = f"{d['kind']} draws {law} with relative spread s: " + ", ".join(f"{k} {v}" for k, v in spread.items())
    x0 = "" if s["initial_state"] is None else f"; x0 uniform in [{s['initial_state']['lower']}, {s['initial_state']['upper']}]"
    return ref + what + x0 + "."


# ------------------------------------------------------------------ command line


def add_parser(sub) -> None:
    """The `passivempc campaign` sub-command."""
    import argparse

    p = sub.add_parser(
        "campaign", help="a robustness campaign: the variants on many mismatched plants (Dask)",
        description="Runs the passive, standard and pointwise-passivity MPC (and any --variant) on plants drawn around the "
                    "example's nominal parameters, checks each plant's passivity (Proposition 1), writes one Parquet file "
                    "per sample and variant, and a report (report.md, summary.json, figures).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("example", nargs="?", help="robot, msd-chain or dc-motor (omit with --report)")
    p.add_argument("--samples", type=int, default=None, help="plants, sample 0 the example's mismatched one (default 100)")
    p.add_argument("--seed", type=int, default=0, help="the campaign's seed (default %(default)s)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="output folder (default results/campaign-EXAMPLE)")
    p.add_argument("--resume", action="store_true", help="continue the campaign stored in --out")
    p.add_argument("--report", type=Path, default=None, metavar="DIR", help="only rebuild the report of the campaign in DIR")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="submit to this existing Dask cluster")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="local worker processes (default: one per core; 0: serial)")
    p.add_argument("--distribution", choices=["uniform", "lognormal"], default="uniform", help="(default %(default)s)")
    p.add_argument("--spread", action="append", default=None, metavar="NAME=REL",
                   help="relative spread of a parameter (repeatable; default: 0.3 on each parameter the example's mismatch changes)")
    p.add_argument("--parameters", type=Path, default=None, metavar="FILE", help="explicit parameter sets (CSV or JSON) instead of draws")
    p.add_argument("--no-reference", action="store_true", help="do not include the example's mismatched plant as sample 0")
    p.add_argument("--x0-box", default=None, metavar="LO:HI,...", help="draw the initial state from this box (one LO:HI per state)")
    p.add_argument("--variants", default="passive,standard,pointwise", help="the built-in variants to run (default %(default)s)")
    p.add_argument("--variant", action="append", default=[], metavar="NAME:key=value,...",
                   help="another variant: keys kind (passive|standard|pointwise), beta, gamma, rho, solver, z_update, soft, soft_quadratic")
    p.add_argument("--solver", choices=list(SOLVER_NAMES), default="ipopt", help="solver of the built-in variants (default %(default)s)")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS")
    p.add_argument("--intervals", type=int, default=None, metavar="N")
    p.add_argument("--horizon", type=float, default=None, metavar="SECONDS")
    p.add_argument("--sampling-period", type=float, default=None, metavar="SECONDS")
    p.add_argument("--tolerance", type=float, default=1e-2, help="max abs state error counted as converged (default %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress line")


def spec_from_args(args) -> CampaignSpec:
    from .examples import EXAMPLES

    if args.example is None:
        raise InvalidArgumentError(f"campaign: name an example ({', '.join(EXAMPLES)}) or give --report DIR")
    if args.example not in EXAMPLES:
        raise InvalidArgumentError(f"campaign: example {args.example!r} is not in the gallery; use one of {', '.join(EXAMPLES)}")
    spread = None
    if args.spread:
        spread = {}
        for item in args.spread:
            k, eq, v = item.partition("=")
            if not eq:
                raise InvalidArgumentError(f"--spread {item!r}: give NAME=REL, such as k1=0.3")
            try:
                spread[k.strip()] = float(v)
            except ValueError:
                raise InvalidArgumentError(f"--spread {item!r}: {v!r} is not a number") from None
    sets = None if args.parameters is None else load_parameter_sets(args.parameters)
    dist = ParameterDistribution(spread=spread, kind=args.distribution, parameter_sets=sets, include_reference=not args.no_reference)
    builtin = {v.name: v for v in DEFAULT_VARIANTS}
    variants = []
    for name in filter(None, (s.strip() for s in args.variants.split(","))):
        if name not in builtin:
            raise InvalidArgumentError(f"--variants: {name!r} is not built in; use passive, standard, pointwise (others via --variant)")
        b = builtin[name]
        variants.append(Variant(b.name, passivity=b.passivity, solver=args.solver))
    variants += [parse_variant(text, args.example, args.solver) for text in args.variant]
    box = None
    if args.x0_box:
        try:
            pairs = [tuple(float(v) for v in item.split(":")) for item in args.x0_box.split(",")]
            if not all(len(pr) == 2 for pr in pairs):
                raise ValueError
        except ValueError:
            raise InvalidArgumentError(f"--x0-box {args.x0_box!r}: give LO:HI per state, comma-separated, such as -0.1:0.1,0:0") from None
        box = Box([a for a, _ in pairs], [b for _, b in pairs])
    return CampaignSpec(
        example=args.example, samples=args.samples, seed=args.seed, distribution=dist, variants=tuple(variants),
        initial_state=box, duration=args.duration, intervals=args.intervals, horizon=args.horizon,
        sampling_period=args.sampling_period, tolerance=args.tolerance,
    )


def main_from_args(args) -> int:
    """Run `passivempc campaign` (or rebuild a report); print where the results are."""
    if args.report is not None:
        summary = build_report(args.report)
        print(_headline(summary, args.report))
        return 0
    spec = spec_from_args(args)
    out = args.out if args.out is not None else Path(f"results/campaign-{spec.example}")
    try:
        result = run_campaign(spec, out, scheduler=args.scheduler, workers=args.workers, resume=args.resume,
                              progress=not args.no_progress)
    except KeyboardInterrupt:
        print(f"passivempc: campaign interrupted; the finished samples are in {out}/; continue with --resume", file=sys.stderr)
        return 130
    print(_headline(result.summary, out))
    return 0


def _headline(summary: dict, out) -> str:
    lines = [f"campaign {summary['example']}: {summary['samples']} plants, seed {summary['seed']}"
             + ("" if summary["complete"] else " (incomplete)")]
    for name, r in summary["variants"].items():
        rate = "—" if r["convergence_rate"] is None else f"{100 * r['convergence_rate']:.1f} %"
        lines.append(f"  {name:<12} converged {rate:>7} ({r['converged']}/{r['stored']}), {r['stopped'] + r['error']} failed runs, "
                     f"{r['samples_with_fallbacks']} with fallbacks")
    for name, q in summary["proposition1"].get("variants", {}).items():
        lines.append(f"  Proposition 1 ({name}): hypotheses hold for {q['hypotheses_hold']} samples, "
                     f"{q['converged_given_hypotheses']} converged, {len(q['contradictions'])} contradictions")
    lines.append(f"written to {out}/ (report.md, summary.json, samples.csv, figures; samples/ and plants/ hold every run)")
    return "\n".join(lines)
