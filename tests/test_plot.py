"""Pictures: each plot writes a real image, the drawn robot is the robot, animations have
frames, sweep heatmaps show the swept grid, and the stick raster shows which links stick
(checked against link-frame velocities written out here and a sliding robot's analytic
stops)."""

import os
import shutil
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib.figure
import matplotlib.quiver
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


# ----------------------------------------------------------------------------------------
# Stick and slip under exact Coulomb friction
# ----------------------------------------------------------------------------------------

STICK_N = 6
STEP = 1e-3  # the default constant step of MoreauTimeStepping; the save times lie on its grid
G = 9.81
MU_T, MU_N = 0.1, 1.0


def stick_robot():
    return jaxsnake.SnakeRobot(STICK_N, HALF_LENGTH, 1.0, jaxsnake.CoulombFriction(MU_T, MU_N))


def step_grid(t1):
    return jnp.arange(0.0, t1 + 1e-12, STEP)


def stick_rollout(gait, v0=(0.0, 0.0)):
    """2.5 s on exact Coulomb ground from the straight robot with CM velocity `v0`, saved at
    every step (the two rollouts below share one compilation)."""
    x0 = np.zeros(2 * STICK_N + 4)
    x0[-2:] = v0
    ts = step_grid(2.5)
    controller = jaxsnake.LinearisingPD(20.0, 5.0)
    return jaxsnake.simulate(
        stick_robot(), gait, controller, ts[-1], x0=jnp.asarray(x0), ts=ts, dt0=STEP
    )


@pytest.fixture(scope="module")
def coulomb_rollout():
    """Lateral undulation from rest."""
    return stick_rollout(jaxsnake.LateralUndulation(0.4, 2.0, 0.6))


@pytest.fixture(scope="module")
def sliding_rollout():
    """A straight robot thrown along and across its axis under the still gait: it slides
    as a rigid body, each link-frame component decelerating at its own mu g."""
    # (v_t, v_n) of every link = (0.5, 0.2) m/s: the links lie along the x axis.
    return stick_rollout(jaxsnake.LateralUndulation(0.0, 1.0, 0.0), v0=(0.5, 0.2))


def link_frame_velocities_from_the_state(x, n, l, h):
    """(v_t, v_n) of every link, written out here: the link CM velocities from the joint
    constraints, x_{i+1} - x_i = l cos(theta_i) + l cos(theta_{i+1}) (the rows of (2.12)),
    with the mean of the link velocities the CM velocity (2.4); rotated into each link's
    frame by (2.3); all in the configuration q - h/2 q_dot, where the scheme imposes stick."""
    x = np.asarray(x)
    theta = x[:, :n] - 0.5 * h * x[:, n + 2 : 2 * n + 2]
    omega = x[:, n + 2 : 2 * n + 2]
    p_dot = x[:, 2 * n + 2 :]
    x_dot = np.zeros_like(theta)
    y_dot = np.zeros_like(theta)
    for i in range(n - 1):
        x_dot[:, i + 1] = x_dot[:, i] - l * (
            np.sin(theta[:, i]) * omega[:, i] + np.sin(theta[:, i + 1]) * omega[:, i + 1]
        )
        y_dot[:, i + 1] = y_dot[:, i] + l * (
            np.cos(theta[:, i]) * omega[:, i] + np.cos(theta[:, i + 1]) * omega[:, i + 1]
        )
    x_dot += (p_dot[:, 0] - x_dot.mean(axis=1))[:, None]
    y_dot += (p_dot[:, 1] - y_dot.mean(axis=1))[:, None]
    c, s = np.cos(theta), np.sin(theta)
    return c * x_dot + s * y_dot, -s * x_dot + c * y_dot


