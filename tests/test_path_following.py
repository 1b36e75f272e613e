"""Line-of-sight path following: the guidance law against a computation by hand, the
active segment at a corner, the steering offset, the batch-minor layout and
derivatives, and the book's robot converging onto a straight path and round a corner.

The closed-loop rollouts are the book's robot (N = 10, l = 0.07 m, m = 1 kg, viscous
friction c_t = 1, c_n = 10) under lateral undulation (alpha = 0.5 rad, omega = 2 rad/s,
delta = 0.5 rad) and the linearising PD controller (k_p = 20, k_d = 5). Lateral
undulation sways the CM from side to side by about 1.5 cm even on a straight course, so a
2 cm band is where the cross-track error can settle; a sign error in the guidance law or
in the steering drives the robot away from the path instead.
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close

import jaxsnake
from jaxsnake import _closed_loop_term, _engine
from jaxsnake.guidance import cross_track_error

N = 10
ROBOT = jaxsnake.SnakeRobot(N, 0.07, 1.0, jaxsnake.ViscousFriction(1.0, 10.0))
GAIT = jaxsnake.LateralUndulation(0.5, 2.0, 0.5)
PD = jaxsnake.LinearisingPD(20.0, 5.0)
LOOK_AHEAD, GAIN, MAX_OFFSET = 1.0, 0.2, 0.3
T1 = 40.0
TS = jnp.linspace(0.0, T1, 401)
BAND = 0.02  # m
SETTLED = 30.0  # s: the error must be inside the band from here on
STRAIGHT = [[0.0, 0.0], [1.0, 0.0]]
LEFT_TURN = [[0.0, 0.0], [3.0, 0.0], [3.0, 5.0]]
RIGHT_TURN = [[0.0, 0.0], [3.0, 0.0], [3.0, -5.0]]


def start(p_y):
    """The robot at rest, straight, heading along +x (the path), its CM at (0, p_y)."""
    return jnp.zeros(2 * N + 4).at[N + 1].set(p_y)


def settling_time(ts, error, band=BAND):
    """The first save time after which |error| stays below `band` (inf if it never does)."""
    outside = np.nonzero(np.abs(np.asarray(error)) >= band)[0]
    if outside.size == 0:
        return float(ts[0])
    if outside[-1] + 1 == len(ts):
        return np.inf
    return float(ts[outside[-1] + 1])


@pytest.fixture(scope="module")
def straight():
    """One rollout from 0.5 m left of the x axis, and a batch from 0.5 m left and right."""
    gait = jaxsnake.PathFollowing(GAIT, STRAIGHT, LOOK_AHEAD, GAIN, MAX_OFFSET)
    single = jaxsnake.simulate(ROBOT, gait, PD, T1, x0=start(0.5), ts=TS)
    batch = jaxsnake.simulate(ROBOT, gait, PD, T1, x0=jnp.stack([start(0.5), start(-0.5)]), ts=TS)
    return gait, single, batch


@pytest.fixture(scope="module")
def corners():
    """A batch of two paths (a left and a right turn of 90 degrees), swept as waypoints."""
    waypoints = jnp.array([LEFT_TURN, RIGHT_TURN])
    gait = jaxsnake.PathFollowing(GAIT, waypoints, LOOK_AHEAD, GAIN, MAX_OFFSET)
    return gait, jaxsnake.simulate(ROBOT, gait, PD, T1, x0=start(0.0), ts=TS)


def _assert_converges(error, sign):
    error = np.asarray(error)
    assert error[0] == pytest.approx(sign * 0.5)
    # Measured: 18.1 s from the left, 16.5 s from the right; asserted with margin.
    assert settling_time(TS, error) < SETTLED
    late = np.asarray(TS) >= SETTLED
    assert np.max(np.abs(error[late])) < BAND
    # Averaged over the sway, the robot is on the path, not beside it.
    assert abs(np.mean(error[late])) < 0.005


def test_converges_onto_a_straight_path_from_the_left(straight):
    gait, single, _ = straight
    _assert_converges(cross_track_error(gait.waypoints, single.position), +1)
    assert float(single.position[-1, 0]) > 5.0  # it travelled along the path, forwards


def test_converges_onto_a_straight_path_from_the_right(straight):
    gait, _, batch = straight
    _assert_converges(cross_track_error(gait.waypoints, batch.position[1]), -1)


def test_a_batch_in_the_batch_minor_layout_matches_one_rollout(straight):
    gait, single, batch = straight
    assert _closed_loop_term._is_batch_minor(ROBOT, gait, PD, 2)
    # The batch shares one adaptive step, so it agrees to the solver's tolerance.
    assert_close(batch.x[0], single.x, atol=1e-4)


def test_follows_a_path_round_a_corner(corners, straight):
    gait, trajectory = corners
    error = cross_track_error(gait.waypoints[:, None], trajectory.position)
    late = np.asarray(TS) >= 35.0
    for k, side in enumerate((+1, -1)):
        # Past the corner at (3, 0) and along the last segment, in the right direction.
        x_end, y_end = np.asarray(trajectory.position[k, -1])
        assert side * y_end > 5.0
        assert abs(x_end - 3.0) < BAND
        assert np.max(np.abs(np.asarray(error[k])[late])) < BAND
        assert np.max(np.abs(np.asarray(error[k]))) < 0.6  # the overshoot at the corner
    # The active segment switches once at the corner: a switch back and forth at every
    # evaluation (ties decided by rounding) would cost the solver many times the steps.
    assert int(trajectory.num_steps[0]) < 2 * int(straight[2].num_steps[0])


# ----------------------------------------------------------------------------------------
# The guidance law, by hand
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("look_ahead", [0.3, 1.0, 2.5])
def test_guidance_law_on_the_x_axis(look_ahead):
    gait = jaxsnake.PathFollowing(GAIT, STRAIGHT, look_ahead, GAIN)
    # Beside the segment, before its start and beyond its end (a straight path is a line).
    p = np.array([[0.5, 0.4], [3.0, -0.25], [-4.0, 1.5], [10.0, -2.0], [0.2, 0.0]])
    expected = -np.arctan(p[:, 1] / look_ahead)
    assert_close(gait.heading_reference(jnp.asarray(p)), expected, rtol=1e-14, atol=1e-15)
    assert_close(cross_track_error(STRAIGHT, p), p[:, 1], rtol=1e-14)
    assert float(gait.heading_reference(jnp.array([0.0, 0.3]))) < 0  # left: turn right


def test_guidance_law_on_a_rotated_translated_path():
    gamma, origin, delta = 2.5, np.array([1.0, -2.0]), 0.7
    tangent = np.array([np.cos(gamma), np.sin(gamma)])
    normal = np.array([-np.sin(gamma), np.cos(gamma)])  # to the left of the direction
    waypoints = np.stack([origin, origin + 3.0 * tangent])
    gait = jaxsnake.PathFollowing(GAIT, waypoints, delta, GAIN)
    along = np.array([0.5, 2.0, -1.0, 5.0, 1.0])
    across = np.array([0.3, -0.6, 1.2, -0.1, 0.0])
    p = origin + along[:, None] * tangent + across[:, None] * normal
    assert_close(cross_track_error(waypoints, p), across, atol=1e-14)
    assert_close(gait.heading_reference(p), gamma - np.arctan(across / delta), atol=1e-14)


def test_active_segment_round_a_corner():
    gait = jaxsnake.PathFollowing(GAIT, LEFT_TURN, LOOK_AHEAD, GAIN)
    # (point, angle of the active segment, cross-track error): the first segment runs
    # along +x to (3, 0), the second along +y from there.
    cases = [
        ((1.0, 0.2), 0.0, 0.2),
        ((-4.0, -0.1), 0.0, -0.1),  # the first segment extended backwards
        ((3.2, 2.0), np.pi / 2, -0.2),  # right of the second segment
        ((3.0, 12.0), np.pi / 2, 0.0),  # the last segment extended forwards
        ((2.5, 0.3), 0.0, 0.3),  # inside the corner, nearer the first segment
        ((2.9, 0.5), np.pi / 2, 0.1),  # inside the corner, nearer the second
        # Outside the corner both segments are nearest at (3, 0); the bisector decides.
        ((3.1, -0.5), 0.0, -0.5),
        ((3.5, -0.1), np.pi / 2, -0.5),
    ]
    for point, gamma, e in cases:
        expected = gamma - np.arctan(e / LOOK_AHEAD)
        got = float(gait.heading_reference(jnp.asarray(point)))
        assert got == pytest.approx(expected, abs=1e-12), point
        assert float(cross_track_error(LEFT_TURN, point)) == pytest.approx(e, abs=1e-12)


def _state(theta, p):
    return jnp.concatenate([jnp.asarray(theta), jnp.asarray(p), jnp.zeros(N + 2)])


def test_reference_adds_the_wrapped_steering_offset():
    t = jnp.asarray(0.8)
    base = GAIT.reference(t, ROBOT, jnp.zeros(2 * N + 4))
    wiggle = 0.05 * np.sin(np.arange(N))
    wiggle -= wiggle.mean()
    p = np.array([2.0, 0.3])
    theta_ref = -np.arctan(0.3 / LOOK_AHEAD)
    # A heading a turn and a bit round (the heading (2.2) is not wrapped), and one whose
    # difference from the reference is more than pi.
    for heading, wrapped in [
        (2 * np.pi + 0.1, 0.1 - theta_ref),
        (3.0, 3.0 - theta_ref - 2 * np.pi),
    ]:
        x = _state(heading + wiggle, p)
        for max_offset, offset in [(None, GAIN * wrapped), (0.02, 0.02 * np.sign(wrapped))]:
            gait = jaxsnake.PathFollowing(GAIT, STRAIGHT, LOOK_AHEAD, GAIN, max_offset)
            phi, phi_dot, phi_ddot = gait.reference(t, ROBOT, x)
            assert_close(phi - base[0], np.full(N - 1, offset), atol=1e-14)
            assert_close(phi_dot, base[1], rtol=1e-15)
            assert_close(phi_ddot, base[2], rtol=1e-15)
    # The same offset as HeadingControl steering to the LOS heading.
    x = _state(0.4 + wiggle, p)
    heading_control = jaxsnake.HeadingControl(GAIT, GAIN, theta_ref)
    path = jaxsnake.PathFollowing(GAIT, STRAIGHT, LOOK_AHEAD, GAIN)
    assert_close(path.reference(t, ROBOT, x)[0], heading_control.reference(t, ROBOT, x)[0])


# ----------------------------------------------------------------------------------------
# Transformations
# ----------------------------------------------------------------------------------------

B = 3
PATHS = jnp.array(
    [[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], [[1.0, 2.0], [0.0, 3.0], [-2.0, 2.5]], RIGHT_TURN]
)
STATES = jnp.stack(
    [_state(0.1 * np.cos(np.arange(N)) + k, [1.2 - k, 0.4 * k - 0.3]) for k in (0.0, 2.0, -3.5)]
)  # (B, 2N+4)


def _batched_gaits(inner):
    return jaxsnake.PathFollowing(
        inner, PATHS, jnp.array([0.5, 1.0, 2.0]), jnp.array([0.2, 0.5, 1.0]), jnp.full(B, 0.4)
    )


# Every leaf leads with B, as in the engine's batch-minor layout.
INNER_GAITS = {
    "native": jaxsnake.LateralUndulation(
        jnp.array([0.5, 0.3, 0.4]), jnp.array([2.0, 1.0, 3.0]), jnp.full(B, 0.5), jnp.zeros(B)
    ),
    "mapped": jaxsnake.JointGait(
        jnp.linspace(0.2, 0.5, B * (N - 1)).reshape(B, N - 1),
        jnp.zeros((B, N - 1)),
        jnp.array([2.0, 1.0, 3.0]),
        jnp.zeros((B, N - 1)),
    ),
}


@pytest.mark.parametrize("inner", list(INNER_GAITS))
def test_batch_minor_reference_matches_each_rollout(inner):
    """A batch in the engine's layout (state `(2N+4, B)`, leaves leading with B) gives
    every rollout's own references, whether or not the wrapped gait has batch-minor code
    (a `JointGait` has none and is mapped per rollout)."""
    gait = _batched_gaits(INNER_GAITS[inner])
    robot = _engine.broadcast_batch_axis(ROBOT, B)
    t = jnp.asarray(1.3)
    batch_minor = jax.jit(lambda g, x: g.reference(t, robot, x))(gait, STATES.T)
    single = jax.jit(lambda g, x: g.reference(t, ROBOT, x))
    for k in range(B):
        one = jax.tree_util.tree_map(lambda a, k=k: a[k] if eqx.is_array(a) else a, gait)
        expected = single(one, STATES[k])
        for got, want in zip(batch_minor, expected, strict=True):
            assert_close(got[:, k], want, rtol=1e-13, atol=1e-15)
    mapped = jax.vmap(lambda g, x: g.reference(t, ROBOT, x))(gait, STATES)
    for got, want in zip(batch_minor, mapped, strict=True):
        assert_close(got.T, want, rtol=1e-13, atol=1e-15)


def test_guidance_gradients_match_finite_differences():
    t = jnp.asarray(0.4)
    x = STATES[1]

    def offset(look_ahead, waypoints):
        gait = jaxsnake.PathFollowing(GAIT, waypoints, look_ahead, 0.5)
        return gait.reference(t, ROBOT, x)[0][0]

    look_ahead, waypoints = jnp.asarray(0.8), PATHS[1]
    d_look_ahead, d_waypoints = jax.grad(offset, argnums=(0, 1))(look_ahead, waypoints)
    h = 1e-6
    fd = (offset(look_ahead + h, waypoints) - offset(look_ahead - h, waypoints)) / (2 * h)
    assert float(d_look_ahead) != 0.0
    assert_close(d_look_ahead, fd, rtol=1e-6)
    step = jnp.zeros_like(waypoints).at[1, 0].set(h)
    fd = (offset(look_ahead, waypoints + step) - offset(look_ahead, waypoints - step)) / (2 * h)
    assert_close(d_waypoints[1, 0], fd, rtol=1e-6)


def test_differentiable_through_a_rollout():
    robot = jaxsnake.SnakeRobot(4, 0.07, 1.0, jaxsnake.ViscousFriction(1.0, 10.0))
    x0 = jnp.zeros(12).at[5].set(0.3)

    def final_error(look_ahead):
        gait = jaxsnake.PathFollowing(GAIT, STRAIGHT, look_ahead, 0.5, MAX_OFFSET)
        trajectory = jaxsnake.simulate(
            robot, gait, PD, 3.0, x0=x0, ts=jnp.array([3.0]), adjoint=diffrax.ForwardMode()
        )
        return cross_track_error(STRAIGHT, trajectory.position)[-1]

    # One compilation serves the derivative and the finite difference's two values.
    with_tangent = jax.jit(lambda a: jax.jvp(final_error, (a,), (jnp.ones_like(a),)))
    look_ahead, h = jnp.asarray(0.5), 1e-5
    _, tangent = with_tangent(look_ahead)
    fd = (with_tangent(look_ahead + h)[0] - with_tangent(look_ahead - h)[0]) / (2 * h)
    assert abs(float(tangent)) > 1e-4
    assert_close(tangent, fd, rtol=1e-3)


def test_cross_track_error_broadcasts():
    positions = jnp.array([[[0.0, 0.1], [2.0, -0.2]], [[1.0, 0.3], [0.5, 0.5]]])  # (2, 2, 2)
    paths = jnp.array([STRAIGHT, [[0.0, 0.0], [0.0, 1.0]]])
    error = cross_track_error(paths[:, None], positions)
    assert error.shape == (2, 2)
    assert_close(error, [[0.1, -0.2], [-1.0, -0.5]], atol=1e-15)


# ----------------------------------------------------------------------------------------
# Bad input
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "waypoints, error",
    [
        ([0.0, 1.0], ValueError),
        ([[0.0, 0.0]], ValueError),
        ([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], ValueError),
        (np.zeros((0, 2)), ValueError),
        ([[0.0, 0.0], [np.nan, 1.0]], ValueError),
        ([[0.0, 0.0], [np.inf, 1.0]], ValueError),
        ([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]], ValueError),  # a repeated point
        ([[-1e308, 0.0], [1e308, 0.0]], ValueError),  # a length beyond float64
        ("path", TypeError),
        ([[0.0, 1j], [1.0, 0.0]], TypeError),
    ],
)
def test_bad_waypoints_are_refused(waypoints, error):
    with pytest.raises(error, match="waypoints"):
        jaxsnake.PathFollowing(GAIT, waypoints, LOOK_AHEAD, GAIN)


@pytest.mark.parametrize(
    "argument, value",
    [
        ("look_ahead", 0.0),
        ("look_ahead", -1.0),
        ("look_ahead", np.nan),
        ("gain", -0.1),
        ("gain", np.inf),
        ("max_offset", 0.0),
        ("max_offset", "big"),
    ],
)
def test_bad_parameters_name_the_parameter(argument, value):
    valid = dict(gait=GAIT, waypoints=STRAIGHT, look_ahead=LOOK_AHEAD, gain=GAIN)
    with pytest.raises((ValueError, TypeError), match=argument):
        jaxsnake.PathFollowing(**{**valid, argument: value})


def test_bad_gait_and_positions_are_refused():
    with pytest.raises(TypeError, match="gait"):
        jaxsnake.PathFollowing("undulate", STRAIGHT, LOOK_AHEAD, GAIN)
    with pytest.raises(ValueError, match="positions"):
        cross_track_error(STRAIGHT, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="waypoints"):
        cross_track_error([1.0, 2.0], [1.0, 2.0])
