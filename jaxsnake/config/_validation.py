"""`validate`: a whole configuration checked, its models built once, the solver, size,
memory and obstacles checked, a `[sweep]` table's values tried; `CheckedConfig`.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

from ._models import (
    _make_controller,
    _make_environment,
    _make_friction,
    _make_gait,
    _make_robot,
)
from ._tables import (
    _ENVIRONMENT,
    _SIMULATION,
    _SWEEP_OPTIONS,
    FLOAT,
    INT,
    OPTIONAL_SECTIONS,
    SECTIONS,
    SOLVERS,
    ConfigError,
    _parameter_names,
    _solver,
)
from ._values import _check_table, _describe, _keys_of, check_value, suggest


def _check_simulation(table: Mapping) -> None:
    if table["t1"] <= table["t0"]:
        raise ConfigError(
            f"simulation.t1 must be greater than simulation.t0 = {table['t0']!r}, got {table['t1']!r}",
            "simulation.t1",
        )
    if table["n_save"] < 2:
        raise ConfigError(
            f"simulation.n_save must be at least 2 (save times include t0 and t1), got {table['n_save']}",
            "simulation.n_save",
        )
    for key in ("rtol", "atol"):
        if table[key] <= 0:
            raise ConfigError(
                f"simulation.{key} must be positive, got {table[key]!r}", f"simulation.{key}"
            )
    if table.get("dt0") is not None and not table["dt0"] > 0:
        raise ConfigError(
            f"simulation.dt0 must be positive (s), got {table['dt0']!r}", "simulation.dt0"
        )
    if table["max_steps"] < 1:
        raise ConfigError(
            f"simulation.max_steps must be a positive integer, got {table['max_steps']}",
            "simulation.max_steps",
        )
    solver = table["solver"]
    if solver != "auto" and solver not in SOLVERS:
        raise ConfigError(
            f"simulation.solver must be 'auto' or one of {', '.join(SOLVERS)}, got {solver!r}"
            + suggest(solver, ("auto", *SOLVERS)),
            "simulation.solver",
        )


def _sweepable(config: Mapping) -> dict[str, tuple[str, str]]:
    """Scalar parameters that a sweep may vary: grid name -> (table, key in the table).

    Those the configuration sets (an unset option such as `smoothing` has no value to
    vary), the robot's `inertia`, which is always a parameter of the robot, and the numbers
    of an `[environment]` table, which are always parameters of its `Environment`.
    """
    names = {}
    for section in ("robot", "friction", "gait", "controller", "environment"):
        if section not in config:
            continue
        table = config[section]
        for key, kind in _keys_of(section, table).items():
            # Every number of an Environment is a leaf of the robot, set or not.
            always = (section, key) == ("robot", "inertia") or section == "environment"
            if kind == FLOAT and (key in table or always):
                names[_parameter_names(section).get(key, key)] = (section, key)
    return names


# The tables whose parameters a [sweep] table may name by section: a TOML dotted key
# `environment.slope = [...]` is the table `environment = { slope = [...] }`.
_SWEPT_SECTIONS = ("robot", "friction", "gait", "controller", "environment")


def _swept_entries(table: Mapping) -> list[tuple[str, str | None, str, Any]]:
    """`(name, section, key, values)` of each entry of a `[sweep]` table, in order: a key
    given by section (`environment.slope`) with its section, any other with None."""
    entries = []
    for key, value in table.items():
        if key in _SWEPT_SECTIONS and isinstance(value, Mapping):
            entries += [(f"{key}.{k}", key, k, v) for k, v in value.items()]
        else:
            entries.append((key, None, key, value))
    return entries


def _check_sweep(config: Mapping, table) -> dict:
    if not isinstance(table, Mapping):
        raise ConfigError(f"[sweep] must be a table, got {_describe(table)}", "sweep")
    sweepable = _sweepable(config)
    aliases = _parameter_names("gait")
    options = {p.key: p.kind for p in _SWEEP_OPTIONS}
    checked, swept = {}, {}
    for written, qualifier, key, value in _swept_entries(table):
        name = f"sweep.{written}"
        if qualifier is None and key in options:
            checked[key] = check_value(name, value, options[key])
            if checked[key] <= 0:
                raise ConfigError(f"{name} must be positive, got {value!r}", name)
            span = config["simulation"]["t1"] - config["simulation"]["t0"]
            if key == "window" and checked[key] > span:
                raise ConfigError(
                    f"{name} must be at most simulation.t1 - simulation.t0 = {span!r}, got {value!r}",
                    name,
                )
            continue
        if qualifier is None:
            parameter = aliases.get(key, key)  # heading_gain is HeadingControl's gain
            target = sweepable.get(parameter)
        else:
            names = _parameter_names(qualifier)
            parameter = names.get(key, key)
            target = (qualifier, key) if sweepable.get(parameter) == (qualifier, key) else None
        if target is None:
            choices = list(sweepable) + list(options)
            if qualifier is not None:
                choices = [k for p, (sec, k) in sweepable.items() if sec == qualifier]
            hint = ""
            if "environment" not in config and key in {p.key for p in _ENVIRONMENT}:
                hint = f"; {key} is a parameter of an [environment] table, which this lacks"
            raise ConfigError(
                f"{name}: not a parameter that can be swept{suggest(key, choices)}{hint} (with "
                f"this configuration: {', '.join(sweepable)}; options: {', '.join(options)})",
                name,
            )
        if target in swept:
            raise ConfigError(
                f"{name}: {target[0]}.{target[1]} is swept twice (also as sweep.{swept[target]})",
                name,
            )
        swept[target] = written
        values = _check_sweep_values(name, value)
        section, config_key = target
        for v in _grid_values(values):
            trial = copy.deepcopy(dict(config))
            trial[section] = {**trial[section], config_key: float(v)}
            try:
                _build_checked(trial)
            except ConfigError as error:
                raise ConfigError(
                    f"{name}: the value {float(v)!r} is impossible: {error}", name
                ) from None
        if qualifier is None:
            checked[key] = values
        else:
            checked.setdefault(qualifier, {})[key] = values
    if not swept:
        raise ConfigError(
            "[sweep] names no parameter to sweep; add e.g. amplitude = [0.3, 0.5, 0.7]", "sweep"
        )
    return checked


def _check_sweep_values(name: str, value):
    if isinstance(value, list):
        if not value:
            raise ConfigError(f"{name} must list at least one value", name)
        return [check_value(f"{name}[{k}]", v, FLOAT) for k, v in enumerate(value)]
    if isinstance(value, Mapping):
        keys = {"start": FLOAT, "stop": FLOAT, "num": INT}
        for key in value:
            if key not in keys:
                raise ConfigError(
                    f"{name}.{key}: unknown key{suggest(key, keys)} (a range has start, stop, num)",
                    f"{name}.{key}",
                )
        for key in keys:
            if key not in value:
                raise ConfigError(
                    f"{name}.{key} is missing (a range has start, stop, num)", f"{name}.{key}"
                )
        checked = {k: check_value(f"{name}.{k}", value[k], keys[k]) for k in keys}
        if checked["num"] < 1:
            raise ConfigError(f"{name}.num must be at least 1, got {checked['num']}", f"{name}.num")
        return checked
    raise ConfigError(
        f"{name} must be a list of values or a table {{start, stop, num}}, got {_describe(value)}",
        name,
    )


def _grid_values(values) -> list[float]:
    import numpy as np

    if isinstance(values, Mapping):
        return list(np.linspace(values["start"], values["stop"], values["num"]))
    return list(values)


class _ReadOnlyTable(dict):
    """A table of a checked configuration: a dict that refuses changes, so that what
    `validate` checked is what `build` builds. Copies (`copy.copy`, `copy.deepcopy`,
    `dict(table)`) are plain, changeable dicts."""

    def _refuse(self, *args, **kwargs):
        raise TypeError(
            "a validated configuration is read-only; change a copy (copy.deepcopy(config)) "
            "and validate it again"
        )

    __setitem__ = __delitem__ = __ior__ = _refuse
    clear = pop = popitem = setdefault = update = _refuse

    def __copy__(self):
        return dict(self)

    def __deepcopy__(self, memo):
        return {key: copy.deepcopy(value, memo) for key, value in self.items()}

    def __reduce__(self):
        return dict, (dict(self),)


class CheckedConfig(_ReadOnlyTable):
    """A configuration that `validate` (or `load_config`) has checked.

    It is read-only, tables included, and `build`, `sweep_grid` and `sweep_options` use it
    without checking it again. It compares equal to the plain dict with the same contents.
    """

    def with_table(self, name: str, table: Mapping) -> CheckedConfig:
        """This configuration with a command's own table (`[optimise]`, `[fit]`), which the
        command has checked, added or replaced; the model's tables are not checked again."""
        return CheckedConfig({**self, name: _read_only(table)})


