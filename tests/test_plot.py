"""Pictures: each plot writes a real image, the drawn robot is the robot, animations have
frames, and sweep heatmaps show the swept grid."""

import os
import shutil
import sys

import equinox as eqx
import jax
import numpy as np
import pytest
import xarray as xr
from helpers import short_rollout
from PIL import Image

import jaxsnake
from jaxsnake import plot

N = 4
HALF_LENGTH = 0.07


@pytest.fixture(scope="module")
def rollout():
    return short_rollout(N, HALF_LENGTH)


def assert_real_png(path, min_size=(200, 150)):
    assert os.path.exists(path)
    with Image.open(path) as image:
        assert image.format == "PNG"
        assert image.size[0] >= min_size[0] and image.size[1] >= min_size[1]
        pixels = np.asarray(image.convert("RGB"))
    # Not blank: many colours, and more than a sliver of non-white pixels.
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 20
    assert np.mean(np.any(pixels < 200, axis=-1)) > 0.01
    assert not any(name.endswith(".tmp.png") for name in os.listdir(os.path.dirname(path)))


@pytest.mark.parametrize(
    "make",
    [
        lambda tr, gait: plot.plot_path(tr, n_snapshots=4),
        lambda tr, gait: plot.plot_path(tr, friction_arrows=True),
        lambda tr, gait: plot.plot_joint_tracking(tr, gait),
        lambda tr, gait: plot.plot_torques_and_power(tr),
        lambda tr, gait: plot.summary_figure(tr, gait),
    ],
    ids=["path", "path_friction", "tracking", "torques", "summary"],
)
def test_rollout_plots_write_real_images(rollout, make, tmp_path):
    trajectory, gait = rollout
    figure = make(trajectory, gait)
    path = tmp_path / "figure.png"
    plot.save_figure(figure, path, dpi=50)
    assert_real_png(str(path))


def test_plots_have_labelled_axes_with_units(rollout):
    trajectory, gait = rollout
    ax = plot.plot_path(trajectory).axes[0]
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"
    assert ax.get_aspect() == 1.0
    angles, errors = plot.plot_joint_tracking(trajectory, gait).axes
    assert "(deg)" in angles.get_ylabel() and "(s)" in errors.get_xlabel()
    torques, power = plot.plot_torques_and_power(trajectory).axes
    assert "(N m)" in torques.get_ylabel() and "(W)" in power.get_ylabel()


def test_tracking_plot_draws_the_gait_reference(rollout):
    trajectory, gait = rollout
    ax = plot.plot_joint_tracking(trajectory, gait, joints=[1]).axes[0]
    measured, reference = (line.get_ydata() for line in ax.get_lines()[:2])
    ts = np.asarray(trajectory.ts)
    # The reference of joint 2 from the gait's formula, alpha sin(w t + delta), in degrees.
    expected = np.degrees(0.5 * np.sin(2 * np.pi * ts + 0.6))
    np.testing.assert_allclose(reference, expected, rtol=1e-10, atol=1e-10)
    phi = np.asarray(trajectory.theta[:, 1] - trajectory.theta[:, 2])
    np.testing.assert_allclose(measured, np.degrees(phi), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="joints"):
        plot.plot_joint_tracking(trajectory, gait, joints=[N - 1])


def test_draw_snake_draws_a_connected_chain_of_links(rollout):
    trajectory, _ = rollout
    robot = trajectory.robot
    x = np.asarray(trajectory.x[-1])
    figure = plot.new_figure()
    ax = figure.add_subplot()
    links = plot.draw_snake(ax, robot, x, friction_arrows=True)
    segments = np.asarray(links.get_segments())
    assert segments.shape == (N, 2, 2)
    # Every link is 2l long, at angle theta_i, and ends where the next begins.
    d = segments[:, 1] - segments[:, 0]
    np.testing.assert_allclose(np.hypot(d[:, 0], d[:, 1]), 2 * HALF_LENGTH, rtol=1e-12)
    np.testing.assert_allclose(
        np.arctan2(d[:, 1], d[:, 0]), np.angle(np.exp(1j * x[:N])), atol=1e-12
    )
    np.testing.assert_allclose(segments[:-1, 1], segments[1:, 0], atol=1e-12)
    # The links' mean midpoint is the CM (equal masses).
    np.testing.assert_allclose(segments.mean(axis=(0, 1)), x[N : N + 2], atol=1e-12)
    # Friction arrows point along the friction forces, one per link.
    quiver = next(c for c in ax.collections if hasattr(c, "U"))
    fx, fy = (np.asarray(f) for f in jaxsnake.friction_forces(robot, x))
    np.testing.assert_allclose(np.arctan2(quiver.V, quiver.U), np.arctan2(fy, fx), atol=1e-9)
    np.testing.assert_allclose(quiver.get_offsets(), segments.mean(axis=1), atol=1e-12)


def test_animate_writes_a_gif_with_frames(rollout, tmp_path):
    trajectory, _ = rollout
    path = tmp_path / "rollout.gif"
    count = plot.animate(trajectory, path, max_frames=8, fps=10, dpi=50)
    assert count == 8
    with Image.open(path) as image:
        assert image.format == "GIF"
        assert image.n_frames == 8
        image.seek(0)
        first = np.asarray(image.convert("RGB"))
        image.seek(7)
        last = np.asarray(image.convert("RGB"))
    assert not np.array_equal(first, last)  # the robot moved
    assert sorted(os.listdir(tmp_path)) == ["rollout.gif"]
    # The follow view, with friction arrows, all save times.
    count = plot.animate(
        trajectory, tmp_path / "follow.gif", view="follow", friction_arrows=True, dpi=40
    )
    assert count == trajectory.ts.shape[0]
    with Image.open(tmp_path / "follow.gif") as image:
        assert image.n_frames == count


