r"""TOML configurations of simulations and sweeps, for the command line.

A configuration is a dict of tables whose keys are the parameter names of the Python API:

```toml
[robot]            # SnakeRobot
n_links = 10
half_length = 0.07 # m
mass = 1.0         # kg; inertia (kg m^2) is optional, m l^2 / 3 by default

[friction]         # model = "viscous" | "coulomb" | "directional_coulomb"
model = "viscous"
ct = 1.0
cn = 10.0

[gait]             # type = "lateral_undulation" | "eel_like" | "joint_gait"
type = "lateral_undulation"
amplitude = 0.5235987755982988
angular_frequency = 3.141592653589793
phase_shift = 0.5235987755982988
offset = 0.0       # heading_gain (and heading) wrap the gait in HeadingControl;
# path = [[0.0, 0.5], [10.0, 0.5]]  # m, waypoints [x, y]: with look_ahead (m) and
# look_ahead = 0.5                  # path_gain, they wrap the gait in PathFollowing
# path_gain = 0.5                   # instead (one or the other, not both)

[controller]       # type = "linearising_pd" | "torque_pd"
type = "linearising_pd"
kp = 20.0
kd = 5.0

[environment]      # optional: jaxsnake.Environment; without it the plane is level and open
slope = 0.0        # rad, the tilt of the plane
downhill = 0.0     # rad, the direction of steepest descent in the plane
pegs = [[0.5, 0.11, 0.03], [0.625, -0.11, 0.03]]  # rows [x, y, radius] (m)
walls = [[0.0, -0.5, 1.5707963267948966]]        # rows [x, y, angle of the normal] (m, rad)
link_half_width = 0.03       # m
contact_stiffness = 100000.0 # N/m
contact_damping_ratio = 1.0
contact_friction = 0.0

[simulation]
t1 = 20.0
t0 = 0.0
n_save = 401       # evenly spaced save times in [t0, t1]
rtol = 1e-6
atol = 1e-8
max_steps = 65536
solver = "auto"    # or a Diffrax solver's name: "Tsit5", "Dopri5", "Kvaerno5", ...

[sweep]            # sweep configurations only
amplitude = [0.3, 0.5, 0.7]                       # a list of values...
phase_shift = { start = 0.2, stop = 0.8, num = 4 } # ...or an evenly spaced range
window = 4.0                                      # s, averages over [t1 - window, t1]
chunk_size = 128                                  # rollouts integrated together
# environment.slope = [0.0, 0.1]  # a parameter by its table (or plainly: slope = [...])
```

Obstacles (pegs, walls) are resolved only by `MoreauTimeStepping`, under `linearising_pd`
with exact Coulomb friction (no `smoothing`) or viscous friction; other combinations are
refused at load, naming the key to change.

`load_config` merges a file over `default_config()` (a table whose `model` or `type`
differs from the default's is merged over that model's own defaults; an `[environment]`
table over the defaults of `Environment`) and validates it;
`validate` raises `ConfigError` naming the offending key as `section.key`; `build` turns a
configuration into the robot, gait, controller and the keyword arguments of
`jaxsnake.simulate`.
"""

from __future__ import annotations

import copy
import difflib
import math
import os
import re
import tomllib
from collections.abc import Mapping
from typing import Any

import tomlkit

from ._files import write_text_atomic
from ._schema import (
    INTEGER,
    NUMBER,
    NUMBERS,
    PEGS,
    POINTS,
    REQUIRED,
    WALLS,
    Parameter,
    config_models,
)
from .control import AbstractController, AbstractLinearisingController
from .environment import Environment
from .friction import AbstractFriction
from .gaits import AbstractGait, HeadingControl, PathFollowing
from .robot import SnakeRobot

__all__ = [
    "CheckedConfig",
    "ConfigError",
    "check_value",
    "read_toml",
    "split_table",
    "suggest",
    "default_config",
    "example_sweep_config",
    "load_config",
    "validate",
    "build",
    "sweep_grid",
    "sweep_options",
    "dump_config",
    "save_config",
]


class ConfigError(ValueError):
    """A configuration that cannot be used; the message names the key as `section.key`.

    `key` holds that name (or the section's name, or None for the file as a whole).
    """

    def __init__(self, message: str, key: str | None = None):
        super().__init__(message)
        self.key = key


