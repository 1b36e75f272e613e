"""`simulate` on a batch: leaves with a batch axis, as `sweep` takes them, integrated as one
system in one call that jit, vmap and grad transform.

Every batched rollout is checked against its own unbatched `simulate` (to solver
tolerance, since the shared step is at least as fine as each rollout's own) and against
`sweep` on the same engine (exactly), and the batch's gradient against central finite
differences of the batched call.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsnake as js

N = 4
T1 = 2.0
TS = jnp.linspace(0.0, T1, 9)
TIGHT = dict(rtol=1e-10, atol=1e-12)


def problem(amplitude=0.5, omega=2.0, cn=6.0, mass=0.7):
    robot = js.SnakeRobot(N, 0.1, mass, js.ViscousFriction(1.0, cn))
    return robot, js.LateralUndulation(amplitude, omega, 0.6), js.LinearisingPD(20.0, 5.0)


AMPLITUDES = np.array([0.3, 0.45, 0.6])
OMEGAS = np.array([1.5, 2.0, 2.5])


def test_a_batch_equals_its_rollouts_alone_and_sweep():
    robot, gait, controller = problem(AMPLITUDES, OMEGAS)
    batch = js.simulate(robot, gait, controller, T1, ts=TS)
    assert batch.x.shape == (3, TS.shape[0], 2 * N + 4) and batch.success.shape == (3,)
    for k in range(3):
        alone = js.simulate(*problem(AMPLITUDES[k], OMEGAS[k]), T1, ts=TS)
        # Each rollout of the batch takes the shared step, at least as fine as its own:
        # both are within the tolerances of the exact solution.
        np.testing.assert_allclose(batch.x[k], alone.x, rtol=0, atol=2e-6)
        np.testing.assert_allclose(batch.work[k], alone.work, rtol=1e-5, atol=1e-7)
    # The same engine as sweep's shared one: one chunk, in batch order, is the same system.
    swept = js.sweep(robot, gait, controller, T1, ts=TS, group_by_timescale=False)
    for name in ("x", "u", "work", "absolute_work", "period", "success"):
        np.testing.assert_array_equal(getattr(batch, name), getattr(swept, name))


def test_batched_robots_and_initial_states():
    robot, gait, controller = problem(mass=np.array([0.5, 0.9]))
    x0 = np.zeros((2, 2 * N + 4))
    x0[1, N] = 0.3  # the second robot starts 0.3 m along x
    batch = js.simulate(robot, gait, controller, T1, ts=TS, x0=x0, **TIGHT)
    for k, mass in enumerate((0.5, 0.9)):
        alone = js.simulate(*problem(mass=mass), T1, ts=TS, x0=x0[k], **TIGHT)
        np.testing.assert_allclose(batch.x[k], alone.x, rtol=0, atol=1e-8)
    np.testing.assert_allclose(batch.robot.mass, [0.5, 0.9])
    # One x0 for every rollout of a batch of parameters.
    shared = js.simulate(robot, gait, controller, T1, ts=TS, x0=x0[1], **TIGHT)
    np.testing.assert_allclose(shared.x[:, 0], np.broadcast_to(x0[1], (2, 2 * N + 4)))


def test_the_batched_call_works_under_jit_and_vmap():
    _, _, controller = problem()

    def velocities(amplitudes, cn):
        robot, gait, _ = problem(amplitudes, 2.0, cn)
        return js.simulate(robot, gait, controller, T1, ts=TS).average_forward_velocity(t_start=1.0)

    eager = velocities(AMPLITUDES, 6.0)
    np.testing.assert_allclose(jax.jit(velocities)(AMPLITUDES, 6.0), eager, rtol=1e-12)
    # vmap over friction coefficients of a batch of gaits: a (2, 3) table.
    table = jax.vmap(velocities, in_axes=(None, 0))(AMPLITUDES, jnp.array([4.0, 6.0]))
    assert table.shape == (2, 3)
    np.testing.assert_allclose(table[1], eager, rtol=1e-6)
    np.testing.assert_allclose(table[0], velocities(AMPLITUDES, 4.0), rtol=1e-6)


def test_the_gradient_of_a_batch_agrees_with_finite_differences():
    robot, _, controller = problem()

    def mean_velocity(parameters):
        amplitudes, omegas = parameters[:3], parameters[3:]
        gait = js.LateralUndulation(amplitudes, omegas, 0.6)
        trajectory = js.simulate(robot, gait, controller, T1, ts=jnp.array([1.0, T1]), **TIGHT)
        return jnp.mean(trajectory.average_forward_velocity(t_start=1.0))

    parameters = jnp.concatenate([AMPLITUDES, OMEGAS])
    gradient = jax.grad(mean_velocity)(parameters)
    for k in range(6):
        h = 1e-4 * max(1.0, abs(float(parameters[k])))
        e = jnp.zeros(6).at[k].set(h)
        # Fourth-order central difference of the same batched call.
        difference = (
            -mean_velocity(parameters + 2 * e)
            + 8 * mean_velocity(parameters + e)
            - 8 * mean_velocity(parameters - e)
            + mean_velocity(parameters - 2 * e)
        ) / (12 * h)
        np.testing.assert_allclose(gradient[k], difference, rtol=1e-6, atol=1e-10)


def test_a_failed_rollout_of_the_batch_raises():
    robot, gait, controller = problem(AMPLITUDES, OMEGAS)
    with pytest.raises(eqx.EquinoxRuntimeError, match="maximum number of solver steps"):
        js.simulate(robot, gait, controller, T1, max_steps=4)


def test_batch_sizes_must_agree():
    robot, _, controller = problem()
    gait = js.LateralUndulation(AMPLITUDES, OMEGAS[:2], 0.6)
    with pytest.raises(ValueError, match=r"gait\.angular_frequency has batch size 2"):
        js.simulate(robot, gait, controller, T1)
    with pytest.raises(ValueError, match=r"x0 has batch size 2 but gait\.amplitude has 3"):
        js.simulate(
            robot, js.LateralUndulation(AMPLITUDES, 2.0, 0.6), controller, T1, x0=np.zeros((2, 12))
        )


def test_a_large_batch_runs_in_chunks_grouped_by_gait_rate():
    robot, _, controller = problem()
    amplitudes = np.array([0.3, 0.6, 0.4, 0.5, 0.35])
    omegas = np.array([2.5, 1.0, 3.0, 1.5, 2.0])  # out of order: the chunks are regrouped
    gait = js.LateralUndulation(amplitudes, omegas, 0.6)
    chunked = js.simulate(robot, gait, controller, T1, ts=TS, chunk_size=2)
    swept = js.sweep(robot, gait, controller, T1, ts=TS, chunk_size=2)
    # The same steps, in two programs that XLA compiles each its own way: the step counts
    # equal, the states equal to rounding as it accumulates over the steps (far inside the
    # 1e-6 of the tolerances, which the comparison with `whole` below measures).
    for name in ("success", "num_steps"):
        np.testing.assert_array_equal(getattr(chunked, name), getattr(swept, name))
    for name in ("x", "u", "work", "absolute_work"):
        np.testing.assert_allclose(
            getattr(chunked, name), getattr(swept, name), rtol=1e-9, atol=1e-12
        )
    whole = js.simulate(robot, gait, controller, T1, ts=TS, **TIGHT)
    np.testing.assert_allclose(chunked.x, whole.x, rtol=0, atol=2e-6)
    # The gradient passes through the chunks.
    velocity = lambda a: js.simulate(
        robot, js.LateralUndulation(a, omegas, 0.6), controller, T1, ts=TS, chunk_size=2
    ).average_forward_velocity(t_start=1.0)
    jacobian = jax.jacrev(lambda a: velocity(a))(jnp.asarray(amplitudes))
    assert jacobian.shape == (5, 5) and np.all(np.isfinite(jacobian))
    # Each rollout's velocity depends on its own amplitude only.
    np.testing.assert_allclose(jacobian - np.diag(np.diag(jacobian)), 0.0, atol=1e-12)
