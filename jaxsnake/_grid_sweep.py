"""`grid_sweep`: the Cartesian product of named parameter values, run with `sweep`, as an
`xarray.Dataset` of locomotion measures with one dimension per parameter, optionally saved
as netCDF; `steady_grid_sweep`: the same grid of gait parameters read on each gait's
periodic orbit (`jaxsnake.periodic_orbits`)."""

from __future__ import annotations

import dataclasses
import json
import os
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._checks import refuse_non_numeric
from ._engine import check_times
from ._files import atomic_path
from ._orbit_batch import periodic_orbits
from ._parameters import ROOTS, declared_parameter, parameter_leaves, resolve_parameter_name
from ._periodic import DEFAULT_SETTLE_PERIODS
from ._reprs import stable_repr
from ._solve_options import (
    DEFAULT_ATOL,
    DEFAULT_MAX_STEPS,
    DEFAULT_RTOL,
    SOLVE_FIELDS,
    SolveOptions,
    solve_options,
)
from ._solver_rules import default_solver
from ._sweep import sweep
from .control import AbstractController
from .gaits import as_gait
from .robot import SnakeRobot

__all__ = ["MEASURES", "STEADY_MEASURES", "grid_sweep", "steady_grid_sweep"]

# The variables of a grid sweep's Dataset: name -> (label, unit, description).
MEASURES = {
    "average_forward_velocity": (
        "average forward velocity",
        "m/s",
        "CM displacement along the mean heading per time",
    ),
    "average_speed": ("average speed", "m/s", "CM distance travelled per time"),
    "mean_power": ("mean actuator power", "W", "mean absolute actuator power"),
    "cost_of_transport": (
        "cost of transport",
        "1",
        "absolute actuator energy / (N m g distance)",
    ),
    "final_x": ("final CM x", "m", "CM x position at t1"),
    "final_y": ("final CM y", "m", "CM y position at t1"),
    "success": ("rollout succeeded", "1", "whether the rollout reached t1 with a finite state"),
}


def _replace(node, names: list[str], value):
    """`node` with the field at the path `names` replaced by `value`.

    Modules are rebuilt through their constructors (`dataclasses.replace`), so the new
    values are validated as at construction; a Module whose constructor does not take its
    fields by name is updated with `eqx.tree_at` instead.
    """
    name, rest = names[0], names[1:]
    child = getattr(node, name)
    new = value if not rest else _replace(child, rest, value)
    try:
        return dataclasses.replace(node, **{name: new})
    except TypeError:
        return eqx.tree_at(lambda n: getattr(n, name), node, new)


def _describe(value, swept: dict[str, str], path: str):
    """A JSON-able description of the fixed parameters, the swept ones labelled."""
    if path in swept:
        return swept[path]
    if isinstance(value, eqx.Module):
        out = {"type": type(value).__name__}
        for field in dataclasses.fields(value):
            out[field.name] = _describe(getattr(value, field.name), swept, f"{path}.{field.name}")
        return out
    if eqx.is_array(value) or isinstance(value, (int, float, np.number)):
        array = np.asarray(value)
        return array.item() if array.ndim == 0 else array.tolist()
    if value is None or isinstance(value, (bool, str)):
        return value
    return stable_repr(value)


class _Grid(NamedTuple):
    """A grid's parameters: the batched trees, and per grid name its path and values."""

    trees: tuple
    paths: list
    coords: dict
    sizes: tuple
    follow_inertia: bool


