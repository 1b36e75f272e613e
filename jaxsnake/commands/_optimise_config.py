"""The configuration of `jaxsnake optimise`: its `[optimise]` table (the keys and the
checks), the benchmark problems' configurations, and the problem a configuration poses.
The command itself, and the keys' documentation, are in `jaxsnake.commands.optimise`.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping

from ..config import check_value, read_toml, split_table, suggest

SECTION = "optimise"
OBJECTIVES = ("average_speed", "average_forward_velocity", "distance_per_energy")
_KEYS = {
    "problem": "string",
    "objective": "string",
    "t_start": "number",
    "t_end": "number",
    "max_power": "number",
    "power": "string",
    "max_torque": "number",
    "max_joint_angle": "number",
    "method": "string",
    "steps": "integer",
    "starts": "integer",
    "seed": "integer",
    "learning_rate": "number",
    "penalty": "number",
    "bounds": "table",
}
_STEPS = {"G3": 200, "G19": 300, "G3C": 200, "G19C": 300, "G3R": 200}
FIXED = "fixed"
METHODS = ("adam", "slsqp")  # `optimise_gait(method=...)`
POWERS = ("absolute", "net")  # `MeanPowerLimit(absolute=True)`, `(absolute=False)`


def gait_table(gait) -> dict:
    """The `[gait]` table of a configuration describing `gait`."""
    import numpy as np

    from ..gaits import EelLike, JointGait, LateralUndulation
    from ..guidance import HeadingControl, PathFollowing

    heading = {}
    if isinstance(gait, HeadingControl):
        heading = {"heading_gain": float(gait.gain), "heading": float(gait.heading)}
        if gait.max_offset is not None:
            raise ValueError("a HeadingControl gait with max_offset has no configuration table")
        gait = gait.gait
    elif isinstance(gait, PathFollowing):
        heading = {
            "path": np.asarray(gait.waypoints, dtype=float).tolist(),
            "look_ahead": float(gait.look_ahead),
            "path_gain": float(gait.gain),
        }
        if gait.max_offset is not None:
            raise ValueError("a PathFollowing gait with max_offset has no configuration table")
        gait = gait.gait
    if isinstance(gait, LateralUndulation):
        kind = "eel_like" if isinstance(gait, EelLike) else "lateral_undulation"
        names = ("amplitude", "angular_frequency", "phase_shift", "offset")
        table = {"type": kind, **{n: float(getattr(gait, n)) for n in names}}
    elif isinstance(gait, JointGait):
        table = {
            "type": "joint_gait",
            "amplitudes": [float(v) for v in np.asarray(gait.amplitudes)],
            "phases": [float(v) for v in np.asarray(gait.phases)],
            "angular_frequency": float(gait.angular_frequency),
            "offsets": [float(v) for v in np.asarray(gait.offsets)],
        }
    else:
        raise ValueError(f"a {type(gait).__name__} gait has no configuration table")
    return {**table, **heading}


def _declared(model) -> dict:
    """A friction law's or controller's declared configuration parameters that are set."""
    return {
        p.key: float(getattr(model, p.name))
        for p in type(model).config_parameters
        if getattr(model, p.name) is not None
    }


def problem_config(name: str = "G3") -> dict:
    """The full configuration (with `[optimise]`) of a benchmark problem, built from
    `jaxsnake.benchmark_problem(name)`."""
    from .. import benchmark_problem
    from ..config import default_config

    robot, gait, controller, objective, constraints, bounds = benchmark_problem(name)
    (power,) = constraints
    config = default_config()
    config["robot"] = {
        "n_links": robot.n_links,
        "half_length": float(robot.half_length),
        "mass": float(robot.mass),
    }
    config["friction"] = {"model": type(robot.friction).config_name, **_declared(robot.friction)}
    config["gait"] = gait_table(gait)
    config["controller"] = {"type": type(controller).config_name, **_declared(controller)}
    config["simulation"].update(t0=0.0, t1=objective.t_end)
    config[SECTION] = {
        "problem": name,
        "objective": "average_speed",
        "t_start": objective.t_start,
        "t_end": objective.t_end,
        "max_power": float(power.max_power),
        "power": POWERS[0] if power.absolute else POWERS[1],
        "method": METHODS[0],  # Adam for every problem
        "steps": _STEPS[name],
        "starts": 1,
        "seed": 0,
        "learning_rate": 0.1,
        "penalty": 10.0,
        "bounds": {
            k: FIXED if v is None else [float(v[0]), float(v[1])] for k, v in bounds.items()
        },
    }
    return config


def load_optimise_config(path: str | None, *, problem: str | None = None) -> dict:
    """The full, checked configuration of `jaxsnake optimise`: the file (if any) merged
    over the configuration of its problem.

    **Raises:** `ConfigError` naming the key.
    """
    from ..config import ConfigError, merge, validate

    raw = {} if path is None else read_toml(path)
    rest, table = split_table(raw, SECTION, path)
    prefix = f"{path}: " if path else ""
    try:
        name = problem or check_value("optimise.problem", table.get("problem", "G3"), "string")
        if name not in _STEPS:
            raise ConfigError(
                f"optimise.problem must be one of {', '.join(map(repr, _STEPS))}, got {name!r}",
                "optimise.problem",
            )
        defaults = problem_config(name)
        config = validate(merge({k: v for k, v in defaults.items() if k != SECTION}, rest))
        options = copy.deepcopy(defaults[SECTION])
        if config["gait"]["type"] != defaults["gait"]["type"]:
            options["bounds"] = {}
        options["bounds"] = _steered_bounds(config, options["bounds"])
        for key, value in table.items():
            if key not in _KEYS:
                raise ConfigError(
                    f"optimise.{key}: unknown key{suggest(key, _KEYS)} (the keys are "
                    f"{', '.join(_KEYS)})",
                    f"optimise.{key}",
                )
            value = check_value(f"optimise.{key}", value, _KEYS[key])
            if key == "bounds":
                options["bounds"] = {**options["bounds"], **value}
            else:
                options[key] = value
        options["problem"] = name
        config = config.with_table(SECTION, options)
        check_options(config)
    except ConfigError as error:
        raise ConfigError(f"{prefix}{error}", error.key) from None
    return config


def _steered_bounds(config: Mapping, bounds: dict) -> dict:
    """The problem's bounds for the gait of `config`: for a gait that heading control or
    path following steers (`heading_gain`, `path` in `[gait]`), keyed by the steered
    gait's leaves (`gait.amplitude`), with the steering's own leaves (its gain, heading,
    path and look-ahead) fixed unless `[optimise.bounds]` frees them."""
    from .._optimise import gait_leaf_names
    from ..config import build
    from ..guidance import HeadingControl, PathFollowing

    _, gait, _, _ = build(config)
    if not isinstance(gait, (HeadingControl, PathFollowing)):
        return bounds
    steering = {name: FIXED for name in gait_leaf_names(gait) if not name.startswith("gait.")}
    return {**steering, **{f"gait.{k}": v for k, v in bounds.items()}}


def check_options(config: Mapping) -> None:
    """Check `[optimise]` against the rest of the configuration; `ConfigError` naming the key."""
    import numpy as np

    from .._optimise import gait_leaf_names
    from ..config import ConfigError, build

    options, sim = config[SECTION], config["simulation"]
    if options.get("power", POWERS[0]) not in POWERS:
        raise ConfigError(
            f"optimise.power must be one of {', '.join(map(repr, POWERS))}, got "
            f"{options['power']!r}{suggest(options['power'], POWERS)}",
            "optimise.power",
        )
    if options.get("method", METHODS[0]) not in METHODS:
        raise ConfigError(
            f"optimise.method must be one of {', '.join(map(repr, METHODS))}, got "
            f"{options['method']!r}{suggest(options['method'], METHODS)}",
            "optimise.method",
        )
    if options.get("method") == "slsqp" and options["starts"] != 1:
        raise ConfigError(
            f"optimise.starts must be 1 with optimise.method = 'slsqp', got {options['starts']!r}",
            "optimise.starts",
        )
    if options["objective"] not in OBJECTIVES:
        raise ConfigError(
            f"optimise.objective must be one of {', '.join(OBJECTIVES)}, got "
            f"{options['objective']!r}{suggest(options['objective'], OBJECTIVES)}",
            "optimise.objective",
        )
    if sim["t0"] != 0.0:
        raise ConfigError(
            f"simulation.t0 must be 0 for optimise (rollouts start at rest at t = 0), got {sim['t0']!r}",
            "simulation.t0",
        )
    if not 0 <= options["t_start"] < options["t_end"]:
        raise ConfigError(
            f"optimise.t_start must be in [0, optimise.t_end = {options['t_end']!r}), got "
            f"{options['t_start']!r}",
            "optimise.t_start",
        )
    if options["t_end"] > sim["t1"]:
        raise ConfigError(
            f"optimise.t_end must be at most simulation.t1 = {sim['t1']!r}, got {options['t_end']!r}",
            "optimise.t_end",
        )
    for key in ("max_power", "max_torque", "max_joint_angle", "learning_rate", "penalty"):
        if key in options and not options[key] > 0:
            raise ConfigError(
                f"optimise.{key} must be positive, got {options[key]!r}", f"optimise.{key}"
            )
    for key in ("steps", "starts"):
        if options[key] < 1:
            raise ConfigError(
                f"optimise.{key} must be a positive integer, got {options[key]!r}",
                f"optimise.{key}",
            )
    _, gait, _, _ = build(config)
    names = gait_leaf_names(gait)
    for key, bound in options["bounds"].items():
        name = f"optimise.bounds.{key}"
        if key not in names:
            raise ConfigError(
                f"{name}: not a parameter of the {config['gait']['type']} gait{suggest(key, names)} "
                f"(its parameters: {', '.join(names)})",
                name,
            )
        if bound == FIXED:
            continue
        ok = (
            isinstance(bound, list)
            and len(bound) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in bound)
            and all(math.isfinite(v) for v in bound)
        )
        if not ok:
            raise ConfigError(
                f"{name} must be [lo, hi] (two finite numbers) or {FIXED!r}, got {bound!r}", name
            )
        if bound[0] > bound[1]:
            raise ConfigError(f"{name} must have lo <= hi, got {bound!r}", name)
        value = np.asarray(getattr_path(gait, key))
        if np.any(value < bound[0]) or np.any(value > bound[1]):
            raise ConfigError(
                f"{name}: the gait's {key} = {value.tolist()} lies outside {bound!r}", name
            )
    free = sum(options["bounds"].get(n) != FIXED for n in names)
    if free == 0:
        raise ConfigError(
            "optimise.bounds fixes every gait parameter: nothing to optimise", "optimise.bounds"
        )


def getattr_path(obj, dotted: str):
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def make_problem(config: Mapping):
    """`(robot, gait, controller, objective, constraints, bounds, kwargs)` of a checked
    configuration, `kwargs` holding the solver settings for `optimise_gait`."""
    from .. import (
        AverageForwardVelocity,
        AverageSpeed,
        DistancePerEnergy,
        JointAngleLimit,
        MeanPowerLimit,
        TorqueLimit,
    )
    from ..config import build

    options = config[SECTION]
    robot, gait, controller, sim_kwargs = build(config)
    window = (options["t_start"], options["t_end"])
    objective = {
        "average_speed": AverageSpeed,
        "average_forward_velocity": AverageForwardVelocity,
        "distance_per_energy": DistancePerEnergy,
    }[options["objective"]](*window)
    constraints = []
    if "max_power" in options:
        absolute = options.get("power", POWERS[0]) == POWERS[0]
        constraints.append(MeanPowerLimit(options["max_power"], *window, absolute=absolute))
    if "max_torque" in options:
        constraints.append(TorqueLimit(options["max_torque"], *window, num=201))
    if "max_joint_angle" in options:
        constraints.append(JointAngleLimit(options["max_joint_angle"], *window, num=201))
    bounds = {
        k: None if v == FIXED else (float(v[0]), float(v[1])) for k, v in options["bounds"].items()
    }
    kwargs = {k: sim_kwargs[k] for k in ("rtol", "atol", "max_steps", "solver", "dt0")}
    return robot, gait, controller, objective, tuple(constraints), bounds, kwargs
