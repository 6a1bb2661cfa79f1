"""Figures of a closed-loop run (eq. 7) in the style of the paper's Figs. 3-8.

Each function returns a matplotlib Figure and never calls `show()`. Index 1 of a pair is
dashed and index 2 solid, as in the paper; bounds are drawn where they apply.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .ocp import PassiveOCP
from .simulate import ClosedLoopResult

__all__ = ["plot_signals", "plot_z_over_beta", "save_figures", "standard_figures"]

_STYLES = ("--", "-", ":", "-.")


def _figure():
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 3.6), layout="constrained")
    return fig, fig.add_subplot()


def plot_signals(
    result: ClosedLoopResult,
    names: Sequence[str],
    *,
    ocp: PassiveOCP | None = None,
    title: str = "",
    ylabel: str = "",
    labels: Sequence[str] | None = None,
    zoom: float | None = None,
):
    """States or inputs named `names` against time on the interval grid (the paper's Figs. 3-6 and 8).

    States are drawn as lines, inputs as steps; with `ocp` its bounds are grey lines and the target a
    dotted blue line. Index 1 of a pair is dashed and index 2 solid, as in the paper.

    **Parameters**

    - `result`: the `ClosedLoopResult`.
    - `names`: state or input names of the run (states and inputs may be mixed).
    - `ocp`: the problem whose bounds and target to draw; None (the default): none.
    - `title`, `ylabel`: the axes' title and y label; default "".
    - `labels`: the legend's labels, one per name; None (the default): the names.
    - `zoom`: adds an inset with the first `zoom` seconds (for fast transients such as the inputs);
      None (the default), or a run not longer: no inset.

    **Returns**

    - A `matplotlib.figure.Figure` (not shown).

    **Raises**

    - `ValueError`: if a name is neither a state nor an input of the run.
    """
    fig, ax = _figure()
    axes = [ax]
    if zoom is not None and zoom < result.t_fine[-1]:
        inset = ax.inset_axes([0.45, 0.45, 0.5, 0.45])
        inset.set_xlim(0.0, zoom)
        inset.tick_params(labelsize=7)
        inset.set_title(f"first {zoom:g} s", fontsize=7)
        axes.append(inset)
    labels = list(names) if labels is None else list(labels)
    for i, name in enumerate(names):
        style = "-" if len(names) == 1 else _STYLES[i % len(_STYLES)]
        for a in axes:
            label = labels[i] if a is ax else None
            if name in result.state_names:
                j = result.state_names.index(name)
                a.plot(result.t_fine, result.x_fine[:, j], style, color="k", label=label)
                box, target = (ocp.state_bounds, ocp.equilibrium.state) if ocp else (None, None)
            else:
                j = result.input_names.index(name)
                u = np.append(result.u_fine[:, j], result.u_fine[-1, j])
                a.step(result.t_fine, u, style, where="post", color="k", label=label)
                box, target = (ocp.input_bounds, ocp.equilibrium.input) if ocp else (None, None)
            if box is not None:
                for b in (box.lower[j], box.upper[j]):
                    if np.isfinite(b):
                        a.axhline(b, color="0.6", lw=0.8, ls="-")
                a.axhline(target[j], color="tab:blue", lw=0.6, ls=":")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.set_xlim(result.t_fine[0], result.t_fine[-1])
    ax.legend(loc="lower left" if zoom is not None else "best")
    ax.grid(alpha=0.3)
    return fig


def plot_z_over_beta(result: ClosedLoopResult, beta: float, *, title: str = "z(t)/beta"):
    """The passivity state relative to its bound, z(t)/beta (Fig. 7), with the bound z/beta = 1.

    **Parameters**

    - `result`: the `ClosedLoopResult` (z at every instant and at the end).
    - `beta`: the bound of the integral constraint, > 0 (`ocp.passivity.beta`).
    - `title`: the axes' title; default "z(t)/beta".

    **Returns**

    - A `matplotlib.figure.Figure`.
    """
    fig, ax = _figure()
    t = np.append(result.t, result.t[-1] + result.settings.get("sampling_period", 0.0))
    ax.plot(t, np.append(result.z, result.z_final) / beta, "-", color="k", label="z/beta")
    ax.axhline(1.0, color="0.6", lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("z / beta")
    ax.set_title(title)
    ax.set_xlim(t[0], t[-1])
    ax.grid(alpha=0.3)
    return fig


def save_figures(figures: dict, out_dir: str | Path, *, dpi: int = 120) -> list[Path]:
    """Write `{filename: Figure}` as PNG files into `out_dir` (which must exist) at `dpi` (default 120).

    **Returns**

    - The paths written, in the order of `figures`.
    """
    out = Path(out_dir)
    paths = []
    for name, fig in figures.items():
        path = out / name
        fig.savefig(path, dpi=dpi)
        paths.append(path)
    return paths


def standard_figures(result: ClosedLoopResult, ocp: PassiveOCP) -> dict:
    """The standard figures of a run: one per state, the inputs, and z/beta where the integral constraint applies.

    **Returns**

    - `{"state_<name>.png": ..., "inputs.png": ..., "z_over_beta.png": ...}` (`Figure` values), for
      `save_figures`.
    """
    figs = {
        f"state_{name}.png": plot_signals(result, [name], ocp=ocp, title=name) for name in result.state_names
    }
    figs["inputs.png"] = plot_signals(result, list(result.input_names), ocp=ocp, title="inputs")
    if ocp.passivity.beta is not None:
        figs["z_over_beta.png"] = plot_z_over_beta(result, ocp.passivity.beta)
    return figs
