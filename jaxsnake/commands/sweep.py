"""Sweep a grid of parameters from a TOML configuration and map the results.

`jaxsnake sweep --config sweep.toml --out DIR` runs every combination of the values in the
configuration's `[sweep]` table (`jaxsnake.grid_sweep`) and writes to DIR:
`sweep.nc` (an xarray/netCDF dataset with one dimension per swept parameter and the
variables average_forward_velocity, average_speed, mean_power, cost_of_transport,
final_x, final_y and success), `average_forward_velocity.png` and
`cost_of_transport.png` (heatmaps over two swept parameters, or line plots over one; with
more, heatmaps over the first two at the first values of the others) and `config.toml`.
Start from `jaxsnake sweep --print-config > sweep.toml`.

Finished chunks are kept in DIR/checkpoints while the sweep runs: a sweep that is
interrupted (Ctrl-C, a time limit) resumes where it stopped when run again with the same
configuration and DIR. The checkpoints are removed once sweep.nc is written.

A bad configuration is reported as one message naming the key (exit code 2). Rollouts that
fail are recorded in `success` (and their values are NaN); a sweep none of whose rollouts
succeeded writes its results and exits with code 1.
"""

from __future__ import annotations

import argparse
import os
import shutil
import time
import warnings

from ._common import (
    CommandLineError,
    RunError,
    add_config_arguments,
    add_dpi_argument,
    check_output_path,
    configuration_to_run,
)

HELP = "sweep a grid of parameters from a TOML configuration; write a dataset and heatmaps"

VARIABLES = ("average_forward_velocity", "cost_of_transport")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, "the TOML sweep configuration", "an example sweep configuration")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_dpi_argument(parser)


def _describe_values(values) -> str:
    if len(values) == 1:
        return f"{values[0]:.4g}"
    return f"{len(values)} values, {values[0]:.4g} … {values[-1]:.4g}"


def run(args) -> int:
    from ..config import (
        ConfigError,
        build,
        example_sweep_config,
        load_config,
        save_config,
        sweep_grid,
        sweep_options,
    )
    from .simulate import describe

    config = configuration_to_run(args, example_sweep_config)
    if config is None:
        return 0
    if "sweep" not in config:
        raise ConfigError(
            f"{args.config}: [sweep] is missing; a sweep needs a table of parameter values, "
            "e.g. amplitude = [0.3, 0.5, 0.7] (see jaxsnake sweep --print-config)",
            "sweep",
        )
    grid = sweep_grid(config)
    options = sweep_options(config)
    robot, gait, controller, sim = build(config)

    out = os.path.abspath(args.out)
    saved = os.path.join(out, "config.toml")
    check_output_path(args.out)
    if os.path.exists(saved):
        try:
            previous = load_config(saved)
        except ConfigError:
            previous = None
        if previous != config:
            raise CommandLineError(
                f"--out {args.out} holds the results of another sweep (its config.toml differs); "
                "choose another folder or remove it"
            )

    print("sweeping")
    for line in describe(robot, gait, controller, sim):
        print("  " + line)
    total = 1
    for name, values in grid.items():
        total *= len(values)
        print(f"  {name:<11} {_describe_values(values)}")
    window = options.get("window", 0.5 * (sim["t1"] - sim["t0"]))
    print(
        f"  {total} rollouts; averages over the last {window:.4g} s, "
        f"t = {sim['t1'] - window:.4g}–{sim['t1']:.4g} s",
        flush=True,
    )

    os.makedirs(out, exist_ok=True)
    save_config(config, saved)
    checkpoints = os.path.join(out, "checkpoints")
    from .. import grid_sweep

    # Every argument grid_sweep checks (the grid's names and values, the window, the chunk
    # size, the solver settings) was checked above as the configuration was loaded, each
    # error naming its key; an error raised from here on is a failure of the run itself.
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:  # shown below, unless all failed
        dataset = grid_sweep(
            robot,
            gait,
            controller,
            sim["t1"],
            grid,
            window=window,
            out=os.path.join(out, "sweep.nc"),
            t0=sim["t0"],
            solver=sim["solver"],
            rtol=sim["rtol"],
            atol=sim["atol"],
            max_steps=sim["max_steps"],
            dt0=sim["dt0"],
            chunk_size=options.get("chunk_size"),
            progress=not args.quiet,
            checkpoint_dir=checkpoints,
        )
    elapsed = time.perf_counter() - start
    shutil.rmtree(checkpoints, ignore_errors=True)
    n_ok = int(dataset["success"].values.sum())
    print(f"  done in {elapsed:.1f} s; {n_ok} of {total} rollouts succeeded")
    if n_ok:  # when none did, the error below says it instead
        for warning in caught:
            warnings.showwarning(
                warning.message, warning.category, warning.filename, warning.lineno
            )
    _report_best(dataset)
    written = ["sweep.nc", *_plot(dataset, out, dpi=args.dpi), "config.toml"]
    print(f"wrote {os.path.join(args.out, '')}: {', '.join(written)}")
    if not n_ok:
        raise RunError(
            f"all {total} rollouts failed (the step budget simulation.max_steps ran out or the "
            f"state became non-finite: check the parameters); the results in {args.out} are NaN"
        )
    return 0


def _report_best(dataset) -> None:
    import numpy as np

    for variable, best in (
        ("average_forward_velocity", "fastest"),
        ("cost_of_transport", "cheapest"),
    ):
        values = dataset[variable].where(dataset["success"].astype(bool))
        if not np.isfinite(values.values).any():
            continue
        flat = np.nanargmax(values.values) if best == "fastest" else np.nanargmin(values.values)
        index = np.unravel_index(flat, values.shape)
        at = ", ".join(
            f"{dim} = {float(dataset[dim].values[i]):.4g}"
            for dim, i in zip(values.dims, index, strict=True)
        )
        unit = dataset[variable].attrs.get("units", "")
        unit = "" if unit in ("", "1") else f" {unit}"
        print(f"  {best:<8}  {variable} = {float(values.values[index]):.4g}{unit} at {at}")


def _plot(dataset, out: str, *, dpi: float = 150.0) -> list[str]:
    from .. import plot

    dims = list(dataset["average_forward_velocity"].dims)
    if len(dims) > 2:
        fixed = ", ".join(f"{d} = {float(dataset[d].values[0]):.4g}" for d in dims[2:])
        print(f"  heatmaps over {dims[0]} × {dims[1]} at the first values of the others ({fixed})")
    written = []
    for variable in VARIABLES:
        if len(dims) == 1:
            figure = plot.plot_sweep_line(dataset, variable, x=dims[0])
        else:
            figure = plot.plot_sweep_heatmap(dataset, variable, x=dims[0], y=dims[1])
        name = f"{variable}.png"
        plot.save_figure(figure, os.path.join(out, name), dpi=dpi)
        written.append(name)
    return written
