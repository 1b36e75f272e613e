"""Simulate one rollout from a TOML configuration and write its pictures and data.

`jaxsnake simulate --config run.toml --out DIR` writes to DIR: `path.png` (the CM path and
the robot at several instants), `tracking.png` (joint angles against their references),
`torques.png` (joint torques and actuator power), `animation.gif`, `trajectory.npz` (the
arrays `ts`, `x`, `u`, `work`, `absolute_work`, and `contact_impulse` of shape
`(T, N, K, 2)` when the `[environment]` has K > 0 pegs and walls) and `config.toml` (the
full configuration used, defaults included). Start from
`jaxsnake simulate --print-config > run.toml`.

The configuration is checked before anything is simulated or written; a bad one is
reported as one message naming the key (exit code 2). A simulation that cannot finish (the
step budget `simulation.max_steps` runs out, the state becomes non-finite) is reported as
one line with the reason (exit code 1). Every file is written atomically, and a DIR that
does not exist yet appears only once all of it is written.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

from ._common import (
    RunError,
    add_config_arguments,
    add_output_arguments,
    configuration_to_run,
    failure_reason,
    output_directory,
    output_options,
)

HELP = "simulate a rollout from a TOML configuration; write pictures, an animation and data"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, "the TOML configuration to simulate", "the default configuration")
    add_output_arguments(parser)


def run(args) -> int:
    from ..config import default_config

    config = configuration_to_run(args, default_config)
    if config is None:
        return 0
    return simulate_and_write(
        config, args.out, animation_name="animation.gif", **output_options(args)
    )


# ----------------------------------------------------------------------------------------
# Shared with `jaxsnake demo`
# ----------------------------------------------------------------------------------------


def _number(value) -> str:
    return f"{float(value):.4g}"


def _degrees(value) -> str:
    return f"{math.degrees(float(value)):.3g}°"


def _model_name(model) -> str:
    name = getattr(type(model), "config_name", type(model).__name__)
    return name.replace("_", " ").replace(" pd", " PD")


def _parameters(model) -> str:
    """`key = value unit, ...` for the parameters a model declares and holds."""
    parts = []
    for parameter in getattr(type(model), "config_parameters", ()):
        value = getattr(model, parameter.name, None)
        if value is None or parameter.kind == "list of numbers":
            continue
        unit = "" if parameter.unit in ("", "1") else f" {parameter.unit}"
        parts.append(f"{parameter.key} = {_number(value)}{unit}")
    return ", ".join(parts)


def _path_text(waypoints) -> str:
    """`(x, y) → (x, y)`: a path's waypoints, the first two and the last of a long one."""
    import numpy as np

    points = [f"({_number(x)}, {_number(y)})" for x, y in np.asarray(waypoints)]
    if len(points) > 4:
        points = [*points[:2], f"… {len(points) - 3} more …", points[-1]]
    return " → ".join(points)


def _gait_text(gait) -> str:
    from ..gaits import JointGait, LateralUndulation
    from ..guidance import HeadingControl, PathFollowing

    if isinstance(gait, HeadingControl):
        return (
            f"{_gait_text(gait.gait)}; heading control, gain {_number(gait.gain)}, heading "
            f"{_degrees(gait.heading)}"
        )
    if isinstance(gait, PathFollowing):
        n = gait.waypoints.shape[-2]
        return (
            f"{_gait_text(gait.gait)}; path following along {n} waypoints "
            f"{_path_text(gait.waypoints)} m, look-ahead {_number(gait.look_ahead)} m, "
            f"gain {_number(gait.gain)}"
        )
    kind = _model_name(gait)
    if isinstance(gait, LateralUndulation):
        return (
            f"{kind}: amplitude {_degrees(gait.amplitude)}, angular frequency "
            f"{_number(gait.angular_frequency)} rad/s (period {_number(gait.period)} s), "
            f"phase shift {_degrees(gait.phase_shift)}, offset {_degrees(gait.offset)}"
        )
    if isinstance(gait, JointGait):
        return (
            f"{kind}: {gait.amplitudes.shape[-1]} joint sinusoids, angular frequency "
            f"{_number(gait.angular_frequency)} rad/s"
        )
    return f"{kind}: {_parameters(gait)}"


def _environment_text(environment) -> str:
    """The slope and the obstacles of an `Environment`, in one line."""
    slope = float(environment.slope)
    text = f"slope {_degrees(slope)} ({_number(slope)} rad)"
    if slope:
        text += f", downhill {_degrees(environment.downhill)}"
    pegs, walls = environment.n_pegs, environment.n_walls
    text += f"; {pegs} peg{'' if pegs == 1 else 's'}, {walls} wall{'' if walls == 1 else 's'}"
    if environment.has_obstacles:
        text += (
            f"; link half-width {_number(environment.link_half_width)} m, contact stiffness "
            f"{_number(environment.contact_stiffness)} N/m, damping ratio "
            f"{_number(environment.contact_damping_ratio)}, "
            + (
                f"contact friction {_number(environment.contact_friction)}"
                if environment.has_contact_friction
                else "frictionless contacts"
            )
        )
    return text


