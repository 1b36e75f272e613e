"""Find the periodic orbit of a configured steady gait (`jaxsnake.periodic_orbit`) and
report its speed and stability.

`jaxsnake orbit --config run.toml --out DIR` takes the configuration `jaxsnake simulate`
runs (its robot, friction, gait and controller; the `[simulation]` table's solver, `dt0`
and `max_steps`, while each period is integrated at the orbit's own tight tolerances,
rtol 1e-10 and atol 1e-12, since Newton's method converges only as far as the period map
is accurate) and writes to DIR: `orbit.json` (the period, the steady forward and lateral
velocity, turning rate, mean absolute and net power and cost of transport, the Floquet
multipliers with their moduli, the spectral radius, whether the orbit is stable, the
periods a plain rollout needs to settle to 1e-6, Newton's steps and residual, and the
orbit's state), `multipliers.png` (the multipliers in the complex plane with the unit
circle) and `config.toml` (the full configuration used).

Ground or gaits without the plane's symmetry (a slope, obstacles, a path of more than one
segment, a gait without a period) are reported as one line saying why (exit code 2);
an orbit that Newton's method does not find, or a period that cannot be integrated, as
one line with the reason (exit code 1), and DIR is not written.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from ._common import (
    CommandLineError,
    add_dpi_argument,
    enable_float64,
    output_directory,
    timed_run,
)

HELP = "find the periodic orbit of a configured gait: its steady speed and Floquet multipliers"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="the TOML configuration (as for simulate)")
    parser.add_argument("--out", metavar="DIR", help="the folder to write the results to")
    parser.add_argument(
        "--settle-periods",
        type=int,
        default=None,
        metavar="K",
        help="periods simulated from rest before Newton starts (default 4)",
    )
    add_dpi_argument(parser, "the multipliers' picture")


def orbit_summary(orbit) -> dict:
    """What `orbit.json` holds: the steady measures, the multipliers and the state."""
    import numpy as np

    multipliers = np.asarray(orbit.multipliers)
    return {
        "period_s": float(orbit.period),
        "forward_velocity_m_per_s": float(orbit.forward_velocity),
        "lateral_velocity_m_per_s": float(orbit.lateral_velocity),
        "turning_rate_rad_per_s": float(orbit.turning_rate),
        "mean_power_w": float(orbit.mean_power),
        "mean_net_power_w": float(orbit.mean_net_power),
        "cost_of_transport": float(orbit.cost_of_transport()),
        "spectral_radius": float(orbit.spectral_radius),
        "stable": bool(orbit.is_stable),
        "settling_periods_to_1e-6": orbit.settling_periods(1e-6),
        "multipliers": [[float(m.real), float(m.imag)] for m in multipliers],
        "multiplier_moduli": [float(abs(m)) for m in multipliers],
        "newton_steps": int(orbit.newton_steps),
        "residual": float(orbit.residual),
        "state": np.asarray(orbit.state).tolist(),
    }


def run(args) -> int:
    from .. import periodic_orbit, plot
    from .._files import write_text_atomic
    from ..config import build, load_config, save_config

    if not args.config or not args.out:
        raise CommandLineError("--config FILE and --out DIR are required")
    if args.settle_periods is not None and args.settle_periods < 0:
        raise CommandLineError(f"--settle-periods must be 0 or more, got {args.settle_periods}")
    enable_float64()
    config = load_config(args.config)
    robot, gait, controller, sim_kwargs = build(config)
    say = lambda text="": print(text, file=sys.stdout, flush=True)
    settle = {} if args.settle_periods is None else {"settle_periods": args.settle_periods}
    with output_directory(args.out) as folder:
        say("finding the periodic orbit")
        try:
            orbit, elapsed = timed_run(
                "orbit search",
                lambda: periodic_orbit(
                    robot,
                    gait,
                    controller,
                    solver=sim_kwargs["solver"],
                    dt0=sim_kwargs["dt0"],
                    max_steps=sim_kwargs["max_steps"],
                    **settle,
                ),
            )
        except ValueError as error:
            raise CommandLineError(str(error)) from error
        summary = orbit_summary(orbit)
        say(f"  found in {elapsed:.1f} s, {summary['newton_steps']} Newton steps (compilation "
            "included)")  # fmt: skip
        say(f"  period                 {summary['period_s']:.4g} s")
        say(f"  forward velocity       {summary['forward_velocity_m_per_s']:.6g} m/s")
        say(f"  lateral velocity       {summary['lateral_velocity_m_per_s']:.3g} m/s")
        say(f"  turning rate           {summary['turning_rate_rad_per_s']:.3g} rad/s")
        say(f"  mean power             {summary['mean_power_w']:.4g} W "
            f"(net {summary['mean_net_power_w']:.4g} W)")  # fmt: skip
        say(f"  cost of transport      {summary['cost_of_transport']:.4g}")
        verdict = "stable" if summary["stable"] else "NOT stable"
        say(f"  largest multiplier     |μ| = {summary['spectral_radius']:.4g} ({verdict})")
        settling = summary["settling_periods_to_1e-6"]
        if settling != float("inf"):
            say(f"  a rollout settles to 1e-6 in about {settling:.0f} periods "
                f"({settling * summary['period_s']:.3g} s) from near the orbit")  # fmt: skip
        where = lambda name: os.path.join(folder, name)
        write_text_atomic(where("orbit.json"), json.dumps(summary, indent=2) + "\n")
        plot.save_figure(plot.plot_multipliers(orbit), where("multipliers.png"), dpi=args.dpi)
        save_config(config, where("config.toml"))
    say(f"wrote {os.path.join(args.out, '')}: orbit.json, multipliers.png, config.toml")
    return 0
