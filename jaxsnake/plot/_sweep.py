"""Pictures of a `jaxsnake.grid_sweep` dataset: a heatmap over two swept parameters and a
line over one, with failed rollouts left blank and the best value marked.
"""

from __future__ import annotations

import numpy as np
from matplotlib.colors import TwoSlopeNorm
from matplotlib.patches import Rectangle

from ._common import PARAMETERS, VARIABLES, _axes

__all__ = ["plot_sweep_heatmap", "plot_sweep_line"]


def _label_of_variable(dataset, variable):
    attrs = dataset[variable].attrs
    name, unit = VARIABLES.get(variable, (attrs.get("long_name", variable.replace("_", " ")), None))
    unit = attrs.get("units", unit)
    return f"{name} ({unit})" if unit and unit != "1" else name


def _label_of_parameter(dataset, dim):
    attrs = dataset[dim].attrs if dim in dataset.coords else {}
    unit = attrs.get("units", PARAMETERS.get(dim))
    name = dim.replace("_", " ")
    return f"{name} ({unit})" if unit and unit != "1" else name


def _at_first_of_other_dims(dataset, variable, keep):
    data = dataset[variable]
    others = [d for d in data.dims if d not in keep]
    fixed = {d: data[d].values[0] if d in data.coords else 0 for d in others}
    selection = {d: 0 for d in others}
    if "success" in dataset and variable != "success":
        ok = dataset["success"].isel(selection)
        data = data.isel(selection).where(ok.astype(bool))
    else:
        data = data.isel(selection)
    note = ", ".join(f"{d} = {float(v):.3g}" for d, v in fixed.items())
    return data, note


def _edges(values):
    values = np.asarray(values, dtype=float)
    if values.size == 1:
        half = 0.5 * (abs(values[0]) if values[0] != 0 else 1.0)
        return np.array([values[0] - half, values[0] + half])
    middle = 0.5 * (values[1:] + values[:-1])
    return np.concatenate([[2 * values[0] - middle[0]], middle, [2 * values[-1] - middle[-1]]])


def _best(variable):
    if variable in ("average_forward_velocity", "average_speed", "final_x"):
        return "max"
    if variable in ("cost_of_transport", "mean_power"):
        return "min"
    return None