def describe(robot, gait, controller, sim_kwargs: dict) -> list[str]:
    """Lines saying what the built objects of a configuration simulate (the solver "auto"
    resolved); the units come from what each model declares."""
    from .. import default_solver

    default_inertia = robot.mass * robot.half_length**2 / 3
    inertia = (
        f"inertia m l²/3 = {_number(default_inertia)} kg m²"
        if math.isclose(float(robot.inertia), float(default_inertia), rel_tol=1e-12)
        else f"inertia {_number(robot.inertia)} kg m²"
    )
    from .._solver_rules import default_step
    from .._solvers.base import engine_layout

    chosen = sim_kwargs["solver"]
    resolved = default_solver(robot, controller) if chosen is None else chosen
    solver = f"{type(resolved).__name__}{' (auto)' if chosen is None else ''}"
    constant_step = engine_layout(resolved).constant_step
    if constant_step is not None:
        # A constant step, the case's own by default; the tolerances do not apply to it.
        step = sim_kwargs.get("dt0") or default_step(robot, controller, resolved) or constant_step
        accuracy = f"constant step {_number(1e3 * step)} ms"
    else:
        accuracy = f"rtol {sim_kwargs['rtol']:g}, atol {sim_kwargs['atol']:g}"
    lines = [
        f"robot       {robot.n_links} links, half length {_number(robot.half_length)} m, "
        f"mass {_number(robot.mass)} kg per link, {inertia}",
        f"friction    {_model_name(robot.friction)}: {_parameters(robot.friction)}",
        f"gait        {_gait_text(gait)}",
        f"controller  {_model_name(controller)}: {_parameters(controller)}",
        f"horizon     t = {_number(sim_kwargs['t0'])}–{_number(sim_kwargs['t1'])} s, "
        f"{len(sim_kwargs['ts'])} save times, solver {solver}, {accuracy}",
    ]
    if robot.environment is not None:
        lines.insert(2, f"environment {_environment_text(robot.environment)}")
    return lines


def save_trajectory(trajectory, path: str) -> None:
    """`ts`, `x`, `u`, `work` and `absolute_work` of a rollout as an `.npz`, atomically,
    with `contact_impulse` `(T, N, K, 2)` (N s, pegs then walls) when there are K > 0
    obstacles."""
    import numpy as np

    from .._files import write_npz_atomic

    fields = ["ts", "x", "u", "work", "absolute_work"]
    if trajectory.contact_impulse.shape[-2] > 0:
        fields.append("contact_impulse")
    write_npz_atomic(path, {name: np.asarray(getattr(trajectory, name)) for name in fields})


_HINT = "raise simulation.max_steps, loosen rtol/atol, or check the parameters"


def run_simulation(robot, gait, controller, sim_kwargs: dict):
    """`jaxsnake.simulate` of the built objects of a configuration.

    **Raises:** `RunError` with the reason, in one line, when the rollout cannot finish.
    """
    from .. import simulate

    try:
        trajectory = simulate(robot, gait, controller, **sim_kwargs)
        trajectory.x.block_until_ready()
    except RuntimeError as error:
        reason = failure_reason(error)
        hint = "" if ";" in reason else f" ({_HINT})"  # a reason with advice of its own
        raise RunError(f"the simulation failed: {reason}{hint}") from error
    return trajectory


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

    **Returns:** the exit code, 0.

    **Raises:** `RunError` with the reason (in one line) when the simulation fails;
    `CommandLineError` when `out` is not a folder.
    """
    from .. import plot, summary_metrics
    from ..config import build, save_config

    stream = sys.stdout if stream is None else stream
    say = lambda text="": print(text, file=stream, flush=True)
    robot, gait, controller, sim_kwargs = build(config)
    say("simulating")
    for line in describe(robot, gait, controller, sim_kwargs):
        say("  " + line)
    # The output folder is claimed first, so that one that cannot be written fails before
    # the simulation; it appears only once everything is written.
    with output_directory(out) as folder:
        start = time.perf_counter()
        trajectory = run_simulation(robot, gait, controller, sim_kwargs)
        elapsed = time.perf_counter() - start
        say(
            f"  done in {elapsed:.1f} s ({int(trajectory.num_steps)} solver steps, "
            "compilation included)"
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