def test_stick_masks_agree_with_the_state_and_are_the_schemes_stick(coulomb_rollout):
    threshold = 1e-6
    masks = plot.stick_masks(coulomb_rollout, threshold=threshold)
    v_t, v_n = link_frame_velocities_from_the_state(coulomb_rollout.x, STICK_N, HALF_LENGTH, STEP)
    np.testing.assert_allclose(masks.v_t, v_t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(masks.v_n, v_n, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(masks.along, np.abs(v_t) < threshold)
    np.testing.assert_array_equal(masks.across, np.abs(v_n) < threshold)
    np.testing.assert_array_equal(masks.ts, np.asarray(coulomb_rollout.ts))
    # At rest at the start; after the start-up the links stick across a good part of the
    # time and slide along all of it (mu_n >> mu_t).
    assert np.all(masks.states[0] == 3)
    later = masks.ts >= 1.0
    assert 0.05 < masks.across[later].mean() < 0.8
    assert not masks.along[later].any() and np.min(np.abs(v_t[later])) > 1e-2
    # What counts as stuck is held within the scheme's band, |v| < 1e-8 m/s, but for the
    # odd sliding component caught passing through zero.
    held = np.abs(v_n[masks.across]) <= 1e-8 * (1 + 1e-6)
    assert held.mean() > 0.99
    # In the end-of-step frames a stuck link seems to creep sideways, at ~ h/2 theta_dot v_t.
    end_of_step = plot.stick_masks(coulomb_rollout, threshold=threshold, dt0=0.0)
    assert end_of_step.across.mean() < 0.1 * masks.across.mean()
    # The fractions are the masks' means, and the window keeps the save times within it.
    fractions = plot.stick_fractions(coulomb_rollout, threshold, window=(1.0, 2.0))
    inside = (masks.ts >= 1.0 - 1e-9) & (masks.ts <= 2.0 + 1e-9)
    np.testing.assert_allclose(fractions["across"], masks.across[inside].mean(axis=0))
    np.testing.assert_allclose(fractions["along"], 0.0)
    np.testing.assert_allclose(fractions["sliding"], 1.0 - fractions["across"])
    assert plot.stick_masks(coulomb_rollout, window=(1.0, 2.0)).ts.shape == (round(1.0 / STEP) + 1,)


def test_a_sliding_straight_robot_sticks_across_then_along_at_v_over_mu_g(sliding_rollout):
    masks = plot.stick_masks(sliding_rollout)
    t = masks.ts
    stop_across, stop_along = 0.2 / (MU_N * G), 0.5 / (MU_T * G)
    # The analytic link-frame velocities of a rigid body decelerating at mu g per component,
    # the same on every link.
    for v, v0, mu, stop in (
        (masks.v_t, 0.5, MU_T, stop_along),
        (masks.v_n, 0.2, MU_N, stop_across),
    ):
        moving = t < stop - STEP
        expected = np.broadcast_to((v0 - mu * G * t[moving])[:, None], v[moving].shape)
        np.testing.assert_allclose(v[moving], expected, rtol=0, atol=1e-9)
    states = masks.states
    both_slide = t < stop_across - STEP
    across_only = (t > stop_across + STEP) & (t < stop_along - STEP)
    at_rest = t > stop_along + STEP
    assert both_slide.sum() >= 5 and across_only.sum() > 200 and at_rest.sum() > 200
    assert np.all(states[both_slide] == 0)  # sliding along and across
    assert np.all(states[across_only] == 1)  # stuck across, sliding along
    assert np.all(states[at_rest] == 3)  # stuck along and across
    fractions = plot.stick_fractions(sliding_rollout)
    np.testing.assert_allclose(fractions["both"], fractions["along"])
    duration = float(t[-1])
    np.testing.assert_allclose(fractions["along"], 1 - stop_along / duration, atol=2 * STEP)
    np.testing.assert_allclose(fractions["across"], 1 - stop_across / duration, atol=2 * STEP)


def test_stick_slip_figure_shows_the_masks(coulomb_rollout, tmp_path):
    window = (0.5, 2.5)
    masks = plot.stick_masks(coulomb_rollout, window=window)
    figure = plot.plot_stick_slip(coulomb_rollout, window=window)
    raster_ax, slip_ax, colorbar_ax = figure.axes
    raster, slip = raster_ax.collections[0], slip_ax.collections[0]
    np.testing.assert_array_equal(np.asarray(raster.get_array()).ravel(), masks.states.T.ravel())
    np.testing.assert_allclose(np.asarray(slip.get_array()).ravel(), np.abs(masks.v_n).T.ravel())
    labels = [text.get_text() for text in raster_ax.get_legend().get_texts()]
    assert any(label.startswith("stuck across") and "v_n" in label for label in labels)
    assert any(label.startswith("stuck along") and "v_t" in label for label in labels)
    assert any(label.startswith("sliding") for label in labels)
    assert "link" in raster_ax.get_ylabel() and slip_ax.get_xlabel() == "time t (s)"
    assert "(m/s)" in colorbar_ax.get_ylabel()
    fractions = plot.stick_fractions(coulomb_rollout, window=window)
    written = [t.get_text() for t in raster_ax.texts if t.get_text().endswith("%")]
    expected = zip(fractions["across"], fractions["along"], strict=True)
    assert written == [f"{100 * a:3.0f} % / {100 * b:3.0f} %" for a, b in expected]
    path = tmp_path / "stick-slip.png"
    plot.save_figure(figure, path, dpi=50)
    assert_real_png(str(path))
    # On a given Axes: the raster alone.
    own = plot.new_figure()
    ax = own.add_subplot()
    assert plot.plot_stick_slip(coulomb_rollout, ax=ax) is own
    assert own.axes == [ax] and ax.get_xlabel() == "time t (s)"


def test_stick_slip_picks_one_rollout_of_a_batch(coulomb_rollout):
    batch = jax.tree_util.tree_map(
        lambda a: jnp.stack([a, a]) if eqx.is_array(a) else a, coulomb_rollout
    )
    picked = plot.stick_masks(batch, rollout=1)
    np.testing.assert_array_equal(picked.across, plot.stick_masks(coulomb_rollout).across)
    for bad in (None, 2, -1, 1.0, True):
        with pytest.raises(ValueError, match="rollout"):
            plot.stick_masks(batch, rollout=bad)
    with pytest.raises(ValueError, match="rollout"):
        plot.plot_stick_slip(coulomb_rollout, rollout=0)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(threshold=0.0), "threshold"),
        (dict(threshold=-1e-6), "threshold"),
        (dict(threshold=float("nan")), "threshold"),
        (dict(threshold="1e-6"), "threshold"),
        (dict(window=(2.0, 1.0)), "window"),
        (dict(window=(10.0, 11.0)), "window"),
        (dict(window=3.0), "window"),
        (dict(dt0=-0.002), "dt0"),
    ],
)
def test_stick_slip_refuses_bad_input_by_name(coulomb_rollout, kwargs, name):
    for function in (plot.stick_masks, plot.stick_fractions, plot.plot_stick_slip):
        with pytest.raises(ValueError, match=name):
            function(coulomb_rollout, **kwargs)


