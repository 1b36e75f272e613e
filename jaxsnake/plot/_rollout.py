r"""Pictures and animations of rollouts and sweeps, with Matplotlib.

Every function draws on a Matplotlib `Axes` it is given, or makes its own
`matplotlib.figure.Figure` (rendered by the Agg backend, without `pyplot`, so that nothing
here changes the backend of an interactive session) and returns it. `save_figure` and
`animate` write files atomically: to a temporary file in the destination's directory, then
`os.replace`.

Angles are shown in degrees, times in s, lengths in m, torques in N m and powers in W.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import TwoSlopeNorm
from matplotlib.figure import Figure
from matplotlib.patches import FancyArrowPatch, Rectangle

from .._files import atomic_path
from ..gaits import as_gait
from ..kinematics import friction_forces, heading, link_positions

__all__ = [
    "new_figure",
    "save_figure",
    "draw_snake",
    "plot_path",
    "plot_joint_tracking",
    "plot_torques_and_power",
    "animate",
    "plot_sweep_heatmap",
    "plot_sweep_line",
    "summary_figure",
    "summary_metrics",
    "steady_window",
]

# Long names and units of the variables of `jaxsnake.sweep.grid_sweep`.
VARIABLES = {
    "average_forward_velocity": ("average forward velocity", "m/s"),
    "average_speed": ("average speed", "m/s"),
    "mean_power": ("mean actuator power", "W"),
    "cost_of_transport": ("cost of transport", "1"),
    "final_x": ("final CM x", "m"),
    "final_y": ("final CM y", "m"),
    "success": ("rollout succeeded", "1"),
}

# Units of the parameters a sweep can vary.
PARAMETERS = {
    "amplitude": "rad",
    "angular_frequency": "rad/s",
    "phase_shift": "rad",
    "offset": "rad",
    "ct": "N s/m",
    "cn": "N s/m",
    "mu_t": "1",
    "mu_n": "1",
    "mu_forward": "1",
    "mu_backward": "1",
    "mu_normal": "1",
    "g": "m/s²",
    "smoothing": "m/s",
    "half_length": "m",
    "mass": "kg",
    "inertia": "kg m²",
    "gain": "1",
    "heading": "rad",
    "max_torque": "N m",
}

_LINK_WIDTH = 3.5


# ----------------------------------------------------------------------------------------
# Figures and files
# ----------------------------------------------------------------------------------------


def new_figure(figsize=(6.4, 4.8), **kwargs) -> Figure:
    """A `Figure` with constrained layout, drawn by the Agg backend (no `pyplot`)."""
    figure = Figure(figsize=figsize, layout="constrained", **kwargs)
    FigureCanvasAgg(figure)
    return figure


def save_figure(figure: Figure, path: str | os.PathLike, *, dpi: float = 150, **kwargs) -> None:
    """Save `figure` to `path` (format from its suffix: .png, .pdf, .svg, ...), atomically."""
    path = os.fspath(path)
    fmt = os.path.splitext(path)[1].lstrip(".").lower() or "png"
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format=fmt, dpi=dpi, **kwargs)


def _axes(ax, figsize=(6.4, 4.8)):
    if ax is None:
        figure = new_figure(figsize)
        return figure, figure.add_subplot()
    return ax.figure, ax


def _single(trajectory, name: str):
    if np.ndim(trajectory.x) != 2:
        raise ValueError(
            f"{name} draws one rollout, got a batch of {np.shape(trajectory.x)[0]}; select one "
            "with jax.tree_util.tree_map(lambda a: a[i] if eqx.is_array(a) else a, trajectory)"
        )


def _colormap(name):
    import matplotlib

    return matplotlib.colormaps[name]


def _body_colours(n: int):
    """One colour per joint or link, tail (dark) to head (light)."""
    return _colormap("viridis")(np.linspace(0.0, 0.9, n))


@eqx.filter_jit
def _rollout_data(trajectory, gait):
    X, Y = trajectory.link_positions()
    phi, phi_dot = trajectory.joint_angles()
    data = {
        "ts": trajectory.ts,
        "theta": trajectory.theta,
        "X": X,
        "Y": Y,
        "p": trajectory.position,
        "heading": trajectory.heading(),
        "phi": phi,
        "phi_dot": phi_dot,
        "u": trajectory.u,
    }
    if gait is not None:
        robot = trajectory.robot
        data["phi_ref"] = jax.vmap(lambda t, x: gait.reference(t, robot, x)[0])(
            trajectory.ts, trajectory.x
        )
    return data


def _rollout_arrays(trajectory, gait=None) -> dict:
    """NumPy arrays of one rollout, from one compiled call: ts, theta, link CMs X and Y,
    p, heading, phi, phi_dot, u and, given the gait, its references phi_ref."""
    gait = None if gait is None else as_gait(gait)
    return {k: np.asarray(v) for k, v in _rollout_data(trajectory, gait).items()}


# ----------------------------------------------------------------------------------------
# The robot
# ----------------------------------------------------------------------------------------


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


def _snapshot_indices(count: int, n: int) -> np.ndarray:
    n = max(1, min(int(n), count))
    return np.unique(np.round(np.linspace(0, count - 1, n)).astype(int))


def plot_path(
    trajectory,
    ax=None,
    n_snapshots: int = 6,
    *,
    friction_arrows: bool = False,
    cmap: str = "viridis",
):
    """The CM path of a rollout and the robot drawn at `n_snapshots` evenly spaced instants,
    its colour and opacity growing with time, on equal axes; the heading arrow is drawn on
    the last snapshot, and `friction_arrows` adds the friction force on each link.

    **Returns:** the `Figure`.
    """
    _single(trajectory, "plot_path")
    data = _rollout_arrays(trajectory)
    ts, theta, X, Y, p = (data[k] for k in ("ts", "theta", "X", "Y", "p"))
    robot = trajectory.robot
    l = float(robot.half_length)
    indices = _snapshot_indices(len(ts), n_snapshots)
    ends = np.concatenate(
        [a.reshape(-1, 2) for a in _link_ends(theta[indices], X[indices], Y[indices], l)] + [p]
    )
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
        )
        forces = None if force_list is None else force_list[k]
        snake.update(theta[i], X[i], Y[i], p[i], data["heading"][i], forces, scale)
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
    every joint.

    **Arguments:**

    - `trajectory`: one rollout; `gait`: the gait it tracked.
    - `ax`: an `Axes` for the angles alone, or None for a new two-panel figure.
    - `joints`: the (0-based) joints to show; by default the first, middle and last.

    **Returns:** the `Figure`.
    """
    _single(trajectory, "plot_joint_tracking")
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
        error = phi - phi_ref
        for j, colour in enumerate(_body_colours(n_joints)):
            ax_error.plot(ts, error[:, j], color=colour, lw=0.9)
        ax_error.set_ylabel("φ − φref (deg)")
        ax_error.set_xlabel("time (s)")
        ax_error.set_title(f"Tracking error of all {n_joints} joints (tail → head: dark → light)")
        ax_error.grid(True, alpha=0.3)
    else:
        ax.set_xlabel("time (s)")
    return figure