# ----------------------------------------------------------------------------------------
# The schema: derived from the models' own declarations (`jaxsnake._schema`)
# ----------------------------------------------------------------------------------------

FLOAT, INT, STR, FLOATS, TABLE = NUMBER, INTEGER, "string", NUMBERS, "table"
_ROW_WIDTHS = {PEGS: 3, WALLS: 3, POINTS: 2}

SECTIONS = ("robot", "friction", "gait", "controller", "environment", "simulation", "sweep")
# The tables a configuration may leave out: without [environment] the robot is on the
# chapter's open, level plane; [sweep] is for sweep configurations only.
OPTIONAL_SECTIONS = ("environment", "sweep")
# The tables whose `model` or `type` key names a class, and the family it is taken from.
_FAMILIES = {
    "friction": ("model", AbstractFriction),
    "gait": ("type", AbstractGait),
    "controller": ("type", AbstractController),
}

_SIMULATION = (
    Parameter("t1", "s", "final time", default=20.0),
    Parameter("t0", "s", "initial time", default=0.0),
    Parameter("n_save", "", "evenly spaced save times in [t0, t1]", default=401, kind=INT),
    Parameter("rtol", "1", "relative tolerance of the adaptive step", default=1e-6),
    Parameter("atol", "1", "absolute tolerance of the adaptive step", default=1e-8),
    Parameter("max_steps", "", "the solver's step budget", default=65536, kind=INT),
    Parameter(
        "solver", "",
        '"auto", "MoreauTimeStepping" or a Diffrax solver: "Tsit5", "Dopri5", "Kvaerno5", ...',
        default="auto", kind=STR,
    ),
    Parameter(
        "dt0", "s",
        "the constant step of MoreauTimeStepping (default 1 ms), the first step of the others",
        default=None,
    ),
)  # fmt: skip
# The keys of the [gait] table that wrap its gait in `PathFollowing` (as `HeadingControl`'s
# wrap it in heading control; the two are exclusive, each setting the reference heading).
_PATH_FOLLOWING = PathFollowing.config_parameters
_STEERING = HeadingControl.config_parameters + _PATH_FOLLOWING

# The [environment] table: the arguments of `jaxsnake.Environment`, whose `g` is left at
# its default (the Coulomb laws' normal load takes their own `friction.g`).
_ENVIRONMENT = Environment.config_parameters
_SWEEP_OPTIONS = (
    Parameter("window", "s", "averaging window at the end of the rollout (default: last half)"),
    Parameter("chunk_size", "", "rollouts integrated together", kind=INT),
)

# Diffrax ODE solvers with an error estimate (the step size is adaptive).
SOLVERS = (
    "Tsit5",
    "Dopri5",
    "Dopri8",
    "Bosh3",
    "Heun",
    "Midpoint",
    "Ralston",
    "Kvaerno3",
    "Kvaerno4",
    "Kvaerno5",
    "ImplicitEuler",
    # jaxsnake's implicit time-stepping for exact Coulomb friction (a constant step).
    "MoreauTimeStepping",
)


def _solver(name: str):
    """The solver a configuration names, or None for "auto"."""
    if name == "auto":
        return None
    if name == "MoreauTimeStepping":
        from ._time_stepping import MoreauTimeStepping

        return MoreauTimeStepping()
    import diffrax

    return getattr(diffrax, name)()


def _models(section: str) -> dict[str, type]:
    """The classes a typed table can name: `{config_name: class}`."""
    return config_models(_FAMILIES[section][1])


def _model_parameters(section: str, cls: type) -> tuple[Parameter, ...]:
    """The parameters of one model's table; a gait's table also takes HeadingControl's and
    PathFollowing's."""
    parameters = tuple(cls.config_parameters)
    if section == "gait":
        parameters += _STEERING
    return parameters


def _parameters_of(section: str, table: Mapping | None = None) -> tuple[Parameter, ...]:
    """The parameters of a table: of a plain table, or of the model a typed table names."""
    if section == "robot":
        return SnakeRobot.config_parameters
    if section == "simulation":
        return _SIMULATION
    if section == "environment":
        return _ENVIRONMENT
    return _model_parameters(section, _models(section)[table[_FAMILIES[section][0]]])


