r"""The dynamics of the snake robot in link angles, Sect. 2.6.

$$\mathbf M_\theta\ddot\theta + \mathbf W\dot\theta^2 - l\mathbf S_\theta\mathbf K\mathbf f_{R,x}
+ l\mathbf C_\theta\mathbf K\mathbf f_{R,y} = \mathbf D^T\mathbf u, \qquad
Nm\ddot{\mathbf p} = \mathbf E^T\mathbf f_R, \qquad (2.33)$$

with $\mathbf M_\theta$, $\mathbf W$ of (2.34a)–(2.34b).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ._checks import check_shape
from ._trig import sincos
from .kinematics import (
    _addition,
    _difference,
    _v_matrix,
    check_state,
    constant,
    ground_forces,
    k_products,
    link_velocities,
    split_state,
    v_products,
)
from .robot import SnakeRobot

__all__ = [
    "mass_matrix",
    "coriolis_matrix",
    "friction_torques",
    "dynamics",
    "link_accelerations",
    "constraint_forces",
]


def _ground_forces(robot: SnakeRobot, x: Array):
    r"""$\mathbf f_R$ of (2.33) at `x`: ground friction and, on a slope, in-plane gravity."""
    theta = split_state(robot, x)[0]
    return ground_forces(robot, theta, *link_velocities(robot, x))


def check_torque(robot: SnakeRobot, u) -> Array:
    """`u` as an array, after checking it has the shape (N - 1,) of Table 2.1."""
    n = robot.n_links
    return check_shape("u", u, (n - 1,), f"one torque per joint of N={n} links")


def mass_matrix(robot: SnakeRobot, theta: Float[Array, " n"]) -> Float[Array, "n n"]:
    r"""$\mathbf M_\theta = J\mathbf I_N + ml^2\mathbf S_\theta\mathbf V\mathbf S_\theta
    + ml^2\mathbf C_\theta\mathbf V\mathbf C_\theta$, eq. (2.34a)."""
    v = constant(_v_matrix(robot.n_links), theta)
    s, c = sincos(theta)
    ml2 = robot.mass * robot.half_length**2
    return robot.inertia * jnp.eye(robot.n_links, dtype=theta.dtype) + ml2 * (
        s[:, None] * v * s[None, :] + c[:, None] * v * c[None, :]
    )


def coriolis_matrix(robot: SnakeRobot, theta: Float[Array, " n"]) -> Float[Array, "n n"]:
    r"""$\mathbf W = ml^2\mathbf S_\theta\mathbf V\mathbf C_\theta
    - ml^2\mathbf C_\theta\mathbf V\mathbf S_\theta$, eq. (2.34b)."""
    v = constant(_v_matrix(robot.n_links), theta)
    s, c = sincos(theta)
    ml2 = robot.mass * robot.half_length**2
    return ml2 * (s[:, None] * v * c[None, :] - c[:, None] * v * s[None, :])


def friction_torques(
    robot: SnakeRobot,
    theta: Float[Array, " n"],
    f_x: Float[Array, " n"],
    f_y: Float[Array, " n"],
) -> Float[Array, " n"]:
    r"""The friction terms of (2.33a) moved to the right-hand side:
    $l\mathbf S_\theta\mathbf K\mathbf f_{R,x} - l\mathbf C_\theta\mathbf K\mathbf f_{R,y}$."""
    l = robot.half_length
    s, c = sincos(theta)
    k_f_x, k_f_y = k_products(f_x, f_y)
    return l * (s * k_f_x - c * k_f_y)


def _joint_torque_terms(u: Float[Array, " n-1"]) -> Float[Array, " n"]:
    # D^T u: (D^T u)_1 = u_1, (D^T u)_i = u_i - u_{i-1}, (D^T u)_N = -u_{N-1}.
    zero = jnp.zeros((1,), u.dtype)
    return jnp.concatenate([u, zero]) - jnp.concatenate([zero, u])


# The most links for which (2.33a) is solved with the dense N x N mass matrix: above it the
# matrix and its factorisation alone would take gigabytes (8 N² bytes each in float64).
DENSE_SOLVE_MAX_LINKS = 4000


def check_dense_solve(robot: SnakeRobot, what: str) -> None:
    """Refuse a robot too large for the dense N × N solve of (2.33a), before allocating it."""
    n = robot.n_links
    if n > DENSE_SOLVE_MAX_LINKS:
        gib = 8 * n**2 / 2**30
        raise ValueError(
            f"n_links = {n} is more than {DENSE_SOLVE_MAX_LINKS}, the most links for which "
            f"{what} solves (2.33a) with the dense N x N mass matrix M_theta ({gib:.3g} GiB in "
            "float64, and O(N³) time per evaluation); for a robot this large control the "
            "joints with LinearisingPD, whose closed loop (2.45) costs O(N) memory and time"
        )


def link_accelerations(
    robot: SnakeRobot, x: Float[Array, " 2*n+4"], u: Float[Array, " n-1"]
) -> tuple[Float[Array, " n"], Float[Array, " 2"]]:
    r"""$(\ddot\theta, \ddot{\mathbf p})$ from (2.33a)–(2.33b), solving the N × N system.

    **Raises:** `ValueError` for a robot of more than `DENSE_SOLVE_MAX_LINKS` links, whose
    mass matrix would not fit in memory.
    """
    check_dense_solve(robot, "the link-angle model (jaxsnake.dynamics, as under TorquePD)")
    x = check_state(robot, x)
    u = check_torque(robot, u)
    theta, _, theta_dot, _ = split_state(robot, x)
    f_x, f_y = _ground_forces(robot, x)
    # W theta_dot^2 (2.34b) as products with V, without building W.
    s, c = sincos(theta)
    v_c2, v_s2 = v_products(c * theta_dot**2, s * theta_dot**2)
    ml2 = robot.mass * robot.half_length**2
    rhs = (
        _joint_torque_terms(u)
        - ml2 * (s * v_c2 - c * v_s2)
        + friction_torques(robot, theta, f_x, f_y)
    )
    theta_ddot = jnp.linalg.solve(mass_matrix(robot, theta), rhs)
    p_ddot = jnp.stack([jnp.sum(f_x), jnp.sum(f_y)]) / robot.total_mass
    return theta_ddot, p_ddot


def dynamics(
    robot: SnakeRobot, x: Float[Array, " 2*n+4"], u: Float[Array, " n-1"]
) -> Float[Array, " 2*n+4"]:
    r"""The model of the snake robot in state-space form, $\dot{\mathbf x} = \mathbf F(\mathbf x,
    \mathbf u)$ of (2.35), from (2.33a)–(2.34d).

    **Arguments:**

    - `robot`: the `SnakeRobot`.
    - `x`: the state $[\theta, \mathbf p, \dot\theta, \dot{\mathbf p}]$, shape `(2N+4,)`.
    - `u`: the joint torques, shape `(N-1,)`; $u_i$ acts on link i from link i + 1.

    **Returns:** $\dot{\mathbf x} = [\dot\theta, \dot{\mathbf p}, \ddot\theta, \ddot{\mathbf p}]$,
    shape `(2N+4,)`.

    **Raises:** `ValueError` for more than `DENSE_SOLVE_MAX_LINKS` links: $\ddot\theta$ is
    solved for with the dense N × N matrix $\mathbf M_\theta$. The closed loop under
    `LinearisingPD` (`jaxsnake.linearised_dynamics`) needs no such solve.
    """
    x = check_state(robot, x)
    theta_ddot, p_ddot = link_accelerations(robot, x, u)
    _, _, theta_dot, p_dot = split_state(robot, x)
    return jnp.concatenate([theta_dot, p_dot, theta_ddot, p_ddot])


def constraint_forces(
    robot: SnakeRobot, x: Float[Array, " 2*n+4"], u: Float[Array, " n-1"]
) -> tuple[Float[Array, " n-1"], Float[Array, " n-1"]]:
    r"""The joint constraint forces, eqs. (2.32a)–(2.32b).

    $\mathbf h_x = (\mathbf D\mathbf D^T)^{-1}(ml\mathbf A(\mathbf C_\theta\dot\theta^2
    + \mathbf S_\theta\ddot\theta) - \mathbf D\mathbf f_{R,x})$ and likewise for
    $\mathbf h_y$; $(h_{x,i}, h_{y,i})$ is the force on link i from link i + 1.

    **Returns:** `(h_x, h_y)`, each of shape `(N-1,)`.

    **Raises:** `ValueError` for more than `DENSE_SOLVE_MAX_LINKS` links (the solve for
    $\ddot\theta$ is dense).
    """
    check_dense_solve(robot, "constraint_forces (and Trajectory.constraint_forces)")
    x = check_state(robot, x)
    theta, _, theta_dot, _ = split_state(robot, x)
    theta_ddot, _ = link_accelerations(robot, x, u)
    f_x, f_y = _ground_forces(robot, x)
    a = constant(_addition(robot.n_links), x)
    d = constant(_difference(robot.n_links), x)
    s, c = sincos(theta)
    ml = robot.mass * robot.half_length
    rhs_x = ml * (a @ (c * theta_dot**2 + s * theta_ddot)) - d @ f_x
    rhs_y = ml * (a @ (s * theta_dot**2 - c * theta_ddot)) - d @ f_y
    dd_t = d @ d.T
    return jnp.linalg.solve(dd_t, rhs_x), jnp.linalg.solve(dd_t, rhs_y)