def test_animate_refuses_what_it_cannot_write(rollout, tmp_path, monkeypatch):
    trajectory, _ = rollout
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        plot.animate(trajectory, tmp_path / "rollout.avi")
    with pytest.raises(ValueError, match="max_frames"):
        plot.animate(trajectory, tmp_path / "rollout.gif", max_frames=0)
    with pytest.raises(ValueError, match="view"):
        plot.animate(trajectory, tmp_path / "rollout.gif", view="sideways")
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(RuntimeError, match="ffmpeg"):
        plot.animate(trajectory, tmp_path / "rollout.mp4")
    assert os.listdir(tmp_path) == []


FAKE_FFMPEG = """#!{python}
import sys
args = sys.argv[1:]
size = args[args.index("-s") + 1]
width, height = (int(v) for v in size.split("x"))
data = sys.stdin.buffer.read()
with open(args[-1], "w") as file:
    file.write(f"{{len(data) // (width * height * 3)}} {{len(data) % (width * height * 3)}}")
"""


def test_animate_pipes_every_frame_to_ffmpeg_for_mp4(rollout, tmp_path, monkeypatch):
    trajectory, _ = rollout
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    ffmpeg = bin_dir / "ffmpeg"
    ffmpeg.write_text(FAKE_FFMPEG.format(python=sys.executable))
    ffmpeg.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    path = tmp_path / "rollout.mp4"
    assert plot.animate(trajectory, path, max_frames=6, dpi=30) == 6
    # The stand-in ffmpeg received exactly six whole RGB frames.
    assert path.read_text() == "6 0"


def test_plots_refuse_a_batch(rollout):
    trajectory, gait = rollout
    batch = jax.tree_util.tree_map(lambda a: a[None] if eqx.is_array(a) else a, trajectory)
    with pytest.raises(ValueError, match="one rollout"):
        plot.plot_path(batch)


def sweep_dataset(dims):
    """A dataset shaped like `grid_sweep`'s, with values from a known formula."""
    coords = {name: np.linspace(0.1, 0.1 * size, size) for name, size in dims.items()}
    mesh = np.meshgrid(*coords.values(), indexing="ij")
    velocity = sum((k + 1) * m for k, m in enumerate(mesh)) - 0.3
    success = np.ones(velocity.shape, bool)
    success[(1,) + (0,) * (len(dims) - 1)] = False
    velocity = np.where(success, velocity, np.nan)
    names = tuple(dims)
    return xr.Dataset(
        {
            "average_forward_velocity": (names, velocity, {"units": "m/s"}),
            "cost_of_transport": (names, np.abs(velocity) + 0.1, {"units": "1"}),
            "success": (names, success),
        },
        coords={name: (name, values) for name, values in coords.items()},
    )


def test_sweep_heatmap_shows_the_grid(tmp_path):
    dataset = sweep_dataset({"amplitude": 4, "phase_shift": 3, "kp": 2})
    figure = plot.plot_sweep_heatmap(dataset, "average_forward_velocity")
    ax, colorbar = figure.axes
    assert ax.get_xlabel() == "amplitude (rad)" and ax.get_ylabel() == "phase shift (rad)"
    assert "m/s" in colorbar.get_ylabel()
    assert "kp = 0.1" in ax.get_title()  # the third dimension is held at its first value
    mesh = ax.collections[0]
    values = mesh.get_array()
    expected = dataset["average_forward_velocity"].isel(kp=0).transpose("phase_shift", "amplitude")
    assert values.shape == (3, 4)
    np.testing.assert_allclose(values.filled(np.nan), expected.values, equal_nan=True)
    assert values.mask[0, 1]  # the failed rollout (amplitude index 1) is blank
    path = tmp_path / "heatmap.png"
    plot.save_figure(figure, path, dpi=60)
    assert_real_png(str(path))
    swapped = plot.plot_sweep_heatmap(dataset, "cost_of_transport", x="kp", y="amplitude")
    assert swapped.axes[0].collections[0].get_array().shape == (4, 2)
    with pytest.raises(ValueError, match="dimensions"):
        plot.plot_sweep_heatmap(dataset, "cost_of_transport", x="ct")
    with pytest.raises(ValueError, match="two swept dimensions"):
        plot.plot_sweep_heatmap(sweep_dataset({"amplitude": 3}), "cost_of_transport")


def test_sweep_line_for_one_dimension(tmp_path):
    dataset = sweep_dataset({"amplitude": 5})
    figure = plot.plot_sweep_line(dataset, "average_forward_velocity")
    ax = figure.axes[0]
    line = ax.get_lines()[0]
    np.testing.assert_allclose(line.get_xdata(), dataset["amplitude"].values)
    np.testing.assert_allclose(
        line.get_ydata(), dataset["average_forward_velocity"].values, equal_nan=True
    )
    assert "m/s" in ax.get_ylabel()
    path = tmp_path / "line.png"
    plot.save_figure(figure, path, dpi=60)
    assert_real_png(str(path))


def test_save_figure_leaves_nothing_behind_on_failure(tmp_path):
    figure = plot.new_figure()
    figure.add_subplot().plot([0, 1], [1, 0])
    with pytest.raises(ValueError):
        plot.save_figure(figure, tmp_path / "figure.unknown-format")
    assert os.listdir(tmp_path) == []
