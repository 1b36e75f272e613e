"""Draw the gallery figures that no command writes (the examples page of the
documentation shows them), into `docs/images/`.

The other gallery pictures are what `jaxsnake demo` and `jaxsnake sweep` write. Run from
the repository root:

    python docs/gallery.py              # every figure below
    python docs/gallery.py stick-slip   # only the ones named
"""

from __future__ import annotations

import argparse
import math
import pathlib

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxsnake as js  # noqa: E402
import jaxsnake.plot as jsplot  # noqa: E402

IMAGES = pathlib.Path(__file__).resolve().parent / "images"


def stick_slip() -> pathlib.Path:
    """`stick-slip.png`: which links stick, along or across, over one gait period of the
    book's robot (N = 10, l = 0.07 m, m = 1 kg) on exact Coulomb ground (mu_t = 0.1,
    mu_n = 1), under `LinearisingPD(20, 5)` and lateral undulation (0.4 rad, 2 rad/s,
    0.6 rad), after two periods of start-up transient."""
    robot = js.SnakeRobot(10, 0.07, 1.0, js.CoulombFriction(mu_t=0.1, mu_n=1.0))
    gait = js.LateralUndulation(amplitude=0.4, angular_frequency=2.0, phase_shift=0.6)
    controller = js.LinearisingPD(kp=20.0, kd=5.0)
    step = 0.002  # MoreauTimeStepping's constant step; the save times lie on its grid
    period = 2 * math.pi / 2.0
    ts = jnp.arange(0.0, 3 * period + 1e-12, step)
    trajectory = js.simulate(robot, gait, controller, ts[-1], ts=ts, dt0=step)
    t_end = float(ts[-1])
    window = (t_end - period, t_end)
    fractions = jsplot.stick_fractions(trajectory, window=window, dt0=step)
    print(f"stick fractions over t = {window[0]:.3f}-{window[1]:.3f} s (link 1 tail ... 10 head)")
    for name in ("across", "along", "both"):
        print(f"  {name:7s}", np.array2string(fractions[name], precision=3, floatmode="fixed"))
    figure = jsplot.plot_stick_slip(trajectory, window=window, dt0=step)
    path = IMAGES / "stick-slip.png"
    jsplot.save_figure(figure, path, dpi=110)
    return path


def peg_field_layout(spacing=0.25, offset=0.11, radius=0.03):
    """Two staggered rows of pegs, rows `(x, y, radius)`: x = -1.0, -0.75, ..., 1.75 at
    y = +offset and the same x + spacing / 2 at y = -offset."""
    xs = np.arange(-1.0, 1.75 + 1e-9, spacing)
    return np.concatenate(
        [
            np.column_stack([xs, np.full_like(xs, offset), np.full_like(xs, radius)]),
            np.column_stack(
                [xs + spacing / 2, np.full_like(xs, -offset), np.full_like(xs, radius)]
            ),
        ]
    )


def peg_field() -> pathlib.Path:
    """`peg-field.gif`: the book's robot (N = 10, l = 0.07 m, m = 1 kg) on isotropic viscous
    ground (c_t = c_n = 3 N s/m, on which open ground gives it no thrust: p'' = -(c/m) p'),
    under `LinearisingPD(20, 5)` and lateral undulation (0.4 rad, 2 rad/s, 0.6 rad),
    straight at rest at x = 1 m heading towards -x, crossing two staggered rows of pegs
    (`peg_field_layout`), with the pegs' contact forces; past the last pegs it stops.

    The amplitude is 0.4 rad, not the 0.5 rad of `tests/test_environment.py`: neither body
    wave fits between the rows, but at 0.5 rad the body, wedged between them, works its way
    out sideways within the first period and never crosses the field; at 0.4 rad it weaves
    through the pegs to the far end."""
    environment = js.Environment(pegs=peg_field_layout())
    robot = js.SnakeRobot(10, 0.07, 1.0, js.ViscousFriction(3.0, 3.0), environment=environment)
    gait = js.LateralUndulation(amplitude=0.4, angular_frequency=2.0, phase_shift=0.6)
    controller = js.LinearisingPD(kp=20.0, kd=5.0)
    n = robot.n_links
    x0 = jnp.zeros(2 * n + 4).at[:n].set(math.pi).at[n].set(1.0)  # towards -x, CM at x = 1
    t1 = 12.0
    ts = jnp.linspace(0.0, t1, 121)
    trajectory = js.simulate(robot, gait, controller, t1, x0=x0, ts=ts)
    position = np.asarray(trajectory.position)
    gaps = jax.vmap(lambda x: js.kinematics.contact_gaps(robot, x))(trajectory.x)
    forces = np.linalg.norm(np.asarray(trajectory.contact_forces()), axis=-1)
    print(
        f"CM from {position[0].round(3)} to {position[-1].round(3)} m in {t1:g} s; "
        f"deepest penetration {-float(jnp.min(gaps)) * 1e3:.1f} mm, "
        f"largest mean contact force {forces.max():.0f} N"
    )
    path = IMAGES / "peg-field.gif"
    frames = jsplot.animate(
        trajectory, path, fps=8, max_frames=61, dpi=80, view="fixed", figsize=(8.0, 3.4)
    )
    print(f"{frames} frames, {path.stat().st_size / 1e6:.2f} MB")
    return path


FIGURES = {"stick-slip": stick_slip, "peg-field": peg_field}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help=f"figures to draw: {', '.join(FIGURES)}")
    names = parser.parse_args(argv).names or list(FIGURES)
    for name in names:
        if name not in FIGURES:
            parser.error(f"unknown figure {name!r}; choose from {', '.join(FIGURES)}")
    for name in names:
        path = FIGURES[name]()
        print(f"wrote docs/images/{path.name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
