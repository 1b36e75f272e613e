"""The objects a checked configuration describes, and a sweep configuration's grid."""

from __future__ import annotations

from collections.abc import Mapping

from ._tables import _SWEEP_OPTIONS, ConfigError, _parameter_names, _solver
from ._validation import _build_checked, _grid_values, _sweepable, _swept_entries, validate


def build(config: Mapping):
    """The objects a configuration describes.

    **Returns:** `(robot, gait, controller, sim_kwargs)`, where `sim_kwargs` holds `t1`,
    `t0`, `ts` (the `n_save` evenly spaced save times), `rtol`, `atol`, `max_steps`,
    `solver` (None for `"auto"`) and `dt0` (None for the default), so that
    `jaxsnake.simulate(robot, gait, controller, **sim_kwargs)` runs it. A `CheckedConfig`
    is built as it is; anything else is validated first.

    **Raises:** `ConfigError` as `validate`.
    """
    import numpy as np

    config = validate(config)
    robot, gait, controller = _build_checked(config)
    sim = config["simulation"]
    solver = _solver(sim["solver"])
    sim_kwargs = {
        "t1": sim["t1"],
        "t0": sim["t0"],
        "ts": np.linspace(sim["t0"], sim["t1"], sim["n_save"]),
        "rtol": sim["rtol"],
        "atol": sim["atol"],
        "max_steps": sim["max_steps"],
        "solver": solver,
        "dt0": sim.get("dt0"),
    }
    return robot, gait, controller, sim_kwargs


def sweep_grid(config: Mapping) -> dict:
    """The grid of a sweep configuration: parameter name -> 1-d NumPy array of values, in
    the order of the `[sweep]` table, as `jaxsnake.grid_sweep` takes it. Names are the
    models' parameter names (the `heading_gain` of a configuration is the `gain` of
    `HeadingControl`; `environment.slope` is `slope`), or, for a name that two models of
    the configuration share (the `g` of a Coulomb law and of an `Environment`), the
    parameter's path (`robot.friction.g`)."""
    import numpy as np

    config = validate(config)
    if "sweep" not in config:
        raise ConfigError("[sweep] is missing: a sweep needs a table of values to sweep", "sweep")
    sweepable = _sweepable(config)
    aliases = _parameter_names("gait")
    options = {p.key for p in _SWEEP_OPTIONS}
    paths = _scalar_leaf_paths(config)
    grid = {}
    for _, qualifier, key, values in _swept_entries(config["sweep"]):
        if qualifier is None and key in options:
            continue
        parameter = (aliases if qualifier is None else _parameter_names(qualifier)).get(key, key)
        section = sweepable[parameter][0]
        grid[_grid_name(paths, section, parameter)] = np.asarray(_grid_values(values), dtype=float)
    return grid


# The pytree path (`jaxsnake._parameters`) under which each table's parameters lie.
_SECTION_PATHS = {
    "robot": "robot.",
    "friction": "robot.friction.",
    "environment": "robot.environment.",
    "gait": "gait.",
    "controller": "controller.",
}


def _scalar_leaf_paths(config: Mapping) -> list[str]:
    """The paths of the scalar array leaves of the models a checked configuration builds."""
    from .._parameters import parameter_leaves

    leaves, _ = parameter_leaves(_build_checked(config))
    return [leaf.path for leaf in leaves if leaf.is_array and leaf.natural_ndim == 0]


def _grid_name(paths: list[str], section: str, parameter: str) -> str:
    """`parameter` itself where it names one leaf of `paths`, else its path in `section`."""
    matches = [p for p in paths if p.rsplit(".", 1)[-1] == parameter]
    if len(matches) <= 1:
        return parameter
    prefix = _SECTION_PATHS[section]
    own = [p for p in matches if p.startswith(prefix)]
    if section == "robot":  # the robot's own fields, not its friction's or environment's
        own = [p for p in own if p == prefix + parameter]
    return own[0] if len(own) == 1 else parameter


def sweep_options(config: Mapping) -> dict:
    """The options of a sweep configuration (`window`, `chunk_size`) that it sets."""
    sweep = validate(config).get("sweep", {})
    return {p.key: sweep[p.key] for p in _SWEEP_OPTIONS if p.key in sweep}
