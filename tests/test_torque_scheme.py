"""`ClosedLoopRosenbrock` (jaxsnake/_solvers/closed_loop_rosenbrock.py): a Rosenbrock solver for the stiff
closed loop of `TorquePD` that steps a batch as one system.

Checked against a tight explicit reference (Tsit5 at rtol 1e-10, an independent method)
on a short horizon, with and without torque saturation, for one rollout and a batch with
different gains, through `simulate` and `sweep`; its linear solve against a dense one;
jit, vmap and a reverse-mode gradient against central differences; and bad input.
"""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import gradient_and_central_differences

import jaxsnake as js
from jaxsnake import _engine
from jaxsnake._solve_options import resolve_options
from jaxsnake._solvers.closed_loop_rosenbrock import ClosedLoopRosenbrock, _ClosedLoopJacobian

N = 5
T1 = 1.0
TS = jnp.linspace(0.0, T1, 41)  # spaced finer than the steps: the dense output is used
# Final and intermediate states agree to well within this; a sign error in the matrix or
# in a coefficient moves the snake by centimetres.
TOLERANCE = 2e-5


def _robot(n=N):
    return js.SnakeRobot(n, 0.07, 1.0, js.ViscousFriction(1.0, 10.0))


def _gait():
    return js.LateralUndulation(0.4, 2.0, 0.6)


def _reference(robot, gait, controller, t1=T1, ts=TS):
    return js.simulate(
        robot, gait, controller, t1, ts=ts, solver=diffrax.Tsit5(), rtol=1e-10, atol=1e-12,
        max_steps=200_000,
    )  # fmt: skip


def _assert_agrees(trajectory, reference):
    np.testing.assert_allclose(trajectory.x, reference.x, rtol=0, atol=TOLERANCE)
    np.testing.assert_allclose(trajectory.work, reference.work, rtol=0, atol=TOLERANCE)
    np.testing.assert_allclose(trajectory.u, reference.u, rtol=0, atol=1e-3)


@pytest.fixture(scope="module")
def references():
    """The reference rollouts without and with saturation (max_torque = 0.1 N m)."""
    robot, gait = _robot(), _gait()
    return {
        max_torque: _reference(robot, gait, js.TorquePD(5.0, 0.5, max_torque=max_torque))
        for max_torque in (None, 0.1)
    }


@pytest.mark.parametrize("max_torque", [None, 0.1])
def test_one_rollout_agrees_with_a_tight_reference(references, max_torque):
    reference = references[max_torque]
    if max_torque is not None:  # the clipped branch is exercised, on and off
        saturated = np.isclose(np.abs(reference.u), max_torque)
        assert saturated.any() and not saturated.all()
    controller = js.TorquePD(5.0, 0.5, max_torque=max_torque)
    trajectory = js.simulate(
        _robot(), _gait(), controller, T1, ts=TS, solver=ClosedLoopRosenbrock()
    )
    assert bool(trajectory.success)
    _assert_agrees(trajectory, reference)
    # The joints have moved far beyond the tolerance, so agreement says something.
    assert np.abs(reference.x[-1] - reference.x[0]).max() > 1e4 * TOLERANCE


def test_a_w_matrix_of_the_pd_torque_alone_agrees_with_the_reference(references):
    """The Rosenbrock-W variant (`jacobian="pd_torque"`, `method="ros34pw2"`)."""
    controller = js.TorquePD(5.0, 0.5, max_torque=0.1)
    solver = ClosedLoopRosenbrock(method="ros34pw2", jacobian="pd_torque")
    trajectory = js.simulate(_robot(), _gait(), controller, T1, ts=TS, solver=solver)
    _assert_agrees(trajectory, references[0.1])


@pytest.fixture(scope="module")
def batch():
    """Three rollouts with different gains (one saturating), their references one by one."""
    kp = jnp.array([2.0, 5.0, 20.0])
    controller = js.TorquePD(kp, 0.1 * kp, max_torque=jnp.array([1.0, 1.0, 0.1]))
    robot, gait = _robot(), _gait()
    references = [
        _reference(robot, gait, js.TorquePD(kp[b], 0.1 * kp[b], controller.max_torque[b]))
        for b in range(3)
    ]
    return robot, gait, controller, references


def test_a_sweep_with_different_gains_agrees_with_the_references(batch):
    robot, gait, controller, references = batch
    trajectory = js.sweep(robot, gait, controller, T1, ts=TS, solver=ClosedLoopRosenbrock())
    assert np.all(trajectory.success)
    # One system: every rollout took the shared steps.
    assert len(set(np.asarray(trajectory.num_steps).tolist())) == 1
    for b, reference in enumerate(references):
        _assert_agrees(jax.tree_util.tree_map(lambda a, b=b: a[b], trajectory), reference)


def test_a_batched_simulate_agrees_with_the_sweep(batch):
    robot, gait, controller, _ = batch
    solver = ClosedLoopRosenbrock()
    batched = js.simulate(robot, gait, controller, T1, ts=TS, solver=solver)
    swept = js.sweep(robot, gait, controller, T1, ts=TS, solver=solver)
    np.testing.assert_allclose(batched.x, swept.x, rtol=0, atol=1e-12)


def test_the_solver_is_explicit_to_the_engine():
    """Not a `diffrax.AbstractImplicitSolver`, so the engine keeps the shared batch."""
    solver = ClosedLoopRosenbrock()
    assert not isinstance(solver, diffrax.AbstractImplicitSolver)
    options = resolve_options(_robot(), js.TorquePD(5.0, 0.5), solver=solver)
    assert not options.is_implicit


