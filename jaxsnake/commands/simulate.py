"""Simulate one rollout from a TOML configuration and write its pictures and data.

`jaxsnake simulate --config run.toml --out DIR` writes to DIR: `path.png` (the CM path and
the robot at several instants), `tracking.png` (joint angles against their references),
`torques.png` (joint torques and actuator power), `animation.gif`, `trajectory.npz` (the
arrays `ts`, `x`, `u`, `work`, `absolute_work`) and `config.toml` (the full configuration
used, defaults included). Start from `jaxsnake simulate --print-config > run.toml`.

The configuration is checked before anything is simulated or written; a bad one is
reported as one message naming the key (exit code 2). Every file is written atomically, and
a DIR that does not exist yet appears only once all of it is written.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

from ._common import CommandLineError, add_output_arguments, enable_float64, output_directory

HELP = "simulate a rollout from a TOML configuration; write pictures, an animation and data"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="the TOML configuration to simulate")
    parser.add_argument("--out", metavar="DIR", help="the folder to write the results to")
    parser.add_argument(
        "--print-config",
        action="store_true",
        help="print the default configuration (TOML) to start from, and exit",
    )
    add_output_arguments(parser)


def run(args) -> int:
    from ..config import default_config, dump_config, load_config

    if args.print_config:
        sys.stdout.write(dump_config(default_config()))
        return 0
    if not args.config or not args.out:
        raise CommandLineError(
            "--config FILE and --out DIR are required (start from --print-config)"
        )
    enable_float64()
    config = load_config(args.config)
    return simulate_and_write(
        config,
        args.out,
        animation=not args.no_animation,
        animation_name="animation.gif",
        max_frames=args.max_frames,
        fps=args.fps,
        dpi=args.dpi,
    )


# ----------------------------------------------------------------------------------------
# Shared with `jaxsnake demo`
# ----------------------------------------------------------------------------------------


def _number(value) -> str:
    return f"{value:.4g}"


_UNITS = {"ct": "N s/m", "cn": "N s/m", "g": "m/s²", "smoothing": "m/s", "max_torque": "N m"}
_CONTROLLER_UNITS = {
    "linearising_pd": {"kp": "1/s²", "kd": "1/s"},
    "torque_pd": {"kp": "N m/rad", "kd": "N m s/rad"},
}


def describe(config: dict) -> list[str]:
    """Lines saying what a configuration simulates (the solver "auto" resolved)."""
    robot, friction, gait, controller, sim = (
        config[k] for k in ("robot", "friction", "gait", "controller", "simulation")
    )
    inertia = robot.get("inertia")
    inertia = (
        f"inertia {_number(inertia)} kg m²"
        if inertia is not None
        else f"inertia m l²/3 = {_number(robot['mass'] * robot['half_length'] ** 2 / 3)} kg m²"
    )
    lines = [
        f"robot       {robot['n_links']} links, half length {_number(robot['half_length'])} m, "
        f"mass {_number(robot['mass'])} kg per link, {inertia}"
    ]

    def parameters(table, tag):
        units = dict(_UNITS, **_CONTROLLER_UNITS.get(table.get(tag), {}))
        return ", ".join(
            f"{k} = {_number(v) if isinstance(v, float) else v}"
            + (f" {units[k]}" if k in units else "")
            for k, v in table.items()
            if k != tag
        )

    lines.append(
        f"friction    {friction['model'].replace('_', ' ')}: {parameters(friction, 'model')}"
    )
    kind = gait["type"].replace("_", " ")
    if gait["type"] in ("lateral_undulation", "eel_like"):
        text = (
            f"{kind}: amplitude {math.degrees(gait['amplitude']):.3g}°, angular frequency "
            f"{_number(gait['angular_frequency'])} rad/s (period "
            f"{_number(2 * math.pi / gait['angular_frequency'])} s), phase shift "
            f"{math.degrees(gait['phase_shift']):.3g}°, offset {math.degrees(gait['offset']):.3g}°"
        )
    else:
        text = (
            f"{kind}: {len(gait['amplitudes'])} joint sinusoids, angular frequency "
            f"{_number(gait['angular_frequency'])} rad/s"
        )
    if "heading_gain" in gait:
        text += (
            f"; heading control, gain {_number(gait['heading_gain'])}, heading "
            f"{math.degrees(gait.get('heading', 0.0)):.3g}°"
        )
    lines.append(f"gait        {text}")
    lines.append(
        f"controller  {controller['type'].replace('_', ' ').replace(' pd', ' PD')}: "
        f"{parameters(controller, 'type')}"
    )
    lines.append(
        f"horizon     t = {_number(sim['t0'])}–{_number(sim['t1'])} s, {sim['n_save']} save times, "
        f"solver {_solver_name(config)}, rtol {sim['rtol']:g}, atol {sim['atol']:g}"
    )
    return lines


def _solver_name(config: dict) -> str:
    from .. import default_solver
    from ..config import build

    solver = config["simulation"]["solver"]
    if solver != "auto":
        return solver
    robot, _, controller, _ = build(config)
    return f"{type(default_solver(robot, controller)).__name__} (auto)"


def save_trajectory(trajectory, path: str) -> None:
    """`ts`, `x`, `u`, `work` and `absolute_work` of a rollout as an `.npz`, atomically."""
    import numpy as np

    from .._files import atomic_path

    arrays = {
        name: np.asarray(getattr(trajectory, name))
        for name in ("ts", "x", "u", "work", "absolute_work")
    }
    with atomic_path(path) as tmp, open(tmp, "wb") as file:
        np.savez(file, **arrays)


def simulate_and_write(
    config: dict,
    out: str,
    *,
    animation: bool = True,
    animation_name: str = "animation.gif",
    max_frames: int = 120,
    fps: float = 20.0,
    dpi: float = 150.0,
    stream=None,
) -> int:
    """Simulate a validated configuration, print what and how it went, write the results.

    **Returns:** the exit code: 0, or 1 when the simulation fails (reported on stderr).
    """
    from .. import plot, simulate, summary_metrics
    from ..config import build, save_config

    stream = sys.stdout if stream is None else stream
    say = lambda text="": print(text, file=stream, flush=True)
    robot, gait, controller, sim_kwargs = build(config)
    say("simulating")
    for line in describe(config):
        say("  " + line)
    start = time.perf_counter()
    try:
        trajectory = simulate(robot, gait, controller, **sim_kwargs)
        trajectory.x.block_until_ready()
    except RuntimeError as error:
        message = str(error).strip().splitlines()
        print(
            "error: the simulation failed: "
            + (message[0] if message else type(error).__name__)
            + "\n(raise simulation.max_steps, loosen rtol/atol, or check the parameters)",
            file=sys.stderr,
        )
        return 1
    elapsed = time.perf_counter() - start
    say(
        f"  done in {elapsed:.1f} s ({int(trajectory.num_steps)} solver steps, compilation included)"
    )
    metrics = summary_metrics(trajectory, periods=2.0)
    say(f"results ({metrics['window']}):")
    say(f"  average forward velocity  {metrics['average_forward_velocity']:.4g} m/s")
    say(
        f"  actuator energy           {metrics['actuator_energy']:.4g} J "
        f"({metrics['total_energy']:.4g} J over the whole rollout)"
    )
    say(f"  mean power                {metrics['mean_power']:.4g} W")
    say(f"  cost of transport         {metrics['cost_of_transport']:.4g}")

    written = []
    with output_directory(out) as folder:
        where = lambda name: os.path.join(folder, name)
        plot.save_figure(plot.plot_path(trajectory), where("path.png"), dpi=dpi)
        plot.save_figure(plot.plot_joint_tracking(trajectory, gait), where("tracking.png"), dpi=dpi)
        plot.save_figure(plot.plot_torques_and_power(trajectory), where("torques.png"), dpi=dpi)
        written += ["path.png", "tracking.png", "torques.png"]
        if animation:
            plot.animate(trajectory, where(animation_name), fps=fps, max_frames=max_frames)
            written.append(animation_name)
        save_trajectory(trajectory, where("trajectory.npz"))
        save_config(config, where("config.toml"))
        written += ["trajectory.npz", "config.toml"]
    say(f"wrote {os.path.join(out, '')}: {', '.join(written)}")
    return 0
