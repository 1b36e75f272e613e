r"""Joint coordinates, the actuated/unactuated partition and partial feedback
linearisation, Sects. 2.7–2.8.

The generalised coordinates are changed from link angles to
$\mathbf q_\phi = [\bar\phi^T, \mathbf p^T]^T$ with $\bar\phi = [\phi_1, \dots, \phi_{N-1},
\theta_N]^T$ and $\theta = \mathbf H\bar\phi$ (2.36)–(2.37). The joint-space state of (2.47) is

$$\mathbf z = [\mathbf q_a^T, \mathbf q_u^T, \dot{\mathbf q}_a^T, \dot{\mathbf q}_u^T]^T, \qquad
\mathbf q_a = \phi \in \mathbb R^{N-1}, \quad \mathbf q_u = [\theta_N, p_x, p_y]^T.$$
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ._checks import check_shape
from ._trig import sincos
from .dynamics import (
    coriolis_matrix,
    mass_matrix,
)
from .kinematics import (
    DENSE_PRODUCT_MAX_LINKS,
    _h_matrix,
    _k_matrix,
    check_state,
    constant,
    cumulative_sum,
    ground_forces,
    k_products,
    k_transpose_products,
    link_velocities,
    split_state,
    v_products,
)
from .robot import SnakeRobot

__all__ = [
    "to_joint_coordinates",
    "from_joint_coordinates",
    "joint_space_model",
    "linearising_torque",
    "control_affine",
    "linearised_dynamics",
]


def _check_joint_state(robot: SnakeRobot, z) -> Array:
    n = robot.n_links
    return check_shape(
        "z", z, (2 * n + 4,), f"the joint-space state [q_a, q_u, q_a_dot, q_u_dot] of N={n}"
    )


def _check_u_bar(robot: SnakeRobot, u_bar) -> Array:
    n = robot.n_links
    return check_shape("u_bar", u_bar, (n - 1,), f"one joint acceleration per joint of N={n}")


def to_joint_coordinates(robot: SnakeRobot, x: Float[Array, " 2*n+4"]) -> Float[Array, " 2*n+4"]:
    r"""Map the link-angle state of (2.35) to the joint-space state of (2.47).

    $\phi = \mathbf D\theta$ (2.1), $\mathbf q_u = [\theta_N, p_x, p_y]$.

    **Returns:** $\mathbf z = [\phi, \theta_N, \mathbf p, \dot\phi, \dot\theta_N,
    \dot{\mathbf p}]$, shape `(2N+4,)`.
    """
    x = check_state(robot, x)
    theta, p, theta_dot, p_dot = split_state(robot, x)
    # D theta as differences of neighbours (2.1): no N x N matrix.
    phi, phi_dot = theta[:-1] - theta[1:], theta_dot[:-1] - theta_dot[1:]
    return jnp.concatenate([phi, theta[-1:], p, phi_dot, theta_dot[-1:], p_dot])


def from_joint_coordinates(robot: SnakeRobot, z: Float[Array, " 2*n+4"]) -> Float[Array, " 2*n+4"]:
    r"""Map the joint-space state of (2.47) back to the link-angle state of (2.35),
    with $\theta = \mathbf H\bar\phi$ (2.37)."""
    z = _check_joint_state(robot, z)
    n = robot.n_links
    phi_bar, p = z[:n], z[n : n + 2]
    phi_bar_dot, p_dot = z[n + 2 : 2 * n + 2], z[2 * n + 2 :]
    # H phi_bar, theta_i = sum_{j >= i} phi_bar_j, as a reversed cumulative sum.
    suffix_sum = lambda v: jnp.cumsum(v[::-1])[::-1]
    return jnp.concatenate([suffix_sum(phi_bar), p, suffix_sum(phi_bar_dot), p_dot])


def _link_state(robot: SnakeRobot, z: Array) -> Array:
    return from_joint_coordinates(robot, z)


def joint_space_model(
    robot: SnakeRobot, z: Float[Array, " 2*n+4"]
) -> tuple[
    Float[Array, "n+2 n+2"], Float[Array, " n+2"], Float[Array, "n+2 2*n"], Float[Array, "n+2 n-1"]
]:
    r"""The model in joint coordinates, $\bar{\mathbf M}\ddot{\mathbf q}_\phi + \bar{\mathbf W}
    + \bar{\mathbf G}\mathbf f_R = \bar{\mathbf B}\mathbf u$, eqs. (2.39)–(2.40).

    **Arguments:** `robot` and the joint-space state `z` of (2.47), shape `(2N+4,)`.

    **Returns:** `(M_bar, W_bar, G_bar, B_bar)` of (2.40b)–(2.40e), shapes `(N+2, N+2)`,
    `(N+2,)`, `(N+2, 2N)` and `(N+2, N-1)`; multiply `G_bar` by
    $\mathbf f_R = [\mathbf f_{R,x}; \mathbf f_{R,y}]$ from `friction_forces`.
    """
    z = _check_joint_state(robot, z)
    n = robot.n_links
    x = _link_state(robot, z)
    theta, _, theta_dot, _ = split_state(robot, x)
    h = constant(_h_matrix(n), z)
    k = constant(_k_matrix(n), z)
    l = robot.half_length
    dtype = z.dtype

    m_theta = mass_matrix(robot, theta)
    m_bar = jnp.zeros((n + 2, n + 2), dtype)
    m_bar = m_bar.at[:n, :n].set(h.T @ m_theta @ h)
    m_bar = m_bar.at[n:, n:].set(robot.total_mass * jnp.eye(2, dtype=dtype))

    w_bar = jnp.concatenate(
        [h.T @ (coriolis_matrix(robot, theta) @ theta_dot**2), jnp.zeros(2, dtype)]
    )

    ones = jnp.ones((1, n), dtype)
    zeros = jnp.zeros((1, n), dtype)
    g_bar = jnp.concatenate(
        [
            jnp.concatenate(
                [-l * h.T @ (jnp.sin(theta)[:, None] * k), l * h.T @ (jnp.cos(theta)[:, None] * k)],
                axis=1,
            ),
            jnp.concatenate([-ones, zeros], axis=1),
            jnp.concatenate([zeros, -ones], axis=1),
        ],
        axis=0,
    )
    b_bar = jnp.concatenate([jnp.eye(n - 1, dtype=dtype), jnp.zeros((3, n - 1), dtype)])
    return m_bar, w_bar, g_bar, b_bar


def _partition(robot: SnakeRobot, z: Array):
    """The blocks of (2.41) and the friction force, all evaluated at `z`."""
    n = robot.n_links
    m_bar, w_bar, g_bar, _ = joint_space_model(robot, z)
    x = _link_state(robot, z)
    f_x, f_y = ground_forces(robot, split_state(robot, x)[0], *link_velocities(robot, x))
    g_f = g_bar @ jnp.concatenate([f_x, f_y])
    a, u = slice(0, n - 1), slice(n - 1, n + 2)
    return m_bar[a, a], m_bar[a, u], m_bar[u, a], m_bar[u, u], w_bar[a] + g_f[a], w_bar[u] + g_f[u]


def linearising_torque(
    robot: SnakeRobot, z: Float[Array, " 2*n+4"], u_bar: Float[Array, " n-1"]
) -> Float[Array, " n-1"]:
    r"""The linearising controller (2.44).

    $\mathbf u = (\bar{\mathbf M}_{11} - \bar{\mathbf M}_{12}\bar{\mathbf M}_{22}^{-1}
    \bar{\mathbf M}_{21})\bar{\mathbf u} + \bar{\mathbf W}_1 + \bar{\mathbf G}_1\mathbf f_R
    - \bar{\mathbf M}_{12}\bar{\mathbf M}_{22}^{-1}(\bar{\mathbf W}_2 + \bar{\mathbf G}_2\mathbf f_R)$,
    under which the joint angles obey $\ddot{\mathbf q}_a = \bar{\mathbf u}$ (2.45a).

    **Arguments:** `robot`, the joint-space state `z` (2.47) and the new input
    `u_bar`, shape `(N-1,)`.

    **Returns:** the joint torques `u`, shape `(N-1,)`.
    """
    u_bar = _check_u_bar(robot, u_bar)
    m11, m12, m21, m22, rest1, rest2 = _partition(robot, z)
    m22_inv_m21 = jnp.linalg.solve(m22, m21)
    m22_inv_rest2 = jnp.linalg.solve(m22, rest2)
    return (m11 - m12 @ m22_inv_m21) @ u_bar + rest1 - m12 @ m22_inv_rest2


def control_affine(
    robot: SnakeRobot, z: Float[Array, " 2*n+4"]
) -> tuple[Float[Array, " 2*n+4"], Float[Array, "2*n+4 n-1"]]:
    r"""The partially linearised model as a control-affine system, eqs. (2.45)–(2.48).

    $\dot{\mathbf z} = \mathbf f(\mathbf z) + \sum_j \mathbf g_j(\mathbf x_1)\bar u_j$ with
    $\mathbf f = [\mathbf x_3; \mathbf x_4; \mathbf 0; \mathcal A]$,
    $\mathbf g_j = [\mathbf 0; \mathbf 0; \mathbf e_j; \mathcal B_j]$, and
    $\mathcal A = -\bar{\mathbf M}_{22}^{-1}(\bar{\mathbf W}_2 + \bar{\mathbf G}_2\mathbf f_R)$,
    $\mathcal B = -\bar{\mathbf M}_{22}^{-1}\bar{\mathbf M}_{21}$ (2.46).

    **Returns:** `(f, g)`: the drift, shape `(2N+4,)`, and the control vector fields
    as columns, shape `(2N+4, N-1)`, so that `z_dot = f + g @ u_bar`.
    """
    z = _check_joint_state(robot, z)
    n = robot.n_links
    _, _, m21, m22, _, rest2 = _partition(robot, z)
    drift_u = -jnp.linalg.solve(m22, rest2)
    b = -jnp.linalg.solve(m22, m21)
    dtype = z.dtype
    f = jnp.concatenate([z[n + 2 :], jnp.zeros(n - 1, dtype), drift_u])
    g = jnp.concatenate([jnp.zeros((n + 2, n - 1), dtype), jnp.eye(n - 1, dtype=dtype), b])
    return f, g


def linearised_dynamics(
    robot: SnakeRobot, x: Float[Array, " 2*n+4"], u_bar: Float[Array, " n-1"]
) -> tuple[Float[Array, " 2*n+4"], Float[Array, " n-1"]]:
    r"""The closed loop $\dot{\mathbf x} = \mathbf F(\mathbf x, \mathbf u)$ under the
    linearising controller (2.44), in the link-angle state of (2.35), without a linear solve.

    Under (2.44) the joint angles obey $\ddot\phi = \bar{\mathbf u}$ (2.45a). Of the
    unactuated part (2.45b), $\bar{\mathbf M}_{22} = \mathrm{diag}(\mathbf e^T\mathbf M_\theta
    \mathbf e, Nm, Nm)$ is diagonal, so $\ddot{\mathbf p} = \mathbf E^T\mathbf f_R / (Nm)$
    and $\ddot\theta_N$ follows from the last row of the first block of (2.39), which is the
    sum of (2.33a) over the links, $\mathbf e^T\mathbf D^T\mathbf u = 0$:
    $\mathbf e^T\mathbf M_\theta\ddot\theta = -\mathbf e^T\mathbf W\dot\theta^2
    + \mathbf e^T(l\mathbf S_\theta\mathbf K\mathbf f_{R,x} - l\mathbf C_\theta\mathbf K
    \mathbf f_{R,y})$ with $\ddot\theta = \mathbf H[\bar{\mathbf u}; 0] + \mathbf e\ddot\theta_N$.
    The torques then follow from (2.33a) by a cumulative sum, since
    $(\mathbf D^T\mathbf u)_i = u_i - u_{i-1}$. The cost is a few products with
    $\mathbf K$ and $\mathbf K^T$: O(N) in time and memory for a large robot.
    The result equals `dynamics(robot, x, linearising_torque(robot, z, u_bar))`.

    **Arguments:** `robot`, the state `x` of (2.35) and the joint accelerations `u_bar`.

    **Returns:** `(x_dot, u)`: the state derivative, shape `(2N+4,)`, and the joint
    torques (2.44) that produce it, shape `(N-1,)`.
    """
    return linearised_dynamics_batch_minor(robot, check_state(robot, x), _check_u_bar(robot, u_bar))


def linearised_dynamics_batch_minor(
    robot: SnakeRobot, x: Array, u_bar: Array
) -> tuple[Array, Array]:
    r"""`linearised_dynamics` for states whose batch axes trail, without shape checks.

    `x` has shape `(2N+4, *batch)` and `u_bar` shape `(N-1, *batch)`; every leaf of `robot`
    (and of its friction law) has shape `batch` or broadcasts to it. The batch then lies
    along the contiguous axis of every array, so that a batch of rollouts is evaluated
    as dense vector arithmetic rather than under `jax.vmap` over single rollouts
    (`benchmarks/results/throughput.md` compares the two). The friction law must act elementwise, as those of
    `jaxsnake.friction` do.
    """
    theta, _, theta_dot, p_dot = split_state(robot, x)
    s, c = sincos(theta)
    l = robot.half_length
    ml2 = robot.mass * l**2

    # theta_ddot = H [u_bar; 0] + e theta_N_ddot; H [u_bar; 0] is a reversed cumulative sum.
    zero = jnp.zeros((1,) + u_bar.shape[1:], x.dtype)
    actuated = jnp.concatenate([cumulative_sum(u_bar, reverse=True), zero])
    # The link velocities (2.12) need K^T S theta_dot and K^T C theta_dot, and friction
    # (2.16) K f_R. W theta_dot^2 (2.34b) needs V C theta_dot^2 and V S theta_dot^2;
    # M_theta w = J w + m l^2 (S V S w + C V C w) (2.34a) is needed for w = H [u_bar; 0] and
    # w = e, and is linear in w. For a small robot V is one dense product; for a large one
    # V = K K^T, so its products with K^T join those of the velocities and its products
    # with K those of friction: two O(N) passes along the chain in all.
    v_inputs = (c * theta_dot**2, s * theta_dot**2, s * actuated, c * actuated, s, c)
    dense = robot.n_links <= DENSE_PRODUCT_MAX_LINKS
    k_t_s, k_t_c, *k_t_v = k_transpose_products(
        s * theta_dot, c * theta_dot, *(() if dense else v_inputs)
    )
    x_dot_links = l * k_t_s + p_dot[0]
    y_dot_links = -l * k_t_c + p_dot[1]
    f_x, f_y = ground_forces(robot, theta, x_dot_links, y_dot_links)
    k_f_x, k_f_y, *v_products_ = k_products(f_x, f_y, *k_t_v)
    if dense:
        v_products_ = v_products(*v_inputs)
    v_c2, v_s2, v_sa, v_ca, v_s, v_c = v_products_
    bias = ml2 * (s * v_c2 - c * v_s2) - l * (s * k_f_x - c * k_f_y)
    mass_actuated = robot.inertia * actuated + ml2 * (s * v_sa + c * v_ca)
    mass_ones = robot.inertia + ml2 * (s * v_s + c * v_c)
    theta_n_ddot = -(jnp.sum(mass_actuated, axis=0) + jnp.sum(bias, axis=0)) / jnp.sum(
        mass_ones, axis=0
    )
    theta_ddot = actuated + theta_n_ddot
    p_ddot = jnp.stack([jnp.sum(f_x, axis=0), jnp.sum(f_y, axis=0)]) / robot.total_mass
    # (2.33a): D^T u = M_theta theta_ddot + W theta_dot^2 - friction torques.
    u = cumulative_sum(mass_actuated + theta_n_ddot * mass_ones + bias)[:-1]
    x_dot = jnp.concatenate([theta_dot, p_dot, theta_ddot, p_ddot])
    return x_dot, u
