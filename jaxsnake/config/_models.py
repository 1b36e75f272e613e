"""The models a checked table describes, with a constructor's errors named by key."""

from __future__ import annotations

import re
from collections.abc import Mapping

from ..environment import Environment
from ..guidance import HeadingControl, PathFollowing
from ..robot import SnakeRobot
from ._tables import _PATH_FOLLOWING, NUMBERS, ConfigError, _models, _parameter_names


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