def plot_torques_and_power(trajectory, axes=None):
    r"""The joint torques $u_i$ and the actuator power, net $\mathbf u^T\dot\phi$ and absolute
    $\sum_i|u_i\dot\phi_i|$, with the mean absolute power over the rollout.

    **Arguments:** `trajectory`, one rollout; `axes`, two `Axes` (torques, power) or None.

    **Returns:** the `Figure`.
    """
    _single(trajectory, "plot_torques_and_power")
    if axes is None:
        figure = new_figure((8.5, 5.5))
        ax_u, ax_p = figure.subplots(2, 1, sharex=True)
    else:
        ax_u, ax_p = axes
        figure = ax_u.figure
    data = _rollout_arrays(trajectory)
    ts, u, phi_dot = data["ts"], data["u"], data["phi_dot"]
    n_joints = u.shape[1]
    for j, colour in enumerate(_body_colours(n_joints)):
        ax_u.plot(ts, u[:, j], color=colour, lw=1.0, label=f"joint {j + 1}")
    ax_u.set_ylabel("joint torque u (N m)")
    ax_u.set_title("Joint torques (tail → head: dark → light)")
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


# ----------------------------------------------------------------------------------------
# Animation
# ----------------------------------------------------------------------------------------


def _nice_step(span: float, count: int = 10) -> float:
    """A 1-2-5 grid spacing giving about `count` lines over `span`."""
    raw = span / count
    power = 10.0 ** math.floor(math.log10(raw))
    return next(m * power for m in (1, 2, 5, 10) if m * power >= raw)


