"""Gaits: exact time derivatives, the book's formulas, and heading control."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close

import jaxsnake


def _derivatives_match(gait, n_joints):
    for t in (0.0, 0.37, 2.9):
        t = jnp.asarray(t)
        phi, phi_dot, phi_ddot = gait(t, n_joints)
        assert_close(jax.jacfwd(lambda s: gait(s, n_joints)[0])(t), phi_dot, rtol=1e-12)
        assert_close(jax.jacfwd(lambda s: gait(s, n_joints)[1])(t), phi_ddot, rtol=1e-12)
        assert phi.shape == (n_joints,)


@pytest.mark.parametrize(
    "gait",
    [
        jaxsnake.LateralUndulation(0.5, 2.0, 0.6, offset=0.1),
        jaxsnake.EelLike(0.7, 1.3, 0.4),
        jaxsnake.JointGait(
            np.linspace(0.1, 0.5, 6), np.linspace(0.0, 3.0, 6), 1.7, np.full(6, -0.05)
        ),
    ],
)
def test_exact_time_derivatives(gait):
    _derivatives_match(gait, 6)


def test_lateral_undulation_formula():
    alpha, omega, delta, phi0 = 0.4, 1.5, 0.7, 0.05
    gait = jaxsnake.LateralUndulation(alpha, omega, delta, offset=phi0)
    t = 1.234
    i = np.arange(1, 8)  # joints 1..N-1 for N = 8
    expected = alpha * np.sin(omega * t + (i - 1) * delta) + phi0
    assert_close(gait(t, 7)[0], expected, rtol=1e-14)
    assert_close(gait.period, 2 * np.pi / omega, rtol=1e-14)


def test_eel_like_amplitude_grows_towards_the_tail():
    n = 8
    gait = jaxsnake.EelLike(0.9, 2.0, 0.5)
    t = 0.3
    i = np.arange(1, n)
    expected = 0.9 * (n - i) / (n + 1) * np.sin(2.0 * t + (i - 1) * 0.5)
    assert_close(gait(t, n - 1)[0], expected, rtol=1e-14)


def test_joint_gait_reproduces_lateral_undulation():
    lateral = jaxsnake.LateralUndulation(0.3, 2.5, 0.45, offset=-0.02)
    joint = jaxsnake.JointGait.from_lateral_undulation(lateral, 9)
    for t in (0.0, 1.1, 4.0):
        for a, b in zip(joint(t, 9), lateral(t, 9), strict=True):
            assert_close(a, b, rtol=1e-14)


def test_bad_gait_parameters_name_the_parameter():
    with pytest.raises(ValueError, match="amplitude"):
        jaxsnake.LateralUndulation(-0.1, 1.0, 0.5)
    with pytest.raises(ValueError, match="angular_frequency"):
        jaxsnake.LateralUndulation(0.1, 0.0, 0.5)
    with pytest.raises(ValueError, match="phases"):
        jaxsnake.JointGait(np.ones(3), np.ones(4), 1.0)
    with pytest.raises(ValueError, match="amplitudes"):
        jaxsnake.JointGait(np.ones(3), np.ones(3), 1.0)(0.0, 5)
    with pytest.raises(TypeError, match="gait"):
        jaxsnake.simulate(
            jaxsnake.SnakeRobot(3, 0.1, 1.0, jaxsnake.ViscousFriction(1, 2)),
            "not a gait",
            jaxsnake.LinearisingPD(10.0, 5.0),
            1.0,
        )


def test_user_callable_gait_equals_the_module():
    robot = jaxsnake.SnakeRobot(4, 0.07, 1.0, jaxsnake.ViscousFriction(1.0, 10.0))
    gait = jaxsnake.LateralUndulation(0.4, 2.0, 0.5)
    controller = jaxsnake.LinearisingPD(20.0, 5.0)
    ts = jnp.linspace(0.0, 2.0, 5)
    from_module = jaxsnake.simulate(robot, gait, controller, 2.0, ts=ts)
    from_callable = jaxsnake.simulate(robot, lambda t: gait(t, 3), controller, 2.0, ts=ts)
    assert_close(from_callable.x, from_module.x, rtol=1e-12)


def test_heading_control_steers_to_the_reference_heading():
    robot = jaxsnake.SnakeRobot(6, 0.07, 1.0, jaxsnake.ViscousFriction(1.0, 10.0))
    base = jaxsnake.LateralUndulation(0.5, 2.0, 0.6)
    target = 0.6
    steered = jaxsnake.HeadingControl(base, gain=0.4, heading=target, max_offset=0.3)
    period = 2 * np.pi / 2.0
    ts = jnp.linspace(40.0 - period, 40.0, 41)
    trajectory = jaxsnake.simulate(robot, steered, jaxsnake.LinearisingPD(20.0, 5.0), 40.0, ts=ts)
    mean_heading = float(jnp.mean(trajectory.heading()))
    assert abs(mean_heading - target) < 0.05
    # The CM moves along the reference heading too.
    d = trajectory.displacement(periods=1)
    assert abs(np.arctan2(float(d[1]), float(d[0])) - target) < 0.1
    # Without heading control, the same gait does not turn to the target heading.
    free = jaxsnake.simulate(robot, base, jaxsnake.LinearisingPD(20.0, 5.0), 40.0, ts=ts)
    assert abs(float(jnp.mean(free.heading())) - target) > 0.3