def _grid_trees(robot, gait, controller, grid: dict) -> _Grid:
    """The robot, gait and controller batched over the Cartesian product of `grid`
    (`grid_sweep`'s names), with the inertia following a swept length or mass where it is
    the default; ValueErrors naming the parameter."""
    if not isinstance(grid, dict) or not grid:
        raise ValueError("grid must be a non-empty dict {parameter name: values}")
    trees = (robot, gait, controller)
    leaves, _ = parameter_leaves(trees)
    arrays = {leaf.path: leaf for leaf in leaves if leaf.is_array}
    scalar_paths = {p: leaf.natural_ndim for p, leaf in arrays.items() if leaf.natural_ndim == 0}
    short = sorted({p.rsplit(".", 1)[-1] for p in scalar_paths})
    valid = short + sorted(scalar_paths)
    for path, leaf in arrays.items():
        if leaf.value.ndim > leaf.natural_ndim:
            raise ValueError(
                f"grid_sweep takes unbatched parameters, but {path} has shape {leaf.value.shape}"
            )

    paths, coords = [], {}
    for name, values in grid.items():
        path = resolve_parameter_name(scalar_paths, name, valid)
        if path in paths:
            raise ValueError(f"grid: parameter {name!r} ({path}) is given twice")
        refuse_non_numeric(f"grid[{name!r}]", values)
        values = np.asarray(values)
        if values.ndim != 1 or values.size == 0 or not np.issubdtype(values.dtype, np.number):
            raise ValueError(
                f"grid[{name!r}] must be a non-empty 1-d array of numbers, got shape {values.shape}"
            )
        paths.append(path)
        coords[name] = values
    sizes = tuple(v.size for v in coords.values())
    mesh = np.meshgrid(*coords.values(), indexing="ij")

    default_inertia = np.allclose(
        np.asarray(robot.inertia), np.asarray(robot.mass * robot.half_length**2 / 3), rtol=1e-6
    )
    follow_inertia = (
        default_inertia
        and "robot.inertia" not in paths
        and any(p in paths for p in ("robot.half_length", "robot.mass"))
    )
    for path, values in zip(paths, mesh, strict=True):
        root, *names = path.split(".")
        k = ROOTS.index(root)
        value = values.reshape(-1).astype(arrays[path].value.dtype)
        trees = trees[:k] + (_replace(trees[k], names, value),) + trees[k + 1 :]
    if follow_inertia:
        r = trees[0]
        trees = (_replace(r, ["inertia"], r.mass * r.half_length**2 / 3),) + trees[1:]

    return _Grid(trees, paths, coords, sizes, follow_inertia)


def _attributes_and_coordinates(robot, gait, controller, grid: _Grid):
    """The Dataset's attributes that name the grid's parameters and the fixed ones, and its
    coordinates with their units."""
    dims = tuple(grid.coords)
    labels = {path: "swept" for path in grid.paths}
    if grid.follow_inertia:
        labels["robot.inertia"] = "mass * half_length**2 / 3"
    attrs = dict(
        grid_paths=json.dumps(dict(zip(dims, grid.paths, strict=True))),
        inertia_follows_geometry=int(grid.follow_inertia),
        parameters=json.dumps(
            {
                root: _describe(tree, labels, root)
                for root, tree in zip(ROOTS, (robot, gait, controller), strict=True)
            }
        ),
    )
    coordinates = {}
    for (name, values), path in zip(grid.coords.items(), grid.paths, strict=True):
        root, *names = path.split(".")
        declared = declared_parameter((robot, gait, controller)[ROOTS.index(root)], names)
        meaning = (
            {} if declared is None else dict(units=declared.unit, long_name=declared.description)
        )
        coordinates[name] = (name, values, meaning)
    return attrs, coordinates


def _dataset(values: dict, measures: dict, grid: _Grid, attrs, coordinates):
    import xarray as xr

    dims = tuple(grid.coords)
    data_vars = {
        name: (
            dims,
            np.asarray(value).reshape(grid.sizes),
            dict(units=measures[name][1], long_name=measures[name][2]),
        )
        for name, value in values.items()
    }
    return xr.Dataset(data_vars, coords=coordinates, attrs=attrs)


