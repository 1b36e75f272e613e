"""Identify the ground friction coefficients from observed positions (`jaxsnake.fit_friction`).

`jaxsnake fit --config fit.toml --data observed.csv --out DIR` fits the coefficients of
the configuration's friction law (`ct`, `cn` for "viscous"; `mu_t`, `mu_n` for "coulomb",
its `g` and `smoothing` held fixed; `mu_forward`, `mu_backward`, `mu_normal` for
"directional_coulomb"), starting from the configuration's values, so that the rollout of
the configuration's robot, gait and controller reproduces the observed positions in the
least-squares sense. It writes to DIR: `fit.toml` (the fitted `[friction]` table, and a
`[fit]` table with the RMS position residual `rms_residual_m` (m), the Gauss–Newton
`standard_errors` and the first guess), `fitted_config.toml` (the full configuration
with the fitted friction, which `jaxsnake simulate --config` runs) and `fit.png`
(observed against simulated paths).

The data file is CSV with a header row naming the columns:

- `t`: the observation times (s), strictly increasing, from `simulation.t0` on;
- `px`, `py`: the CM position (m), and/or
- `x1`, ..., `xN`, `y1`, ..., `yN`: the positions (m) of the N link CMs (link 1 is the tail).

Other column names are refused. The rollout starts at `simulation.t0` at rest, straight
along the x axis with its CM at the origin (as `jaxsnake simulate` starts), so the
positions must be given in that frame. An optional `[fit]` table sets `steps` (the most
optimiser steps, default 100), `observe` ("auto", the default, fits every position the file
holds; or "cm", "links") and `standard_errors` (true). The rollouts use the configuration's
solver and step budget, with the tighter tolerances of `fit_friction` (rtol 1e-8, atol
1e-10), so that the solver's error stays well below the observations' noise. A bad
configuration or data file is reported as one message naming the key or column (exit code
2); a fit that fails (a rollout that cannot finish) as one line with the reason (exit code
1), and DIR is not written.
"""

from __future__ import annotations

import argparse
import copy
import csv
import math
import os
import re
import sys

from ..config import check_value, read_toml, split_table, suggest
from ._common import (
    CommandLineError,
    add_dpi_argument,
    enable_float64,
    output_directory,
    positive_int,
    timed_run,
)

HELP = "fit friction coefficients to observed positions (CSV) through the rollout"

SECTION = "fit"
_KEYS = {"steps": "integer", "observe": "string", "standard_errors": "boolean"}
OBSERVE = ("auto", "cm", "links")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="the TOML configuration: robot, friction (the first guess), gait, controller, "
        "simulation and an optional [fit] table",
    )
    parser.add_argument(
        "--data",
        metavar="CSV",
        help="the observations: a header row, then columns t, and px, py (CM) and/or "
        "x1..xN, y1..yN (links)",
    )
    parser.add_argument("--out", metavar="DIR", help="the folder to write the results to")
    parser.add_argument(
        "--steps",
        type=positive_int,
        metavar="N",
        help="the most optimiser steps (overrides [fit])",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_dpi_argument(parser, "fit.png")


def load_fit_config(path: str) -> dict:
    """The checked configuration of `jaxsnake fit`: the file merged over the defaults."""
    from ..config import ConfigError, default_config, merge, validate

    raw = read_toml(path)
    rest, table = split_table(raw, SECTION, path)
    try:
        config = validate(merge(default_config(), rest))
        options = {"steps": 100, "observe": "auto", "standard_errors": True}
        for key, value in table.items():
            name = f"fit.{key}"
            if key not in _KEYS:
                raise ConfigError(
                    f"{name}: unknown key{suggest(key, _KEYS)} (the keys are {', '.join(_KEYS)})",
                    name,
                )
            if _KEYS[key] == "boolean":
                if not isinstance(value, bool):
                    raise ConfigError(f"{name} must be true or false, got {value!r}", name)
            else:
                value = check_value(name, value, _KEYS[key])
            options[key] = value
        if options["steps"] < 1:
            raise ConfigError(
                f"fit.steps must be a positive integer, got {options['steps']!r}", "fit.steps"
            )
        if options["observe"] not in OBSERVE:
            raise ConfigError(
                f"fit.observe must be one of {', '.join(OBSERVE)}, got {options['observe']!r}",
                "fit.observe",
            )
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}", error.key) from None
    return config.with_table(SECTION, options)


