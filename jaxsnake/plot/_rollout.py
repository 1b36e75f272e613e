r"""Pictures of one rollout: the CM path with the robot at a few instants, the joints
tracking their references, the torques and actuator power, and one page with all three.

Angles are shown in degrees, times in s, lengths in m, torques in N m and powers in W.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .._trajectory import _require_one_rollout, summary_metrics
from ..kinematics import friction_forces
from ._common import (
    _body_colours,
    _colormap,
    _drawn_joints,
    _joints_phrase,
    _rollout_arrays,
    _snapshot_indices,
    new_figure,
)
from ._environment import (
    _ContactArrows,
    _EnvironmentArtists,
    _wall_frame,
    contact_arrow_scale,
    contact_points,
    frame_contact_forces,
    nearby_peg_extents,
)
from ._snake import _capsule_width, _force_scale, _link_ends, _SnakeArtists

__all__ = ["plot_path", "plot_joint_tracking", "plot_torques_and_power", "summary_figure"]


def plot_path(
    trajectory,
    ax=None,
    n_snapshots: int = 6,
    *,
    friction_arrows: bool = False,
    cmap: str = "viridis",
    contact_arrows: bool = True,
    contact_scale: float | None = None,
):
    """The CM path of a rollout and the robot drawn at `n_snapshots` evenly spaced instants,
    its colour and opacity growing with time, on equal axes; the heading arrow is drawn on
    the last snapshot, and `friction_arrows` adds the friction force on each link.

    A robot with an environment is drawn in it (`draw_environment`); among obstacles the
    links are drawn as their capsules, the view takes in the pegs near the motion, and
    `contact_arrows` draws the obstacles' forces on the links at the contact points: at
    the snapshot of save time k, row k - 1 of `Trajectory.contact_forces()` (the mean
    force since the previous save time; row 0 at the first), to the common scale
    `contact_scale` (m/N; by default 0.8 link lengths for the 90th percentile of the
    nonzero forces shown), with a scale arrow; arrows are cut at two link lengths.

    **Returns:** the `Figure`.
    """
    _require_one_rollout(trajectory, "plot_path")
    data = _rollout_arrays(trajectory)
    ts, theta, X, Y, p = (data[k] for k in ("ts", "theta", "X", "Y", "p"))
    robot = trajectory.robot
    environment = robot.environment
    l = float(robot.half_length)
    indices = _snapshot_indices(len(ts), n_snapshots)
    ends = np.concatenate(
        [a.reshape(-1, 2) for a in _link_ends(theta[indices], X[indices], Y[indices], l)] + [p]
    )
    motion_low, motion_high = ends.min(axis=0), ends.max(axis=0)
    if environment is not None:
        near = nearby_peg_extents(environment, motion_low, motion_high, 4 * l)
        ends = np.concatenate([ends, near]) if len(near) else ends
    low, high = ends.min(axis=0), ends.max(axis=0)
    if ax is None:  # a figure shaped like the motion (within limits), legend on the right
        width, height = np.maximum(high - low, 4 * l) * 1.1
        axes_width = 7.0
        axes_height = axes_width * float(np.clip(height / width, 0.3, 1.0))
        figure = new_figure((axes_width + 2.3, axes_height + 1.1))
        ax = figure.add_subplot()
    else:
        figure = ax.figure
    ax.plot(p[:, 0], p[:, 1], color="0.35", lw=1.0, ls="--", label="CM path", zorder=2)
    ax.plot(*p[0], "o", color="0.35", ms=4, zorder=2)
    colours = _colormap(cmap)(np.linspace(0.1, 0.85, len(indices)))
    alphas = np.linspace(0.35, 1.0, len(indices)) if len(indices) > 1 else [1.0]
    force_list = scale = None
    if friction_arrows:
        force_list = [
            tuple(np.asarray(f) for f in friction_forces(robot, trajectory.x[i])) for i in indices
        ]
        scale = _force_scale(max(float(np.max(np.hypot(*f))) for f in force_list), l, None)
    if environment is not None:
        _EnvironmentArtists(ax, environment, *_wall_frame(low - 4 * l, high + 4 * l))
    arrows = None
    if contact_arrows and robot.has_obstacles:
        contacts = frame_contact_forces(trajectory)[indices]
        points = contact_points(robot, trajectory.x[indices])
        contact_scale, reference = contact_arrow_scale(contacts, l, contact_scale)
        arrows = [
            _ContactArrows(
                ax,
                contact_scale,
                reference,
                l,
                zorder=3.6 + 0.01 * k,
                key=k == len(indices) - 1,
            )
            for k in range(len(indices))
        ]
    for k, (i, colour, alpha) in enumerate(zip(indices, colours, alphas, strict=True)):
        snake = _SnakeArtists(
            ax,
            l,
            2 * robot.n_links * l,
            color=colour,
            alpha=float(alpha),
            show_heading=k == len(indices) - 1,
            label=f"t = {ts[i]:.3g} s",
            zorder=3 + 0.01 * k,
            capsule_width=_capsule_width(robot),
        )
        forces = None if force_list is None else force_list[k]
        snake.update(theta[i], X[i], Y[i], p[i], data["heading"][i], forces, scale)
        if arrows is not None:
            arrows[k].update(points[k], contacts[k])
    ax.update_datalim(ends)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.margins(0.04)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"CM path and the robot at {len(indices)} instants (head: large dot)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", frameon=False)
    return figure


def _joint_selection(n_joints: int, joints):
    if joints is None:
        return sorted({int(j) for j in np.round(np.linspace(0, n_joints - 1, min(n_joints, 3)))})
    joints = [int(j) for j in joints]
    for j in joints:
        if not 0 <= j < n_joints:
            raise ValueError(f"joints must be indices in [0, {n_joints - 1}], got {j}")
    return joints


def plot_joint_tracking(trajectory, gait, ax=None, *, joints: Sequence[int] | None = None):
    r"""Joint angles $\phi_i$ (solid) against the gait's references $\phi_{i,ref}$ (dashed).

    Without `ax`, a second panel below shows the tracking error $\phi_i - \phi_{i,ref}$ of
    every joint (of 100 evenly spaced ones on a longer robot).

    **Arguments:**

    - `trajectory`: one rollout; `gait`: the gait it tracked.
    - `ax`: an `Axes` for the angles alone, or None for a new two-panel figure.
    - `joints`: the (0-based) joints to show; by default the first, middle and last.

    **Returns:** the `Figure`.
    """
    _require_one_rollout(trajectory, "plot_joint_tracking")
    data = _rollout_arrays(trajectory, gait)
    ts = data["ts"]
    phi, phi_ref = np.degrees(data["phi"]), np.degrees(data["phi_ref"])
    n_joints = phi.shape[1]
    joints = _joint_selection(n_joints, joints)
    if ax is None:
        figure = new_figure((8.5, 5.5))
        ax, ax_error = figure.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    else:
        figure, ax_error = ax.figure, None
    for k, j in enumerate(joints):
        colour = f"C{k % 10}"
        ax.plot(ts, phi[:, j], color=colour, lw=1.5, label=f"joint {j + 1}")
        ax.plot(ts, phi_ref[:, j], color=colour, lw=1.0, ls="--", alpha=0.9)
    ax.plot([], [], color="0.3", lw=1.0, ls="--", label="reference")
    ax.set_ylabel("joint angle φ (deg)")
    ax.set_title(
        f"Joint angles (solid) and references (dashed), {len(joints)} of {n_joints} joints"
    )
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", frameon=False)
    if ax_error is not None:
        drawn = _drawn_joints(n_joints)
        error = phi[:, drawn] - phi_ref[:, drawn]
        for k, colour in enumerate(_body_colours(n_joints)[drawn]):
            ax_error.plot(ts, error[:, k], color=colour, lw=0.9)
        ax_error.set_ylabel("φ − φref (deg)")
        ax_error.set_xlabel("time (s)")
        ax_error.set_title(
            f"Tracking error of {_joints_phrase(drawn, n_joints)} (tail → head: dark → light)"
        )
        ax_error.grid(True, alpha=0.3)
    else:
        ax.set_xlabel("time (s)")
    return figure


def plot_torques_and_power(trajectory, axes=None):
    r"""The joint torques $u_i$ and the actuator power, net $\mathbf u^T\dot\phi$ and absolute
    $\sum_i|u_i\dot\phi_i|$, with the mean absolute power over the rollout. The torques of
    every joint are drawn (of 100 evenly spaced ones on a longer robot); the
    power sums over all of them.

    **Arguments:** `trajectory`, one rollout; `axes`, two `Axes` (torques, power) or None.

    **Returns:** the `Figure`.
    """
    _require_one_rollout(trajectory, "plot_torques_and_power")
    if axes is None:
        figure = new_figure((8.5, 5.5))
        ax_u, ax_p = figure.subplots(2, 1, sharex=True)
    else:
        ax_u, ax_p = axes
        figure = ax_u.figure
    data = _rollout_arrays(trajectory)
    ts, u, phi_dot = data["ts"], data["u"], data["phi_dot"]
    n_joints = u.shape[1]
    drawn = _drawn_joints(n_joints)
    for j, colour in zip(drawn, _body_colours(n_joints)[drawn], strict=True):
        ax_u.plot(ts, u[:, j], color=colour, lw=1.0, label=f"joint {j + 1}")
    ax_u.set_ylabel("joint torque u (N m)")
    shown = "" if len(drawn) == n_joints else f", {_joints_phrase(drawn, n_joints)}"
    ax_u.set_title(f"Joint torques (tail → head: dark → light{shown})")
    ax_u.grid(True, alpha=0.3)
    if n_joints <= 10:
        ax_u.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", frameon=False)
    power = u * phi_dot
    ax_p.plot(ts, power.sum(axis=1), color="tab:blue", lw=1.0, label="net uᵀφ̇")
    ax_p.plot(ts, np.abs(power).sum(axis=1), color="tab:orange", lw=1.0, label="absolute Σ|uᵢφ̇ᵢ|")
    if len(ts) > 1:
        mean = float(trajectory.mean_power())
        ax_p.axhline(
            mean,
            color="tab:red",
            ls="--",
            lw=1.0,
            label=f"mean absolute,\nwhole rollout:\n{mean:.3g} W",
        )
    ax_p.set_ylabel("actuator power (W)")
    ax_p.set_xlabel("time (s)")
    ax_p.set_title("Actuator power")
    ax_p.grid(True, alpha=0.3)
    ax_p.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", frameon=False)
    return figure


def summary_figure(trajectory, gait, *, periods: float = 2.0):
    """One page on a rollout: path and snapshots, joint tracking, torques and power, titled
    with the average forward velocity, mean power and cost of transport of `summary_metrics`.

    **Returns:** the `Figure`.
    """
    _require_one_rollout(trajectory, "summary_figure")
    figure = new_figure((16.0, 9.0))
    grid = figure.add_gridspec(2, 3, height_ratios=(1.0, 1.2))
    plot_path(trajectory, figure.add_subplot(grid[0, :]))
    plot_joint_tracking(trajectory, gait, figure.add_subplot(grid[1, 0]))
    ax_u = figure.add_subplot(grid[1, 1])
    ax_p = figure.add_subplot(grid[1, 2])
    plot_torques_and_power(trajectory, (ax_u, ax_p))
    ax_u.set_xlabel("time (s)")
    if ax_u.get_legend() is not None:
        ax_u.get_legend().remove()
    metrics = summary_metrics(trajectory, periods)
    figure.suptitle(
        f"{trajectory.n_links}-link robot: average forward velocity "
        f"{metrics['average_forward_velocity']:.3g} m/s, mean power {metrics['mean_power']:.3g} W, "
        f"cost of transport {metrics['cost_of_transport']:.3g} ({metrics['window']})"
    )
    return figure
