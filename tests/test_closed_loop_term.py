"""`jaxsnake.ClosedLoopTerm`: the closed loop as a Diffrax term that owns the engine's state.

Its rows are checked part by part against the state's definition, and a solve of the term
by hand, with `diffrax.diffeqsolve`, against the engine's rollout of the same case."""

import diffrax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsnake as js
from jaxsnake._engine import add_batch_axis
from jaxsnake._solvers.base import engine_layout

N = 5
GAIT = js.LateralUndulation(0.4, 2.0, 0.6)
PD = js.LinearisingPD(20.0, 5.0)
PEGS_AND_A_WALL = js.Environment(
    pegs=[[0.3, 0.15, 0.02], [0.6, -0.1, 0.02]], walls=[[0.0, 0.6, -1.5708]]
)


def _robot(friction, environment=None):
    return js.SnakeRobot(N, 0.07, 1.0, friction, environment=environment)


@pytest.mark.parametrize("carries_torques", [False, True])
@pytest.mark.parametrize("environment", [None, PEGS_AND_A_WALL], ids=["open", "obstacles"])
def test_its_rows_split_and_join_as_the_state_defines_them(environment, carries_torques):
    robot = _robot(js.CoulombFriction(0.1, 1.0), environment)
    term = js.ClosedLoopTerm(*add_batch_axis((robot, GAIT, PD)), carries_torques=carries_torques)
    obstacles = 0 if environment is None else 3
    impulses = 2 * obstacles * N
    assert term.rows == 2 * N + 4 + 2 + impulses + (N - 1 if carries_torques else 0)
    assert term.carries_torques == carries_torques
    y = jnp.asarray(np.random.default_rng(0).normal(size=(term.rows, 3)))
    parts = term.split(y)
    np.testing.assert_array_equal(parts.x, y[: 2 * N + 4])
    np.testing.assert_array_equal(parts.work, y[2 * N + 4])
    np.testing.assert_array_equal(parts.absolute_work, y[2 * N + 5])
    assert parts.contact_impulse.shape == (impulses, 3)
    assert (parts.u is not None) == carries_torques
    np.testing.assert_array_equal(term.join(*parts), y)


def test_its_initial_state_carries_the_closed_loops_torques():
    robot = _robot(js.ViscousFriction(1.0, 10.0))
    x0 = jnp.zeros((1, robot.state_size)).at[0, 1].set(0.2)
    term = js.ClosedLoopTerm(*add_batch_axis((robot, GAIT, PD)), carries_torques=True)
    y0 = term.initial_state(0.3, x0)
    parts = term.split(y0)
    np.testing.assert_array_equal(parts.x[:, 0], x0[0])
    assert float(parts.work[0]) == 0.0 and float(parts.absolute_work[0]) == 0.0
    _, u = PD.closed_loop(robot, x0[0], GAIT.reference(0.3, robot, x0[0]))
    np.testing.assert_allclose(parts.u[:, 0], u, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "friction, solver",
    [
        (js.CoulombFriction(0.1, 1.0), js.MoreauTimeStepping()),
        (js.ViscousFriction(1.0, 10.0), diffrax.Tsit5()),
    ],
    ids=["moreau", "tsit5"],
)
def test_a_solve_of_the_term_by_hand_is_the_engines_rollout(friction, solver):
    # The engine adds nothing to the term but its checks and its bookkeeping: the same
    # solver, step and term by hand give the rollout that `simulate` returns.
    robot = _robot(friction)
    layout = engine_layout(solver)
    term = js.ClosedLoopTerm(
        *add_batch_axis((robot, GAIT, PD)), carries_torques=layout.carries_torques
    )
    y0 = term.initial_state(0.0, jnp.zeros((1, robot.state_size)))
    step = 1e-3
    solution = diffrax.diffeqsolve(
        term, solver, 0.0, 0.5, step, y0, stepsize_controller=diffrax.ConstantStepSize()
    )
    parts = term.split(solution.ys[-1])
    if layout.constant_step is None:
        # An adaptive solver: the engine's rollout, held to a tight tolerance, agrees with
        # Tsit5's fifth order at 1 ms.
        rollout = js.simulate(robot, GAIT, PD, 0.5, solver=solver, rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose(parts.x[:, 0], rollout.x[-1], rtol=0, atol=1e-9)
        np.testing.assert_allclose(parts.work[0], rollout.work[-1], rtol=0, atol=1e-9)
        return
    rollout = js.simulate(robot, GAIT, PD, 0.5, solver=solver, dt0=step)
    np.testing.assert_allclose(parts.x[:, 0], rollout.x[-1], rtol=0, atol=1e-13)
    np.testing.assert_allclose(parts.u[:, 0], rollout.u[-1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(parts.work[0], rollout.work[-1], rtol=0, atol=1e-13)
