r"""Kinematics of the snake robot, Sect. 2.3–2.4.

The constant matrices of Sect. 2.3 ($\mathbf A$, $\mathbf D$, $\mathbf T$, $\mathbf K$,
$\mathbf V$, $\mathbf H$) depend only on the link count N, so they are built once per N
in NumPy and enter traced code as constants. Everything that depends on the state is a
pure JAX function of `(robot, x)`, with `x` the state of (2.35):

$$\mathbf x = [\theta^T, \mathbf p^T, \dot\theta^T, \dot{\mathbf p}^T]^T \in \mathbb R^{2N+4}.$$

The state-dependent functions multiply by $\mathbf K$, $\mathbf K^T$ and $\mathbf V$
through `k_products`, `k_transpose_products` and `v_products`: dense products with the
cached matrices for a small robot, and for a large one O(N) recurrences (cumulative sums
along the chain) that never build an N × N matrix, so that memory grows as N.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._checks import check_shape
from ._trig import sincos
from .environment import contact_geometry
from .robot import SnakeRobot

__all__ = [
    "addition_matrix",
    "contact_gaps",
    "difference_matrix",
    "T_matrix",
    "T_inverse",
    "K_matrix",
    "V_matrix",
    "H_matrix",
    "sigma",
    "split_state",
    "link_positions",
    "link_velocities",
    "link_velocities_sigma",
    "heading",
    "forward_velocity",
    "friction_forces",
    "ground_forces",
]


# ---------------------------------------------------------------------------------------
# Constant matrices (NumPy, cached per N)
# ---------------------------------------------------------------------------------------


@functools.cache
def _addition(n: int) -> np.ndarray:
    return np.eye(n - 1, n) + np.eye(n - 1, n, k=1)


@functools.cache
def _difference(n: int) -> np.ndarray:
    return np.eye(n - 1, n) - np.eye(n - 1, n, k=1)


@functools.cache
def _t_matrix(n: int) -> np.ndarray:
    return np.vstack([_difference(n), np.full((1, n), 1.0 / n)])


@functools.cache
def _t_inverse(n: int) -> np.ndarray:
    d = _difference(n)
    return np.hstack([d.T @ np.linalg.inv(d @ d.T), np.ones((n, 1))])


@functools.cache
def _k_matrix(n: int) -> np.ndarray:
    d = _difference(n)
    return _addition(n).T @ np.linalg.solve(d @ d.T, d)


@functools.cache
def _v_matrix(n: int) -> np.ndarray:
    d, a = _difference(n), _addition(n)
    v = a.T @ np.linalg.solve(d @ d.T, a)
    return 0.5 * (v + v.T)  # symmetric by construction; remove rounding asymmetry


@functools.cache
def _h_matrix(n: int) -> np.ndarray:
    return np.triu(np.ones((n, n)))


@functools.cache
def _sigma_unit(n: int) -> np.ndarray:
    # sigma_i of (2.14) for l = 1; row i (0-based) holds a_j for j < i, (a_i + b_i)/2 on
    # the diagonal and b_j for j > i, with a_j = (2j - 1)/N and b_j = (2j - 1 - 2N)/N.
    j = np.arange(1, n + 1)
    a = (2 * j - 1) / n
    b = (2 * j - 1 - 2 * n) / n
    rows = np.where(j[None, :] < j[:, None], a[None, :], b[None, :])
    np.fill_diagonal(rows, 0.5 * (a + b))
    return rows


def addition_matrix(n: int) -> Float[Array, "n-1 n"]:
    r"""The addition matrix $\mathbf A \in \mathbb R^{(N-1)\times N}$ of Sect. 2.3."""
    return jnp.asarray(_addition(n))


def difference_matrix(n: int) -> Float[Array, "n-1 n"]:
    r"""The difference matrix $\mathbf D \in \mathbb R^{(N-1)\times N}$ of Sect. 2.3."""
    return jnp.asarray(_difference(n))


def T_matrix(n: int) -> Float[Array, "n n"]:
    r"""$\mathbf T = [\mathbf D;\ \mathbf e^T/N]$, eq. (2.9)."""
    return jnp.asarray(_t_matrix(n))


def T_inverse(n: int) -> Float[Array, "n n"]:
    r"""$\mathbf T^{-1} = [\mathbf D^T(\mathbf D\mathbf D^T)^{-1}\ \ \mathbf e]$, eq. (2.10)."""
    return jnp.asarray(_t_inverse(n))


def K_matrix(n: int) -> Float[Array, "n n"]:
    r"""$\mathbf K = \mathbf A^T(\mathbf D\mathbf D^T)^{-1}\mathbf D$, eq. (2.34d)."""
    return jnp.asarray(_k_matrix(n))


def V_matrix(n: int) -> Float[Array, "n n"]:
    r"""$\mathbf V = \mathbf A^T(\mathbf D\mathbf D^T)^{-1}\mathbf A$, eq. (2.34c)."""
    return jnp.asarray(_v_matrix(n))


def H_matrix(n: int) -> Float[Array, "n n"]:
    r"""The upper-triangular matrix of ones $\mathbf H$ with $\theta = \mathbf H\bar\phi$, (2.37)."""
    return jnp.asarray(_h_matrix(n))


def sigma(robot: SnakeRobot) -> Float[Array, "n n"]:
    r"""The row vectors $\sigma_i$ of (2.14), stacked: row i is $\sigma_i$."""
    return robot.half_length * jnp.asarray(_sigma_unit(robot.n_links))


def constant(matrix: np.ndarray, like: Array) -> Array:
    """A constant matrix in the floating dtype of `like`."""
    return jnp.asarray(matrix, dtype=like.dtype)


# ---------------------------------------------------------------------------------------
# Products with K and its transpose, without N x N matrices
# ---------------------------------------------------------------------------------------

# Up to this many links the products with K and K^T are dense matrix products, which are the
# faster form for small robots; above it, they are the O(N) recurrences below, so that no
# N x N matrix is ever built (the comparison is in `benchmarks/results/large-robots.md`).
DENSE_PRODUCT_MAX_LINKS = 64


def cumulative_sum(v: Array, *, reverse: bool = False) -> Array:
    """The cumulative sum of `v` along axis 0 (the links or joints), trailing axes kept.

    `jnp.cumsum` for a small robot; above `DENSE_PRODUCT_MAX_LINKS` links a sequential
    `jax.lax.scan`, which is O(N) in time and memory on every backend and in every layout,
    where XLA's CPU cumulative sum over a leading axis can cost O(N²).
    """
    if v.shape[0] <= DENSE_PRODUCT_MAX_LINKS:
        return jnp.cumsum(v[::-1] if reverse else v, axis=0)[:: -1 if reverse else 1]

    def step(total, item):
        total = total + item
        return total, total

    _, sums = jax.lax.scan(step, jnp.zeros_like(v[0]), v, reverse=reverse)
    return sums


def _k_transpose_columns(c: Array) -> Array:
    r"""$\mathbf K^T\mathbf c$ along axis 0, in O(N).

    $\mathbf w = \mathbf K^T\mathbf c = \mathbf D^T(\mathbf D\mathbf D^T)^{-1}\mathbf A\mathbf c$
    is the one vector with $\mathbf D\mathbf w = \mathbf A\mathbf c$ and
    $\mathbf e^T\mathbf w = 0$, the chain walk of (2.6)–(2.8): $w_{i+1} = w_i - (c_i + c_{i+1})$,
    a cumulative sum, less its mean.
    """
    walk = -cumulative_sum(c[:-1] + c[1:])
    walk = jnp.concatenate([jnp.zeros_like(c[:1]), walk], axis=0)
    return walk - jnp.mean(walk, axis=0)


def _k_columns(f: Array) -> Array:
    r"""$\mathbf K\mathbf f$ along axis 0, in O(N).

    $\mathbf y = (\mathbf D\mathbf D^T)^{-1}\mathbf D\mathbf f$ solves
    $\mathbf D^T\mathbf y = \mathbf f - \bar f\mathbf e$, since
    $\mathbf D^T(\mathbf D\mathbf D^T)^{-1}\mathbf D$ projects onto the complement of
    $\mathbf e$; with $(\mathbf D^T\mathbf y)_i = y_i - y_{i-1}$ that is a cumulative sum
    (the joint forces of (2.32) that balance the forces $\mathbf f$). Then
    $\mathbf K\mathbf f = \mathbf A^T\mathbf y$, $(\mathbf A^T\mathbf y)_i = y_{i-1} + y_i$.
    """
    y = cumulative_sum(f - jnp.mean(f, axis=0))[:-1]
    zero = jnp.zeros_like(f[:1])
    return jnp.concatenate([y, zero], axis=0) + jnp.concatenate([zero, y], axis=0)


def _dense_products(matrix: np.ndarray, vectors: tuple[Array, ...]) -> tuple[Array, ...]:
    """`matrix @ v` for every v of shape `(N, *batch)`, as one matrix product.

    For one rollout the product is written row-wise, `(r, N) @ matrix.T`, so that under
    `jax.vmap` the batch leads every operand and XLA needs no transposes; for trailing
    batch axes it is one `(N, N) @ (N, r * batch)` product.
    """
    if vectors[0].ndim == 1:
        rows = jnp.stack(vectors)
        return tuple(rows @ constant(matrix.T, rows))
    stacked = jnp.stack(vectors, axis=1)  # (N, r, *batch)
    products = constant(matrix, stacked) @ stacked.reshape(stacked.shape[0], -1)
    return tuple(jnp.moveaxis(products.reshape(stacked.shape), 1, 0))


def _columnwise_products(operator, vectors: tuple[Array, ...]) -> tuple[Array, ...]:
    # All vectors side by side, (N, r, *batch), so that one cumulative sum serves them all.
    stacked = operator(jnp.stack(vectors, axis=1))
    return tuple(jnp.moveaxis(stacked, 1, 0))


def k_products(*vectors: Array) -> tuple[Array, ...]:
    r"""$\mathbf K\mathbf v$ (2.34d) for every `v` of shape `(N, *batch)` (batch axes trailing).

    Dense for at most `DENSE_PRODUCT_MAX_LINKS` links, O(N) in time and memory above
    (`_k_columns`); the two agree to rounding.
    """
    n = vectors[0].shape[0]
    if n <= DENSE_PRODUCT_MAX_LINKS:
        return _dense_products(_k_matrix(n), vectors)
    return _columnwise_products(_k_columns, vectors)


def k_transpose_products(*vectors: Array) -> tuple[Array, ...]:
    r"""$\mathbf K^T\mathbf v$ for every `v` of shape `(N, *batch)`, as `k_products` does
    $\mathbf K\mathbf v$ (O(N) above `DENSE_PRODUCT_MAX_LINKS` links: `_k_transpose_columns`)."""
    n = vectors[0].shape[0]
    if n <= DENSE_PRODUCT_MAX_LINKS:
        return _dense_products(_k_matrix(n).T, vectors)
    return _columnwise_products(_k_transpose_columns, vectors)


def v_products(*vectors: Array) -> tuple[Array, ...]:
    r"""$\mathbf V\mathbf v$ (2.34c) for every `v` of shape `(N, *batch)`.

    Dense for at most `DENSE_PRODUCT_MAX_LINKS` links; above, as
    $\mathbf K(\mathbf K^T\mathbf v)$, since
    $\mathbf K\mathbf K^T = \mathbf A^T(\mathbf D\mathbf D^T)^{-1}\mathbf D\mathbf D^T
    (\mathbf D\mathbf D^T)^{-1}\mathbf A = \mathbf V$.
    """
    n = vectors[0].shape[0]
    if n <= DENSE_PRODUCT_MAX_LINKS:
        return _dense_products(_v_matrix(n), vectors)
    return k_products(*k_transpose_products(*vectors))


# ---------------------------------------------------------------------------------------
# State-dependent kinematics
# ---------------------------------------------------------------------------------------


def check_state(robot: SnakeRobot, x) -> Array:
    """`x` as an array, after checking it has the shape (2N + 4,) of (2.35)."""
    n = robot.n_links
    return check_shape("x", x, (2 * n + 4,), f"the state [theta, p, theta_dot, p_dot] of N={n}")


def split_state(
    robot: SnakeRobot, x: Float[Array, " 2*n+4"]
) -> tuple[Float[Array, " n"], Float[Array, " 2"], Float[Array, " n"], Float[Array, " 2"]]:
    r"""Split the state of (2.35) into $(\theta, \mathbf p, \dot\theta, \dot{\mathbf p})$."""
    n = robot.n_links
    return x[:n], x[n : n + 2], x[n + 2 : 2 * n + 2], x[2 * n + 2 :]


def link_positions(
    robot: SnakeRobot, x: Float[Array, " 2*n+4"]
) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
    r"""Global positions of the link CMs, eqs. (2.11a)–(2.11b).

    $\mathbf X = -l\mathbf K^T\cos\theta + \mathbf e p_x$,
    $\mathbf Y = -l\mathbf K^T\sin\theta + \mathbf e p_y$.

    **Arguments:** `robot`, and the state `x` of (2.35), shape `(2N+4,)`.

    **Returns:** `(X, Y)`, each of shape `(N,)`.
    """
    x = check_state(robot, x)
    theta, p, _, _ = split_state(robot, x)
    l = robot.half_length
    s, c = sincos(theta)
    k_t_c, k_t_s = k_transpose_products(c, s)
    return -l * k_t_c + p[0], -l * k_t_s + p[1]


def link_velocities(
    robot: SnakeRobot, x: Float[Array, " 2*n+4"]
) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
    r"""Global velocities of the link CMs, eqs. (2.12a)–(2.12b).

    $\dot{\mathbf X} = l\mathbf K^T\mathbf S_\theta\dot\theta + \mathbf e\dot p_x$,
    $\dot{\mathbf Y} = -l\mathbf K^T\mathbf C_\theta\dot\theta + \mathbf e\dot p_y$.

    **Returns:** `(X_dot, Y_dot)`, each of shape `(N,)`.
    """
    x = check_state(robot, x)
    theta, _, theta_dot, p_dot = split_state(robot, x)
    l = robot.half_length
    s, c = sincos(theta)
    k_t_s, k_t_c = k_transpose_products(s * theta_dot, c * theta_dot)
    return l * k_t_s + p_dot[0], -l * k_t_c + p_dot[1]


def link_velocities_sigma(
    robot: SnakeRobot, x: Float[Array, " 2*n+4"]
) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
    r"""Link CM velocities row by row, eqs. (2.13a)–(2.13b) with $\sigma_i$ of (2.14).

    $\dot x_i = \dot p_x - \sigma_i\mathbf S_\theta\dot\theta$,
    $\dot y_i = \dot p_y + \sigma_i\mathbf C_\theta\dot\theta$. Equal to `link_velocities`.
    """
    x = check_state(robot, x)
    theta, _, theta_dot, p_dot = split_state(robot, x)
    s = sigma(robot).astype(x.dtype)
    return (
        p_dot[0] - s @ (jnp.sin(theta) * theta_dot),
        p_dot[1] + s @ (jnp.cos(theta) * theta_dot),
    )


def heading(robot: SnakeRobot, x: Float[Array, " 2*n+4"]) -> Float[Array, ""]:
    r"""The heading $\bar\theta = \frac1N\sum_i\theta_i$, eq. (2.2)."""
    x = check_state(robot, x)
    return jnp.mean(split_state(robot, x)[0])


def forward_velocity(robot: SnakeRobot, x: Float[Array, " 2*n+4"]) -> Float[Array, ""]:
    r"""The forward velocity $\bar v_t = \dot p_x\cos\bar\theta + \dot p_y\sin\bar\theta$, (2.5)."""
    x = check_state(robot, x)
    _, _, _, p_dot = split_state(robot, x)
    theta_bar = heading(robot, x)
    return p_dot[0] * jnp.cos(theta_bar) + p_dot[1] * jnp.sin(theta_bar)


def friction_forces(
    robot: SnakeRobot, x: Float[Array, " 2*n+4"]
) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
    r"""Global-frame ground friction forces on the links, $(\mathbf f_{R,x}, \mathbf f_{R,y})$ (2.16).

    The law is `robot.friction`: (2.19) for Coulomb, (2.25) for viscous friction. On a slope
    (`robot.environment`) a Coulomb law presses with the normal load $m g\cos\beta$.

    **Returns:** `(f_x, f_y)`, each of shape `(N,)`.
    """
    x = check_state(robot, x)
    x_dot, y_dot = link_velocities(robot, x)
    return robot.friction(robot.normal_load_mass, split_state(robot, x)[0], x_dot, y_dot)


def ground_forces(robot: SnakeRobot, theta: Array, x_dot: Array, y_dot: Array):
    r"""The ground's forces on the links: friction (2.16) and, on a slope, the in-plane
    gravity $m g\sin\beta\,\mathbf d$ (`jaxsnake.environment`). The external force
    $\mathbf f_R$ of (2.33) and (2.40). Any trailing batch layout (`theta`, `x_dot`, `y_dot`
    of shape `(N, *batch)`, the robot's leaves broadcasting with `batch`).
    """
    f_x, f_y = robot.friction(robot.normal_load_mass, theta, x_dot, y_dot)
    if robot.environment is not None:
        a_x, a_y = robot.environment.slope_acceleration()
        f_x, f_y = f_x + robot.mass * a_x, f_y + robot.mass * a_y
    return f_x, f_y


def contact_gaps(robot, x) -> Float[Array, "K n"]:
    r"""The gap (m) between every obstacle of the robot's `Environment` and every link of
    one state `x` (2.35): the smallest over a wall's two contacts, negative where a link
    penetrates. Shape `(K, N)`, pegs first, then walls (`environment.contact_geometry`
    has the geometry)."""
    environment = robot.environment
    theta = split_state(robot, x)[0]
    xs, ys = link_positions(robot, x)
    gap = contact_geometry(environment, xs, ys, jnp.cos(theta), jnp.sin(theta), robot.half_length)[
        0
    ]
    peg_gaps = gap[: environment.n_pegs]
    wall_gaps = (
        gap[environment.n_pegs :].reshape((environment.n_walls, 2) + gap.shape[1:]).min(axis=1)
    )
    return jnp.concatenate([peg_gaps, wall_gaps])