def test_the_velocity_space_solve_equals_the_dense_solve():
    """(I - tau A) z = r, solved by eliminating the positions, against a dense solve with
    the Jacobian of the engine's vector field by `jax.jacfwd`, for two rollouts."""
    batch = 2
    robot = _engine.broadcast_batch_axis(_robot(), batch)
    gait = js.LateralUndulation(jnp.array([0.3, 0.5]), jnp.array([1.0, 2.5]), 0.6)
    gait = jax.tree_util.tree_map(
        lambda a: jnp.broadcast_to(a, (batch,)) if jnp.ndim(a) == 0 else a, gait
    )
    controller = js.TorquePD(jnp.array([5.0, 50.0]), jnp.array([0.5, 5.0]), jnp.array([0.3, 9.0]))
    term = js.ClosedLoopTerm(robot, gait, controller)
    rng = np.random.default_rng(0)
    y = jnp.asarray(rng.normal(scale=0.3, size=(2 * N + 6, batch)))
    tau, t, time_scale = 0.004, 0.7, 0.01
    rhs = jnp.asarray(rng.normal(size=y.shape))

    @jax.jit
    def solve(term, y, rhs):
        f0, matrix = _ClosedLoopJacobian.linearise(term, t, y, tau)
        return f0, matrix.solve(rhs, time_scale)

    f0, solved = solve(term, y, rhs)
    np.testing.assert_allclose(f0, term.vf(t, y, None), rtol=1e-14, atol=1e-14)

    @jax.jit
    def dense_solve(one, state, rhs):
        def field(state, time):
            return js.ClosedLoopTerm(*one).vf(time, state[:, None], None)[:, 0]

        jacobian = jax.jacfwd(field)(state, t)
        rate = jax.jacfwd(field, argnums=1)(state, t)
        return jnp.linalg.solve(jnp.eye(2 * N + 6) - tau * jacobian, rhs + time_scale * rate)

    for b in range(batch):
        one = jax.tree_util.tree_map(lambda a, b=b: a[b : b + 1], (robot, gait, controller))
        dense = dense_solve(one, y[:, b], rhs[:, b])
        np.testing.assert_allclose(solved[:, b], dense, rtol=1e-10, atol=1e-12)


def test_jit_and_vmap_agree_with_eager():
    robot, controller = _robot(), js.TorquePD(5.0, 0.5)
    solver = ClosedLoopRosenbrock()

    def final_position(amplitude):
        gait = js.LateralUndulation(amplitude, 2.0, 0.6)
        return js.simulate(robot, gait, controller, 0.3, solver=solver).x[-1, N : N + 2]

    amplitudes = jnp.array([0.3, 0.5])
    eager = np.stack([final_position(a) for a in amplitudes])
    np.testing.assert_allclose(jax.jit(final_position)(amplitudes[0]), eager[0], atol=1e-12)
    np.testing.assert_allclose(jax.vmap(final_position)(amplitudes), eager, atol=1e-7)


@pytest.mark.slow  # its compilation: reverse mode through the forward-mode Jacobian
def test_reverse_mode_gradient_matches_central_differences():
    """Through the Jacobian too: the step is differentiated exactly, forward-over-reverse
    where it linearises the closed loop."""
    robot = _robot(3)

    def objective(parameters):
        amplitude, kp = parameters
        gait = js.LateralUndulation(amplitude, 2.0, 0.6)
        trajectory = js.simulate(
            robot, gait, js.TorquePD(kp, 0.1 * kp), 0.4, solver=ClosedLoopRosenbrock(),
            adjoint=diffrax.RecursiveCheckpointAdjoint(),
        )  # fmt: skip
        return trajectory.x[-1, 3] + 0.5 * trajectory.x[-1, 4] + trajectory.work[-1]

    gradient, central = gradient_and_central_differences(objective, [0.4, 5.0], 1e-5)
    assert np.all(np.abs(gradient) > 1e-6)  # a gradient that is there
    np.testing.assert_allclose(gradient, central, rtol=1e-3)


def test_bad_options_are_refused_by_name():
    with pytest.raises(ValueError, match="method must be one of"):
        ClosedLoopRosenbrock(method="rk4")
    with pytest.raises(ValueError, match="jacobian must be one of"):
        ClosedLoopRosenbrock(jacobian="numerical")


def test_a_pd_torque_matrix_needs_a_torque_pd():
    with pytest.raises(TypeError, match="controller must be a TorquePD"):
        js.simulate(
            _robot(), _gait(), js.LinearisingPD(20.0, 5.0), 0.1,
            solver=ClosedLoopRosenbrock(jacobian="pd_torque"),
        )  # fmt: skip


def test_it_steps_only_the_closed_loop_term():
    # Diffrax ties a solver to its terms by `term_structure`: any other term is refused
    # before anything is traced.
    term = diffrax.ODETerm(lambda t, y, args: -y)
    for solver in (ClosedLoopRosenbrock(), js.MoreauTimeStepping()):
        with pytest.raises(ValueError, match="Terms are not compatible with solver"):
            diffrax.diffeqsolve(term, solver, 0.0, 1.0, 0.1, jnp.ones(3))


def test_a_robot_too_large_for_its_dense_jacobian_is_refused():
    robot = js.SnakeRobot(4001, 0.07, 1.0, js.ViscousFriction(1.0, 10.0))
    with pytest.raises(ValueError, match=r"n_links = 4001 is more than 4000"):
        js.simulate(
            robot, _gait(), js.LinearisingPD(20.0, 5.0), 1e-3, solver=ClosedLoopRosenbrock()
        )