def plot_sweep_heatmap(dataset, variable: str, x: str | None = None, y: str | None = None, ax=None):
    """A heatmap of one variable of a `grid_sweep` dataset over two swept parameters.

    Other swept dimensions are held at their first values (named in the title). Failed
    rollouts (`success` false) are left blank; the best cell (fastest, or cheapest for cost
    of transport and power) is starred; small grids carry their values.

    **Arguments:** `dataset`, an `xarray.Dataset`; `variable`, one of its variables; `x`,
    `y`, the dimensions on the axes (by default its first two); `ax`, an `Axes` or None.

    **Returns:** the `Figure`.
    """
    if variable not in dataset:
        raise ValueError(f"variable must be one of {list(dataset.data_vars)}, got {variable!r}")
    dims = list(dataset[variable].dims)
    if len(dims) < 2:
        raise ValueError(f"a heatmap needs two swept dimensions; {variable} has {dims}")
    x = dims[0] if x is None else x
    y = next(d for d in dims if d != x) if y is None else y
    for name, value in (("x", x), ("y", y)):
        if value not in dims:
            raise ValueError(f"{name} must be one of the dimensions {dims}, got {value!r}")
    if x == y:
        raise ValueError(f"x and y must differ, got {x!r} twice")
    figure, ax = _axes(ax, figsize=(6.4, 5.0))
    data, note = _at_first_of_other_dims(dataset, variable, (x, y))
    z = np.asarray(data.transpose(y, x).values, dtype=float)
    xs, ys = np.asarray(data[x].values, float), np.asarray(data[y].values, float)
    finite = z[np.isfinite(z)]
    norm, cmap = None, "viridis"
    if finite.size and finite.min() < 0 < finite.max():
        norm, cmap = TwoSlopeNorm(vcenter=0.0, vmin=finite.min(), vmax=finite.max()), "RdBu_r"
    mesh = ax.pcolormesh(
        _edges(xs), _edges(ys), np.ma.masked_invalid(z), cmap=cmap, norm=norm, shading="flat"
    )
    colorbar = figure.colorbar(mesh, ax=ax)
    colorbar.set_label(_label_of_variable(dataset, variable))
    if z.size <= 144 and finite.size:
        for iy, yv in enumerate(ys):
            for ix, xv in enumerate(xs):
                if np.isfinite(z[iy, ix]):
                    shade = mesh.cmap(mesh.norm(z[iy, ix]))
                    light = 0.299 * shade[0] + 0.587 * shade[1] + 0.114 * shade[2] > 0.5
                    ax.text(
                        xv,
                        yv,
                        f"{z[iy, ix]:.3g}",
                        ha="center",
                        va="center",
                        fontsize=7,
                        color="black" if light else "white",
                    )
                else:
                    ax.text(xv, yv, "failed", ha="center", va="center", fontsize=7, color="0.3")
    title = VARIABLES.get(variable, (variable.replace("_", " "),))[0].capitalize()
    best = _best(variable)
    if best and finite.size:
        flat = np.nanargmax(z) if best == "max" else np.nanargmin(z)
        iy, ix = np.unravel_index(flat, z.shape)
        xe, ye = _edges(xs), _edges(ys)
        ax.add_patch(
            Rectangle(
                (xe[ix], ye[iy]), xe[ix + 1] - xe[ix], ye[iy + 1] - ye[iy],
                fill=False, edgecolor="red", linewidth=2.0, zorder=4,
            )
        )  # fmt: skip
        title += f"\n{best} {z[iy, ix]:.3g} (red) at {x} = {xs[ix]:.3g}, {y} = {ys[iy]:.3g}"
    if note:
        title += f"\n(at {note})"
    ax.set_xticks(xs if xs.size <= 12 else ax.get_xticks())
    ax.set_yticks(ys if ys.size <= 12 else ax.get_yticks())
    ax.set_xlim(_edges(xs)[[0, -1]])  # the automatic ticks may reach beyond the grid
    ax.set_ylim(_edges(ys)[[0, -1]])
    ax.tick_params(axis="x", labelrotation=45 if xs.size > 6 else 0)
    ax.set_xlabel(_label_of_parameter(dataset, x))
    ax.set_ylabel(_label_of_parameter(dataset, y))
    ax.set_title(title)
    return figure


def plot_sweep_line(dataset, variable: str, x: str | None = None, ax=None):
    """One variable of a `grid_sweep` dataset against one swept parameter (others held at
    their first values); failed rollouts are left out and marked on the axis.

    **Returns:** the `Figure`.
    """
    if variable not in dataset:
        raise ValueError(f"variable must be one of {list(dataset.data_vars)}, got {variable!r}")
    dims = list(dataset[variable].dims)
    x = dims[0] if x is None else x
    if x not in dims:
        raise ValueError(f"x must be one of the dimensions {dims}, got {x!r}")
    figure, ax = _axes(ax, figsize=(6.4, 4.2))
    data, note = _at_first_of_other_dims(dataset, variable, (x,))
    xs = np.asarray(data[x].values, float)
    z = np.asarray(data.values, float)
    ax.plot(xs, z, "o-", color="tab:blue", ms=4)
    failed = ~np.isfinite(z)
    if failed.any():
        ax.plot(
            xs[failed],
            np.full(failed.sum(), np.nanmin(z) if np.isfinite(z).any() else 0.0),
            "x",
            color="tab:red",
            label="failed",
        )
        ax.legend(fontsize="small")
    best = _best(variable)
    if best and np.isfinite(z).any():
        k = np.nanargmax(z) if best == "max" else np.nanargmin(z)
        ax.plot(xs[k], z[k], "*", ms=14, mfc="none", mec="red", mew=1.5)
        ax.annotate(
            f"{best} {z[k]:.3g} at {xs[k]:.3g}",
            (xs[k], z[k]),
            textcoords="offset points",
            xytext=(6, 6),
            fontsize="small",
        )
    ax.margins(x=0.1)
    ax.set_xlabel(_label_of_parameter(dataset, x))
    ax.set_ylabel(_label_of_variable(dataset, variable))
    title = VARIABLES.get(variable, (variable.replace("_", " "),))[0].capitalize()
    ax.set_title(title + (f" (at {note})" if note else ""))
    ax.grid(True, alpha=0.3)
    return figure