def _defaults(parameters) -> dict[str, Any]:
    return {
        p.key: p.default for p in parameters if p.default is not None and p.default is not REQUIRED
    }


def _model_defaults(section: str, name: str) -> dict[str, Any]:
    """The table of a model with its defaults: what a configuration that names it starts from."""
    cls = _models(section)[name]
    return _defaults(cls.config_parameters)


def _parameter_names(section: str) -> dict[str, str]:
    """Configuration keys that differ from the constructor's argument: `{key: argument}`."""
    if section == "gait":
        return {p.key: p.name for p in _STEERING if p.key != p.name}
    return {}


def _comment(section: str, key: str, table: Mapping) -> str | None:
    """The comment `dump_config` writes beside `section.key`: its unit and meaning."""
    if section in _FAMILIES:
        tag = _FAMILIES[section][0]
        names = [f'"{name}"' for name in _models(section)]
        if key == tag:
            return " or ".join([", ".join(names[:-1]), names[-1]]) if len(names) > 1 else names[0]
        try:
            parameters = _parameters_of(section, table)
        except KeyError:
            return None
    elif section == "sweep":
        parameters = _SWEEP_OPTIONS
    elif section in ("robot", "environment", "simulation"):
        parameters = _parameters_of(section)
    else:
        return None
    for parameter in parameters:
        if parameter.key == key:
            return parameter.comment or None
    return None


def default_config() -> dict:
    """The configuration of `jaxsnake demo`: a 10-link robot on viscous ground in lateral
    undulation (30° amplitude, 0.5 Hz, 30° phase shift) under linearising PD control, 20 s."""
    return {
        "robot": _defaults(SnakeRobot.config_parameters),
        "friction": {"model": "viscous", **_model_defaults("friction", "viscous")},
        "gait": {"type": "lateral_undulation", **_model_defaults("gait", "lateral_undulation")},
        "controller": {"type": "linearising_pd", **_model_defaults("controller", "linearising_pd")},
        "simulation": _defaults(_SIMULATION),
    }


def example_sweep_config() -> dict:
    """A small sweep: amplitude × phase shift of lateral undulation on a 6-link robot."""
    config = default_config()
    config["robot"]["n_links"] = 6
    config["simulation"].update(t1=8.0, n_save=161)
    config["sweep"] = {
        "amplitude": {"start": 0.2, "stop": 0.8, "num": 4},
        "phase_shift": [0.3, 0.6, 0.9],
        "window": 4.0,
    }
    return config


# ----------------------------------------------------------------------------------------
# Loading and merging
# ----------------------------------------------------------------------------------------


