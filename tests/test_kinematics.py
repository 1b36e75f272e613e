"""Kinematics, eqs. (2.1)-(2.14), (2.34c)-(2.34d) and (2.37)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref
from helpers import (
    HALF_LENGTH,
    N_VALUES,
    assert_close,
    assert_tree_allclose,
    check_float32,
    check_grad_wrt_arrays,
    check_jit_matches_eager,
    check_vmap_matches_loop,
    make_pair,
    make_robot,
    make_robot_float32,
    random_states,
)

import jaxsnake
from jaxsnake import kinematics as kin

link_positions = jax.jit(jaxsnake.link_positions)
link_velocities = jax.jit(jaxsnake.link_velocities)
link_velocities_sigma = jax.jit(kin.link_velocities_sigma)
heading = jax.jit(jaxsnake.heading)
forward_velocity = jax.jit(jaxsnake.forward_velocity)


def np_A(n):
    A = np.zeros((n - 1, n))
    for i in range(n - 1):
        A[i, i] = A[i, i + 1] = 1.0
    return A


def np_D(n):
    D = np.zeros((n - 1, n))
    for i in range(n - 1):
        D[i, i], D[i, i + 1] = 1.0, -1.0
    return D


# ----------------------------------------------------------------------------------------
# Matrices
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", N_VALUES)
def test_addition_and_difference_matrices(n):
    A = np.asarray(kin.addition_matrix(n))
    D = np.asarray(kin.difference_matrix(n))
    assert A.shape == D.shape == (n - 1, n)
    assert_close(A, np_A(n), rtol=0, atol=0)
    assert_close(D, np_D(n), rtol=0, atol=0)
    v = np.arange(1.0, n + 1) ** 2
    assert_close(A @ v, v[:-1] + v[1:], rtol=0, atol=0)
    assert_close(D @ v, v[:-1] - v[1:], rtol=0, atol=0)


@pytest.mark.parametrize("n", N_VALUES)
def test_T_and_its_inverse(n):
    T = np.asarray(kin.T_matrix(n))
    Ti = np.asarray(kin.T_inverse(n))
    assert T.shape == Ti.shape == (n, n)
    expected_T = np.vstack([np_D(n), np.full((1, n), 1.0 / n)])  # (2.9)
    assert_close(T, expected_T, rtol=0, atol=1e-15)
    assert_close(Ti @ T, np.eye(n), rtol=0, atol=1e-12)
    assert_close(T @ Ti, np.eye(n), rtol=0, atol=1e-12)
    D = np_D(n)
    expected_Ti = np.hstack([D.T @ np.linalg.inv(D @ D.T), np.ones((n, 1))])  # (2.10)
    assert_close(Ti, expected_Ti, rtol=1e-12)


@pytest.mark.parametrize("n", N_VALUES)
def test_K_and_V_matrices(n):
    K = np.asarray(kin.K_matrix(n))
    V = np.asarray(kin.V_matrix(n))
    A, D = np_A(n), np_D(n)
    inv = np.linalg.inv(D @ D.T)
    assert_close(K, A.T @ inv @ D, rtol=1e-12)  # (2.34d)
    assert_close(V, A.T @ inv @ A, rtol=1e-12)  # (2.34c)
    assert_close(K @ K.T, V, rtol=1e-12)
    assert_close(V, V.T, rtol=1e-14)


@pytest.mark.parametrize("n", N_VALUES)
def test_K_reproduces_chain_positions(n):
    """(2.11): X = -l K^T cos(theta) + e p_x against the chain walk of (2.6)."""
    K = np.asarray(kin.K_matrix(n))
    l = 0.3
    for x in random_states(30 + n, n, count=3):
        th, p = x[:n], x[n : n + 2]
        X, Y = ref.link_positions_chain(th, p, l)
        assert_close(-l * K.T @ np.cos(th) + p[0], X, rtol=1e-12)
        assert_close(-l * K.T @ np.sin(th) + p[1], Y, rtol=1e-12)


@pytest.mark.parametrize("n", N_VALUES)
def test_H_matrix(n):
    H = np.asarray(kin.H_matrix(n))
    assert_close(H, np.triu(np.ones((n, n))), rtol=0, atol=0)  # (2.37)
    rng = np.random.default_rng(n)
    theta = rng.uniform(-3, 3, n)
    phibar = np.concatenate([theta[:-1] - theta[1:], [theta[-1]]])
    assert_close(H @ phibar, theta, rtol=1e-14)


@pytest.mark.parametrize("n", N_VALUES)
def test_sigma_rows(n):
    """(2.14): sigma_i = [a_1..a_{i-1}, (a_i+b_i)/2, b_{i+1}..b_N], and sigma = -l K^T."""
    l = 0.3
    robot = make_robot(n, "viscous_aniso", half_length=l)
    sig = np.asarray(kin.sigma(robot))
    assert sig.shape == (n, n)
    expected = np.zeros((n, n))
    for i in range(1, n + 1):
        for j in range(1, n + 1):
            a_j = l * (2 * j - 1) / n
            b_j = l * (2 * j - 1 - 2 * n) / n
            if j < i:
                expected[i - 1, j - 1] = a_j
            elif j == i:
                expected[i - 1, j - 1] = (a_j + b_j) / 2
            else:
                expected[i - 1, j - 1] = b_j
    assert_close(sig, expected, rtol=1e-13)
    K = np.asarray(kin.K_matrix(n))
    assert_close(sig, -l * K.T, rtol=1e-12)


# ----------------------------------------------------------------------------------------
# Positions and velocities
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", N_VALUES)
def test_link_positions_vs_chain_walk(n):
    robot, rrobot = make_pair(n, "viscous_aniso")
    for x in random_states(40 + n, n):
        X, Y = link_positions(robot, x)
        assert X.shape == Y.shape == (n,)
        assert_tree_allclose((X, Y), ref.link_positions(rrobot, x), rtol=1e-12)


@pytest.mark.parametrize("n", N_VALUES)
def test_link_positions_satisfy_constraints(n):
    """(2.6): neighbouring CMs are l cos + l cos apart; (2.4): their mean is p."""
    robot = make_robot(n, "viscous_aniso")
    l = HALF_LENGTH
    for x in random_states(50 + n, n):
        th, p = x[:n], x[n : n + 2]
        X, Y = (np.asarray(a) for a in link_positions(robot, x))
        assert_close(X[1:] - X[:-1], l * np.cos(th[:-1]) + l * np.cos(th[1:]), rtol=1e-12)
        assert_close(Y[1:] - Y[:-1], l * np.sin(th[:-1]) + l * np.sin(th[1:]), rtol=1e-12)
        assert_close([X.mean(), Y.mean()], p, rtol=1e-12, atol=1e-14)


def test_head_is_link_n():
    """A straight snake at theta = 0 has its links ordered along +x: link N is the head."""
    n = 5
    robot = make_robot(n, "viscous_aniso")
    X, Y = (np.asarray(a) for a in link_positions(robot, np.zeros(2 * n + 4)))
    assert np.all(np.diff(X) > 0)
    assert_close(np.diff(X), np.full(n - 1, 2 * HALF_LENGTH), rtol=1e-14)
    assert_close(Y, np.zeros(n), rtol=0, atol=1e-15)


@pytest.mark.parametrize("n", N_VALUES)
def test_link_velocities_vs_chain_walk(n):
    robot, rrobot = make_pair(n, "viscous_aniso")
    for x in random_states(60 + n, n):
        expected = ref.link_velocities(rrobot, x)
        assert_tree_allclose(link_velocities(robot, x), expected, rtol=1e-12)
        # (2.13)-(2.14) give the same velocities as (2.12).
        assert_tree_allclose(link_velocities_sigma(robot, x), expected, rtol=1e-12)


@pytest.mark.parametrize("n", [2, 5, 10])
def test_link_velocities_are_time_derivative_of_positions(n):
    """jax.jvp of link_positions along (theta_dot, p_dot) equals link_velocities."""
    robot = make_robot(n, "viscous_aniso")
    for x in random_states(70 + n, n, count=3):
        tangent = np.concatenate([x[n + 2 :], np.zeros(n + 2)])
        _, dpos = jax.jvp(lambda s: jaxsnake.link_positions(robot, s), (x,), (tangent,))
        assert_tree_allclose(link_velocities(robot, x), dpos, rtol=1e-12)


@pytest.mark.parametrize("n", [2, 5, 10])
def test_link_velocities_finite_difference_along_motion(n):
    """Positions at x(t +- h) with x(t) moving at constant rates: independent of autodiff."""
    robot = make_robot(n, "viscous_aniso")
    h = 1e-6
    for x in random_states(75 + n, n, count=2):
        rate = np.concatenate([x[n + 2 :], np.zeros(n + 2)])
        plus = link_positions(robot, x + h * rate)
        minus = link_positions(robot, x - h * rate)
        fd = tuple(
            (np.asarray(a) - np.asarray(b)) / (2 * h) for a, b in zip(plus, minus, strict=True)
        )
        assert_tree_allclose(link_velocities(robot, x), fd, rtol=1e-7)


@pytest.mark.parametrize("n", N_VALUES)
def test_heading_and_forward_velocity(n):
    """(2.2) and (2.5)."""
    robot, rrobot = make_pair(n, "viscous_aniso")
    for x in random_states(80 + n, n):
        th_bar = np.mean(x[:n])
        pd = x[2 * n + 2 :]
        assert_close(heading(robot, x), th_bar, rtol=1e-14)
        assert_close(
            forward_velocity(robot, x), pd[0] * np.cos(th_bar) + pd[1] * np.sin(th_bar), rtol=1e-13
        )
        assert_close(heading(robot, x), ref.heading(rrobot, x), rtol=1e-14)
        assert_close(forward_velocity(robot, x), ref.forward_velocity(rrobot, x), rtol=1e-13)
        assert np.shape(heading(robot, x)) == ()
        assert np.shape(forward_velocity(robot, x)) == ()


def test_matrices_are_jax_arrays():
    n = 4
    robot = make_robot(n, "viscous_aniso")
    for m in [
        kin.addition_matrix(n),
        kin.difference_matrix(n),
        kin.T_matrix(n),
        kin.T_inverse(n),
        kin.K_matrix(n),
        kin.V_matrix(n),
        kin.H_matrix(n),
        kin.sigma(robot),
    ]:
        assert isinstance(m, jax.Array)


# ----------------------------------------------------------------------------------------
# Transformations
# ----------------------------------------------------------------------------------------

KIN_FUNCTIONS = {
    "link_positions": jaxsnake.link_positions,
    "link_velocities": jaxsnake.link_velocities,
    "link_velocities_sigma": kin.link_velocities_sigma,
    "heading": jaxsnake.heading,
    "forward_velocity": jaxsnake.forward_velocity,
}


@pytest.mark.parametrize("fname", list(KIN_FUNCTIONS))
def test_kinematics_transforms(fname):
    fn = KIN_FUNCTIONS[fname]
    n = 4
    robot = make_robot(n, "viscous_aniso")
    states = random_states(90, n, count=3)
    check_jit_matches_eager(fn, robot, states[0])
    check_vmap_matches_loop(fn, (robot,), [(x,) for x in states])
    check_grad_wrt_arrays(fn, (robot, states[0]), argnums=(1,))
    check_float32(
        lambda: fn(make_robot_float32(n, "viscous_aniso"), states[0].astype(np.float32)),
        lambda: fn(robot, states[0].astype(np.float32).astype(np.float64)),
    )


def test_sigma_grad_wrt_half_length():
    n = 5
    robot = make_robot(n, "viscous_aniso")

    def f(l):
        r = jaxsnake.SnakeRobot(n, l, robot.mass, robot.friction)
        return jnp.sum(kin.sigma(r) ** 2)

    l0 = 0.3
    h = 1e-6
    fd = (f(l0 + h) - f(l0 - h)) / (2 * h)
    assert_close(jax.grad(f)(l0), fd, rtol=1e-7)
