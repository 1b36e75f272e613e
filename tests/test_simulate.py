"""Rollouts: agreement with SciPy integrating the independent reference, tracking,
physical limits, failure reporting and transforms."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref
from helpers import assert_close
from scipy.integrate import solve_ivp

import jaxsnake

# The closed loop that the engine behind `jaxsnake.simulate` and `jaxsnake.sweep` integrates.
from jaxsnake import _closed_loop_term as closed_loop_term  # noqa: E402

N = 4
HALF_LENGTH, MASS = 0.07, 1.0
GAIT = dict(amplitude=0.5, angular_frequency=2.0, phase_shift=0.6, offset=0.05)
# The save grids' length of the linearising rollouts below: the number of save times is
# part of a compiled program, so that rollouts on grids of one length share it.
SAVES = 401


def robots(ct=1.0, cn=10.0):
    robot = jaxsnake.SnakeRobot(N, HALF_LENGTH, MASS, jaxsnake.ViscousFriction(ct, cn))
    reference = ref.RefRobot(N, HALF_LENGTH, MASS, ref.RefFriction("viscous", dict(ct=ct, cn=cn)))
    return robot, reference


def reference_gait(t):
    i = np.arange(N - 1)
    a, w, d, o = (GAIT[k] for k in ("amplitude", "angular_frequency", "phase_shift", "offset"))
    angle = w * t + i * d
    return a * np.sin(angle) + o, a * w * np.cos(angle), -a * w**2 * np.sin(angle)


def reference_joint_state(x):
    theta, theta_dot = x[:N], x[N + 2 : 2 * N + 2]
    return theta[:-1] - theta[1:], theta_dot[:-1] - theta_dot[1:]


def reference_linearising_torque(robot, x, u_bar):
    """The torque that gives phi_ddot = u_bar, found from the reference dynamics alone:
    phi_ddot is affine in u, so probe it with unit torques and solve."""

    def phi_ddot(u):
        theta_ddot = ref.dynamics(robot, x, u)[N + 2 : 2 * N + 2]
        return theta_ddot[:-1] - theta_ddot[1:]

    base = phi_ddot(np.zeros(N - 1))
    columns = np.stack([phi_ddot(e) - base for e in np.eye(N - 1)], axis=1)
    return np.linalg.solve(columns, u_bar - base)


def test_simulate_agrees_with_scipy_on_the_independent_reference():
    robot, reference = robots()
    kp, kd = 20.0, 5.0

    def closed_loop(t, x):
        phi, phi_dot = reference_joint_state(x)
        phi_ref, phi_ref_dot, phi_ref_ddot = reference_gait(t)
        u_bar = phi_ref_ddot + kd * (phi_ref_dot - phi_dot) + kp * (phi_ref - phi)
        return ref.dynamics(reference, x, reference_linearising_torque(reference, x, u_bar))

    t1 = 2.0
    ts = np.linspace(0.0, t1, SAVES)
    expected = solve_ivp(
        closed_loop,
        (0.0, t1),
        np.zeros(2 * N + 4),
        method="DOP853",
        t_eval=ts,
        rtol=1e-12,
        atol=1e-13,
    ).y.T
    trajectory = jaxsnake.simulate(
        robot,
        jaxsnake.LateralUndulation(**GAIT),
        jaxsnake.LinearisingPD(kp, kd),
        t1,
        ts=jnp.asarray(ts),
        rtol=1e-10,
        atol=1e-12,
    )
    assert_close(trajectory.x, expected, rtol=1e-6, atol=1e-9)
    # The CM really moved, so the comparison is not between two resting robots.
    assert np.linalg.norm(expected[-1, N : N + 2]) > 1e-3


def test_torque_pd_agrees_with_scipy_on_the_independent_reference():
    robot, reference = robots(ct=0.5, cn=5.0)
    kp, kd = 0.5, 0.05

    def closed_loop(t, x):
        phi, phi_dot = reference_joint_state(x)
        phi_ref, phi_ref_dot, _ = reference_gait(t)
        return ref.dynamics(reference, x, kp * (phi_ref - phi) + kd * (phi_ref_dot - phi_dot))

    t1 = 1.0
    ts = np.linspace(0.0, t1, 5)
    expected = solve_ivp(
        closed_loop,
        (0.0, t1),
        np.zeros(2 * N + 4),
        method="Radau",
        t_eval=ts,
        rtol=1e-11,
        atol=1e-13,
    ).y.T
    controller = jaxsnake.TorquePD(kp, kd)
    # Gentle gains on a heavy link (4 kd / J = 7.4/s): the default is explicit, Tsit5.
    assert isinstance(jaxsnake.default_solver(robot, controller), diffrax.Tsit5)
    trajectory = jaxsnake.simulate(
        robot,
        jaxsnake.LateralUndulation(**GAIT),
        controller,
        t1,
        ts=jnp.asarray(ts),
        rtol=1e-10,
        atol=1e-12,
    )
    assert_close(trajectory.x, expected, rtol=1e-6, atol=1e-9)


@pytest.fixture(scope="module")
def long_rollout():
    robot, _ = robots()
    gait = jaxsnake.LateralUndulation(**GAIT)
    ts = jnp.linspace(0.0, 20.0, SAVES)
    trajectory = jaxsnake.simulate(robot, gait, jaxsnake.LinearisingPD(20.0, 5.0), 20.0, ts=ts)
    return robot, gait, trajectory


def test_linearising_pd_tracks_the_reference(long_rollout):
    _, gait, trajectory = long_rollout
    phi, phi_dot = trajectory.joint_angles()
    phi_ref, phi_ref_dot, _ = jax.vmap(lambda t: gait(t, N - 1))(trajectory.ts)
    late = trajectory.ts > 10.0
    # e'' + kd e' + kp e = 0 decays like exp(-2.5 t): after 10 s only solver error is left.
    assert float(jnp.max(jnp.abs(phi - phi_ref)[late])) < 1e-5
    assert float(jnp.max(jnp.abs(phi_dot - phi_ref_dot)[late])) < 1e-4
    # Early on the robot starts straight while the reference does not: a real transient.
    assert float(jnp.max(jnp.abs(phi - phi_ref)[trajectory.ts < 0.2])) > 1e-2


@pytest.mark.parametrize("n_links", [4, 10])
def test_energy_quadratures_match_a_dense_trapezoid_rule(n_links):
    # The engine integrates u . phi_dot and sum |u_i phi_dot_i| beside the state. Check both
    # against the trapezoid rule on a 0.5 ms grid of the rollout's own torques and joint
    # rates (quadrature error about 1e-8 J here). The net work is under the step-size
    # control; the absolute work, whose integrand has kinks, is not, and is held to 2e-3 of
    # its final value, the accuracy documented in `jaxsnake.simulate`.
    robot = jaxsnake.SnakeRobot(n_links, 0.07, 1.0, jaxsnake.ViscousFriction(1.0, 10.0))
    gait = jaxsnake.LateralUndulation(0.45, 2.7, 0.5)
    ts = jnp.linspace(0.0, 10.0, 20001)
    trajectory = jaxsnake.simulate(robot, gait, jaxsnake.LinearisingPD(20.0, 5.0), 10.0, ts=ts)
    assert bool(trajectory.success)
    _, phi_dot = trajectory.joint_angles()
    power = trajectory.u * phi_dot

    def trapezoid(values):
        steps = 0.5 * (values[1:] + values[:-1]) * jnp.diff(ts)
        return jnp.concatenate([jnp.zeros(1), jnp.cumsum(steps)])

    work = trapezoid(jnp.sum(power, axis=1))
    absolute = trapezoid(jnp.sum(jnp.abs(power), axis=1))
    assert float(absolute[-1]) > 1.02 * float(jnp.abs(work[-1]))  # joint powers change sign
    assert float(jnp.max(jnp.abs(trajectory.work - work))) < 1e-6 * float(absolute[-1])
    error = float(jnp.max(jnp.abs(trajectory.absolute_work - absolute)))
    assert error < 2e-3 * float(absolute[-1])


def test_trajectory_quantities(long_rollout):
    robot, _, trajectory = long_rollout
    assert bool(trajectory.success)
    # Work is the integral of u . phi_dot: compare with the trapezoid rule on the samples.
    _, phi_dot = trajectory.joint_angles()
    power = jnp.sum(trajectory.u * phi_dot, axis=1)
    trapezoid = jnp.concatenate(
        [jnp.zeros(1), jnp.cumsum(0.5 * (power[1:] + power[:-1]) * jnp.diff(trajectory.ts))]
    )
    assert_close(trajectory.work, trapezoid, rtol=2e-3)
    absolute = jnp.sum(jnp.abs(trajectory.u * phi_dot), axis=1)
    assert float(jnp.min(jnp.diff(trajectory.absolute_work))) >= 0.0
    assert float(trajectory.absolute_work[-1]) >= float(jnp.abs(trajectory.work[-1]))
    assert float(jnp.max(absolute)) > 0.0
    # Window quantities are consistent with each other.
    energy = trajectory.actuator_energy(10.0, 20.0)
    assert_close(trajectory.mean_power(10.0, 20.0), energy / 10.0, rtol=1e-12)
    distance = jnp.linalg.norm(trajectory.displacement(10.0, 20.0))
    assert_close(trajectory.average_speed(10.0, 20.0), distance / 10.0, rtol=1e-12)
    assert_close(
        trajectory.cost_of_transport(10.0, 20.0), energy / (N * MASS * 9.81 * distance), rtol=1e-12
    )
    # The forward velocity averaged over the last two periods matches the time average of
    # (2.5) sampled densely.
    period = 2 * np.pi / GAIT["angular_frequency"]
    window = trajectory.ts >= 20.0 - 2 * period
    v = trajectory.forward_velocity()
    average = float(trajectory.average_forward_velocity(periods=2))
    assert average > 0.01
    assert abs(float(jnp.mean(v[window])) - average) < 0.1 * average
    # Constraint forces and link positions have the documented shapes.
    h_x, h_y = trajectory.constraint_forces()
    assert h_x.shape == h_y.shape == (SAVES, N - 1)
    X, Y = trajectory.link_positions()
    assert_close(jnp.mean(X, axis=1), trajectory.position[:, 0], rtol=1e-12)


def test_isotropic_friction_gives_no_net_motion():
    robot, _ = robots(ct=3.0, cn=3.0)
    trajectory = jaxsnake.simulate(
        robot,
        jaxsnake.LateralUndulation(**GAIT),
        jaxsnake.LinearisingPD(20.0, 5.0),
        10.0,
        ts=jnp.linspace(0.0, 10.0, SAVES),
    )
    assert float(jnp.max(jnp.abs(trajectory.position))) < 1e-9
    assert float(jnp.max(jnp.abs(trajectory.theta))) > 0.1  # the body did undulate


def test_higher_anisotropy_is_faster():
    speeds = []
    for cn in (2.0, 5.0, 10.0, 20.0):
        robot, _ = robots(ct=1.0, cn=cn)
        trajectory = jaxsnake.simulate(
            robot,
            jaxsnake.LateralUndulation(**GAIT),
            jaxsnake.LinearisingPD(20.0, 5.0),
            12.0,
            ts=jnp.asarray([6.0, 12.0]),
        )
        speeds.append(float(trajectory.average_speed(6.0, 12.0)))
    assert np.all(np.diff(speeds) > 0), speeds


def test_a_horizon_given_as_a_number_or_as_an_array_compiles_one_program(caplog):
    # The horizon is an array leaf of the rollout's program: a Python number (weakly
    # typed) and an array of the save times' dtype (strongly typed) must not compile it
    # twice.
    robot, _ = robots()
    gait, controller = jaxsnake.LateralUndulation(**GAIT), jaxsnake.LinearisingPD(20.0, 5.0)
    ts = jnp.asarray([0.25, 0.5])
    with jax.log_compiles(True), caplog.at_level("WARNING", logger="jax"):
        as_number = jaxsnake.simulate(robot, gait, controller, 0.5, ts=ts)
        as_array = jaxsnake.simulate(robot, gait, controller, ts[-1], t0=ts[0] - ts[0], ts=ts)
        later = jaxsnake.simulate(robot, gait, controller, 0.6, ts=jnp.asarray([0.25, 0.6]))
    compiled = [
        r
        for r in caplog.records
        if "_simulate_one" in r.getMessage() and "Finished XLA compilation" in r.getMessage()
    ]
    assert len(compiled) <= 1
    np.testing.assert_array_equal(as_number.x, as_array.x)
    # The same program, run to another horizon: not a result baked into it.
    np.testing.assert_allclose(later.x[0], as_number.x[0], rtol=1e-6, atol=1e-9)
    assert np.max(np.abs(np.asarray(later.x[-1] - as_number.x[-1]))) > 1e-3


def test_solver_failure_is_reported_not_returned_as_nan():
    robot, _ = robots()
    gait = jaxsnake.LateralUndulation(**GAIT)
    with pytest.raises(Exception, match="max_steps|maximum number of solver steps"):
        jaxsnake.simulate(robot, gait, jaxsnake.LinearisingPD(20.0, 5.0), 5.0, max_steps=4)

    def broken(t):
        nan = jnp.where(t > 0.5, jnp.nan, 0.0) * jnp.ones(N - 1)
        return nan, nan, nan

    with pytest.raises(
        Exception, match="non-finite|maximum number of solver steps|minimum step size"
    ):
        jaxsnake.simulate(robot, broken, jaxsnake.LinearisingPD(20.0, 5.0), 1.0, max_steps=2000)


def test_bad_times_and_initial_state_name_the_parameter():
    robot, _ = robots()
    gait, controller = jaxsnake.LateralUndulation(**GAIT), jaxsnake.LinearisingPD(20.0, 5.0)
    with pytest.raises(ValueError, match="t1"):
        jaxsnake.simulate(robot, gait, controller, -1.0)
    with pytest.raises(ValueError, match="ts"):
        jaxsnake.simulate(robot, gait, controller, 1.0, ts=jnp.asarray([0.5, 2.0]))
    with pytest.raises(ValueError, match="ts"):
        jaxsnake.simulate(robot, gait, controller, 1.0, ts=jnp.asarray([0.5, 0.2]))
    with pytest.raises(ValueError, match="x0"):
        jaxsnake.simulate(robot, gait, controller, 1.0, x0=jnp.zeros(3))
    with pytest.raises(TypeError, match="controller"):
        jaxsnake.simulate(robot, gait, "pd", 1.0)
    with pytest.raises(ValueError, match="kp"):
        jaxsnake.LinearisingPD(-1.0, 1.0)
    with pytest.raises(ValueError, match="max_torque"):
        jaxsnake.TorquePD(1.0, 1.0, max_torque=0.0)


def test_jit_and_vmap_agree_with_eager():
    robot, _ = robots()
    controller = jaxsnake.LinearisingPD(20.0, 5.0)
    ts = jnp.asarray([0.5, 1.0])

    def final_position(amplitude):
        gait = jaxsnake.LateralUndulation(amplitude, 2.0, 0.6)
        return jaxsnake.simulate(robot, gait, controller, 1.0, ts=ts).position[-1]

    amplitudes = jnp.asarray([0.2, 0.4, 0.6])
    loop = jnp.stack([final_position(a) for a in amplitudes])
    assert_close(jax.jit(final_position)(amplitudes[1]), loop[1], rtol=1e-12)
    assert_close(jax.vmap(final_position)(amplitudes), loop, rtol=1e-7, atol=1e-10)


def test_torque_saturation_is_respected():
    robot, _ = robots()
    controller = jaxsnake.TorquePD(5.0, 0.2, max_torque=0.05)
    trajectory = jaxsnake.simulate(
        robot, jaxsnake.LateralUndulation(**GAIT), controller, 0.5, ts=jnp.linspace(0, 0.5, 11)
    )
    assert float(jnp.max(jnp.abs(trajectory.u))) <= 0.05 + 1e-12
    assert float(jnp.max(jnp.abs(trajectory.u))) > 0.049  # it does saturate


def test_float32_rollout_runs_and_is_close():
    robot64, _ = robots()
    robot32 = jax.tree_util.tree_map(
        lambda a: a.astype(jnp.float32) if eqx.is_array(a) else a, robot64
    )
    gait32 = jax.tree_util.tree_map(
        lambda a: a.astype(jnp.float32), jaxsnake.LateralUndulation(**GAIT)
    )
    controller = jaxsnake.LinearisingPD(20.0, 5.0)
    ts = jnp.asarray([1.0, 2.0], jnp.float32)
    trajectory = jaxsnake.simulate(robot32, gait32, controller, 2.0, ts=ts, rtol=1e-4, atol=1e-6)
    assert trajectory.x.dtype == jnp.float32
    expected = jaxsnake.simulate(
        robot64, jaxsnake.LateralUndulation(**GAIT), controller, 2.0, ts=jnp.asarray([1.0, 2.0])
    )
    assert_close(trajectory.x, expected.x, rtol=1e-3, atol=1e-5)


@pytest.mark.parametrize("gait_class", [jaxsnake.LateralUndulation, jaxsnake.EelLike])
@pytest.mark.parametrize(
    "friction",
    [
        jaxsnake.ViscousFriction(jnp.linspace(0.5, 1.5, 5), 10.0),
        jaxsnake.CoulombFriction(0.1, jnp.linspace(0.5, 1.0, 5), smoothing=0.05),
        jaxsnake.DirectionalCoulombFriction(0.1, 0.3, 1.0, smoothing=0.05),
    ],
    ids=["viscous", "coulomb", "directional"],
)
def test_batch_minor_vector_field_equals_each_rollout_alone(gait_class, friction):
    # The engine evaluates a batch of these gaits, controllers and friction laws in the
    # batch-minor layout (2N+6, B); every column must equal that rollout evaluated alone.
    n, batch = 6, 5
    rng = np.random.default_rng(3)
    leaf = lambda low, high: jnp.asarray(rng.uniform(low, high, batch))
    robot = jaxsnake.SnakeRobot(n, 0.07, 1.0, friction)
    robot = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (batch,)), robot)
    robot = eqx.tree_at(lambda r: r.half_length, robot, leaf(0.05, 0.1))
    gait = gait_class(leaf(0.2, 0.6), leaf(1.0, 3.0), leaf(0.3, 0.9), leaf(-0.1, 0.1))
    controller = jaxsnake.LinearisingPD(leaf(10.0, 30.0), jnp.full(batch, 5.0))
    assert closed_loop_term._is_batch_minor(robot, gait, controller, batch)
    y = jnp.asarray(rng.normal(size=(2 * n + 6, batch)))
    t = 0.7
    together = jaxsnake.ClosedLoopTerm(robot, gait, controller).vf(t, y, None)
    for b in range(batch):
        pick = lambda tree, b=b: jax.tree_util.tree_map(lambda a: a[b], tree)
        x_dot, _, power, absolute = closed_loop_term._closed_loop(
            pick(robot), pick(gait), pick(controller), t, y[: 2 * n + 4, b]
        )
        alone = jnp.concatenate([x_dot, power[None], absolute[None]])
        assert_close(together[:, b], alone, rtol=1e-12, atol=1e-12)


def test_other_components_fall_back_to_vmap():
    robot = jaxsnake.SnakeRobot(4, 0.07, 1.0, jaxsnake.ViscousFriction(1.0, 10.0))
    gait = jaxsnake.LateralUndulation(0.3, 2.0, 0.5)
    pd = jaxsnake.LinearisingPD(20.0, 5.0)
    batch_minor = closed_loop_term._is_batch_minor
    assert batch_minor(robot, gait, pd, 2)
    assert not batch_minor(robot, gait, pd, 1)  # one rollout: a vector
    assert not batch_minor(robot, jaxsnake.HeadingControl(gait, 1.0, 0.0), pd, 2)
    assert not batch_minor(robot, gait, jaxsnake.TorquePD(1.0, 0.1), 2)
