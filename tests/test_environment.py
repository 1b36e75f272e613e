"""Slopes, pegs and walls (`jaxsnake.Environment`), resolved by `MoreauTimeStepping`.

Checked against references written here, independent of the scheme: a brute-force gap
between a capsule and an obstacle, the analytic motion of a straight robot on a slope and
of one thrown against a wall (the penetration that stores its kinetic energy, the
rebound of a lossless contact), momentum and energy balances, the impossibility of
propulsion under isotropic friction on open ground, and finite differences.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsnake
from jaxsnake._solvers.moreau_time_stepping import initial_solver_state
from jaxsnake._solvers.step_terms import contacts_resolved, smallest
from jaxsnake.environment import Environment, contact_geometry
from jaxsnake.kinematics import contact_gaps, link_positions, link_velocities

G = 9.81
N = 4
HALF_LENGTH = 0.07
MASS = 1.0
CONTROLLER = jaxsnake.LinearisingPD(20.0, 5.0)
MOREAU = jaxsnake.MoreauTimeStepping()


def robot_in(environment, friction=None, n=N):
    friction = jaxsnake.ViscousFriction(0.0, 0.0) if friction is None else friction
    return jaxsnake.SnakeRobot(n, HALF_LENGTH, MASS, friction, environment=environment)


def still_gait():
    """Every joint held at zero: the robot stays straight, a rigid body."""
    return jaxsnake.LateralUndulation(0.0, 1.0, 0.0)


def state(n, *, position=(0.0, 0.0), velocity=(0.0, 0.0), angle=0.0):
    x0 = np.zeros(2 * n + 4)
    x0[:n] = angle
    x0[n : n + 2] = position
    x0[2 * n + 2 :] = velocity
    return jnp.asarray(x0)


def kinetic_energy(robot, x):
    xd, yd = link_velocities(robot, x)
    theta_dot = x[robot.n_links + 2 : 2 * robot.n_links + 2]
    return 0.5 * robot.mass * jnp.sum(xd**2 + yd**2) + 0.5 * robot.inertia * jnp.sum(theta_dot**2)


def contact_energy(robot, x):
    environment = robot.environment
    theta = x[: robot.n_links]
    xs, ys = link_positions(robot, x)
    gap = contact_geometry(environment, xs, ys, jnp.cos(theta), jnp.sin(theta), HALF_LENGTH)[0]
    return 0.5 * environment.contact_stiffness * jnp.sum(jnp.minimum(gap, 0.0) ** 2)


# ----------------------------------------------------------------------------------------
# Geometry
# ----------------------------------------------------------------------------------------


def test_contact_gaps_match_a_brute_force_distance():
    rng = np.random.default_rng(0)
    pegs = np.column_stack([rng.uniform(-0.3, 0.3, 5), rng.uniform(-0.3, 0.3, 5), [0.02] * 5])
    walls = np.array([[0.0, -0.25, np.pi / 2], [0.4, 0.0, np.pi + 0.3]])
    environment = Environment(pegs=pegs, walls=walls, link_half_width=0.01)
    robot = robot_in(environment, n=5)
    x = jnp.asarray(rng.normal(size=14) * np.r_[[0.8] * 5, [0.05] * 2, [0.0] * 7])
    gaps = np.asarray(contact_gaps(robot, x))
    xs, ys = (np.asarray(a) for a in link_positions(robot, x))
    theta = np.asarray(x[:5])
    s = np.linspace(-HALF_LENGTH, HALF_LENGTH, 20001)
    for i in range(5):
        axis_x = xs[i] + s * np.cos(theta[i])
        axis_y = ys[i] + s * np.sin(theta[i])
        for k, (px, py, r) in enumerate(pegs):
            expected = np.min(np.hypot(axis_x - px, axis_y - py)) - r - 0.01
            assert gaps[k, i] == pytest.approx(expected, abs=1e-8)
        for k, (wx, wy, angle) in enumerate(walls):
            signed = (axis_x - wx) * np.cos(angle) + (axis_y - wy) * np.sin(angle)
            assert gaps[5 + k, i] == pytest.approx(np.min(signed) - 0.01, abs=1e-12)


def test_environment_refuses_bad_input_naming_the_parameter():
    with pytest.raises(ValueError, match="pegs"):
        Environment(pegs=[[0.0, 0.0]])
    with pytest.raises(ValueError, match="radius"):
        Environment(pegs=[[0.0, 0.0, -0.1]])
    with pytest.raises(ValueError, match="slope"):
        Environment(slope=1.6)
    with pytest.raises(ValueError, match="contact_stiffness"):
        Environment(contact_stiffness=0.0)
    with pytest.raises(TypeError, match="environment"):
        jaxsnake.SnakeRobot(3, 0.1, 1.0, jaxsnake.ViscousFriction(1, 1), environment={})


def test_obstacles_need_the_time_stepping_scheme():
    robot = robot_in(Environment(pegs=[[0.0, 0.5, 0.05]]), jaxsnake.ViscousFriction(1.0, 10.0))
    assert isinstance(jaxsnake.default_solver(robot, CONTROLLER), jaxsnake.MoreauTimeStepping)
    with pytest.raises(ValueError, match="obstacle"):
        jaxsnake.simulate(robot, still_gait(), CONTROLLER, 0.1, solver=diffrax.Dopri8())
    torque = jaxsnake.TorquePD(1.0, 0.1)
    assert isinstance(jaxsnake.default_solver(robot, torque), jaxsnake.MoreauTimeStepping)
    # A smoothed law's log-cosh dissipation is taken by the step too.
    smoothed = robot_in(
        Environment(pegs=[[0.0, 0.5, 0.05]]), jaxsnake.CoulombFriction(0.1, 1, smoothing=0.01)
    )
    assert isinstance(jaxsnake.default_solver(smoothed, CONTROLLER), jaxsnake.MoreauTimeStepping)
    not_monotone = robot_in(
        Environment(pegs=[[0.0, 0.5, 0.05]]),
        jaxsnake.DirectionalCoulombFriction(0.1, 0.5, 1.0, smoothing=0.01),
    )
    with pytest.raises(ValueError, match="obstacles"):
        jaxsnake.default_solver(not_monotone, CONTROLLER)


# ----------------------------------------------------------------------------------------
# Slopes
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("downhill", [0.0, 2.0])
def test_a_straight_robot_on_a_slope_slides_at_g_sin_minus_mu_cos(downhill):
    # Aligned downhill, mu_t < tan(beta): a_t = g (sin beta - mu_t cos beta), exactly.
    beta, mu_t = 0.3, 0.1
    robot = robot_in(
        Environment(slope=beta, downhill=downhill), jaxsnake.CoulombFriction(mu_t, 1.0)
    )
    ts = jnp.linspace(0.0, 1.0, 11)
    x0 = state(N, angle=downhill)
    trajectory = jaxsnake.simulate(robot, still_gait(), CONTROLLER, 1.0, x0=x0, ts=ts)
    along = trajectory.velocity @ jnp.array([np.cos(downhill), np.sin(downhill)])
    expected = G * (np.sin(beta) - mu_t * np.cos(beta)) * np.asarray(ts)
    np.testing.assert_allclose(np.asarray(along[1:]), expected[1:], rtol=1e-6)
    across = trajectory.velocity @ jnp.array([-np.sin(downhill), np.cos(downhill)])
    assert float(jnp.max(jnp.abs(across))) < 1e-10


def test_a_straight_robot_on_a_slope_below_its_friction_angle_stays_at_rest():
    beta, mu_t = 0.3, 0.4  # tan(0.3) = 0.309 < 0.4
    robot = robot_in(Environment(slope=beta), jaxsnake.CoulombFriction(mu_t, 1.0))
    ts = jnp.linspace(0.0, 1.0, 11)
    trajectory = jaxsnake.simulate(robot, still_gait(), CONTROLLER, 1.0, ts=ts)
    assert float(jnp.max(jnp.abs(trajectory.velocity))) <= 1e-8
    assert float(jnp.max(jnp.abs(trajectory.position))) <= 1e-8


def test_viscous_friction_on_a_slope_reaches_the_terminal_speed_in_the_ode_model():
    # The smooth model (2.33) under an ODE solver: terminal speed m g sin(beta) / c_t.
    beta, ct = 0.2, 2.0
    robot = robot_in(Environment(slope=beta), jaxsnake.ViscousFriction(ct, 10.0))
    trajectory = jaxsnake.simulate(robot, still_gait(), CONTROLLER, 10.0, rtol=1e-10, atol=1e-10)
    assert float(trajectory.velocity[-1, 0]) == pytest.approx(
        MASS * G * np.sin(beta) / ct, rel=1e-6
    )


def test_directional_friction_forward_speed_falls_as_an_uphill_slope_steepens():
    # One batch of slopes; the robot heads towards +x, uphill (downhill = pi).
    slopes = jnp.array([0.0, 0.02, 0.04])
    robot = jaxsnake.SnakeRobot(
        10,
        0.07,
        1.0,
        jaxsnake.DirectionalCoulombFriction(0.11, 0.14, 0.20),
        environment=Environment(slope=slopes, downhill=np.pi),
    )
    gait = jaxsnake.LateralUndulation(0.5, 2.0, 0.6)
    x0 = jnp.zeros((3, 24))
    ts = jnp.linspace(0.0, 8.0, 81)
    trajectory = jaxsnake.simulate(robot, gait, CONTROLLER, 8.0, x0=x0, ts=ts)
    speed = np.asarray(trajectory.average_forward_velocity(periods=2))
    assert speed[0] > 0
    assert np.all(np.diff(speed) < 0)


# ----------------------------------------------------------------------------------------
# Contacts
# ----------------------------------------------------------------------------------------


def wall_impact(damping_ratio, v0=0.2, stiffness=1e4, h=1e-4):
    # A straight robot along x slides sideways (-y) into a wall parallel to it.
    environment = Environment(
        walls=[[0.0, -0.05, np.pi / 2]],
        link_half_width=0.02,
        contact_stiffness=stiffness,
        contact_damping_ratio=damping_ratio,
    )
    robot = robot_in(environment)
    ts = jnp.linspace(0.0, 0.4, 2001)
    trajectory = jaxsnake.simulate(
        robot, still_gait(), CONTROLLER, 0.4, x0=state(N, velocity=(0.0, -v0)), ts=ts, dt0=h
    )
    gaps = jax.vmap(lambda x: contact_gaps(robot, x))(trajectory.x)
    return robot, trajectory, gaps


def test_a_lossless_contact_stores_the_impact_energy_and_returns_it():
    v0, stiffness = 0.2, 1e4
    robot, trajectory, gaps = wall_impact(0.0, v0, stiffness)
    # Each link meets the wall at both ends: 2 N springs of stiffness kappa for mass N m,
    # so the deepest penetration is v0 sqrt(m / (2 kappa)), within the stated bound
    # v0 sqrt(M / kappa) for the whole robot's mass M.
    depth = -float(jnp.min(gaps))
    assert depth == pytest.approx(v0 * np.sqrt(MASS / (2 * stiffness)), rel=0.01)
    assert depth <= v0 * np.sqrt(N * MASS / stiffness)
    # It bounces back at the speed it came with: no energy lost.
    assert float(trajectory.velocity[-1, 1]) == pytest.approx(v0, rel=2e-3)
    assert float(jnp.max(jnp.abs(trajectory.velocity[:, 0]))) < 1e-12
    # The contact impulse on the links is the momentum the robot gained, 2 N m v0.
    impulse = jnp.sum(trajectory.contact_impulse[-1], axis=(0, 1))
    np.testing.assert_allclose(
        np.asarray(impulse), [0.0, float(N * MASS * (trajectory.velocity[-1, 1] + v0))], atol=1e-10
    )


def test_a_damped_contact_dissipates_the_impact():
    v0 = 0.2
    _, trajectory, gaps = wall_impact(1.0, v0)
    rebound = float(trajectory.velocity[-1, 1])
    assert abs(rebound) < 0.2 * v0  # it comes to rest on the wall
    # Penetration is smaller than the lossless contact's.
    assert -float(jnp.min(gaps)) < v0 * np.sqrt(MASS / (2 * 1e4))


def peg_row(spacing=0.25, offset=0.11, radius=0.03):
    xs = np.arange(-1.0, 2.0, spacing)
    return np.concatenate(
        [
            np.column_stack([xs, np.full_like(xs, offset), np.full_like(xs, radius)]),
            np.column_stack(
                [xs + spacing / 2, np.full_like(xs, -offset), np.full_like(xs, radius)]
            ),
        ]
    )


def test_with_isotropic_friction_only_obstacles_propel_the_robot():
    gait = jaxsnake.LateralUndulation(0.5, 2.0, 0.6)
    friction = jaxsnake.ViscousFriction(3.0, 3.0)  # c_t = c_n: p'' = -(c / m) p'
    ts = jnp.linspace(0.0, 6.0, 1201)
    x0 = state(10, angle=np.pi)  # heading towards -x
    robots = [
        jaxsnake.SnakeRobot(10, 0.07, 1.0, friction),
        jaxsnake.SnakeRobot(10, 0.07, 1.0, friction, environment=Environment(pegs=peg_row())),
    ]
    open_ground, pegs = (
        jaxsnake.simulate(robot, gait, CONTROLLER, 6.0, x0=x0, ts=ts, solver=MOREAU)
        for robot in robots
    )
    # On open ground the CM never leaves rest.
    assert float(jnp.max(jnp.abs(open_ground.x[:, 10:12]))) < 1e-12
    # Among the pegs the same gait moves it forward, over three periods.
    assert float(pegs.average_forward_velocity(periods=3)) > 0.02
    assert float(jnp.max(jnp.abs(pegs.contact_impulse))) > 0.1
    # The saved torques are the scheme's, which push on the pegs: their power integrates
    # to the work quadrature.
    phi_dot = pegs.joint_angles()[1]
    power = jnp.sum(pegs.u * phi_dot, axis=-1)
    work = jnp.sum(0.5 * (power[1:] + power[:-1]) * jnp.diff(pegs.ts))
    assert float(work) == pytest.approx(float(pegs.work[-1]), rel=0.02)


def test_a_lossless_contact_keeps_the_energy_balance_of_the_rest_of_the_system():
    # Frictionless ground and contacts, no damping: kinetic + contact energy changes by
    # the actuators' work, up to the scheme's first-order error, which halves with h.
    environment = Environment(
        pegs=[[0.0, 0.09, 0.03], [0.12, -0.09, 0.03]],
        contact_stiffness=1e4,
        contact_damping_ratio=0.0,
    )
    robot = jaxsnake.SnakeRobot(
        6, 0.07, 1.0, jaxsnake.ViscousFriction(0.0, 0.0), environment=environment
    )
    gait = jaxsnake.LateralUndulation(0.5, 2.0, 0.6)
    ts = jnp.linspace(0.0, 3.0, 31)
    imbalance = []
    for h in (1e-3, 5e-4):
        trajectory = jaxsnake.simulate(robot, gait, CONTROLLER, 3.0, ts=ts, dt0=jnp.asarray(h))
        energy = jax.vmap(lambda x: kinetic_energy(robot, x) + contact_energy(robot, x))(
            trajectory.x
        )
        balance = energy - energy[0] - trajectory.work
        imbalance.append(float(jnp.max(jnp.abs(balance))) / float(trajectory.absolute_work[-1]))
        stored = jax.vmap(lambda x: contact_energy(robot, x))(trajectory.x)
        assert float(jnp.max(stored)) > 0  # the contacts were loaded
    assert imbalance[1] < 1e-2
    assert imbalance[0] / imbalance[1] > 1.6
    # A damped contact fails the same balance by far more.
    damped = jaxsnake.SnakeRobot(
        6,
        0.07,
        1.0,
        jaxsnake.ViscousFriction(0.0, 0.0),
        environment=Environment(pegs=environment.pegs, contact_stiffness=1e4),
    )
    trajectory = jaxsnake.simulate(damped, gait, CONTROLLER, 3.0, ts=ts, dt0=jnp.asarray(5e-4))
    energy = jax.vmap(lambda x: kinetic_energy(damped, x) + contact_energy(damped, x))(trajectory.x)
    lost = float(jnp.max(jnp.abs(energy - energy[0] - trajectory.work)))
    assert lost / float(trajectory.absolute_work[-1]) > 10 * imbalance[1]


def test_contact_friction_along_a_wall_decelerates_at_mu_c_g_sin_beta():
    # A slope presses the robot against a wall below it with N m g sin(beta); sliding along
    # the wall on frictionless ground, contact friction decelerates it at mu_c g sin(beta).
    beta, mu_c, v0 = 0.2, 0.3, 0.5
    environment = Environment(
        slope=beta,
        downhill=-np.pi / 2,
        walls=[[0.0, -0.02, np.pi / 2]],
        link_half_width=0.02,
        contact_friction=mu_c,
    )
    robot = robot_in(environment)
    ts = jnp.linspace(0.0, 0.1, 11)
    trajectory = jaxsnake.simulate(
        robot, still_gait(), CONTROLLER, 0.1, x0=state(N, velocity=(v0, 0.0)), ts=ts
    )
    speed = np.asarray(trajectory.velocity[:, 0])
    deceleration = -np.diff(speed[5:]) / np.diff(np.asarray(ts[5:]))
    np.testing.assert_allclose(deceleration, mu_c * G * np.sin(beta), rtol=1e-3)


@pytest.mark.parametrize(
    "controller",
    [CONTROLLER, jaxsnake.TorquePD(50.0, 5.0, max_torque=3.0)],
    ids=["linearising", "torque-limited"],
)
def test_frictionless_contacts_move_as_zero_contact_friction_with_a_smaller_step(controller):
    # Without contact_friction the step drops each contact's tangential component; with
    # contact_friction = 0 that component is there, its bound zero. The motion is the same.
    near = peg_row(offset=0.1)[np.abs(peg_row()[:, 0]) < 0.5]
    gait = jaxsnake.LateralUndulation(0.5, 2.0, 0.6)
    ts = jnp.linspace(0, 0.8, 5)
    friction = jaxsnake.ViscousFriction(1.0, 10.0)

    def run(**contact):
        robot = jaxsnake.SnakeRobot(
            6, 0.07, 1.0, friction, environment=Environment(pegs=near, **contact)
        )
        trajectory = jaxsnake.simulate(
            robot, gait, controller, 0.8, x0=state(6, angle=np.pi), ts=ts
        )
        assert bool(trajectory.success)
        return robot, trajectory

    frictionless, free = run()
    zero, held = run(contact_friction=0.0)
    _, rubbed = run(contact_friction=0.5)
    assert not frictionless.environment.has_contact_friction
    modes = lambda robot: initial_solver_state(robot, (), jnp.float64, "auto")[1].shape[0]
    _, resolved, _ = contacts_resolved(frictionless, "auto")
    assert resolved > 0
    assert modes(zero) - modes(frictionless) == resolved * 6  # a component less per contact
    assert float(jnp.max(jnp.abs(free.contact_impulse))) > 0.01  # the pegs are pressed
    np.testing.assert_allclose(free.x, held.x, rtol=0, atol=1e-10)
    np.testing.assert_allclose(free.contact_impulse, held.contact_impulse, rtol=0, atol=1e-10)
    np.testing.assert_allclose(free.u, held.u, rtol=0, atol=1e-8)
    # Contact friction, where there is some, changes the motion: the comparison can fail.
    assert float(jnp.max(jnp.abs(rubbed.x[-1] - free.x[-1]))) > 1e-4


def test_a_sweep_over_peg_layouts_matches_rollouts_one_by_one():
    near = lambda offset: peg_row(offset=offset)[np.abs(peg_row()[:, 0]) < 0.5]
    layouts = jnp.stack([near(0.10), near(0.11)])
    gait = jaxsnake.LateralUndulation(0.5, 2.0, 0.6)
    x0 = state(6, angle=np.pi)
    ts = jnp.linspace(0, 0.8, 3)
    friction = jaxsnake.ViscousFriction(3.0, 3.0)
    batch = jaxsnake.SnakeRobot(6, 0.07, 1.0, friction, environment=Environment(pegs=layouts))
    swept = jaxsnake.sweep(batch, gait, CONTROLLER, 0.8, x0=x0, ts=ts)
    assert float(jnp.min(jnp.max(jnp.abs(swept.contact_impulse), axis=(1, 2, 3, 4)))) > 0.01
    for b in range(2):
        robot = jaxsnake.SnakeRobot(
            6, 0.07, 1.0, friction, environment=Environment(pegs=layouts[b])
        )
        one = jaxsnake.simulate(robot, gait, CONTROLLER, 0.8, x0=x0, ts=ts)
        np.testing.assert_allclose(swept.x[b], one.x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(swept.contact_impulse[b], one.contact_impulse, atol=1e-10)


def test_gradients_with_respect_to_the_gait_and_the_pegs_match_finite_differences():
    friction = jaxsnake.ViscousFriction(3.0, 3.0)
    x0 = state(6, angle=np.pi)
    ts = jnp.linspace(0.0, 0.6, 2)
    near = peg_row()[np.abs(peg_row()[:, 0]) < 0.3]  # the pegs the body reaches by 0.6 s

    def distance(amplitude, peg_offset):
        pegs = jnp.asarray(near).at[:, 1].add(jnp.sign(near[:, 1]) * peg_offset)
        robot = jaxsnake.SnakeRobot(6, 0.07, 1.0, friction, environment=Environment(pegs=pegs))
        gait = jaxsnake.LateralUndulation(amplitude, 2.0, 0.6)
        trajectory = jaxsnake.simulate(robot, gait, CONTROLLER, 0.6, x0=x0, ts=ts)
        return -trajectory.position[-1, 0]  # forward is -x

    value, (d_amplitude, d_offset) = jax.value_and_grad(distance, argnums=(0, 1))(0.5, 0.0)
    assert np.isfinite(float(d_amplitude)) and np.isfinite(float(d_offset))
    assert abs(float(d_offset)) > 1e-2  # the pegs matter: moving them changes the motion
    eps = 1e-5
    fd_amplitude = (distance(0.5 + eps, 0.0) - distance(0.5 - eps, 0.0)) / (2 * eps)
    fd_offset = (distance(0.5, eps) - distance(0.5, -eps)) / (2 * eps)
    assert float(d_amplitude) == pytest.approx(float(fd_amplitude), rel=1e-3, abs=1e-6)
    assert float(d_offset) == pytest.approx(float(fd_offset), rel=1e-3, abs=1e-6)


@pytest.mark.parametrize("k", [1, 4, 7])
def test_the_nearest_contacts_are_those_top_k_picks_ties_and_all(k):
    # The step picks each link's nearest contacts by k passes of argmin; they must be
    # exactly lax.top_k's of the negated gaps, order and ties included (equal gaps: the
    # lower index first).
    rng = np.random.default_rng(7)
    gaps = jnp.asarray(rng.integers(-3, 6, size=(5, 3, 7)) * 0.01)  # many ties
    values, indices = smallest(gaps, k)
    negated, expected = jax.lax.top_k(-gaps, k)
    np.testing.assert_array_equal(np.asarray(indices), np.asarray(expected))
    np.testing.assert_array_equal(np.asarray(values), -np.asarray(negated))


def test_resolving_only_the_nearest_contacts_changes_nothing_until_a_link_needs_more():
    gait = jaxsnake.LateralUndulation(0.5, 2.0, 0.6)
    near = peg_row()[np.abs(peg_row()[:, 0]) < 0.5]
    robot = jaxsnake.SnakeRobot(
        6, 0.07, 1.0, jaxsnake.ViscousFriction(3.0, 3.0), environment=Environment(pegs=near)
    )
    x0 = state(6, angle=np.pi)
    ts = jnp.linspace(0.0, 0.8, 3)
    runs = [
        jaxsnake.simulate(
            robot,
            gait,
            CONTROLLER,
            0.8,
            x0=x0,
            ts=ts,
            solver=jaxsnake.MoreauTimeStepping(contacts_per_link=m),
        )
        for m in (None, 2)
    ]
    assert float(jnp.max(jnp.abs(runs[0].contact_impulse))) > 0.01  # the pegs were pushed
    np.testing.assert_allclose(runs[1].x, runs[0].x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(runs[1].contact_impulse, runs[0].contact_impulse, atol=1e-12)
    # A link held against a wall at both ends needs two contacts: with one, the step fails
    # and says so.
    walled = robot_in(
        Environment(
            walls=[[0.0, -0.02, np.pi / 2]], link_half_width=0.02, slope=0.1, downhill=-np.pi / 2
        )
    )
    solver = jaxsnake.MoreauTimeStepping(contacts_per_link=1)
    with pytest.raises(eqx.EquinoxRuntimeError):
        jaxsnake.simulate(walled, still_gait(), CONTROLLER, 0.05, solver=solver)
    with pytest.raises(ValueError, match="contacts_per_link"):
        jaxsnake.MoreauTimeStepping(contacts_per_link=0)