def read_toml(path: str | os.PathLike) -> dict:
    """A TOML file's tables, as `tomllib` reads them: the one reader of every configuration,
    the commands' own tables (`[optimise]`, `[fit]`) included.

    **Raises:** `ConfigError` beginning with the file's name for a missing, unreadable or
    malformed file.
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as file:
            return tomllib.load(file)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except OSError as error:
        raise ConfigError(f"{path}: cannot read the configuration: {error.strerror}") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not valid TOML: the file is not UTF-8 text") from None


def split_table(raw: Mapping, section: str, path: str | None = None) -> tuple[dict, dict]:
    """`(the other tables, raw[section])`: a command's own table (`[optimise]`, `[fit]`)
    taken out of a configuration before the rest is merged and validated.

    **Raises:** `ConfigError` if `raw[section]` is present and not a table.
    """
    rest = {k: v for k, v in raw.items() if k != section}
    table = raw.get(section, {})
    if not isinstance(table, Mapping):
        prefix = f"{path}: " if path else ""
        raise ConfigError(f"{prefix}[{section}] must be a table", section)
    return rest, dict(table)


def load_config(path: str | os.PathLike, *, defaults: Mapping | None = None) -> dict:
    """Read a TOML configuration, merge it over `defaults` (`default_config()` unless given)
    and validate it.

    **Returns:** the merged configuration.

    **Raises:** `ConfigError` for an unreadable or malformed file or an invalid configuration,
    the message beginning with the file's name.
    """
    path = os.fspath(path)
    raw = read_toml(path)
    try:
        return validate(merge(default_config() if defaults is None else defaults, raw))
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}", error.key) from None


def merge(defaults: Mapping, overrides: Mapping) -> dict:
    """`overrides` merged table by table over `defaults`.

    A table whose `model` (friction) or `type` (gait, controller) differs from the default's
    is merged over that model's own defaults instead, so that keys of the default model do
    not leak into it. An `[environment]` table that `defaults` lacks is merged over the
    defaults of `jaxsnake.Environment` (a level plane, no obstacles).
    """
    merged = copy.deepcopy(dict(defaults))
    for section, table in overrides.items():
        if section == "environment" and isinstance(table, Mapping) and section not in merged:
            # An [environment] table starts from the defaults of `jaxsnake.Environment`.
            merged[section] = _defaults(_ENVIRONMENT)
        if not isinstance(table, Mapping) or not isinstance(merged.get(section), Mapping):
            merged[section] = copy.deepcopy(table)
            continue
        base = merged[section]
        if section in _FAMILIES:
            tag = _FAMILIES[section][0]
            kind = table.get(tag, base.get(tag))
            if kind != base.get(tag):
                models = _models(section)
                # A kind that is not a string (a list, a table) is left for `validate` to name.
                known = isinstance(kind, str) and kind in models
                defaults = _model_defaults(section, kind) if known else {}
                base = {tag: kind, **defaults}
        merged[section] = {**base, **copy.deepcopy(dict(table))}
        if section == "environment":  # in the order of the schema, as `dump_config` writes it
            order = {p.key: k for k, p in enumerate(_ENVIRONMENT)}
            merged[section] = dict(
                sorted(merged[section].items(), key=lambda item: order.get(item[0], len(order)))
            )
    return merged


# ----------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------


def suggest(word: str, choices) -> str:
    """`"; did you mean 'x'?"` for the closest of `choices` to `word`, or `""`."""
    close = difflib.get_close_matches(str(word), list(choices), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def _describe(value) -> str:
    kind = {
        bool: "a boolean",
        str: "a string",
        list: "a list",
        dict: "a table",
        int: "an integer",
        float: "a number",
    }.get(type(value), type(value).__name__)
    return f"{value!r} ({kind})"


def check_value(name: str, value, kind: str):
    """`value` checked to be of `kind` (`"number"`, finite; `"integer"`; `"string"`;
    `"list of numbers"`; `"table"`; a list of rows of numbers, `PEGS`, `WALLS` or `POINTS`)
    and converted (int → float for numbers), or `ConfigError` naming the key `name`."""
    is_number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind == FLOAT:
        if not is_number:
            raise ConfigError(f"{name} must be a number, got {_describe(value)}", name)
        if not math.isfinite(value):
            raise ConfigError(f"{name} must be finite, got {value!r}", name)
        return float(value)
    if kind == INT:
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(f"{name} must be an integer, got {_describe(value)}", name)
        return value
    if kind == STR:
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {_describe(value)}", name)
        return value
    if kind == FLOATS:
        if not isinstance(value, list) or not value:
            raise ConfigError(
                f"{name} must be a non-empty list of numbers, got {_describe(value)}", name
            )
        return [check_value(f"{name}[{k}]", v, FLOAT) for k, v in enumerate(value)]
    if kind in _ROW_WIDTHS:
        return _check_rows(name, value, kind)
    if kind == TABLE:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{name} must be a table, got {_describe(value)}", name)
        return dict(value)
    raise AssertionError(kind)


def _check_rows(name: str, value, kind: str) -> list[list[float]]:
    """A list of rows of `_ROW_WIDTHS[kind]` finite numbers each (`[[x, y, radius], ...]`),
    converted to floats; an empty list is allowed (no obstacles)."""
    width = _ROW_WIDTHS[kind]
    row = kind.split(" ", 2)[-1].rsplit(" ", 1)[0]  # "[x, y, radius]"
    if not isinstance(value, list):
        raise ConfigError(f"{name} must be a {kind}, got {_describe(value)}", name)
    checked = []
    for k, entry in enumerate(value):
        if not isinstance(entry, list) or len(entry) != width:
            raise ConfigError(
                f"{name}[{k}] must be a row {row} of {width} numbers, got {_describe(entry)}",
                f"{name}[{k}]",
            )
        checked.append([check_value(f"{name}[{k}][{j}]", v, FLOAT) for j, v in enumerate(entry)])
    return checked


def _keys_of(section: str, table: Mapping) -> dict[str, str]:
    """The allowed keys of a table (for typed tables, of its model), checking the model."""
    if section not in _FAMILIES:
        return {p.key: p.kind for p in _parameters_of(section)}
    tag = _FAMILIES[section][0]
    models = _models(section)
    name = f"{section}.{tag}"
    if tag not in table:
        raise ConfigError(f"{name} is missing; one of {', '.join(map(repr, models))}", name)
    kind = table[tag]
    if not isinstance(kind, str):
        raise ConfigError(f"{name} must be a string, got {_describe(kind)}", name)
    if kind not in models:
        raise ConfigError(
            f"{name} must be one of {', '.join(map(repr, models))}, got {kind!r}"
            + suggest(kind, models),
            name,
        )
    return {tag: STR, **{p.key: p.kind for p in _model_parameters(section, models[kind])}}


def _check_table(section: str, table) -> dict:
    if not isinstance(table, Mapping):
        raise ConfigError(f"[{section}] must be a table, got {_describe(table)}", section)
    keys = _keys_of(section, table)
    checked = {}
    for key, value in table.items():
        name = f"{section}.{key}"
        if key not in keys:
            where = section
            if section in _FAMILIES:
                tag = _FAMILIES[section][0]
                where = f"{section} {tag} {table[tag]!r}"
                others = [
                    name
                    for name, cls in _models(section).items()
                    if key in (p.key for p in _model_parameters(section, cls))
                ]
                if others:
                    raise ConfigError(
                        f"{name} is not a parameter of {where} (it belongs to "
                        f"{' or '.join(map(repr, others))}); its keys are {', '.join(keys)}",
                        name,
                    )
            raise ConfigError(
                f"{name}: unknown key{suggest(key, keys)} (the keys of [{where}] are "
                f"{', '.join(keys)})",
                name,
            )
        checked[key] = check_value(name, value, keys[key])
    if section in _FAMILIES:
        tag = _FAMILIES[section][0]
        parameters = _model_parameters(section, _models(section)[checked[tag]])
        for key in (p.key for p in parameters if p.default is REQUIRED):
            if key not in checked:
                name = f"{section}.{key}"
                raise ConfigError(f"{name} is required by {section} {tag} {checked[tag]!r}", name)
    return checked


class _Constructing:
    """Re-raise a model constructor's ValueError/TypeError as ConfigError naming the key."""

    def __init__(self, section: str, table: Mapping):
        self.section = section
        names = _parameter_names(section)
        self.keys = {names.get(k, k): k for k in table}

    def __enter__(self):
        return self

    def __exit__(self, kind, error, traceback):
        if kind is None or not issubclass(kind, (ValueError, TypeError)):
            return False
        if isinstance(error, ConfigError):
            return False
        message = str(error)
        match = re.match(r"(\w+)", message)
        parameter = match.group(1) if match else None
        if parameter in self.keys:
            name = f"{self.section}.{self.keys[parameter]}"
            message = name + message[len(parameter) :]
        else:
            name = self.section
            message = f"[{self.section}]: {message}"
        raise ConfigError(message, name) from None


