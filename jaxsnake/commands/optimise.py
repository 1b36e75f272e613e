"""Optimise a gait by gradient ascent through the rollout (`jaxsnake.optimise_gait`).

`jaxsnake optimise --config opt.toml --out DIR` maximises the objective of the
configuration's `[optimise]` table over the gait's parameters, under its power (and
torque, joint-angle) limits and bounds, and writes to DIR: `history.png` (objective,
constraint and gradient norm against the step), `history.csv` and `history.json` (every
step of every start), `best_gait.toml` (the full configuration with the optimised gait,
which `jaxsnake simulate --config` runs as it is) and `config.toml` (the configuration
used). It prints the best speed and its mean power.

Without `--config` it solves the benchmark problem G3 (`jaxsnake.benchmark_problem`);
`--print-config` prints that configuration to start from. A configuration is merged over
the problem named by `optimise.problem` ("G3", the default, "G19", or "G3C" and "G19C" on
exact Coulomb ground): a file holding only
`[optimise]` with `steps = 50` solves G3 in 50 steps. The `[optimise]` keys:

```toml
[optimise]
problem = "G3"                 # the defaults: "G3", "G19", "G3C" or "G19C"
objective = "average_speed"    # or "average_forward_velocity", "distance_per_energy"
t_start = 10.0                 # s, the window the objective and the limits average over
t_end = 20.0                   # s, at most simulation.t1
max_power = 1.0                # W, mean actuator power over the window
power = "absolute"             # or "net" (G3C, G19C): sum of |u_i dphi_i/dt|, or of u_i dphi_i/dt
# max_torque = 2.0             # N m, peak joint torque (optional)
# max_joint_angle = 1.0        # rad, peak joint angle (optional)
method = "adam"                # or "slsqp": sequential quadratic programming, one start
steps = 200                    # gradient evaluations per start
starts = 1                     # > 1: starts drawn uniformly inside the bounds
seed = 0                       # of those draws
learning_rate = 0.1            # Adam's, in the unconstrained parameters
penalty = 10.0                 # the augmented Lagrangian's initial weight

[optimise.bounds]              # gait parameter -> [lo, hi], or "fixed"; others are free
amplitude = [0.0, 1.2]
angular_frequency = [0.5, 4.0]
phase_shift = [0.1, 1.5]
offset = "fixed"
```

For a gait that `heading_gain` or `path` in `[gait]` steers, the bounds name the steered
gait's parameters `gait.amplitude`, ..., and the steering's own (`gain`, `heading`,
`waypoints`, `look_ahead`) are fixed unless `[optimise.bounds]` gives them bounds.

A bad configuration is reported as one message naming the key (exit code 2). A run that
finds no feasible gait writes its results, says so in one line, and exits with code 1; a
run whose every rollout fails writes nothing and says why (exit code 1).
"""

from __future__ import annotations

import argparse
import copy
import csv
import io
import json
import math
import os
import sys
import time
from collections.abc import Mapping

from ..config import check_value, read_toml, split_table, suggest
from ._common import (
    CommandLineError,
    RunError,
    add_dpi_argument,
    enable_float64,
    failure_reason,
    output_directory,
    positive_int,
)