_LINK_COLUMN = re.compile(r"([xy])([1-9][0-9]*)")


def read_observations(path: str, n_links: int, t0: float = 0.0) -> dict:
    """The observations of a data file: `{"ts": (T,), "cm": (T, 2) or None,
    "links": (T, N, 2) or None}`.

    **Raises:** `CommandLineError` naming the file, the column or the line at fault.
    """
    import numpy as np

    try:
        with open(path, newline="", encoding="utf-8") as file:
            rows = list(csv.reader(file))
    except FileNotFoundError:
        raise CommandLineError(f"--data {path}: no such file") from None
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise CommandLineError(f"--data {path}: cannot read it as CSV: {error}") from None
    rows = [row for row in rows if row and any(cell.strip() for cell in row)]
    if not rows:
        raise CommandLineError(f"--data {path}: the file is empty (it needs a header row)")
    header = [cell.strip() for cell in rows[0]]
    where = f"--data {path}"
    if "t" not in header:
        raise CommandLineError(
            f"{where}: no 't' column (the header is {', '.join(header)}); the columns are t, "
            f"px, py and/or x1..x{n_links}, y1..y{n_links}"
        )
    duplicates = sorted({c for c in header if header.count(c) > 1})
    if duplicates:
        raise CommandLineError(f"{where}: repeated columns {', '.join(duplicates)}")
    known = {"t", "px", "py"} | {f"{a}{i}" for a in "xy" for i in range(1, n_links + 1)}
    unknown = [c for c in header if c not in known]
    if unknown:
        hints = []
        for c in unknown:
            match = _LINK_COLUMN.fullmatch(c)
            if match and int(match.group(2)) > n_links:
                hints.append(f"{c!r} (the robot has {n_links} links)")
            else:
                close = suggest(c, sorted(known)).replace("; did you mean", " (did you mean")
                hints.append(f"{c!r}{close + ')' if close else ''}")
        raise CommandLineError(
            f"{where}: unknown column{'s' if len(unknown) > 1 else ''} {', '.join(hints)}; "
            f"the columns are t, px, py and/or x1..x{n_links}, y1..y{n_links}"
        )
    has_cm = "px" in header or "py" in header
    if has_cm and not ("px" in header and "py" in header):
        raise CommandLineError(f"{where}: the CM position needs both px and py columns")
    link_columns = [c for c in header if _LINK_COLUMN.fullmatch(c)]
    needed = [f"{a}{i}" for a in "xy" for i in range(1, n_links + 1)]
    if link_columns and set(link_columns) != set(needed):
        missing = [c for c in needed if c not in link_columns]
        raise CommandLineError(
            f"{where}: link positions need every column x1..x{n_links}, y1..y{n_links}; "
            f"missing {', '.join(missing)}"
        )
    if not has_cm and not link_columns:
        raise CommandLineError(
            f"{where}: no position columns; give px, py and/or x1..x{n_links}, y1..y{n_links}"
        )
    values = np.empty((len(rows) - 1, len(header)))
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise CommandLineError(
                f"{where}, line {line}: {len(row)} values for {len(header)} columns"
            )
        for k, cell in enumerate(row):
            try:
                values[line - 2, k] = float(cell)
            except ValueError:
                raise CommandLineError(
                    f"{where}, line {line}, column {header[k]}: not a number: {cell!r}"
                ) from None
            if not math.isfinite(values[line - 2, k]):
                raise CommandLineError(
                    f"{where}, line {line}, column {header[k]}: not finite: {cell!r}"
                )
    if values.shape[0] < 2:
        raise CommandLineError(f"{where}: at least two observations are needed")
    column = lambda name: values[:, header.index(name)]
    ts = column("t")
    steps = np.diff(ts)
    if np.any(steps <= 0):
        line = int(np.flatnonzero(steps <= 0)[0]) + 3
        raise CommandLineError(
            f"{where}, line {line}: t must be strictly increasing, got {float(ts[line - 3])!r} "
            f"then {float(ts[line - 2])!r}"
        )
    if ts[0] < t0:
        raise CommandLineError(
            f"{where}: the first time t = {float(ts[0])!r} is before simulation.t0 = {t0!r}"
        )
    if not ts[-1] > t0:
        raise CommandLineError(f"{where}: the times must extend past simulation.t0 = {t0!r}")
    cm = np.stack([column("px"), column("py")], -1) if has_cm else None
    links = None
    if link_columns:
        links = np.stack(
            [
                np.stack([column(f"x{i}") for i in range(1, n_links + 1)], -1),
                np.stack([column(f"y{i}") for i in range(1, n_links + 1)], -1),
            ],
            -1,
        )
    return {"ts": ts, "cm": cm, "links": links}


