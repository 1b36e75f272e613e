"""The robot drawn: its links, joints, head, CM, heading arrow and, optionally, the
friction force on each link, as Matplotlib artists that move to a new configuration
(shared by still pictures and animations).
"""

from __future__ import annotations

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.patches import FancyArrowPatch

from ..kinematics import friction_forces, heading, link_positions

__all__ = ["draw_snake"]

_LINK_WIDTH = 3.5


def _link_ends(theta, X, Y, l):
    """Tail and head ends of every link: two arrays of shape (..., N, 2)."""
    direction = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    centre = np.stack([X, Y], axis=-1)
    return centre - l * direction, centre + l * direction


class _SnakeArtists:
    """The artists of one drawn robot; `update` moves them to a new configuration."""

    def __init__(self, ax, l, total_length, *, color, alpha, show_heading, label, zorder=3.0):
        self.ax, self.l, self.total_length = ax, l, total_length
        self.links = LineCollection(
            [], colors=[color], linewidths=_LINK_WIDTH, alpha=alpha, capstyle="round", zorder=zorder
        )
        self.links.set_label(label)
        ax.add_collection(self.links, autolim=False)
        (self.joints,) = ax.plot(
            [], [], "o", ms=3.0, mfc="white", mec=color, mew=0.8, alpha=alpha, zorder=zorder + 0.1
        )
        (self.head,) = ax.plot(
            [], [], "o", ms=6.0, color=color, mec="black", mew=0.6, alpha=alpha, zorder=zorder + 0.2
        )
        (self.centre,) = ax.plot(
            [], [], "+", ms=8, mew=1.5, color="black", alpha=alpha, zorder=zorder + 0.3
        )
        self.arrow = None
        if show_heading:
            self.arrow = FancyArrowPatch(
                (0, 0),
                (0, 0),
                arrowstyle="-|>",
                mutation_scale=12,
                color="black",
                lw=1.2,
                alpha=alpha,
                zorder=zorder + 0.4,
            )
            ax.add_artist(self.arrow)  # not add_patch: the placeholder must not set limits
        self.forces = None

    @property
    def artists(self):
        extra = [a for a in (self.arrow, self.forces) if a is not None]
        return [self.links, self.joints, self.head, self.centre, *extra]

    def update(self, theta, X, Y, p, heading_angle, forces=None, force_scale=None):
        tails, heads = _link_ends(theta, X, Y, self.l)
        self.links.set_segments(np.stack([tails, heads], axis=1))
        self.joints.set_data(heads[:-1, 0], heads[:-1, 1])
        self.head.set_data([heads[-1, 0]], [heads[-1, 1]])
        self.centre.set_data([p[0]], [p[1]])
        if self.arrow is not None:
            length = 0.3 * self.total_length
            tip = p + length * np.array([np.cos(heading_angle), np.sin(heading_angle)])
            self.arrow.set_positions(tuple(p), tuple(tip))
        if forces is not None:
            fx, fy = (np.asarray(f) * force_scale for f in forces)
            if self.forces is None:
                self.forces = self.ax.quiver(
                    X,
                    Y,
                    fx,
                    fy,
                    angles="xy",
                    scale_units="xy",
                    scale=1.0,
                    color="tab:red",
                    width=0.004,
                    zorder=self.links.get_zorder() + 0.5,
                )
            else:
                self.forces.set_offsets(np.stack([X, Y], axis=1))
                self.forces.set_UVC(fx, fy)


def _force_scale(largest: float, l: float, scale: float | None) -> float:
    if scale is not None:
        return float(scale)
    return 1.6 * l / largest if largest > 0 else 0.0


def draw_snake(
    ax,
    robot,
    x,
    *,
    friction_arrows: bool = False,
    color="tab:blue",
    alpha: float = 1.0,
    show_heading: bool = True,
    friction_scale: float | None = None,
    label: str | None = None,
):
    r"""Draw the robot in state `x` on `ax`.

    Links are segments from each link CM $\pm l(\cos\theta_i, \sin\theta_i)$ (2.11), joints
    white dots, the head (link N) a filled dot, the CM a cross and the heading $\bar\theta$
    (2.2) an arrow from the CM, 0.3 robot lengths long.

    **Arguments:**

    - `ax`: a Matplotlib `Axes`.
    - `robot`: the `SnakeRobot`; `x`: its state, shape `(2N+4,)`.
    - `friction_arrows`: also draw the ground friction force on each link (2.16) as an
      arrow from the link's CM; `friction_scale` (m/N) sets their length, by default the
      largest is 0.8 link lengths.
    - `color`, `alpha`, `label`: the links' colour, opacity and legend label.
    - `show_heading`: draw the heading arrow.

    **Returns:** the `LineCollection` of the links.
    """
    x = np.asarray(x, dtype=float)
    n = robot.n_links
    X, Y = (np.asarray(a) for a in link_positions(robot, x))
    l = float(robot.half_length)
    snake = _SnakeArtists(
        ax, l, 2 * n * l, color=color, alpha=alpha, show_heading=show_heading, label=label
    )
    forces = scale = None
    if friction_arrows:
        forces = tuple(np.asarray(f) for f in friction_forces(robot, x))
        scale = _force_scale(float(np.max(np.hypot(*forces))), l, friction_scale)
    snake.update(x[:n], X, Y, x[n : n + 2], float(heading(robot, x)), forces, scale)
    ax.update_datalim(np.concatenate(_link_ends(x[:n], X, Y, l)))
    if forces is not None:  # the arrows' tips too
        ax.update_datalim(np.stack([X + scale * forces[0], Y + scale * forces[1]], axis=1))
    ax.autoscale_view()
    return snake.links