def _with_parameters(table: Mapping, tag: str | None) -> dict:
    return {k: v for k, v in table.items() if k != tag}


def _make_friction(table: Mapping):
    cls = _models("friction")[table["model"]]
    with _Constructing("friction", table):
        return cls(**_with_parameters(table, "model"))


def _make_robot(table: Mapping, friction, environment=None):
    with _Constructing("robot", table):
        return SnakeRobot(friction=friction, environment=environment, **table)


def _make_environment(table: Mapping | None) -> Environment | None:
    """The `jaxsnake.Environment` of an `[environment]` table, or None without one."""
    if table is None:
        return None
    # An empty list of pegs or walls is none of them.
    arguments = {k: (None if k in ("pegs", "walls") and not v else v) for k, v in table.items()}
    with _Constructing("environment", table):
        return Environment(**arguments)


def _make_gait(table: Mapping, n_links: int):
    parameters = _with_parameters(table, "type")
    heading_keys = {p.key: p.name for p in HeadingControl.config_parameters}
    heading = {heading_keys[k]: parameters.pop(k) for k in heading_keys if k in parameters}
    path_keys = {p.key: p.name for p in _PATH_FOLLOWING}
    path = {path_keys[k]: parameters.pop(k) for k in path_keys if k in parameters}
    if heading and path:
        key = next(k for k in heading_keys if k in table)
        raise ConfigError(
            f"gait.{key}: heading control and path following (gait.path) are exclusive, each "
            "setting the reference heading; remove gait.heading_gain and gait.heading to "
            "follow the path, or gait.path, gait.look_ahead and gait.path_gain to hold a heading",
            f"gait.{key}",
        )
    if heading and "gain" not in heading:
        raise ConfigError(
            "gait.heading needs gait.heading_gain, the gain of the heading controller",
            "gait.heading",
        )
    if path:
        if "waypoints" not in path:
            key = next(k for k in path_keys if k in table)
            raise ConfigError(
                f"gait.{key} needs gait.path, the waypoints [x, y] (m) of the path to follow",
                f"gait.{key}",
            )
        for p in _PATH_FOLLOWING:
            if p.name not in path:
                unit = "" if p.unit in ("", "1") else f" ({p.unit})"
                raise ConfigError(
                    f"gait.{p.key} is required by gait.path: the {p.description}{unit}",
                    f"gait.{p.key}",
                )
    cls = _models("gait")[table["type"]]
    for parameter in cls.config_parameters:
        value = parameters.get(parameter.key)
        if parameter.kind == NUMBERS and value is not None and len(value) != n_links - 1:
            name = f"gait.{parameter.key}"
            raise ConfigError(
                f"{name} must have n_links - 1 = {n_links - 1} entries (one per joint), "
                f"got {len(value)}",
                name,
            )
    with _Constructing("gait", table):
        gait = cls(**parameters)
        if heading:
            gait = HeadingControl(gait, gain=heading["gain"], heading=heading.get("heading", 0.0))
        if path:
            gait = PathFollowing(gait, **path)
    return gait


