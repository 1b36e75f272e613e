"""Draw the README gallery's figures that no command writes, into `docs/images/`.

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


def stick_slip() -> None:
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
    jsplot.save_figure(figure, IMAGES / "stick-slip.png", dpi=110)


FIGURES = {"stick-slip": stick_slip}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help=f"figures to draw: {', '.join(FIGURES)}")
    names = parser.parse_args(argv).names or list(FIGURES)
    for name in names:
        if name not in FIGURES:
            parser.error(f"unknown figure {name!r}; choose from {', '.join(FIGURES)}")
    for name in names:
        FIGURES[name]()
        print(f"wrote docs/images/{name}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
