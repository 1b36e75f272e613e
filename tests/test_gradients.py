"""Gradients through the rollout: `jax.grad` (checkpointed reverse mode) against central
finite differences, a batch's gradient against the batch of gradients, and `jax.jacfwd`
with `diffrax.ForwardMode` against `jax.grad`.

The objective is the average forward velocity over [6, 10] s of a 10 s rollout of a
five-link robot, a function of ten parameters spread over the gait, the friction law, the
controller and the robot. Tight solver tolerances make the derivative of the discretised
solve (what automatic differentiation gives) agree with that of the exact solution (what
finite differences approach).
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close

import jaxsnake as js
from jaxsnake import AverageForwardVelocity
from jaxsnake._engine import integrate
from jaxsnake._solve_options import resolve_options

N = 5
T1 = 10.0
WINDOW = (6.0, 10.0)
TOL = dict(rtol=1e-10, atol=1e-12)
NAMES = (
    "amplitude",
    "angular_frequency",
    "phase_shift",
    "offset",
    "ct",
    "cn",
    "kp",
    "kd",
    "mass",
    "half_length",
)
V0 = np.array([0.5, 2.0, 0.7, 0.05, 1.0, 10.0, 20.0, 5.0, 1.0, 0.07])
# the parameters the gradient must match finite differences for, component by component
CHECKED = ("amplitude", "angular_frequency", "phase_shift", "ct", "cn")
OBJECTIVE = AverageForwardVelocity(*WINDOW)


def build(v):
    """(robot, gait, controller) from the parameter vector (or a batch of them, (B, 10))."""
    p = dict(zip(NAMES, jnp.moveaxis(jnp.asarray(v), -1, 0), strict=True))
    robot = js.SnakeRobot(N, p["half_length"], p["mass"], js.ViscousFriction(p["ct"], p["cn"]))
    gait = js.LateralUndulation(
        p["amplitude"], p["angular_frequency"], p["phase_shift"], p["offset"]
    )
    return robot, gait, js.LinearisingPD(p["kp"], p["kd"])


def velocity(v, adjoint=None):
    robot, gait, controller = build(v)
    trajectory = js.simulate(
        robot, gait, controller, T1, ts=jnp.asarray(WINDOW), adjoint=adjoint, **TOL
    )
    return OBJECTIVE(trajectory)


def batch_velocity(vs):
    """Sum over a batch of the per-rollout velocities, the batch integrated as one system."""
    robot, gait, controller = build(vs)
    x0 = jnp.zeros((vs.shape[0], 2 * N + 4))
    trajectory = integrate(
        robot,
        gait,
        controller,
        x0,
        0.0,
        T1,
        jnp.asarray(WINDOW),
        resolve_options(robot, controller, solver=diffrax.Tsit5(), max_steps=65536, **TOL),
        throw=True,
    )
    return jnp.sum(eqx.filter_vmap(OBJECTIVE)(trajectory))


def five_point_difference(f, v, k, h):
    """A fourth-order central difference of f along coordinate k."""
    e = np.zeros_like(v)
    e[k] = h
    values = [float(f(jnp.asarray(v + c * e))) for c in (-2, -1, 1, 2)]
    return (values[0] - 8 * values[1] + 8 * values[2] - values[3]) / (12 * h)


@pytest.fixture(scope="module")
def forward():
    return jax.jit(velocity)


@pytest.fixture(scope="module")
def gradient():
    return jax.jit(jax.grad(velocity))


@pytest.fixture(scope="module")
def grad_v0(gradient):
    return np.asarray(gradient(jnp.asarray(V0)))


def test_the_objective_is_a_real_forward_motion(forward):
    # the robot moves forwards at a few cm/s: the gradient below is of a non-trivial value
    value = float(forward(jnp.asarray(V0)))
    assert 0.005 < value < 0.5


def test_gradient_matches_central_differences(forward, grad_v0):
    fd = np.array(
        [
            five_point_difference(forward, V0, k, 1e-3 * max(abs(V0[k]), 0.1))
            for k in range(len(NAMES))
        ]
    )
    for name in CHECKED:
        k = NAMES.index(name)
        assert abs(fd[k]) > 1e-4, f"d v / d {name} = {fd[k]} is too small to test"
        assert abs(grad_v0[k] - fd[k]) <= 1e-5 * abs(fd[k]), (
            f"d v / d {name}: grad {grad_v0[k]!r} vs finite differences {fd[k]!r}"
        )
    # and every other leaf (offset, gains, mass, half-length) norm-wise
    assert_close(grad_v0, fd, rtol=1e-5, atol=0.0, err_msg="grad vs finite differences")


def test_gradient_of_a_batch_is_the_batch_of_gradients(gradient):
    rng = np.random.default_rng(7)
    vs = V0 * (1 + 0.15 * rng.uniform(-1, 1, size=(3, V0.size)))
    batch = np.asarray(jax.jit(jax.grad(batch_velocity))(jnp.asarray(vs)))
    assert batch.shape == vs.shape
    for b in range(vs.shape[0]):
        single = np.asarray(gradient(jnp.asarray(vs[b])))
        assert_close(batch[b], single, rtol=1e-7, atol=0.0, err_msg=f"rollout {b}")
    # the rollouts differ, so do their gradients: the comparison above is not vacuous
    assert np.max(np.abs(batch[0] - batch[1])) > 1e-3 * np.max(np.abs(batch[0]))


def test_jacfwd_with_forward_mode_equals_grad(grad_v0):
    jacobian = jax.jit(jax.jacfwd(lambda v: velocity(v, adjoint=diffrax.ForwardMode())))
    forward_mode = np.asarray(jacobian(jnp.asarray(V0)))
    assert forward_mode.shape == (len(NAMES),)
    assert_close(forward_mode, grad_v0, rtol=1e-9, atol=0.0, err_msg="jacfwd vs grad")