# ----------------------------------------------------------------------------------------
# Environments: pegs, walls, a slope, the capsules and the contact forces
# ----------------------------------------------------------------------------------------

WIDTH = 0.03  # the capsules' half-width
PEGS = np.array([[0.0, 0.055, 0.02], [0.1, -0.065, 0.02], [3.0, 3.0, 0.02]])
WALLS = np.array([[0.0, -0.3, np.pi / 2]])  # the line y = -0.3, free side above
SLOPE, DOWNHILL = 0.05, np.pi / 2  # downhill along +y: towards the first peg


def environment_robot(pegs=PEGS, walls=WALLS):
    environment = jaxsnake.Environment(
        slope=SLOPE, downhill=DOWNHILL, pegs=pegs, walls=walls, link_half_width=WIDTH
    )
    return jaxsnake.SnakeRobot(
        N, HALF_LENGTH, 1.0, jaxsnake.ViscousFriction(3.0, 3.0), environment=environment
    )


def one_of(batch, b):
    return jax.tree_util.tree_map(lambda a: a[b] if eqx.is_array(a) else a, batch)


@pytest.fixture(scope="module")
def environment_rollouts():
    """`(touching, apart)`: 1 s among the obstacles, the slope pulling the body onto the
    first peg; and the same with every obstacle 10 m away, never touched (one batch)."""
    far = np.array([10.0, 10.0, 0.0])
    layouts = jnp.asarray(np.stack([PEGS, PEGS + far]))
    walls = jnp.asarray(np.stack([WALLS, WALLS - np.array([0.0, 10.0, 0.0])]))
    robot = environment_robot(layouts, walls)
    gait = jaxsnake.LateralUndulation(0.5, 2 * np.pi, 0.6)
    batch = jaxsnake.simulate(
        robot, gait, jaxsnake.LinearisingPD(20.0, 5.0), 1.0, ts=jnp.linspace(0.0, 1.0, 11)
    )
    assert bool(jnp.all(batch.success))
    return one_of(batch, 0), one_of(batch, 1)


def by_gid(artists, gid):
    return [a for a in artists if a.get_gid() == gid]


def contact_quiver(ax):
    (quiver,) = by_gid(ax.collections, "contact forces")
    return quiver


