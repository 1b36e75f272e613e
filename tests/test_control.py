"""Controllers: the solve-free linearised closed loop against the reference."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref
from helpers import assert_close, make_pair, random_states

import jaxsnake


@pytest.mark.parametrize("n", [2, 3, 5, 10, 20])
@pytest.mark.parametrize("friction_name", ["viscous_aniso", "coulomb_smooth", "directional_exact"])
def test_linearised_dynamics_against_reference(n, friction_name):
    robot, reference = make_pair(n, friction_name)
    rng = np.random.default_rng(n)
    step = jax.jit(jaxsnake.linearised_dynamics)
    torque_of_2_44 = jax.jit(
        lambda robot, x, u_bar: jaxsnake.linearising_torque(
            robot, jaxsnake.to_joint_coordinates(robot, x), u_bar
        )
    )
    for x in random_states(n, n, count=3):
        u_bar = rng.normal(size=n - 1)
        x_dot, u = step(robot, jnp.asarray(x), jnp.asarray(u_bar))
        # The torques reproduce, through the reference, the same motion ...
        assert_close(x_dot, ref.dynamics(reference, x, np.asarray(u)), rtol=1e-9)
        # ... in which the joint accelerations are exactly u_bar (2.45a).
        theta_ddot = np.asarray(x_dot)[n + 2 : 2 * n + 2]
        assert_close(theta_ddot[:-1] - theta_ddot[1:], u_bar, rtol=1e-9)
        # And they are the torques of (2.44).
        assert_close(u, torque_of_2_44(robot, jnp.asarray(x), jnp.asarray(u_bar)), rtol=1e-9)


def test_controllers_close_the_loop_as_documented():
    robot, _ = make_pair(5, "viscous_aniso")
    x = jnp.asarray(random_states(1, 5, count=1)[0])
    gait = jaxsnake.LateralUndulation(0.4, 1.5, 0.5)
    reference = gait(0.3, 4)
    phi, phi_dot = jaxsnake.control.joint_state(robot, x)

    pd = jaxsnake.LinearisingPD(7.0, 3.0)
    x_dot, u = pd.closed_loop(robot, x, reference)
    u_bar = reference[2] + 3.0 * (reference[1] - phi_dot) + 7.0 * (reference[0] - phi)
    assert_close(x_dot, jaxsnake.dynamics(robot, x, u), rtol=1e-9)
    theta_ddot = x_dot[7:12]
    assert_close(theta_ddot[:-1] - theta_ddot[1:], u_bar, rtol=1e-9)

    torque_pd = jaxsnake.TorquePD(2.0, 0.5)
    x_dot, u = torque_pd.closed_loop(robot, x, reference)
    assert_close(u, 2.0 * (reference[0] - phi) + 0.5 * (reference[1] - phi_dot), rtol=1e-12)
    assert_close(x_dot, jaxsnake.dynamics(robot, x, u), rtol=1e-12)