def run(args) -> int:

    if not args.config or not args.data or not args.out:
        raise CommandLineError("--config FILE, --data CSV and --out DIR are required")
    enable_float64()
    config = load_fit_config(args.config)
    if args.steps is not None:
        config = config.with_table(SECTION, {**config[SECTION], "steps": args.steps})
    data = read_observations(args.data, config["robot"]["n_links"], config["simulation"]["t0"])
    return fit_and_write(config, data, args.out, progress=not args.quiet, dpi=args.dpi)


def fit_and_write(
    config: dict, data: dict, out: str, *, progress: bool = True, dpi: float = 150.0, stream=None
) -> int:
    """Fit a checked configuration to the observations, print and write the results.

    **Raises:** `RunError` with the reason, in one line, when the fit fails.
    """
    from .. import fit_friction, plot
    from .._fit import friction_coefficients
    from ..config import build, save_config

    stream = sys.stdout if stream is None else stream
    say = lambda text="": print(text, file=stream, flush=True)
    options = config[SECTION]
    robot, gait, controller, sim_kwargs = build(config)
    observe = options["observe"]
    if observe == "auto":
        observe = {(True, False): "cm", (False, True): "links", (True, True): "both"}[
            (data["cm"] is not None, data["links"] is not None)
        ]
    if observe == "cm" and data["cm"] is None:
        raise CommandLineError("fit.observe is 'cm' but the data file has no px, py columns")
    if observe == "links" and data["links"] is None:
        raise CommandLineError("fit.observe is 'links' but the data file has no x1.., y1.. columns")
    observed = {"cm": data["cm"], "links": data["links"], "both": (data["cm"], data["links"])}[
        observe
    ]
    names = friction_coefficients(robot.friction)
    initial = {n: float(getattr(robot.friction, n)) for n in names}
    say(
        f"fitting {', '.join(names)} of {config['friction']['model']} friction to "
        f"{len(data['ts'])} observations ({observe}) over "
        f"[{data['ts'][0]:g}, {data['ts'][-1]:g}] s, from {_show(initial)}"
    )
    # The output folder is claimed first: one that cannot be written fails before the fit.
    with output_directory(out) as folder:
        result, elapsed = timed_run(
            "fit",
            lambda: fit_friction(
                robot,
                gait,
                controller,
                data["ts"],
                observed,
                observe=observe,
                steps=options["steps"],
                standard_errors=options["standard_errors"],
                progress=progress,
                t0=sim_kwargs["t0"],
                solver=sim_kwargs["solver"],
                max_steps=sim_kwargs["max_steps"],
                dt0=sim_kwargs["dt0"],
            ),
        )
        say(f"  done in {elapsed:.1f} s, {len(result.history.rms)} steps (compilation included)")
        errors = result.standard_errors or {}
        for n in names:
            text = f"  {n} = {result.coefficients[n]:.6g}"
            if n in errors:
                text += f" ± {errors[n]:.2g}"
            say(text + f"  (from {initial[n]:.6g})")
        say(f"  RMS position residual {result.rms:.4g} m")

        friction_table = copy.deepcopy(config["friction"])
        friction_table.update(result.coefficients)
        report = {
            SECTION: {
                "rms_residual_m": result.rms,
                "observe": observe,
                "observations": int(len(data["ts"])),
                "steps": int(len(result.history.rms)),
                "initial": initial,
            },
            "friction": friction_table,
        }
        if errors:
            report[SECTION]["standard_errors"] = errors
        fitted_config = {k: copy.deepcopy(v) for k, v in config.items() if k != SECTION}
        fitted_config["friction"] = friction_table
        where = lambda name: os.path.join(folder, name)
        save_config(report, where("fit.toml"))
        save_config(fitted_config, where("fitted_config.toml"))
        figure = plot.plot_fit(result, cm=data["cm"], links=data["links"])
        plot.save_figure(figure, where("fit.png"), dpi=dpi)
    say(f"wrote {os.path.join(out, '')}: fit.toml, fitted_config.toml, fit.png")
    return 0


def _show(coefficients: dict) -> str:
    return ", ".join(f"{k} = {v:.4g}" for k, v in coefficients.items())