def grid_sweep(
    robot: SnakeRobot,
    gait,
    controller: AbstractController,
    t1,
    grid: dict,
    *,
    ts=None,
    window=None,
    out: str | os.PathLike | None = None,
    **sweep_kwargs,
):
    r"""Sweep the Cartesian product of named parameter values; measures as an `xarray.Dataset`.

    **Arguments:**

    - `robot`, `gait`, `controller`: the fixed parameters (unbatched), as for `simulate`.
    - `t1`: the final time (s).
    - `grid`: `{name: values}`, each `values` a non-empty 1-d array. A name is a scalar
      field found anywhere in the robot, its friction law, the gait or the controller
      (`"amplitude"`, `"angular_frequency"`, `"phase_shift"`, `"cn"`, `"ct"`, `"kp"`,
      `"half_length"`, ...) or, where a field name is ambiguous, its dotted path
      (`"robot.friction.cn"`, `"gait.amplitude"`, `"controller.kp"`). When `half_length` or
      `mass` is swept and the robot's inertia is the default $J = ml^2/3$, the inertia
      follows the swept values.
    - `ts`: extra save times; the window's ends are always saved.
    - `window`: the averaging window (s) at the end of the rollout; defaults to the last
      half of $[t_0, t_1]$.
    - `out`: a path ending in `.nc` to save the Dataset to as netCDF (written atomically).
    - `sweep_kwargs`: passed to `sweep` (`t0`, `x0`, `options`, `solver`, `rtol`, `atol`, `max_steps`,
      `chunk_size`, `progress`, `checkpoint_dir`, `devices`, ...).

    **Returns:** an `xarray.Dataset` with one dimension per grid name (in the order given,
    with the values as coordinates) and the variables, over the window
    $[t_1 - \text{window}, t_1]$:

    - `average_forward_velocity`: CM displacement along the mean heading per time (m/s).
    - `average_speed`: CM distance per time (m/s).
    - `mean_power`: mean absolute actuator power $\int\sum_i|u_i\dot\phi_i|\,dt/T$ (W).
    - `cost_of_transport`: absolute actuator energy per weight and distance.
    - `final_x`, `final_y`: the CM position at $t_1$ (m).
    - `success`: whether the rollout reached $t_1$ (the measures of one that did not are NaN).

    Its `attrs` record `t0`, `t1`, the window, the tolerances, the solver and, as JSON,
    the fixed parameters.

    **Raises:** `ValueError` naming the parameter for an unknown or ambiguous name or bad
    values, or naming `window` or `out`.
    """
    gait = as_gait(gait)
    if out is not None and not os.fspath(out).endswith(".nc"):
        raise ValueError(f"out must be a path ending in .nc, got {os.fspath(out)!r}")
    t0 = sweep_kwargs.pop("t0", 0.0)
    t0, t1, _ = check_times(t0, t1, None)
    t0, t1 = float(t0), float(t1)
    window = 0.5 * (t1 - t0) if window is None else float(window)
    if not (0.0 < window <= t1 - t0):
        raise ValueError(f"window must be in (0, t1 - t0] = (0, {t1 - t0}], got {window}")

    grid = _grid_trees(robot, gait, controller, grid)
    trees, t_start = grid.trees, t1 - window
    save = np.asarray([t_start, t1]) if ts is None else np.asarray(ts, dtype=float).ravel()
    save = np.unique(np.concatenate([save, [t_start, t1]]))
    trajectory = sweep(*trees, t1, ts=save, t0=t0, **sweep_kwargs)

    def measures(tr):
        return dict(
            average_forward_velocity=tr.average_forward_velocity(t_start=t_start, t_end=t1),
            average_speed=tr.average_speed(t_start, t1),
            mean_power=tr.mean_power(t_start, t1, absolute=True),
            cost_of_transport=tr.cost_of_transport(t_start, t1),
            final_x=tr.position[-1, 0],
            final_y=tr.position[-1, 1],
        )

    values = jax.vmap(measures)(trajectory)
    values["success"] = trajectory.success
    # The options the sweep ran with, recorded with the dataset (defaults filled in).
    shortcuts = {k: sweep_kwargs.get(k) for k in SOLVE_FIELDS}
    chosen = solve_options(sweep_kwargs.get("options"), **shortcuts)
    solver = chosen.solver or default_solver(*trees[::2])
    named, coordinates = _attributes_and_coordinates(robot, gait, controller, grid)
    attrs = dict(
        t0=t0,
        t1=t1,
        window=window,
        window_start=t_start,
        rtol=float(DEFAULT_RTOL if chosen.rtol is None else chosen.rtol),
        atol=float(DEFAULT_ATOL if chosen.atol is None else chosen.atol),
        max_steps=chosen.max_steps or DEFAULT_MAX_STEPS,
        solver=type(solver).__name__,
        **named,
    )
    dataset = _dataset(values, MEASURES, grid, attrs, coordinates)
    if out is not None:
        _write_netcdf(dataset, os.fspath(out))
    return dataset


def _write_netcdf(dataset, path: str) -> None:
    with atomic_path(path) as tmp:
        dataset.to_netcdf(tmp)


# The variables of a steady grid sweep's Dataset: name -> (label, unit, description).
STEADY_MEASURES = {
    "forward_velocity": (
        "steady forward velocity",
        "m/s",
        "CM displacement along the heading at the period's start per time, on the orbit",
    ),
    "lateral_velocity": ("steady lateral velocity", "m/s", "CM drift across it per time"),
    "turning_rate": ("steady turning rate", "rad/s", "the heading's turn per time"),
    "mean_power": ("steady mean actuator power", "W", "mean absolute actuator power"),
    "mean_net_power": ("steady mean net power", "W", "mean net actuator power"),
    "cost_of_transport": (
        "steady cost of transport",
        "1",
        "absolute actuator energy / (N m g distance) over a period",
    ),
    "spectral_radius": (
        "spectral radius",
        "1",
        "the largest Floquet multiplier's modulus: below 1 the orbit is exponentially stable",
    ),
    "newton_steps": ("Newton steps", "1", "Newton's steps to the orbit"),
    "converged": (
        "orbit found",
        "1",
        "whether Newton found the orbit (the measures of a gait whose orbit it did not are NaN)",
    ),
}


