"""Exact Coulomb friction by implicit time-stepping (`jaxsnake.MoreauTimeStepping`).

Checked against references written here, independent of the scheme: the analytic motion
of a sliding straight robot (deceleration mu g, rest at t = v0 / (mu g)), a general-purpose
constrained minimiser of the step's convex problem, the smoothed law at tight tolerance
as its smoothing goes to zero, and central finite differences of the same discrete scheme.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

import jaxsnake
from jaxsnake._engine import add_batch_axis
from jaxsnake._solvers import piecewise as _piecewise
from jaxsnake._solvers import prescribed_step as _prescribed_step
from jaxsnake._solvers import step_terms as _step_terms
from jaxsnake.kinematics import link_positions

G = 9.81
N = 4
HALF_LENGTH = 0.07
MASS = 1.0


def robot_with(friction, n=N):
    return jaxsnake.SnakeRobot(n, HALF_LENGTH, MASS, friction)


def still_gait():
    """Every joint held at zero: the robot stays straight, a rigid body."""
    return jaxsnake.LateralUndulation(0.0, 1.0, 0.0)


def sliding_state(n, v_x, v_y):
    x0 = np.zeros(2 * n + 4)
    x0[2 * n + 2 :] = v_x, v_y
    return jnp.asarray(x0)


CONTROLLER = jaxsnake.LinearisingPD(20.0, 5.0)
# The save grids' length of the scheme's rollouts below: the number of save times is part
# of a compiled program, so that rollouts of one case on grids of one length share it.
SAVES = 401


# ----------------------------------------------------------------------------------------
# The default and its refusals
# ----------------------------------------------------------------------------------------


def test_exact_coulomb_defaults_to_time_stepping():
    robot = robot_with(jaxsnake.CoulombFriction(0.1, 1.0))
    assert isinstance(jaxsnake.default_solver(robot, CONTROLLER), jaxsnake.MoreauTimeStepping)
    smoothed = robot_with(jaxsnake.CoulombFriction(0.1, 1.0, smoothing=1e-3))
    assert not isinstance(
        jaxsnake.default_solver(smoothed, CONTROLLER), jaxsnake.MoreauTimeStepping
    )


class _Unactuated(jaxsnake.AbstractController):
    """Neither linearising nor a torque controller: the scheme knows no step for it."""

    def closed_loop(self, robot, x, reference):
        u = jnp.zeros(robot.n_links - 1)
        return jaxsnake.dynamics(robot, x, u), u


def test_exact_coulomb_under_a_controller_the_scheme_cannot_take_is_refused_with_advice():
    robot = robot_with(jaxsnake.CoulombFriction(0.1, 1.0))
    with pytest.raises(ValueError, match="smoothing"):
        jaxsnake.default_solver(robot, _Unactuated())


def test_viscous_friction_under_time_stepping_converges_to_the_smooth_solution():
    # A linear viscous law is one quadratic term of the step's problem; the scheme is
    # first order, so its error at 1 ms is ~1e-3 of the motion and halves with the step.
    robot = robot_with(jaxsnake.ViscousFriction(1.0, 10.0))
    gait = jaxsnake.LateralUndulation(0.4, 2.0, 0.6)
    reference = jaxsnake.simulate(robot, gait, CONTROLLER, 3.0, rtol=1e-10, atol=1e-10)
    errors = []
    for h in (2e-3, 1e-3):
        trajectory = jaxsnake.simulate(
            robot, gait, CONTROLLER, 3.0, solver=jaxsnake.MoreauTimeStepping(), dt0=jnp.asarray(h)
        )
        errors.append(float(jnp.max(jnp.abs(trajectory.position[-1] - reference.position[-1]))))
    travelled = float(jnp.linalg.norm(reference.position[-1]))  # from rest at the origin
    assert travelled > 0.02
    assert errors[1] < 5e-3 * travelled
    assert 1.6 < errors[0] / errors[1] < 2.5


@pytest.mark.parametrize(
    "friction", [jaxsnake.DirectionalCoulombFriction(0.1, 0.5, 1.0, smoothing=0.01)]
)
def test_time_stepping_refuses_laws_it_cannot_resolve(friction):
    with pytest.raises(ValueError, match="MoreauTimeStepping needs"):
        jaxsnake.simulate(
            robot_with(friction),
            still_gait(),
            CONTROLLER,
            0.1,
            solver=jaxsnake.MoreauTimeStepping(),
        )


@pytest.mark.parametrize("bad", [0.0, -1e-8, "1e-8"])
def test_stick_velocity_must_be_positive(bad):
    with pytest.raises(ValueError, match="stick_velocity"):
        jaxsnake.MoreauTimeStepping(stick_velocity=bad)


# ----------------------------------------------------------------------------------------
# Stick in finite time
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("axis", ["along", "across"])
def test_a_sliding_straight_robot_stops_at_v0_over_mu_g_and_stays_at_rest(axis):
    mu_t, mu_n, v0, h = 0.1, 1.0, 0.5, 1e-3
    mu = mu_t if axis == "along" else mu_n
    robot = robot_with(jaxsnake.CoulombFriction(mu_t, mu_n))
    stop = v0 / (mu * G)
    ts = jnp.linspace(0.0, 2.5 * stop, SAVES)
    x0 = sliding_state(N, v0, 0.0) if axis == "along" else sliding_state(N, 0.0, v0)
    trajectory = jaxsnake.simulate(robot, still_gait(), CONTROLLER, ts[-1], x0=x0, ts=ts, dt0=h)
    speed = np.asarray(trajectory.x[:, 2 * N + 2 + (0 if axis == "along" else 1)])
    t = np.asarray(ts)
    sliding = t < stop - h
    # Constant deceleration mu g while sliding: the impulse of a sliding law is exact.
    np.testing.assert_allclose(speed[sliding], v0 - mu * G * t[sliding], rtol=0, atol=1e-9)
    # Exactly at rest from the step after the analytic stopping time on.
    assert np.all(np.abs(speed[t > stop + h]) <= 1e-8)
    travelled = float(trajectory.x[-1, N + (0 if axis == "along" else 1)])
    assert travelled == pytest.approx(v0**2 / (2 * mu * G), abs=v0 * h)
    # The other components never move.
    other = np.asarray(trajectory.x[:, 2 * N + 2 + (1 if axis == "along" else 0)])
    assert np.max(np.abs(other)) <= 1e-12


def test_the_smoothed_law_only_decays_towards_rest():
    mu_t, v0, eps = 0.1, 0.5, 1e-3
    robot = robot_with(jaxsnake.CoulombFriction(mu_t, 1.0, smoothing=eps))
    stop = v0 / (mu_t * G)
    ts = jnp.asarray([stop + 0.01, stop + 0.05])
    trajectory = jaxsnake.simulate(
        robot,
        still_gait(),
        CONTROLLER,
        ts[-1],
        x0=sliding_state(N, v0, 0.0),
        ts=ts,
        rtol=1e-10,
        atol=1e-14,
        max_steps=200_000,
    )
    speed = np.asarray(trajectory.x[:, 2 * N + 2])
    # Still moving after the exact law's stopping time, ever slower, never reversing.
    assert np.all(speed > 0)
    assert speed[1] < speed[0] < 1e-2 * v0


def test_the_robot_at_rest_stays_exactly_at_rest():
    robot = robot_with(jaxsnake.CoulombFriction(0.1, 1.0))
    ts = jnp.linspace(0.0, 1.0, SAVES)
    trajectory = jaxsnake.simulate(robot, still_gait(), CONTROLLER, 1.0, ts=ts)
    assert np.max(np.abs(np.asarray(trajectory.x))) == 0.0


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_directional_friction_decelerates_forward_and_backward_at_its_own_mu(direction):
    mu_f, mu_b, v0, h = 0.11, 0.14, 0.3, 1e-3
    robot = robot_with(jaxsnake.DirectionalCoulombFriction(mu_f, mu_b, 0.2))
    # The head, link N, lies at +x when the robot is straight along the x axis.
    x_links, _ = link_positions(robot, jnp.zeros(2 * N + 4))
    assert float(x_links[-1]) > float(x_links[0])
    ts = jnp.linspace(0.0, 0.1, SAVES)
    trajectory = jaxsnake.simulate(
        robot,
        still_gait(),
        CONTROLLER,
        ts[-1],
        x0=sliding_state(N, direction * v0, 0.0),
        ts=ts,
        dt0=h,
    )
    speed = np.asarray(trajectory.x[:, 2 * N + 2])
    mu = mu_f if direction > 0 else mu_b
    np.testing.assert_allclose(speed, direction * (v0 - mu * G * np.asarray(ts)), atol=1e-9)


def test_directional_law_with_equal_coefficients_is_coulomb():
    gait = jaxsnake.LateralUndulation(0.4, 2.0, 0.6)
    ts = jnp.linspace(0.0, 0.5, SAVES)
    a = jaxsnake.simulate(
        robot_with(jaxsnake.DirectionalCoulombFriction(0.15, 0.15, 0.9)),
        gait,
        CONTROLLER,
        0.5,
        ts=ts,
    )
    b = jaxsnake.simulate(
        robot_with(jaxsnake.CoulombFriction(0.15, 0.9)), gait, CONTROLLER, 0.5, ts=ts
    )
    np.testing.assert_allclose(np.asarray(a.x), np.asarray(b.x), rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------------------
# The convex step, against an independent minimiser
# ----------------------------------------------------------------------------------------


def random_step_problem(seed, k=10, stick=False):
    rng = np.random.default_rng(seed)
    jac = tuple(rng.normal(size=k) for _ in range(3))
    free = rng.normal(size=k) * (0.02 if stick else 0.5)
    upper = rng.uniform(0.5, 5.0, size=k)
    lower = upper * rng.uniform(0.5, 1.5, size=k)
    metric = tuple(rng.uniform(0.5, 3.0, size=1)[0] for _ in range(3))
    return jac, free, upper, lower, metric


def minimise_independently(jac, free, upper, lower, metric, h):
    """The step's problem as a smooth constrained one in (x, s+, s-), solved by SLSQP:
    minimise 1/2 x^T M x + h sum(F+ s+ + F- s-) with s+ - s- = a + J x, s+, s- >= 0."""
    k = free.size
    j = np.stack(jac, axis=1)  # (k, 3)
    m = np.asarray(metric)

    def split(z):
        return z[:3], z[3 : 3 + k], z[3 + k :]

    def objective(z):
        x, sp, sm = split(z)
        return 0.5 * np.sum(m * x**2) + h * np.sum(upper * sp + lower * sm)

    def gradient(z):
        x, sp, sm = split(z)
        return np.concatenate([m * x, h * upper, h * lower])

    constraint = {
        "type": "eq",
        "fun": lambda z: split(z)[1] - split(z)[2] - free - j @ split(z)[0],
        "jac": lambda z: np.concatenate([-j, np.eye(k), -np.eye(k)], axis=1),
    }
    z0 = np.concatenate([np.zeros(3), np.maximum(free, 0), np.maximum(-free, 0)])
    bounds = [(None, None)] * 3 + [(0, None)] * (2 * k)
    result = scipy.optimize.minimize(
        objective,
        z0,
        jac=gradient,
        constraints=[constraint],
        bounds=bounds,
        method="SLSQP",
        options=dict(ftol=1e-15, maxiter=1000),
    )
    assert result.success, result.message
    return result.x[:3]


# The step as the scheme runs it, inside a compiled program: one for every problem of this
# size, where an eager call would compile its walk's loop anew each time.
friction_impulse = jax.jit(_piecewise.friction_impulse, static_argnums=(7, 8))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("stick", [False, True])
def test_friction_step_solves_its_convex_problem(seed, stick):
    jac, free, upper, lower, metric, h = *random_step_problem(seed, stick=stick), 0.05
    warm = (jnp.zeros(3), jnp.zeros(free.size, bool))
    impulse, force, stuck, converged = friction_impulse(
        tuple(map(jnp.asarray, jac)),
        jnp.asarray(free),
        jnp.asarray(upper),
        jnp.asarray(lower),
        tuple(map(jnp.asarray, metric)),
        h,
        warm,
        1e-8,
        200,
    )
    assert bool(converged)
    expected = minimise_independently(jac, free, upper, lower, metric, h)
    np.testing.assert_allclose(np.asarray(impulse), expected, rtol=1e-5, atol=1e-7)
    # The optimality conditions: M x = h J^T f with f in -dD(v) component by component.
    v = free + sum(j * float(x) for j, x in zip(jac, impulse, strict=True))
    f = np.asarray(force)
    np.testing.assert_allclose(
        np.asarray(metric) * np.asarray(impulse),
        h * np.stack(jac) @ f,
        rtol=0,
        atol=1e-7 * h * np.max(upper),
    )
    assert np.all(-f <= upper * (1 + 1e-9)) and np.all(f <= lower * (1 + 1e-9))
    sliding = ~np.asarray(stuck)
    np.testing.assert_allclose(f[sliding], np.where(v > 0, -upper, lower)[sliding])
    assert np.all(np.abs(v[~sliding]) <= 1e-8 * (1 + 1e-6))
    # Friction power is never positive where a component slides, and within the stick band
    # |v| < delta of an asymmetric law at most |F+ - F-| delta / 2 (the regularisation).
    assert np.all((f * v)[sliding] <= 0)
    assert np.all((f * v)[~sliding] <= 0.5 * np.abs(upper - lower)[~sliding] * 1e-8 + 1e-18)
    if stick:
        assert np.any(~sliding)


def test_friction_power_is_never_positive_along_a_rollout():
    robot = robot_with(jaxsnake.CoulombFriction(0.1, 1.0), n=6)
    gait = jaxsnake.LateralUndulation(0.25, 1.2, 0.4)
    term = jaxsnake.ClosedLoopTerm(*add_batch_axis((robot, gait, CONTROLLER)), carries_torques=True)
    solver = jaxsnake.MoreauTimeStepping()
    y = jnp.zeros((term.rows, 1))  # the state, the work quadratures, the torques
    assert term.rows == 2 * 6 + 6 + 5
    warm = solver.init(term, 0.0, 1.0, y, None)
    h = 2e-3
    captured = []
    original = _step_terms.piecewise_impulse

    def capture(jac, free, *rest, **keywords):
        out = original(jac, free, *rest, **keywords)
        impulse, force, _, converged = out
        v = free + sum(j * x for j, x in zip(jac, impulse, strict=True))
        captured.append((jnp.max(force * v), converged))
        return out

    def step(carry, t):
        y, warm = carry
        y, warm, _ = _prescribed_step.moreau_step(term, t, h, y, warm)
        return (y, warm), captured[-1]

    _step_terms.piecewise_impulse = capture
    try:
        _, (power, converged) = jax.lax.scan(step, (y, warm), jnp.arange(1500) * h)
    finally:
        _step_terms.piecewise_impulse = original
    assert bool(jnp.all(converged))
    assert float(jnp.max(power)) <= 1e-12


# ----------------------------------------------------------------------------------------
# Against the smoothed law as its smoothing goes to zero
# ----------------------------------------------------------------------------------------


def average_forward_velocity(robot, trajectory, start):
    ts = np.asarray(trajectory.ts)
    fv = jax.vmap(lambda x: jaxsnake.forward_velocity(robot, x))(trajectory.x)
    return float(np.mean(np.asarray(fv)[ts >= start]))


def test_the_smoothed_law_converges_to_the_exact_scheme():
    gait = jaxsnake.LateralUndulation(0.4, 2.0, 0.6)
    t1, ts = 3.0, jnp.linspace(0.0, 3.0, 301)
    exact_robot = robot_with(jaxsnake.CoulombFriction(0.1, 1.0), n=5)
    exact = jaxsnake.simulate(exact_robot, gait, CONTROLLER, t1, ts=ts, dt0=1e-4)
    v_exact = average_forward_velocity(exact_robot, exact, 1.5)
    assert v_exact > 0.05
    errors = []
    for eps in (1e-2, 3e-3, 1e-3, 3e-4):
        robot = robot_with(jaxsnake.CoulombFriction(0.1, 1.0, smoothing=eps), n=5)
        smooth = jaxsnake.simulate(
            robot, gait, CONTROLLER, t1, ts=ts, rtol=1e-9, atol=1e-12, max_steps=400_000
        )
        errors.append(abs(average_forward_velocity(robot, smooth, 1.5) - v_exact) / v_exact)
    # Each smaller smoothing brings the smoothed law closer to the exact scheme, by more
    # than tenfold over the sequence (the exact scheme's own error at its step of 0.1 ms
    # is about 1e-4 of the velocity).
    assert all(a > b for a, b in zip(errors, errors[1:], strict=False))
    assert errors[-1] < 0.1 * errors[0]


def test_the_scheme_converges_at_first_order_in_its_step():
    robot = robot_with(jaxsnake.CoulombFriction(0.1, 1.0), n=5)
    gait = jaxsnake.LateralUndulation(0.4, 2.0, 0.6)
    # The step as an array, so that the four rollouts share one compilation.
    final = {
        h: np.asarray(
            jaxsnake.simulate(robot, gait, CONTROLLER, 2.0, dt0=jnp.asarray(h)).x[-1, 5:7]
        )
        for h in (4e-3, 2e-3, 1e-3, 1.25e-4)
    }
    reference = final[1.25e-4]
    errors = [np.linalg.norm(final[h] - reference) for h in (4e-3, 2e-3, 1e-3)]
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e-3


# ----------------------------------------------------------------------------------------
# Batches, transformations and gradients
# ----------------------------------------------------------------------------------------


def test_a_batch_matches_its_rollouts_one_by_one():
    robot = robot_with(jaxsnake.CoulombFriction(0.1, 1.0))
    amplitudes = jnp.asarray([0.2, 0.35, 0.5])
    gaits = jaxsnake.LateralUndulation(amplitudes, jnp.asarray([1.0, 2.0, 3.0]), 0.5)
    batch = jaxsnake.simulate(robot, gaits, CONTROLLER, 0.5)
    swept = jaxsnake.sweep(robot, gaits, CONTROLLER, 0.5)
    for b in range(3):
        one = jaxsnake.simulate(
            robot,
            jaxsnake.LateralUndulation(amplitudes[b], [1.0, 2.0, 3.0][b], 0.5),
            CONTROLLER,
            0.5,
        )
        np.testing.assert_allclose(np.asarray(batch.x[b]), np.asarray(one.x), atol=1e-12)
        np.testing.assert_allclose(np.asarray(swept.x[b]), np.asarray(one.x), atol=1e-12)


def test_a_gait_without_the_batch_layout_is_mapped():
    robot = robot_with(jaxsnake.CoulombFriction(0.1, 1.0))
    gait = jaxsnake.LateralUndulation(0.4, 2.0, 0.6)
    as_callable = jaxsnake.CallableGait(lambda t: gait(t, N - 1))
    a = jaxsnake.simulate(robot, gait, CONTROLLER, 0.5)
    b = jaxsnake.simulate(robot, as_callable, CONTROLLER, 0.5)
    np.testing.assert_allclose(np.asarray(a.x), np.asarray(b.x), atol=1e-13)


def final_cm_x(amplitude, mu_n, t1=0.6):
    robot = robot_with(jaxsnake.CoulombFriction(0.1, mu_n))
    gait = jaxsnake.LateralUndulation(amplitude, 2.0, 0.6)
    return jaxsnake.simulate(robot, gait, CONTROLLER, t1).x[-1, N]


def test_gradients_are_finite_and_match_finite_differences_of_the_scheme():
    amplitude, mu_n = 0.4, 1.0
    grad = jax.grad(final_cm_x, argnums=(0, 1))(amplitude, mu_n)
    assert all(np.isfinite(float(g)) for g in grad)
    step = 1e-6
    fd_amplitude = (final_cm_x(amplitude + step, mu_n) - final_cm_x(amplitude - step, mu_n)) / (
        2 * step
    )
    fd_mu = (final_cm_x(amplitude, mu_n + step) - final_cm_x(amplitude, mu_n - step)) / (2 * step)
    assert float(grad[0]) == pytest.approx(float(fd_amplitude), rel=1e-4)
    assert float(grad[1]) == pytest.approx(float(fd_mu), rel=1e-4)


def test_jit_and_vmap_of_simulate():
    robot = robot_with(jaxsnake.CoulombFriction(0.1, 1.0))

    def final(amplitude):
        gait = jaxsnake.LateralUndulation(amplitude, 2.0, 0.6)
        return jaxsnake.simulate(robot, gait, CONTROLLER, 0.4).x[-1]

    amplitudes = jnp.asarray([0.2, 0.45])
    mapped = jax.jit(jax.vmap(final))(amplitudes)
    for b in range(2):
        np.testing.assert_allclose(
            np.asarray(mapped[b]), np.asarray(final(amplitudes[b])), atol=1e-12
        )


def test_a_failed_walk_is_reported_not_returned():
    robot = robot_with(jaxsnake.CoulombFriction(0.1, 1.0))
    gait = jaxsnake.LateralUndulation(0.4, 2.0, 0.6)
    solver = jaxsnake.MoreauTimeStepping(max_iterations=1)
    with pytest.raises(eqx.EquinoxRuntimeError):
        jaxsnake.simulate(robot, gait, CONTROLLER, 0.2, solver=solver)
    with pytest.warns(RuntimeWarning, match="did not converge"):
        swept = jaxsnake.sweep(robot, gait, CONTROLLER, 0.2, solver=solver)
    assert not bool(swept.success[0])


def test_a_rigid_slide_does_no_joint_work():
    # A robot sliding with its joints still: the joints do no work, and all the kinetic
    # energy is dissipated by friction.
    robot = robot_with(jaxsnake.CoulombFriction(0.1, 1.0))
    trajectory = jaxsnake.simulate(
        robot, still_gait(), CONTROLLER, 1.0, x0=sliding_state(N, 0.5, 0.0)
    )
    assert abs(float(trajectory.work[-1])) <= 1e-12
    assert abs(float(trajectory.absolute_work[-1])) <= 1e-12


def test_the_step_budget_covers_a_long_horizon_at_a_constant_step():
    from jaxsnake._solve_options import DEFAULT_MAX_STEPS, resolve_options

    robot = robot_with(jaxsnake.CoulombFriction(0.1, 1.0))
    options = resolve_options(robot, CONTROLLER, horizon=(0.0, 200.0))
    assert options.max_steps == 200_001 > DEFAULT_MAX_STEPS
    options = resolve_options(robot, CONTROLLER, horizon=(0.0, 1.0), dt0=1e-3)
    assert options.max_steps == DEFAULT_MAX_STEPS