def test_the_environment_is_drawn_pegs_walls_slope_and_capsules(environment_rollouts):
    touching, _ = environment_rollouts
    robot, x = touching.robot, np.asarray(touching.x[-1])
    figure = plot.new_figure()
    ax = figure.add_subplot()
    plot.draw_snake(ax, robot, x)
    # One disc per peg, centred on it, of its radius.
    (pegs,) = by_gid(ax.collections, "pegs")
    paths = pegs.get_paths()
    assert len(paths) == len(PEGS)
    for path, (px, py, r) in zip(paths, PEGS, strict=True):
        vertices = path.vertices
        np.testing.assert_allclose(vertices.min(axis=0), [px - r, py - r], atol=1e-3 * r)
        np.testing.assert_allclose(vertices.max(axis=0), [px + r, py + r], atol=1e-3 * r)
    # The wall: a line along y = -0.3 across the view, the blocked side (below) hatched.
    (wall,) = by_gid(ax.lines, "wall")
    ys = np.asarray(wall.get_ydata())
    np.testing.assert_allclose(ys, -0.3, atol=1e-12)
    xs = np.asarray(wall.get_xdata())
    low, high = ax.get_xlim()
    assert xs.min() < low and xs.max() > high
    (side,) = by_gid(ax.patches, "wall side")
    assert side.get_hatch() and np.all(side.get_xy()[:, 1] <= -0.3 + 1e-12)
    assert np.min(side.get_xy()[:, 1]) < -0.3
    # The slope: an arrow, and its angle in degrees.
    assert by_gid(ax.texts, "slope")
    assert any(f"slope {np.degrees(SLOPE):.3g}°" in t.get_text() for t in ax.texts)
    # Each link drawn as its capsule: every outline point lies w from the link's axis.
    (capsules,) = by_gid(ax.collections, "capsules")
    outlines = [p.vertices for p in capsules.get_paths()]
    assert len(outlines) == N
    X, Y = (np.asarray(a) for a in jaxsnake.link_positions(robot, x))
    for i, outline in enumerate(outlines):
        direction = np.array([np.cos(x[i]), np.sin(x[i])])
        relative = outline - np.array([X[i], Y[i]])
        along = np.clip(relative @ direction, -HALF_LENGTH, HALF_LENGTH)
        distance = np.linalg.norm(relative - along[:, None] * direction, axis=1)
        np.testing.assert_allclose(distance, WIDTH, rtol=1e-9)
    # The view takes in the pegs beside the robot, not the far one.
    assert ax.get_ylim()[1] > 0.055 + 0.02 and ax.get_xlim()[1] < 3.0


def test_contact_arrows_start_at_the_contact_point_and_push_the_link_off_the_peg(
    environment_rollouts,
):
    touching, _ = environment_rollouts
    robot = touching.robot
    forces = np.asarray(touching.contact_forces())  # (T-1, N, K, 2)
    k = int(np.argmax(np.abs(forces).sum(axis=(1, 2, 3))))  # the most loaded interval
    assert np.abs(forces[k, :, 0]).max() > 0.1  # the first peg was touched
    assert np.all(forces[:, :, 2] == 0) and np.all(forces[:, :, 3] == 0)  # far peg, wall
    figure = plot.new_figure()
    ax = figure.add_subplot()
    plot.draw_snake(ax, robot, touching.x[k + 1], contact_forces=forces[k])
    quiver = contact_quiver(ax)
    uv = np.column_stack([quiver.U, quiver.V]).reshape(N, len(PEGS) + len(WALLS), 2)
    offsets = np.asarray(quiver.get_offsets()).reshape(uv.shape)
    assert np.count_nonzero(np.hypot(uv[..., 0], uv[..., 1])) == np.count_nonzero(
        np.hypot(forces[k, ..., 0], forces[k, ..., 1])
    )
    gaps = np.asarray(jaxsnake.kinematics.contact_gaps(robot, touching.x[k + 1]))  # (K, N)
    centre, radius = PEGS[0, :2], PEGS[0, 2]
    for i in np.flatnonzero(np.hypot(*forces[k, :, 0].T) > 0):
        # The arrow starts on the capsule's surface where it meets the peg (the peg's
        # radius plus the gap, negative when penetrating) and points away from the peg.
        offset = offsets[i, 0] - centre
        assert np.linalg.norm(offset) == pytest.approx(radius + gaps[0, i], abs=1e-9)
        assert offset @ uv[i, 0] > 0.9 * np.linalg.norm(offset) * np.linalg.norm(uv[i, 0])
    # The scale arrow: a round force (1, 2 or 5 times a power of ten), drawn to the same
    # scale as the arrows.
    (key,) = [a for a in ax.artists if isinstance(a, matplotlib.quiver.QuiverKey)]
    force = float(key.label.split()[2])
    assert key.label == f"contact force {force:g} N"
    assert f"{force / 10 ** np.floor(np.log10(force)):.6f}" in ("1.000000", "2.000000", "5.000000")
    i = int(np.argmax(np.hypot(*forces[k, :, 0].T)))
    scale = np.linalg.norm(uv[i, 0]) / np.linalg.norm(forces[k, i, 0])
    assert key.U / force == pytest.approx(scale, rel=1e-9)