def _make_controller(table: Mapping):
    cls = _models("controller")[table["type"]]
    with _Constructing("controller", table):
        return cls(**_with_parameters(table, "type"))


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
    """Refuse, naming `robot.n_links`, a robot too large for the solver or the controller
    (a dense N x N solve), as the rollout would before allocating it."""
    from ._engine import resolve_options
    from ._time_stepping import MoreauTimeStepping, supports_time_stepping

    solver = _solver(simulation["solver"])
    if robot.has_obstacles:
        _check_obstacles(robot, controller, solver)
    exact = robot.friction.sliding_force_bounds(robot.mass) is not None
    if exact and not supports_time_stepping(robot, controller) and solver is None:
        raise ConfigError(
            f"friction.smoothing: exact {_model_label(robot.friction)} friction under "
            f"{_model_label(controller)} is not resolved yet (its stick and slip are solved "
            "under a linearising controller such as linearising_pd); give friction.smoothing "
            "(m/s), or a simulation.solver",
            "friction.smoothing",
        )
    if isinstance(solver, MoreauTimeStepping) and not supports_time_stepping(robot, controller):
        raise ConfigError(
            "simulation.solver: MoreauTimeStepping needs exact coulomb or directional_coulomb "
            "friction (no smoothing) or viscous friction, and a linearising controller such as "
            "linearising_pd",
            "simulation.solver",
        )
    try:
        resolve_options(robot, controller, solver=solver)
    except ValueError as error:
        raise ConfigError(f"robot.{error}", "robot.n_links") from None
    _check_memory(robot, simulation["n_save"])


def _check_memory(robot, n_save: int) -> None:
    """Refuse, naming `robot.n_links` and `simulation.n_save`, a rollout whose saved
    states and working memory cannot fit (before the save times are built)."""
    import jax.numpy as jnp

    from ._memory import check_fits_in_memory, robot_rollout_memory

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


