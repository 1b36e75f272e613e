"""The contact forces of a rollout among obstacles over time: per obstacle, the load it
takes from the robot, or per link, the obstacles' push on it (`jaxsnake.environment`).
"""

from __future__ import annotations

import numpy as np

from .._trajectory import _require_one_rollout
from ._common import _axes, _body_colours

__all__ = ["plot_contact_forces"]

_MAX_LEGEND = 10


def _obstacle_names(environment) -> list[str]:
    pegs = np.asarray(environment.pegs, dtype=float)
    names = [f"peg {k + 1} at ({x:.3g}, {y:.3g}) m" for k, (x, y, _) in enumerate(pegs)]
    return names + [f"wall {k + 1}" for k in range(environment.n_walls)]


def plot_contact_forces(trajectory, ax=None, *, by: str = "obstacle"):
    r"""The magnitude of the contact force over time, one line per obstacle or per link.

    `by="obstacle"`: for each obstacle k (pegs, then walls), $|\sum_i \mathbf F_{ik}|$, the
    total force it exerts on the robot (the load it bears). `by="link"`: for each link i,
    $|\sum_k \mathbf F_{ik}|$, the net push of all obstacles on it. $\mathbf F_{ik}$ is
    the mean force over each interval between save times (`Trajectory.contact_forces()`),
    drawn as a step over that interval. Every obstacle (or link) gets a line; those never
    loaded lie flat at zero in grey, and the legend names the loaded ones (the first
    ten).

    **Arguments:** `trajectory`, one rollout among obstacles, with at least two save
    times; `ax`, an `Axes` or None for a new figure; `by`, `"obstacle"` or `"link"`.

    **Returns:** the `Figure`.
    """
    _require_one_rollout(trajectory, "plot_contact_forces")
    if by not in ("obstacle", "link"):
        raise ValueError(f"by must be 'obstacle' or 'link', got {by!r}")
    robot = trajectory.robot
    if not robot.has_obstacles:
        raise ValueError(
            "plot_contact_forces needs a rollout among obstacles (a robot whose environment "
            "has pegs or walls)"
        )
    ts = np.asarray(trajectory.ts)
    if len(ts) < 2:
        raise ValueError("plot_contact_forces needs a rollout with at least two save times")
    forces = np.asarray(trajectory.contact_forces())  # (T-1, N, K, 2)
    total = forces.sum(axis=1 if by == "obstacle" else 2)  # (T-1, K or N, 2)
    magnitude = np.hypot(total[..., 0], total[..., 1])
    magnitude = np.concatenate([magnitude, magnitude[-1:]])  # the last step reaches ts[-1]
    if by == "obstacle":
        names = _obstacle_names(robot.environment)
        loaded_colours = [f"C{k % 10}" for k in range(len(names))]
    else:
        names = [f"link {i + 1}" for i in range(robot.n_links)]
        loaded_colours = list(_body_colours(robot.n_links))
    figure, ax = _axes(ax, (8.5, 4.0))
    peak = magnitude.max(axis=0)
    legend = 0
    for k, name in enumerate(names):
        loaded = peak[k] > 0
        shown = loaded and legend < _MAX_LEGEND
        legend += shown
        ax.plot(
            ts,
            magnitude[:, k],
            drawstyle="steps-post",
            color=loaded_colours[k] if loaded else "0.75",
            lw=1.2 if loaded else 0.8,
            label=name if shown else None,
            zorder=2 if loaded else 1,
        )
    count = int(np.sum(peak > 0))
    what = "obstacle on the robot" if by == "obstacle" else "obstacles on each link"
    ax.set_title(
        f"Contact force of each {what}, mean over each save interval "
        f"({count} of {len(names)} loaded)"
    )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("contact force (N)")
    ax.grid(True, alpha=0.3)
    if legend:
        title = None if count <= _MAX_LEGEND else f"first {_MAX_LEGEND} of {count} loaded"
        ax.legend(
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
            fontsize="small",
            frameon=False,
            title=title,
            title_fontsize="small",
        )
    return figure