HELP = "optimise a gait through the differentiable rollout; write its history and best gait"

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
_STEPS = {"G3": 200, "G19": 300, "G3C": 200, "G19C": 300}
_METHOD = {"G3": "adam", "G19": "adam", "G3C": "adam", "G19C": "adam"}
FIXED = "fixed"
METHODS = ("adam", "slsqp")  # `optimise_gait(method=...)`
POWERS = ("absolute", "net")  # `MeanPowerLimit(absolute=True)`, `(absolute=False)`


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", metavar="FILE", help="the TOML configuration (default: problem G3)"
    )
    parser.add_argument("--out", metavar="DIR", help="the folder to write the results to")
    parser.add_argument(
        "--problem",
        choices=tuple(_STEPS),
        help="the benchmark problem to solve, or to merge the configuration over",
    )
    parser.add_argument(
        "--steps", type=positive_int, metavar="N", help="gradient steps (overrides the file)"
    )
    parser.add_argument(
        "--starts", type=positive_int, metavar="K", help="starts (overrides the file)"
    )
    parser.add_argument("--seed", type=int, metavar="S", help="seed of the starts' draws")
    parser.add_argument(
        "--print-config",
        action="store_true",
        help="print the configuration of the problem (G3 unless --problem) and exit",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_dpi_argument(parser, "history.png")


# ----------------------------------------------------------------------------------------
# Configurations
# ----------------------------------------------------------------------------------------


def gait_table(gait) -> dict:
    """The `[gait]` table of a configuration describing `gait`."""
    import numpy as np

    from ..gaits import EelLike, HeadingControl, JointGait, LateralUndulation, PathFollowing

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
    friction = robot.friction
    config["friction"] = {
        "model": type(friction).config_name,
        **{
            p.key: float(getattr(friction, p.name))
            for p in type(friction).config_parameters
            if getattr(friction, p.name) is not None
        },
    }
    config["gait"] = gait_table(gait)
    config["controller"] = {
        "type": "linearising_pd",
        "kp": float(controller.kp),
        "kd": float(controller.kd),
    }
    config["simulation"].update(t0=0.0, t1=objective.t_end)
    config[SECTION] = {
        "problem": name,
        "objective": "average_speed",
        "t_start": objective.t_start,
        "t_end": objective.t_end,
        "max_power": float(power.max_power),
        "power": POWERS[0] if power.absolute else POWERS[1],
        "method": _METHOD[name],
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
    from ..gaits import HeadingControl, PathFollowing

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


_CONSTRAINT_NAMES = {
    "MeanPowerLimit": ("mean_power", "W"),
    "TorqueLimit": ("peak_torque", "N m"),
    "JointAngleLimit": ("peak_joint_angle", "rad"),
}


def _constraint_name(constraint, index: int) -> tuple[str, str]:
    """(label, unit) of a constraint in the history and the printed summary."""
    if type(constraint).__name__ == "MeanPowerLimit" and not constraint.absolute:
        return "mean_net_power", "W"
    return _CONSTRAINT_NAMES.get(type(constraint).__name__, (f"constraint_{index}", ""))
_OBJECTIVE_UNITS = {
    "average_speed": "m/s",
    "average_forward_velocity": "m/s",
    "distance_per_energy": "m/J",
}


# ----------------------------------------------------------------------------------------
# Running and writing
# ----------------------------------------------------------------------------------------


def run(args) -> int:
    from ..config import dump_config

    if args.print_config:
        sys.stdout.write(dump_config(problem_config(args.problem or "G3")))
        return 0
    if not args.out:
        raise CommandLineError("--out DIR is required")
    enable_float64()
    config = load_optimise_config(args.config, problem=args.problem)
    overrides = {
        k: getattr(args, k) for k in ("steps", "starts", "seed") if getattr(args, k) is not None
    }
    if overrides:
        config = config.with_table(SECTION, {**config[SECTION], **overrides})
    return optimise_and_write(config, args.out, progress=not args.quiet, dpi=args.dpi)


def optimise_and_write(
    config: dict, out: str, *, progress: bool = True, dpi: float = 150.0, stream=None
) -> int:
    """Optimise a checked configuration, print the outcome and write the results.

    **Raises:** `RunError` with the reason, in one line, when every rollout fails (nothing
    is written), or when no iterate is feasible (after the results are written).
    """
    import jax

    from .. import optimise_gait, plot

    stream = sys.stdout if stream is None else stream
    say = lambda text="": print(text, file=stream, flush=True)
    options = config[SECTION]
    robot, gait, controller, objective, constraints, bounds, kwargs = make_problem(config)
    free = [k for k, v in options["bounds"].items() if v != FIXED]
    say(
        f"optimising {options['objective']} over [{options['t_start']:g}, {options['t_end']:g}] s "
        f"of a {config['gait']['type']} gait on {robot.n_links} links by "
        f"{options.get('method', METHODS[0])}: {options['steps']} steps, "
        f"{options['starts']} start(s); bounded: {', '.join(free) or 'none'}"
    )
    # The output folder is claimed first: one that cannot be written fails before the run.
    with output_directory(out) as folder:
        started = time.perf_counter()
        try:
            result = optimise_gait(
                robot,
                gait,
                controller,
                objective,
                constraints=constraints,
                bounds=bounds,
                steps=options["steps"],
                starts=options["starts"],
                key=jax.random.PRNGKey(options["seed"]),
                learning_rate=options["learning_rate"],
                penalty=options["penalty"],
                progress=progress,
                method=options.get("method", METHODS[0]),
                **kwargs,
            )
        except RuntimeError as error:  # every rollout failed
            raise RunError(f"the optimisation failed: {failure_reason(error)}") from error
        elapsed = time.perf_counter() - started
        unit = _OBJECTIVE_UNITS[options["objective"]]
        say(f"  done in {elapsed:.1f} s (compilation included)")
        status = "best feasible" if result.feasible else "no feasible gait found; least violating"
        say(
            f"{status}: {options['objective']} {result.objective:.6g} {unit} "
            f"(start {result.best_start}, step {result.best_step})"
        )
        for j, (c, g) in enumerate(zip(constraints, result.constraints, strict=True)):
            label, c_unit = _constraint_name(c, j)
            limit = float(c.limit)
            say(f"  {label} {g + limit:.6g} {c_unit} (limit {limit:.6g} {c_unit})")

        best_config = {k: copy.deepcopy(v) for k, v in config.items() if k != SECTION}
        best_config["gait"] = gait_table(result.gait)
        where = lambda name: os.path.join(folder, name)
        write_history_csv(result, constraints, where("history.csv"))
        write_history_json(result, constraints, config, where("history.json"))
        figure = plot.plot_history(result, options["objective"], _constraint_labels(constraints))
        plot.save_figure(figure, where("history.png"), dpi=dpi)
        from ..config import save_config

        save_config(best_config, where("best_gait.toml"))
        save_config(config, where("config.toml"))
    say(
        f"wrote {os.path.join(out, '')}: history.png, history.csv, history.json, "
        "best_gait.toml, config.toml"
    )
    if not result.feasible:
        raise RunError(
            f"no iterate met every constraint (the least violating one is written to {out}); "
            "try more steps, more starts or a larger penalty"
        )
    return 0


def _gait_columns(gaits) -> list[tuple[str, object]]:
    """(column name, array with leading (S, K)) for every gait leaf, vectors split per joint
    (`offsets_1`) and arrays per entry (a path's `waypoints_2_1`, the x of its second point)."""
    import jax
    import numpy as np

    from .._optimise import gait_leaf_names

    leaves = [np.asarray(a) for a in jax.tree_util.tree_leaves(gaits)]
    columns = []
    for name, leaf in zip(gait_leaf_names(gaits), leaves, strict=True):
        for index in np.ndindex(leaf.shape[2:]):
            suffix = "".join(f"_{i + 1}" for i in index)
            columns.append((name + suffix, leaf[(..., *index)]))
    return columns


def _constraint_labels(constraints) -> list[str]:
    return [_constraint_name(c, j)[0] + "_g" for j, c in enumerate(constraints)]


def write_history_csv(result, constraints, path: str) -> None:
    """One row per step and start: objective, constraint values g, gradient norm, ...,
    and the gait's parameters."""
    from .._files import write_text_atomic

    h = result.history
    labels = _constraint_labels(constraints)
    columns = _gait_columns(h.gaits)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(
        ["step", "start", "objective", *labels, "grad_norm", "feasible", "success", "wall_time_s"]
        + [name for name, _ in columns]
    )
    steps, starts = h.objective.shape
    for s in range(steps):
        for k in range(starts):
            writer.writerow(
                [s, k, repr(float(h.objective[s, k]))]
                + [repr(float(v)) for v in h.constraints[s, k]]
                + [repr(float(h.grad_norm[s, k])), int(h.feasible[s, k]), int(h.success[s, k])]
                + [f"{h.wall_time[s]:.6f}"]
                + [repr(float(a[s, k])) for _, a in columns]
            )
    write_text_atomic(path, buffer.getvalue())


def write_history_json(result, constraints, config, path: str) -> None:
    """The best gait, its values and the whole history as JSON (NaN written as null)."""
    import numpy as np

    from .._files import write_text_atomic

    h = result.history

    def nested(array):
        array = np.asarray(array, dtype=float)
        return np.where(np.isfinite(array), array, np.nan).tolist()

    def clean(value):
        if isinstance(value, float):
            return value if math.isfinite(value) else None
        if isinstance(value, list):
            return [clean(v) for v in value]
        return value

    data = {
        "problem": config[SECTION]["problem"],
        "objective_name": config[SECTION]["objective"],
        "constraint_names": _constraint_labels(constraints),
        "best": {
            "objective": result.objective,
            "constraints": [float(v) for v in result.constraints],
            "feasible": result.feasible,
            "start": result.best_start,
            "step": result.best_step,
            "gait": gait_table(result.gait),
        },
        "history": {
            "objective": clean(nested(h.objective)),
            "constraints": clean(nested(h.constraints)),
            "grad_norm": clean(nested(h.grad_norm)),
            "feasible": np.asarray(h.feasible).tolist(),
            "success": np.asarray(h.success).tolist(),
            "penalty_weight": clean(nested(h.penalty_weight)),
            "multipliers": clean(nested(h.multipliers)),
            "wall_time_s": clean(nested(h.wall_time)),
            "gait": {name: clean(nested(a)) for name, a in _gait_columns(h.gaits)},
        },
        "options": config[SECTION],
    }
    write_text_atomic(path, json.dumps(data, indent=1, allow_nan=False) + "\n")
