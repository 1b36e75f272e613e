"""Animations of one rollout: frames drawn by blitting, written as a GIF (Pillow) or an
MP4 (piped to `ffmpeg`), atomically; a robot with an environment moves in it, with the
obstacles' contact forces.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess

import equinox as eqx
import jax
import numpy as np
from matplotlib.collections import LineCollection

from .._files import atomic_path
from .._trajectory import _require_one_rollout
from ..kinematics import friction_forces
from ._common import _rollout_arrays, _snapshot_indices, new_figure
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

__all__ = ["animate"]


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
    contact_arrows: bool = True,
    contact_scale: float | None = None,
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
    - `contact_arrows`, `contact_scale`: among obstacles, draw the obstacles' forces on
      the links at the contact points: in the frame of save time k, row k - 1 of
      `Trajectory.contact_forces()` (the mean force since the previous save time; row 0
      in the first frame), to the scale `contact_scale` (m/N; by default 0.8 link
      lengths for the 90th percentile of the nonzero forces of the frames), with a scale
      arrow in the corner; arrows are cut at two link lengths.

    A robot with an environment moves in it: pegs, walls and a slope's downhill arrow
    (`draw_environment`), its links drawn as their capsules among obstacles; the fixed
    view takes in the pegs near the motion.

    **Returns:** the number of frames written.

    **Raises:** `ValueError` for another suffix or bad options; `RuntimeError` for `.mp4`
    when `ffmpeg` is not on `PATH`.
    """
    _require_one_rollout(trajectory, "animate")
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
    environment = robot.environment
    contacts = points = None
    if contact_arrows and robot.has_obstacles:
        contacts = frame_contact_forces(trajectory)[frames]
        points = contact_points(robot, trajectory.x[frames])

    figure = new_figure(figsize, dpi=dpi)
    ax = figure.add_subplot()
    aspect = figsize[1] / figsize[0]
    ends = np.concatenate([a.reshape(-1, 2) for a in _link_ends(theta, X, Y, l)])
    motion = ends
    if environment is not None:
        near = nearby_peg_extents(environment, ends.min(axis=0), ends.max(axis=0), 4 * l)
        ends = np.concatenate([ends, near]) if len(near) else ends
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
    scene = None
    if environment is not None:
        low = np.minimum(motion.min(axis=0), centre - half) - half
        high = np.maximum(motion.max(axis=0), centre + half) + half
        scene = _EnvironmentArtists(ax, environment, *_wall_frame(low, high))
    (trail,) = ax.plot([], [], color="0.4", ls="--", lw=1.0, label="CM path")
    snake = _SnakeArtists(
        ax,
        l,
        length,
        color="tab:blue",
        alpha=1.0,
        show_heading=True,
        label=None,
        capsule_width=_capsule_width(robot),
    )
    arrows = None
    if contacts is not None:
        arrows = _ContactArrows(
            ax,
            *contact_arrow_scale(contacts, l, contact_scale),
            l,
            zorder=snake.links.get_zorder() + 0.6,
        )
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
        if arrows is not None:
            k = frame_position[i]
            arrows.update(points[k], contacts[k])
        clock.set_text(f"t = {ts[i]:6.2f} s")

    frame_position = {int(i): k for k, i in enumerate(frames)}
    draw(frames[0])  # create every artist (the friction arrows too) before blitting
    moving = [trail, clock, *snake.artists] + ([grid] if follow else [])
    if arrows is not None:
        moving.append(arrows.quiver)
    if follow and scene is not None:
        # The obstacles move across a following view, and what is fixed to the axes (the
        # notes, the legend, the scale arrow) must stay drawn above them.
        fixed = [*ax.texts, ax.get_legend()]
        if arrows is not None and arrows.quiver_key is not None:
            fixed.append(arrows.quiver_key)
        moving += scene.artists + [a for a in fixed if a is not None and a not in moving]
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
