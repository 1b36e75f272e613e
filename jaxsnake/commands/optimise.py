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
exact Coulomb ground, "G3R" there with torque-limited servos): a file holding only
`[optimise]` with `steps = 50` solves G3 in 50 steps. The `[optimise]` keys:

```toml
[optimise]
problem = "G3"                 # the defaults: "G3", "G19", "G3C", "G19C" or "G3R"
objective = "average_speed"    # or "average_forward_velocity", "distance_per_energy"
t_start = 10.0                 # s, the window the objective and the limits average over
t_end = 20.0                   # s, at most simulation.t1
max_power = 1.0                # W, mean actuator power over the window
power = "absolute"             # or "net" (G3C, G19C, G3R): sum of |u_i dphi_i/dt|, or of u_i dphi_i/dt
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

from ._common import (
    CommandLineError,
    RunError,
    add_dpi_argument,
    enable_float64,
    output_directory,
    positive_int,
    timed_run,
)
from ._optimise_config import (
    _STEPS,
    FIXED,
    METHODS,
    SECTION,
    check_options,
    gait_table,
    load_optimise_config,
    make_problem,
    problem_config,
)

__all__ = [
    "check_options",
    "gait_table",
    "load_optimise_config",
    "make_problem",
    "optimise_and_write",
    "problem_config",
    "run",
]

HELP = "optimise a gait through the differentiable rollout; write its history and best gait"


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
        result, elapsed = timed_run(
            "optimisation",
            lambda: optimise_gait(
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
            ),
        )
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