_OBSTACLES = (
    "obstacles (environment.pegs, environment.walls) are resolved only by MoreauTimeStepping, "
    "under a linearising controller such as linearising_pd with exact coulomb or "
    "directional_coulomb friction (no smoothing) or viscous friction"
)


def _check_obstacles(robot, controller, solver) -> None:
    """Refuse, naming the key to change, obstacles with a controller, a friction law or a
    solver that `MoreauTimeStepping` cannot take (`jaxsnake.default_solver` and
    `resolve_options` raise ValueError for them)."""
    from ._time_stepping import MoreauTimeStepping, supports_time_stepping

    if not isinstance(controller, AbstractLinearisingController):
        raise ConfigError(
            f"controller.type: {_OBSTACLES}; {_model_label(controller)} sets the torques "
            'directly: use type = "linearising_pd", or remove the obstacles',
            "controller.type",
        )
    if not supports_time_stepping(robot, controller):
        if getattr(robot.friction, "smoothing", None) is not None:
            raise ConfigError(
                f"friction.smoothing: {_OBSTACLES}; remove friction.smoothing (the exact "
                "law's stick and slip are resolved with the contacts)",
                "friction.smoothing",
            )
        raise ConfigError(
            f"friction.model: {_OBSTACLES}; {_model_label(robot.friction)} friction is none of "
            "them",
            "friction.model",
        )
    if solver is not None and not isinstance(solver, MoreauTimeStepping):
        raise ConfigError(
            f"simulation.solver: {type(solver).__name__} cannot resolve the contacts: "
            f'{_OBSTACLES}; use solver = "auto" or "MoreauTimeStepping"',
            "simulation.solver",
        )


def _model_label(model) -> str:
    return getattr(type(model), "config_name", type(model).__name__)


# ----------------------------------------------------------------------------------------
# Building
# ----------------------------------------------------------------------------------------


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
    from ._parameters import parameter_leaves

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


# ----------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------


def _plain(value, name: str):
    """`value` as the Python types tomlkit writes (NumPy scalars and arrays converted), or
    TypeError naming `name`."""
    import numpy as np

    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic) or (isinstance(value, np.ndarray) and value.ndim == 0):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{name}[{k}]") for k, v in enumerate(value)]
    if isinstance(value, Mapping):
        return {str(k): _plain(v, f"{name}.{k}") for k, v in value.items() if v is not None}
    raise TypeError(f"{name}: cannot write {type(value).__name__} {value!r} as TOML")


def _toml_item(value):
    if isinstance(value, Mapping):
        table = tomlkit.inline_table()
        table.update({k: _toml_item(v) for k, v in value.items()})
        return table
    if isinstance(value, list):
        array = tomlkit.array()
        array.extend(_toml_item(v) for v in value)
        if value and all(isinstance(v, list) for v in value):
            array.multiline(True)  # rows (pegs, walls, a path): one a line
        return array
    return tomlkit.item(value)


def dump_config(config: Mapping, *, comments: bool = True) -> str:
    """A configuration as TOML text; `tomllib.loads` of it gives the configuration back.

    Tables are written in the order robot, friction, gait, controller, simulation, sweep,
    then any others; None values (unset options) are left out. With `comments`, each known
    key carries its unit and meaning, as the models declare them, as a trailing comment.
    """
    document = tomlkit.document()
    tables = {k: v for k, v in config.items() if isinstance(v, Mapping)}
    for key, value in config.items():
        if key not in tables and value is not None:
            document.add(str(key), _toml_item(_plain(value, str(key))))
    order = [s for s in SECTIONS if s in tables] + [s for s in tables if s not in SECTIONS]
    for section in order:
        table = tomlkit.table()
        for key, value in tables[section].items():
            if value is None:
                continue
            item = _toml_item(_plain(value, f"{section}.{key}"))
            note = _comment(section, key, tables[section]) if comments else None
            if note:
                item.comment(note)
            table.add(str(key), item)
        document.add(str(section), table)
    return tomlkit.dumps(document)


def save_config(config: Mapping, path: str | os.PathLike) -> None:
    """Write a configuration to `path` as TOML, atomically."""
    write_text_atomic(path, dump_config(config))