def _read_only(table: Mapping) -> _ReadOnlyTable:
    return _ReadOnlyTable(
        (key, _read_only(value) if isinstance(value, Mapping) else value)
        for key, value in table.items()
    )


def validate(config: Mapping) -> CheckedConfig:
    """Check a full configuration (every table present, as `default_config()` has them).

    **Returns:** the configuration as a read-only `CheckedConfig`, with integers given for
    numbers converted to floats; a `CheckedConfig` is returned as it is.

    **Raises:** `ConfigError` naming the first offending key as `section.key`: an unknown
    table or key (with the closest known name), a value of the wrong type, or a value the
    model rejects (a negative mass, `t1 <= t0`, a joint gait of the wrong length, ...).
    """
    if isinstance(config, CheckedConfig):
        return config
    if not isinstance(config, Mapping):
        raise ConfigError(f"a configuration must be a table, got {_describe(config)}")
    for section in config:
        if section not in SECTIONS:
            raise ConfigError(
                f"[{section}]: unknown table{suggest(section, SECTIONS)} (the tables are "
                f"{', '.join(SECTIONS)})",
                section,
            )
    for section in SECTIONS:
        if section not in config and section not in OPTIONAL_SECTIONS:
            raise ConfigError(f"[{section}] is missing", section)
    checked = {
        section: _check_table(section, config[section])
        for section in SECTIONS
        if section in config and section != "sweep"
    }
    for key in (p.key for p in _SIMULATION if p.default is not None):
        if key not in checked["simulation"]:
            raise ConfigError(f"simulation.{key} is missing", f"simulation.{key}")
    if "n_links" not in checked["robot"]:
        raise ConfigError("robot.n_links is missing", "robot.n_links")
    _build_checked(checked)
    if "sweep" in config:
        checked["sweep"] = _check_sweep(checked, config["sweep"])
    return CheckedConfig(_read_only(checked))