def animate(
    trajectory,
    path: str | os.PathLike,
    *,
    fps: float = 20,
    max_frames: int = 120,
    dpi: float = 80,
    friction_arrows: bool = False,
    view: str = "auto",
    figsize=(6.4, 4.8),
) -> int:
    """Write an animation of a rollout: a GIF, or an MP4 when `ffmpeg` is installed.

    Frames are at save times, evenly thinned to at most `max_frames`; the rollout plays in
    `frames / fps` seconds. Frames are drawn by blitting, and the file is written atomically.

    **Arguments:**

    - `trajectory`: one rollout; `path`: a `.gif` or `.mp4` file.
    - `fps`: frames per second; `max_frames`: the most frames; `dpi`: the resolution.
    - `friction_arrows`: draw the friction force on each link.
    - `view`: `"fixed"` shows the whole motion in one frame, with axes in m; `"follow"`
      keeps the robot in the middle of a window three robot lengths wide over a grid whose
      spacing is printed; `"auto"` follows when the whole motion would make the robot small.
    - `figsize`: the figure's size in inches.

    **Returns:** the number of frames written.

    **Raises:** `ValueError` for another suffix or bad options; `RuntimeError` for `.mp4`
    when `ffmpeg` is not on `PATH`.
    """
    _single(trajectory, "animate")
    path = os.fspath(path)
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"path must end in .gif or .mp4, got {path!r}")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise RuntimeError(
            "writing an MP4 needs ffmpeg, which is not on PATH; install it or write a .gif"
        )
    if isinstance(max_frames, bool) or not isinstance(max_frames, int) or max_frames < 1:
        raise ValueError(f"max_frames must be a positive integer, got {max_frames!r}")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not fps > 0:
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    if view not in ("auto", "fixed", "follow"):
        raise ValueError(f"view must be 'auto', 'fixed' or 'follow', got {view!r}")

    data = _rollout_arrays(trajectory)
    ts, theta, X, Y, p = (data[k] for k in ("ts", "theta", "X", "Y", "p"))
    robot = trajectory.robot
    l = float(robot.half_length)
    length = 2 * robot.n_links * l
    frames = _snapshot_indices(len(ts), max_frames)
    forces = scale = None
    if friction_arrows:
        fx, fy = eqx.filter_jit(jax.vmap(friction_forces, in_axes=(None, 0)))(robot, trajectory.x)
        forces = np.asarray(fx), np.asarray(fy)
        scale = _force_scale(float(np.max(np.hypot(*forces))), l, None)

    figure = new_figure(figsize)
    ax = figure.add_subplot()
    aspect = figsize[1] / figsize[0]
    ends = np.concatenate([a.reshape(-1, 2) for a in _link_ends(theta, X, Y, l)])
    centre = 0.5 * (ends.min(axis=0) + ends.max(axis=0))
    half = 0.5 * (ends.max(axis=0) - ends.min(axis=0)) + 2 * l
    half = np.maximum(half, [half[1] / aspect, half[0] * aspect])  # fill the frame
    follow = view == "follow" or (view == "auto" and 2 * half[0] > 4 * length)
    if follow:
        half = np.array([1.5 * length, 1.5 * length * aspect])
        spacing = _nice_step(2 * half[0])
        ax.set_xticks([])
        ax.set_yticks([])
        ax.text(
            0.02,
            0.02,
            f"grid {spacing:g} m",
            transform=ax.transAxes,
            fontsize="small",
            color="0.3",
            va="bottom",
        )
        grid = LineCollection([], colors="0.85", linewidths=0.8, zorder=1)
        ax.add_collection(grid, autolim=False)
    else:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(True, alpha=0.3)
        grid = None
    ax.set_xlim(centre[0] - half[0], centre[0] + half[0])
    ax.set_ylim(centre[1] - half[1], centre[1] + half[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_title(f"{robot.n_links}-link snake robot")
    (trail,) = ax.plot([], [], color="0.4", ls="--", lw=1.0, label="CM path")
    snake = _SnakeArtists(ax, l, length, color="tab:blue", alpha=1.0, show_heading=True, label=None)
    clock = ax.text(
        0.98, 0.96, "", transform=ax.transAxes, ha="right", va="top", family="monospace"
    )
    ax.legend(loc="upper left", fontsize="small")

    def draw(i):
        if follow:
            cx, cy = p[i]
            ax.set_xlim(cx - half[0], cx + half[0])
            ax.set_ylim(cy - half[1], cy + half[1])
            xs = np.arange(
                math.floor((cx - half[0]) / spacing), math.ceil((cx + half[0]) / spacing) + 1
            )
            ys = np.arange(
                math.floor((cy - half[1]) / spacing), math.ceil((cy + half[1]) / spacing) + 1
            )
            lines = [[(v * spacing, cy - half[1]), (v * spacing, cy + half[1])] for v in xs]
            lines += [[(cx - half[0], v * spacing), (cx + half[0], v * spacing)] for v in ys]
            grid.set_segments(lines)
        trail.set_data(p[: i + 1, 0], p[: i + 1, 1])
        frame_forces = None if forces is None else (forces[0][i], forces[1][i])
        snake.update(theta[i], X[i], Y[i], p[i], data["heading"][i], frame_forces, scale)
        clock.set_text(f"t = {ts[i]:6.2f} s")

    draw(frames[0])  # create every artist (the friction arrows too) before blitting
    moving = [trail, clock, *snake.artists] + ([grid] if follow else [])
    for artist in moving:
        artist.set_animated(True)
    canvas = figure.canvas
    canvas.draw()
    figure.set_layout_engine("none")  # the layout is fixed from now on
    background = canvas.copy_from_bbox(figure.bbox)
    images = []
    for i in frames:
        draw(i)
        canvas.restore_region(background)
        for artist in sorted(moving, key=lambda a: a.get_zorder()):
            ax.draw_artist(artist)
        images.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())

    with atomic_path(path) as tmp:
        if suffix == ".gif":
            _write_gif(tmp, images, fps)
        else:
            _write_mp4(tmp, images, fps)
    return len(frames)


def _write_gif(path: str, images, fps: float) -> None:
    from PIL import Image

    first = Image.fromarray(images[0]).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
    rest = [
        Image.fromarray(image).quantize(palette=first, dither=Image.Dither.NONE)
        for image in images[1:]
    ]
    first.save(
        path,
        format="GIF",
        save_all=True,
        append_images=rest,
        duration=max(20, int(round(1000 / fps))),
        loop=0,
    )


def _write_mp4(path: str, images, fps: float) -> None:
    height, width, _ = images[0].shape
    command = [
        shutil.which("ffmpeg"),
        "-y",
        "-loglevel",
        "error",
        "-f",
        "rawvideo",
        "-pix_fmt",
        "rgb24",
        "-s",
        f"{width}x{height}",
        "-r",
        f"{fps:g}",
        "-i",
        "-",
        "-vf",
        "pad=ceil(iw/2)*2:ceil(ih/2)*2",
        "-pix_fmt",
        "yuv420p",
        "-vcodec",
        "libx264",
        "-f",
        "mp4",
        path,
    ]
    process = subprocess.run(
        command, input=b"".join(i.tobytes() for i in images), capture_output=True
    )
    if process.returncode != 0:
        raise RuntimeError(f"ffmpeg failed: {process.stderr.decode(errors='replace').strip()}")


# ----------------------------------------------------------------------------------------
# Sweeps
# ----------------------------------------------------------------------------------------


def _label_of_variable(dataset, variable):
    attrs = dataset[variable].attrs
    name, unit = VARIABLES.get(variable, (attrs.get("long_name", variable.replace("_", " ")), None))
    unit = attrs.get("units", unit)
    return f"{name} ({unit})" if unit and unit != "1" else name


def _label_of_parameter(dataset, dim):
    attrs = dataset[dim].attrs if dim in dataset.coords else {}
    unit = attrs.get("units", PARAMETERS.get(dim))
    name = dim.replace("_", " ")
    return f"{name} ({unit})" if unit and unit != "1" else name


def _at_first_of_other_dims(dataset, variable, keep):
    data = dataset[variable]
    others = [d for d in data.dims if d not in keep]
    fixed = {d: data[d].values[0] if d in data.coords else 0 for d in others}
    selection = {d: 0 for d in others}
    if "success" in dataset and variable != "success":
        ok = dataset["success"].isel(selection)
        data = data.isel(selection).where(ok.astype(bool))
    else:
        data = data.isel(selection)
    note = ", ".join(f"{d} = {float(v):.3g}" for d, v in fixed.items())
    return data, note


def _edges(values):
    values = np.asarray(values, dtype=float)
    if values.size == 1:
        half = 0.5 * (abs(values[0]) if values[0] != 0 else 1.0)
        return np.array([values[0] - half, values[0] + half])
    middle = 0.5 * (values[1:] + values[:-1])
    return np.concatenate([[2 * values[0] - middle[0]], middle, [2 * values[-1] - middle[-1]]])


def _best(variable):
    if variable in ("average_forward_velocity", "average_speed", "final_x"):
        return "max"
    if variable in ("cost_of_transport", "mean_power"):
        return "min"
    return None


def plot_sweep_heatmap(dataset, variable: str, x: str | None = None, y: str | None = None, ax=None):
    """A heatmap of one variable of a `grid_sweep` dataset over two swept parameters.

    Other swept dimensions are held at their first values (named in the title). Failed
    rollouts (`success` false) are left blank; the best cell (fastest, or cheapest for cost
    of transport and power) is starred; small grids carry their values.

    **Arguments:** `dataset`, an `xarray.Dataset`; `variable`, one of its variables; `x`,
    `y`, the dimensions on the axes (by default its first two); `ax`, an `Axes` or None.

    **Returns:** the `Figure`.
    """
    if variable not in dataset:
        raise ValueError(f"variable must be one of {list(dataset.data_vars)}, got {variable!r}")
    dims = list(dataset[variable].dims)
    if len(dims) < 2:
        raise ValueError(f"a heatmap needs two swept dimensions; {variable} has {dims}")
    x = dims[0] if x is None else x
    y = next(d for d in dims if d != x) if y is None else y
    for name, value in (("x", x), ("y", y)):
        if value not in dims:
            raise ValueError(f"{name} must be one of the dimensions {dims}, got {value!r}")
    if x == y:
        raise ValueError(f"x and y must differ, got {x!r} twice")
    figure, ax = _axes(ax, figsize=(6.4, 5.0))
    data, note = _at_first_of_other_dims(dataset, variable, (x, y))
    z = np.asarray(data.transpose(y, x).values, dtype=float)
    xs, ys = np.asarray(data[x].values, float), np.asarray(data[y].values, float)
    finite = z[np.isfinite(z)]
    norm, cmap = None, "viridis"
    if finite.size and finite.min() < 0 < finite.max():
        norm, cmap = TwoSlopeNorm(vcenter=0.0, vmin=finite.min(), vmax=finite.max()), "RdBu_r"
    mesh = ax.pcolormesh(
        _edges(xs), _edges(ys), np.ma.masked_invalid(z), cmap=cmap, norm=norm, shading="flat"
    )
    colorbar = figure.colorbar(mesh, ax=ax)
    colorbar.set_label(_label_of_variable(dataset, variable))
    if z.size <= 144 and finite.size:
        for iy, yv in enumerate(ys):
            for ix, xv in enumerate(xs):
                if np.isfinite(z[iy, ix]):
                    shade = mesh.cmap(mesh.norm(z[iy, ix]))
                    light = 0.299 * shade[0] + 0.587 * shade[1] + 0.114 * shade[2] > 0.5
                    ax.text(
                        xv,
                        yv,
                        f"{z[iy, ix]:.3g}",
                        ha="center",
                        va="center",
                        fontsize=7,
                        color="black" if light else "white",
                    )
                else:
                    ax.text(xv, yv, "failed", ha="center", va="center", fontsize=7, color="0.3")
    title = VARIABLES.get(variable, (variable.replace("_", " "),))[0].capitalize()
    best = _best(variable)
    if best and finite.size:
        flat = np.nanargmax(z) if best == "max" else np.nanargmin(z)
        iy, ix = np.unravel_index(flat, z.shape)
        xe, ye = _edges(xs), _edges(ys)
        ax.add_patch(
            Rectangle(
                (xe[ix], ye[iy]), xe[ix + 1] - xe[ix], ye[iy + 1] - ye[iy],
                fill=False, edgecolor="red", linewidth=2.0, zorder=4,
            )
        )  # fmt: skip
        title += f"\n{best} {z[iy, ix]:.3g} (red) at {x} = {xs[ix]:.3g}, {y} = {ys[iy]:.3g}"
    if note:
        title += f"\n(at {note})"
    ax.set_xticks(xs if xs.size <= 12 else ax.get_xticks())
    ax.set_yticks(ys if ys.size <= 12 else ax.get_yticks())
    ax.set_xlim(_edges(xs)[[0, -1]])  # the automatic ticks may reach beyond the grid
    ax.set_ylim(_edges(ys)[[0, -1]])
    ax.tick_params(axis="x", labelrotation=45 if xs.size > 6 else 0)
    ax.set_xlabel(_label_of_parameter(dataset, x))
    ax.set_ylabel(_label_of_parameter(dataset, y))
    ax.set_title(title)
    return figure


def plot_sweep_line(dataset, variable: str, x: str | None = None, ax=None):
    """One variable of a `grid_sweep` dataset against one swept parameter (others held at
    their first values); failed rollouts are left out and marked on the axis.

    **Returns:** the `Figure`.
    """
    if variable not in dataset:
        raise ValueError(f"variable must be one of {list(dataset.data_vars)}, got {variable!r}")
    dims = list(dataset[variable].dims)
    x = dims[0] if x is None else x
    if x not in dims:
        raise ValueError(f"x must be one of the dimensions {dims}, got {x!r}")
    figure, ax = _axes(ax, figsize=(6.4, 4.2))
    data, note = _at_first_of_other_dims(dataset, variable, (x,))
    xs = np.asarray(data[x].values, float)
    z = np.asarray(data.values, float)
    ax.plot(xs, z, "o-", color="tab:blue", ms=4)
    failed = ~np.isfinite(z)
    if failed.any():
        ax.plot(
            xs[failed],
            np.full(failed.sum(), np.nanmin(z) if np.isfinite(z).any() else 0.0),
            "x",
            color="tab:red",
            label="failed",
        )
        ax.legend(fontsize="small")
    best = _best(variable)
    if best and np.isfinite(z).any():
        k = np.nanargmax(z) if best == "max" else np.nanargmin(z)
        ax.plot(xs[k], z[k], "*", ms=14, mfc="none", mec="red", mew=1.5)
        ax.annotate(
            f"{best} {z[k]:.3g} at {xs[k]:.3g}",
            (xs[k], z[k]),
            textcoords="offset points",
            xytext=(6, 6),
            fontsize="small",
        )
    ax.margins(x=0.1)
    ax.set_xlabel(_label_of_parameter(dataset, x))
    ax.set_ylabel(_label_of_variable(dataset, variable))
    title = VARIABLES.get(variable, (variable.replace("_", " "),))[0].capitalize()
    ax.set_title(title + (f" (at {note})" if note else ""))
    ax.grid(True, alpha=0.3)
    return figure


# ----------------------------------------------------------------------------------------
# One page
# ----------------------------------------------------------------------------------------


def steady_window(trajectory, periods: float = 2.0):
    """The window over which `summary_metrics` averages: the last `periods` gait periods, or
    the whole rollout when it is shorter or the gait has no period.

    **Returns:** `(t_start, t_end, description)`.
    """
    ts = np.asarray(trajectory.ts)
    t0, t1 = float(ts[0]), float(ts[-1])
    period = float(np.asarray(trajectory.period))
    if math.isfinite(period) and periods * period < t1 - t0:
        start = t1 - periods * period
        return start, t1, f"last {periods:g} gait periods, t = {start:.3g}–{t1:.3g} s"
    return t0, t1, f"whole rollout, t = {t0:.3g}–{t1:.3g} s"


@eqx.filter_jit
def _metrics(trajectory, t_start, t_end):
    velocity = trajectory.average_forward_velocity(t_start=t_start, t_end=t_end)
    return {
        "average_forward_velocity": velocity,
        "average_speed": trajectory.average_speed(t_start, t_end),
        "actuator_energy": trajectory.actuator_energy(t_start, t_end),
        "total_energy": trajectory.actuator_energy(),
        "mean_power": trajectory.mean_power(t_start, t_end),
        "cost_of_transport": trajectory.cost_of_transport(t_start, t_end),
    }


def summary_metrics(trajectory, periods: float = 2.0) -> dict:
    """Figures of merit of one rollout over `steady_window(trajectory, periods)`.

    **Returns:** a dict of floats: `t_start`, `t_end` and `window` (a description);
    `average_forward_velocity` and `average_speed` (m/s); `actuator_energy` (J, absolute,
    over the window) and `total_energy` (J, absolute, over the whole rollout); `mean_power`
    (W, absolute) and `cost_of_transport` (dimensionless), over the window.
    """
    _single(trajectory, "summary_metrics")
    t_start, t_end, window = steady_window(trajectory, periods)
    dtype = trajectory.ts.dtype
    values = _metrics(trajectory, jnp.asarray(t_start, dtype), jnp.asarray(t_end, dtype))
    return {
        "t_start": t_start,
        "t_end": t_end,
        "window": window,
        **{k: float(v) for k, v in values.items()},
    }


def summary_figure(trajectory, gait, *, periods: float = 2.0):
    """One page on a rollout: path and snapshots, joint tracking, torques and power, titled
    with the average forward velocity, mean power and cost of transport of `summary_metrics`.

    **Returns:** the `Figure`.
    """
    _single(trajectory, "summary_figure")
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