def steady_grid_sweep(
    robot: SnakeRobot,
    gait,
    controller: AbstractController,
    grid: dict,
    *,
    settle_periods: int = DEFAULT_SETTLE_PERIODS,
    tolerance: float = 1e-9,
    max_newton_steps: int = 20,
    options: SolveOptions | None = None,
    out: str | os.PathLike | None = None,
):
    r"""The steady measures of the Cartesian product of gait parameter values, read on each
    gait's periodic orbit; as an `xarray.Dataset`, as `grid_sweep` gives a rollout's.

    Every gait of the grid is found as a periodic orbit of the reduced state by
    `jaxsnake.periodic_orbits`, in one compiled program, so that a map of the steady speed
    and of the stability over amplitude and phase shift, say, is one call with no
    transient to wait out and no averaging window to choose.

    **Arguments:** `robot`, `gait` (periodic: of time alone, or steered as `periodic_orbit`
    allows) and `controller`, unbatched; `grid`, `{name: values}` as for `grid_sweep`,
    naming gait parameters (`"amplitude"`, `"angular_frequency"`, `"phase_shift"`,
    `"offset"`, ...: the orbits are those of a batch of gaits); `settle_periods`,
    `tolerance`, `max_newton_steps`, `options`: as for `periodic_orbits`; `out`, a path
    ending in `.nc` to save the Dataset to (written atomically).

    **Returns:** an `xarray.Dataset` with one dimension per grid name and the variables
    `forward_velocity`, `lateral_velocity`, `turning_rate` (the orbit's SE(2) displacement
    per period over the period), `mean_power`, `mean_net_power`, `cost_of_transport`,
    `spectral_radius`, `newton_steps` and `converged` (where False, the others are NaN).

    **Raises:** `ValueError` naming the parameter as `grid_sweep` does, for a name that is
    not a gait parameter, for ground or gaits without the plane's symmetry (as
    `periodic_orbit`), or naming `out`.
    """
    gait = as_gait(gait)
    if out is not None and not os.fspath(out).endswith(".nc"):
        raise ValueError(f"out must be a path ending in .nc, got {os.fspath(out)!r}")
    grid = _grid_trees(robot, gait, controller, grid)
    others = [path for path in grid.paths if not path.startswith("gait.")]
    if others:
        raise ValueError(
            f"steady_grid_sweep sweeps gait parameters only (it finds the orbits of a batch "
            f"of gaits), got {', '.join(others)}: sweep those with grid_sweep, or call it "
            "once per value"
        )
    batched = grid.trees[1]
    # Every array leaf of the gait leads with the batch (the swept ones already do).
    size = int(np.prod(grid.sizes))
    gaits = jax.tree_util.tree_map(
        lambda fixed, swept: (
            jnp.broadcast_to(fixed, (size,) + jnp.shape(fixed))
            if eqx.is_array(fixed) and jnp.shape(swept) == jnp.shape(fixed)
            else swept
        ),
        gait,
        batched,
    )
    orbits = periodic_orbits(
        robot, gaits, controller, settle_periods=settle_periods, tolerance=tolerance,
        max_newton_steps=max_newton_steps, options=options,
    )  # fmt: skip
    values = dict(
        forward_velocity=orbits.forward_velocity,
        lateral_velocity=orbits.lateral_velocity,
        turning_rate=orbits.turning_rate,
        mean_power=orbits.mean_power,
        mean_net_power=orbits.mean_net_power,
        cost_of_transport=orbits.cost_of_transport(),
        spectral_radius=orbits.spectral_radius,
        newton_steps=orbits.newton_steps,
        converged=orbits.converged,
    )
    named, coordinates = _attributes_and_coordinates(robot, gait, controller, grid)
    attrs = dict(
        settle_periods=settle_periods,
        tolerance=float(tolerance),
        max_newton_steps=max_newton_steps,
        solver=type(
            (options or SolveOptions()).solver or default_solver(robot, controller)
        ).__name__,
        **named,
    )
    dataset = _dataset(values, STEADY_MEASURES, grid, attrs, coordinates)
    if out is not None:
        _write_netcdf(dataset, os.fspath(out))
    return dataset
