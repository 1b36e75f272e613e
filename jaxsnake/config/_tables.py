"""The schema of a configuration's tables, derived from the models' own declarations
(`jaxsnake._schema`), and the default configurations; `ConfigError`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .._schema import (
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
from ..control import AbstractController
from ..environment import Environment
from ..friction import AbstractFriction
from ..gaits import AbstractGait
from ..guidance import HeadingControl, PathFollowing
from ..robot import SnakeRobot


class ConfigError(ValueError):
    """A configuration that cannot be used; the message names the key as `section.key`.

    `key` holds that name (or the section's name, or None for the file as a whole).
    """

    def __init__(self, message: str, key: str | None = None):
        super().__init__(message)
        self.key = key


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
        from .._solvers.moreau_time_stepping import MoreauTimeStepping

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