def test_contact_arrows_appear_only_where_obstacles_push(environment_rollouts, rollout):
    touching, apart = environment_rollouts
    magnitudes = []
    for trajectory in (touching, apart):
        ax = plot.plot_path(trajectory, n_snapshots=11).axes[0]
        quivers = by_gid(ax.collections, "contact forces")
        assert len(quivers) == 11  # one set of arrows per snapshot
        magnitudes.append(np.concatenate([np.hypot(q.U, q.V) for q in quivers]))
    loaded, unloaded = magnitudes
    assert np.count_nonzero(loaded) > 0
    assert np.count_nonzero(unloaded) == 0
    # Without contact_arrows, or without an environment, no contact arrows at all.
    ax = plot.plot_path(touching, contact_arrows=False).axes[0]
    assert not by_gid(ax.collections, "contact forces")
    ax = plot.plot_path(rollout[0]).axes[0]
    assert not by_gid(ax.collections, "contact forces") and not by_gid(ax.collections, "pegs")
    assert not by_gid(ax.collections, "capsules")


def test_draw_snake_refuses_contact_forces_it_cannot_place(environment_rollouts, rollout):
    touching, _ = environment_rollouts
    ax = plot.new_figure().add_subplot()
    with pytest.raises(ValueError, match="contact_forces"):
        plot.draw_snake(ax, touching.robot, touching.x[0], contact_forces=np.zeros((N, 2, 2)))
    with pytest.raises(ValueError, match="contact_forces"):
        plot.draw_snake(ax, rollout[0].robot, rollout[0].x[0], contact_forces=np.zeros((N, 1, 2)))


def test_draw_environment_draws_one_layout_and_leaves_the_view(environment_rollouts):
    robot = environment_rollouts[0].robot
    ax = plot.new_figure().add_subplot()
    ax.set(xlim=(-1.0, 1.0), ylim=(-0.5, 0.5))
    pegs, side, wall, slope = plot.draw_environment(ax, robot.environment)
    assert (pegs.get_gid(), side.get_gid(), wall.get_gid(), slope.get_gid()) == (
        "pegs",
        "wall side",
        "wall",
        "slope",
    )
    assert ax.get_xlim() == (-1.0, 1.0) and ax.get_ylim() == (-0.5, 0.5)
    batch = jaxsnake.Environment(pegs=np.stack([PEGS, PEGS]))
    with pytest.raises(ValueError, match="one layout"):
        plot.draw_environment(ax, batch)


def test_plot_contact_forces_draws_one_line_per_obstacle_or_link(environment_rollouts, rollout):
    touching, _ = environment_rollouts
    forces = np.asarray(touching.contact_forces())
    figure = plot.plot_contact_forces(touching)
    assert isinstance(figure, matplotlib.figure.Figure)
    lines = figure.axes[0].get_lines()
    assert len(lines) == len(PEGS) + len(WALLS)
    # Each obstacle's line is the magnitude of its total force on the robot, as steps.
    expected = np.hypot(*forces.sum(axis=1).transpose(2, 0, 1))  # (T-1, K)
    for k, line in enumerate(lines):
        np.testing.assert_allclose(line.get_ydata()[:-1], expected[:, k], rtol=1e-12)
        np.testing.assert_allclose(line.get_xdata(), np.asarray(touching.ts))
    assert np.max(lines[0].get_ydata()) > 0.1 and np.max(lines[2].get_ydata()) == 0
    lines = plot.plot_contact_forces(touching, by="link").axes[0].get_lines()
    assert len(lines) == N
    with pytest.raises(ValueError, match="by"):
        plot.plot_contact_forces(touching, by="peg")
    with pytest.raises(ValueError, match="obstacles"):
        plot.plot_contact_forces(rollout[0])


def test_animate_moves_the_robot_among_the_obstacles(environment_rollouts, tmp_path):
    touching, _ = environment_rollouts
    for view in ("fixed", "follow"):
        path = tmp_path / f"{view}.gif"
        assert plot.animate(touching, path, max_frames=4, dpi=40, view=view) == 4
        with Image.open(path) as image:
            assert image.n_frames == 4
            image.seek(0)
            first = np.asarray(image.convert("RGB"))
            image.seek(3)
            last = np.asarray(image.convert("RGB"))
        assert not np.array_equal(first, last)
        # The pegs' grey is on the frames.
        assert np.any(np.all(np.abs(first.astype(int) - 140) < 8, axis=-1))
