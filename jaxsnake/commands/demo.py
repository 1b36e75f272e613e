"""Simulate the built-in example and write its pictures, animation and data.

A 10-link robot (links 0.14 m long, 1 kg each) on viscous ground (c_t = 1, c_n = 10 N s/m)
in lateral undulation (30° amplitude, 0.5 Hz, 30° phase shift between joints) under the
linearising PD controller (k_p = 20, k_d = 5), for 20 s. `jaxsnake demo` prints what it
simulated and its average forward velocity, actuator energy, mean power and cost of
transport, and writes to DIR (default ./jaxsnake-demo): path.png, tracking.png,
torques.png, demo.gif, trajectory.npz and config.toml, a configuration that
`jaxsnake simulate --config` runs again.
"""

from __future__ import annotations

import argparse

from ._common import (
    add_output_arguments,
    enable_float64,
    output_options,
    positive_float,
    positive_int,
)

HELP = "simulate a built-in example and write its pictures, animation and data"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        metavar="DIR",
        default="jaxsnake-demo",
        help="the folder to write the results to (default: ./jaxsnake-demo)",
    )
    parser.add_argument(
        "--t1", type=positive_float, metavar="T", help="the final time in s (default: 20)"
    )
    parser.add_argument(
        "--n-links", type=positive_int, metavar="N", help="the number of links (default: 10)"
    )
    parser.add_argument(
        "--n-save",
        type=positive_int,
        metavar="N",
        help="the number of evenly spaced save times (default: 401)",
    )
    add_output_arguments(parser)


def run(args) -> int:
    from ..config import default_config, validate
    from .simulate import simulate_and_write

    enable_float64()
    config = default_config()
    if args.t1 is not None:
        config["simulation"]["t1"] = args.t1
    if args.n_links is not None:
        config["robot"]["n_links"] = args.n_links
    if args.n_save is not None:
        config["simulation"]["n_save"] = args.n_save
    config = validate(config)
    return simulate_and_write(config, args.out, animation_name="demo.gif", **output_options(args))
