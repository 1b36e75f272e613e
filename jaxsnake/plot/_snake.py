"""The robot drawn: its links, joints, head, CM, heading arrow and, optionally, the
friction force on each link, as Matplotlib artists that move to a new configuration
(shared by still pictures and animations); among obstacles, each link's capsule and its
environment (`_environment.py`).
"""

from __future__ import annotations

import numpy as np
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.patches import FancyArrowPatch

from ..kinematics import friction_forces, heading, link_positions
from ._environment import (
    _ContactArrows,
    _EnvironmentArtists,
    _wall_frame,
    contact_arrow_scale,
    contact_points,
    nearby_peg_extents,
)

__all__ = ["draw_snake"]

_LINK_WIDTH = 3.5
_CAPSULE_ARC = np.linspace(-0.5 * np.pi, 0.5 * np.pi, 12)


def _link_ends(theta, X, Y, l):
    """Tail and head ends of every link: two arrays of shape (..., N, 2)."""
    direction = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    centre = np.stack([X, Y], axis=-1)
    return centre - l * direction, centre + l * direction


def _capsules(theta, X, Y, l, w):
    """Each link's capsule outline, half-width `w` about the segment between its ends:
    shape (N, 24, 2)."""
    tails, heads = _link_ends(theta, X, Y, l)
    head_arc = theta[:, None] + _CAPSULE_ARC  # (N, 12), about the head end
    tail_arc = head_arc + np.pi
    outline = np.concatenate(
        [
            heads[:, None] + w * np.stack([np.cos(head_arc), np.sin(head_arc)], axis=-1),
            tails[:, None] + w * np.stack([np.cos(tail_arc), np.sin(tail_arc)], axis=-1),
        ],
        axis=1,
    )
    return outline


class _SnakeArtists:
    """The artists of one drawn robot; `update` moves them to a new configuration. With a
    `capsule_width` w, each link is also drawn as its contact capsule, half-width w."""

    def __init__(
        self,
        ax,
        l,
        total_length,
        *,
        color,
        alpha,
        show_heading,
        label,
        zorder=3.0,
        capsule_width=None,
    ):
        self.ax, self.l, self.total_length = ax, l, total_length
        self.capsule_width = capsule_width
        self.capsules = None
        if capsule_width is not None:
            self.capsules = PolyCollection(
                [],
                facecolors=[color],
                edgecolors=[color],
                linewidths=0.8,
                alpha=0.3 * alpha,
                zorder=zorder - 0.05,
                gid="capsules",
            )
            ax.add_collection(self.capsules, autolim=False)
        self.links = LineCollection(
            [],
            colors=[color],
            linewidths=_LINK_WIDTH if capsule_width is None else 1.5,
            alpha=alpha,
            capstyle="round",
            zorder=zorder,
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
        extra = [a for a in (self.capsules, self.arrow, self.forces) if a is not None]
        return [self.links, self.joints, self.head, self.centre, *extra]

    def update(self, theta, X, Y, p, heading_angle, forces=None, force_scale=None):
        tails, heads = _link_ends(theta, X, Y, self.l)
        self.links.set_segments(np.stack([tails, heads], axis=1))
        if self.capsules is not None:
            self.capsules.set_verts(_capsules(theta, X, Y, self.l, self.capsule_width))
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


def _capsule_width(robot) -> float | None:
    """The links' capsule half-width among obstacles, None elsewhere (nothing to touch)."""
    if not robot.has_obstacles:
        return None
    return float(np.asarray(robot.environment.link_half_width))


def _check_contact_forces(robot, contact_forces, name: str = "contact_forces") -> np.ndarray:
    if not robot.has_obstacles:
        raise ValueError(f"{name} needs a robot whose environment has obstacles")
    forces = np.asarray(contact_forces, dtype=float)
    shape = (robot.n_links, robot.environment.n_obstacles, 2)
    if forces.shape != shape:
        raise ValueError(
            f"{name} must have shape (N, K, 2) = {shape} (one row of "
            f"Trajectory.contact_forces()), got {forces.shape}"
        )
    return forces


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
    show_environment: bool = True,
    contact_forces=None,
    contact_scale: float | None = None,
):
    r"""Draw the robot in state `x` on `ax`.

    Links are segments from each link CM $\pm l(\cos\theta_i, \sin\theta_i)$ (2.11), joints
    white dots, the head (link N) a filled dot, the CM a cross and the heading $\bar\theta$
    (2.2) an arrow from the CM, 0.3 robot lengths long. A robot with an environment
    (`robot.environment`) is drawn in it (`draw_environment`: pegs, walls, a slope's
    downhill arrow); among obstacles each link is also drawn as its capsule, of the
    environment's `link_half_width`, and the view takes in the pegs near the robot.

    **Arguments:**

    - `ax`: a Matplotlib `Axes`.
    - `robot`: the `SnakeRobot`; `x`: its state, shape `(2N+4,)`.
    - `friction_arrows`: also draw the ground friction force on each link (2.16) as an
      arrow from the link's CM; `friction_scale` (m/N) sets their length, by default the
      largest is 0.8 link lengths.
    - `color`, `alpha`, `label`: the links' colour, opacity and legend label.
    - `show_heading`: draw the heading arrow.
    - `show_environment`: draw the robot's environment, if it has one (turn it off to
      draw a second robot in the same environment).
    - `contact_forces`: the force of each obstacle on each link, shape `(N, K, 2)` (N),
      e.g. row `k - 1` of `Trajectory.contact_forces()` for the state at save time k:
      drawn as arrows from the contact points (a peg's nearest point on the capsule, a
      wall's penetrating end), with a scale arrow in the corner; `contact_scale` (m/N)
      sets their length, by default 0.8 link lengths for the 90th percentile of the
      nonzero forces. Arrows are cut at two link lengths: a body wedged between pegs can
      bear forces far above the rest.

    **Returns:** the `LineCollection` of the links.
    """
    x = np.asarray(x, dtype=float)
    n = robot.n_links
    X, Y = (np.asarray(a) for a in link_positions(robot, x))
    l = float(robot.half_length)
    environment = robot.environment
    if contact_forces is not None:
        contact_forces = _check_contact_forces(robot, contact_forces)
    snake = _SnakeArtists(
        ax,
        l,
        2 * n * l,
        color=color,
        alpha=alpha,
        show_heading=show_heading,
        label=label,
        capsule_width=_capsule_width(robot),
    )
    forces = scale = None
    if friction_arrows:
        forces = tuple(np.asarray(f) for f in friction_forces(robot, x))
        scale = _force_scale(float(np.max(np.hypot(*forces))), l, friction_scale)
    snake.update(x[:n], X, Y, x[n : n + 2], float(heading(robot, x)), forces, scale)
    ends = np.concatenate(_link_ends(x[:n], X, Y, l))
    ax.update_datalim(ends)
    if forces is not None:  # the arrows' tips too
        ax.update_datalim(np.stack([X + scale * forces[0], Y + scale * forces[1]], axis=1))
    if environment is not None:
        low, high = ends.min(axis=0), ends.max(axis=0)
        near = nearby_peg_extents(environment, low, high, 4 * l)
        if len(near):
            ax.update_datalim(near)
        if show_environment:
            _EnvironmentArtists(ax, environment, *_wall_frame(low - 4 * l, high + 4 * l))
    if contact_forces is not None:
        arrows = _ContactArrows(
            ax,
            *contact_arrow_scale(contact_forces, l, contact_scale),
            l,
            zorder=snake.links.get_zorder() + 0.6,
        )
        arrows.update(contact_points(robot, x[None])[0], contact_forces)
    ax.autoscale_view()
    return snake.links