def _build_checked(config: Mapping):
    friction = _make_friction(config["friction"])
    environment = _make_environment(config.get("environment"))
    robot = _make_robot(config["robot"], friction, environment)
    gait = _make_gait(config["gait"], robot.n_links)
    controller = _make_controller(config["controller"])
    _check_simulation(config["simulation"])
    _check_size(robot, controller, config["simulation"])
    return robot, gait, controller


def _check_size(robot, controller, simulation: Mapping) -> None:
    """Refuse, naming the key to change, a case that the solver rules refuse
    (`jaxsnake._solver_rules`: the same decision as the rollout's, read from the same
    table, in the configuration's words), and a rollout that cannot fit in memory."""
    from .._solve_options import resolve_options
    from .._solver_rules import SolverRefusal

    solver = _solver(simulation["solver"])
    try:
        resolve_options(robot, controller, solver=solver)
    except SolverRefusal as refusal:
        raise _config_refusal(robot, controller, solver, refusal) from None
    _check_memory(robot, simulation["n_save"])


def _config_refusal(robot, controller, solver, refusal) -> ConfigError:
    """The `ConfigError` of a `SolverRefusal`: its `part` names the key to change."""
    smoothed = getattr(robot.friction, "smoothing", None) is not None
    if refusal.part == "n_links":
        return ConfigError(f"robot.{refusal}", "robot.n_links")
    if refusal.part == "solver":  # an ODE solver among obstacles
        return ConfigError(
            f"simulation.solver: {type(solver).__name__} cannot resolve the contacts: "
            f'{_OBSTACLES}; use solver = "auto" or "MoreauTimeStepping"',
            "simulation.solver",
        )
    if robot.has_obstacles and smoothed:
        return ConfigError(
            f"friction.smoothing: {_OBSTACLES}; this smoothed law's tangential force is not "
            "monotone, so remove friction.smoothing (the exact law's stick and slip are "
            "resolved with the contacts)",
            "friction.smoothing",
        )
    if robot.has_obstacles and refusal.part == "friction":
        return ConfigError(
            f"friction.model: {_OBSTACLES}; {_model_label(robot.friction)} friction is none of "
            "them",
            "friction.model",
        )
    if solver is not None:  # MoreauTimeStepping named for a case it cannot take
        return ConfigError(
            f"simulation.solver: MoreauTimeStepping needs {_STEPPED_FRICTION}, and a "
            "linearising or a torque controller",
            "simulation.solver",
        )
    if refusal.part == "friction":  # exact friction that no default solver takes
        return ConfigError(
            f"friction.smoothing: exact {_model_label(robot.friction)} friction under "
            f"{_model_label(controller)} is not resolved (its stick and slip are solved "
            "under a linearising or a torque controller); give friction.smoothing (m/s), or "
            "a simulation.solver",
            "friction.smoothing",
        )
    return ConfigError(f"controller.type: {refusal}", "controller.type")


def _check_memory(robot, n_save: int) -> None:
    """Refuse, naming `robot.n_links` and `simulation.n_save`, a rollout whose saved
    states and working memory cannot fit (before the save times are built)."""
    import jax.numpy as jnp

    from .._memory import check_fits_in_memory, robot_rollout_memory

    itemsize = jnp.dtype(jnp.result_type(float)).itemsize
    required = robot_rollout_memory(robot, n_save, itemsize=itemsize)
    # The key to blame: the save times when the saved states (about 3N numbers a save
    # time) outweigh the N x N working matrix, else the number of links.
    saved_dominates = n_save * 3 * robot.n_links >= robot.n_links**2
    try:
        check_fits_in_memory(
            required,
            f"robot.n_links = {robot.n_links} and simulation.n_save = {n_save}",
            "use fewer links or save times",
        )
    except ValueError as error:
        key = "simulation.n_save" if saved_dominates else "robot.n_links"
        raise ConfigError(str(error), key) from None


_STEPPED_FRICTION = (
    "coulomb friction, exact or smoothed, directional_coulomb friction, exact or smoothed "
    "with its larger tangential coefficient at most three times the smaller, or viscous "
    "friction"
)
_OBSTACLES = (
    "obstacles (environment.pegs, environment.walls) are resolved only by MoreauTimeStepping, "
    f"with {_STEPPED_FRICTION}"
)


def _model_label(model) -> str:
    return getattr(type(model), "config_name", type(model).__name__)
