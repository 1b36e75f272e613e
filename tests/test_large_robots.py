"""Large robots: the products with K, K^T and V of (2.11)-(2.14) and (2.34) in O(N), so that
the closed loop, the kinematics and a whole rollout never build an N x N matrix.

The O(N) forms are checked against the dense matrices of the book, for one rollout and for
trailing batch axes, under jit, vmap and grad; a rollout of a 20 000-link robot runs with
the dense builders made to fail; the dense solve of (2.33a) is refused for robots too
large for it, before anything is allocated.
"""

from __future__ import annotations

import importlib

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref
from helpers import assert_close, make_pair, make_robot, random_state

import jaxsnake
from jaxsnake import kinematics as kin
from jaxsnake.joint_space import linearised_dynamics_batch_minor

# The module: `jaxsnake.dynamics` is also the name of its function `dynamics`.
dyn = importlib.import_module("jaxsnake.dynamics")

SMALL_N = (2, 3, 5, 10, 50)
# Batch layouts: one rollout, one trailing batch axis (the engine's), two.
LAYOUTS = ((), (3,), (2, 3))


def _vectors(seed, n, layout, count=3):
    rng = np.random.default_rng(seed)
    return [jnp.asarray(rng.normal(size=(n, *layout))) for _ in range(count)]


def _dense(matrix, v):
    return np.einsum("ij,j...->i...", matrix, np.asarray(v))


# ----------------------------------------------------------------------------------------
# The products
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("layout", LAYOUTS, ids=str)
@pytest.mark.parametrize("n", SMALL_N + (65, 200))
def test_linear_products_equal_dense_products(n, layout):
    """K v, K^T v (2.34d) and V v = K (K^T v) (2.34c) from cumulative sums equal the dense
    products with the book's matrices."""
    K, V = np.asarray(kin.K_matrix(n)), np.asarray(kin.V_matrix(n))
    # Compiled, as the engine calls them: one program per shape, not one per operation.
    k_columns, k_transpose_columns = jax.jit(kin._k_columns), jax.jit(kin._k_transpose_columns)
    for k, v in enumerate(_vectors(10 + n, n, layout)):
        scale = np.abs(v).max()
        tol = dict(rtol=1e-12, atol=1e-13 * scale)
        assert_close(k_columns(v), _dense(K, v), **tol, err_msg=f"K v, vector {k}")
        assert_close(k_transpose_columns(v), _dense(K.T, v), **tol, err_msg="K^T v")
        assert_close(k_columns(k_transpose_columns(v)), _dense(V, v), **tol, err_msg="V v")


@pytest.mark.parametrize("layout", ((), (2, 3)), ids=str)
@pytest.mark.parametrize("n", (2, 10, 50))
def test_product_helpers_agree_in_both_forms(n, layout, monkeypatch):
    """`k_products`, `k_transpose_products`, `v_products` and `cumulative_sum` give the
    same numbers dense (small N, the default) and in O(N) form, in any batch layout."""
    vectors = _vectors(20 + n, n, layout)

    def everything(vectors):
        return (
            kin.k_products(*vectors),
            kin.k_transpose_products(*vectors),
            kin.v_products(*vectors),
            kin.cumulative_sum(vectors[0]),
            kin.cumulative_sum(vectors[0], reverse=True),
        )

    # Each form traced afresh (a new function to jit: the form is chosen at trace time) and
    # compiled as one program.
    monkeypatch.setattr(kin, "DENSE_PRODUCT_MAX_LINKS", 10**9)
    dense = jax.jit(lambda vectors: everything(vectors))(vectors)
    monkeypatch.setattr(kin, "DENSE_PRODUCT_MAX_LINKS", 1)
    linear = jax.jit(lambda vectors: everything(vectors))(vectors)
    for got, want in zip(
        jax.tree_util.tree_leaves(linear), jax.tree_util.tree_leaves(dense), strict=True
    ):
        assert_close(got, want, rtol=1e-12, atol=1e-13)
    assert_close(linear[3], np.cumsum(np.asarray(vectors[0]), axis=0), rtol=1e-13)
    assert_close(linear[4], np.cumsum(np.asarray(vectors[0])[::-1], axis=0)[::-1], rtol=1e-13)


def test_linear_products_have_the_book_structure():
    """K^T reproduces the chain's constraints (2.7) with zero mean (2.4), and the rows of
    D^T (D D^T)^{-1} D, the projection behind K f, annihilate e: K e = 0."""
    n = 300
    rng = np.random.default_rng(3)
    c = jnp.asarray(rng.normal(size=n))
    w = np.asarray(kin._k_transpose_columns(c))
    assert_close(w[:-1] - w[1:], np.asarray(c[:-1] + c[1:]), rtol=1e-12)
    assert abs(w.mean()) < 1e-12 * np.abs(w).max()
    assert_close(kin._k_columns(jnp.ones(n)), np.zeros(n), atol=1e-12)


# ----------------------------------------------------------------------------------------
# The closed loop and the kinematics in O(N) form
# ----------------------------------------------------------------------------------------


def _batch_minor_case(seed, n, layout):
    """States and joint accelerations with batch axes trailing, and a robot whose leaves
    have the batch shape."""
    rng = np.random.default_rng(seed)
    size = int(np.prod(layout, dtype=int))
    xs = np.stack([random_state(rng, n) for _ in range(size)], axis=-1)
    u_bar = rng.normal(size=(n - 1, size))
    robot = jaxsnake.SnakeRobot(
        n,
        jnp.asarray(rng.uniform(0.05, 0.3, size)).reshape(layout),
        jnp.asarray(rng.uniform(0.5, 2.0, size)).reshape(layout),
        jaxsnake.ViscousFriction(
            jnp.asarray(rng.uniform(0.2, 1.0, size)).reshape(layout),
            jnp.asarray(rng.uniform(2.0, 10.0, size)).reshape(layout),
        ),
    )
    return (
        robot,
        jnp.asarray(xs.reshape(2 * n + 4, *layout)),
        jnp.asarray(u_bar.reshape(n - 1, *layout)),
    )


@pytest.mark.parametrize("layout", ((), (3,)), ids=str)
@pytest.mark.parametrize("n", SMALL_N)
def test_closed_loop_in_linear_form_equals_dense(n, layout, monkeypatch):
    """The closed loop under (2.44) in the batch-minor layout: O(N) form = dense form."""
    if layout == ():
        robot, x, u_bar = _batch_minor_case(40 + n, n, (1,))
        robot = jax.tree_util.tree_map(lambda a: a[0] if eqx.is_array(a) else a, robot)
        x, u_bar = x[:, 0], u_bar[:, 0]
    else:
        robot, x, u_bar = _batch_minor_case(40 + n, n, layout)
    # A new function each time, so that jit traces again after the switch.
    evaluate = lambda: jax.jit(lambda *a: linearised_dynamics_batch_minor(*a))(robot, x, u_bar)
    monkeypatch.setattr(kin, "DENSE_PRODUCT_MAX_LINKS", 10**9)
    dense_x_dot, dense_u = evaluate()
    monkeypatch.setattr(kin, "DENSE_PRODUCT_MAX_LINKS", 1)
    x_dot, u = evaluate()
    assert_close(x_dot, dense_x_dot, rtol=1e-12, err_msg="x_dot")
    assert_close(u, dense_u, rtol=1e-12, err_msg="u")


@pytest.mark.parametrize("n", (5, 50))
def test_kinematics_and_dynamics_in_linear_form_equal_dense(n, monkeypatch):
    """Link positions and velocities (2.11)-(2.12), friction torques and the dynamics
    (2.33) of one state: O(N) form = dense form."""
    robot = make_robot(n, "viscous_aniso")
    rng = np.random.default_rng(n)
    x, u = jnp.asarray(random_state(rng, n)), jnp.asarray(rng.normal(size=n - 1))

    def everything(x, u):
        theta = x[:n]
        f_x, f_y = jaxsnake.friction_forces(robot, x)
        return (
            jaxsnake.link_positions(robot, x),
            jaxsnake.link_velocities(robot, x),
            dyn.friction_torques(robot, theta, f_x, f_y),
            jaxsnake.dynamics(robot, x, u),
            jaxsnake.to_joint_coordinates(robot, x),
        )

    monkeypatch.setattr(kin, "DENSE_PRODUCT_MAX_LINKS", 10**9)
    dense = jax.jit(lambda *a: everything(*a))(x, u)
    monkeypatch.setattr(kin, "DENSE_PRODUCT_MAX_LINKS", 1)
    linear = jax.jit(lambda *a: everything(*a))(x, u)
    for got, want in zip(
        jax.tree_util.tree_leaves(linear), jax.tree_util.tree_leaves(dense), strict=True
    ):
        assert_close(got, want, rtol=1e-12, atol=1e-13)


def test_closed_loop_of_a_long_robot_matches_reference():
    """Above `DENSE_PRODUCT_MAX_LINKS` links (the O(N) form by default), the closed loop
    matches the independent reference: the torques (2.44) and the dynamics they give."""
    n = 2 * kin.DENSE_PRODUCT_MAX_LINKS + 7
    robot, rrobot = make_pair(n, "viscous_aniso")
    rng = np.random.default_rng(7)
    x = random_state(rng, n)
    u_bar = rng.normal(size=n - 1)
    x_dot, u = jax.jit(jaxsnake.linearised_dynamics)(robot, x, u_bar)
    u_ref = ref.linearising_torque(rrobot, ref.to_joint_coordinates(rrobot, x), u_bar)
    assert_close(u, u_ref, rtol=1e-9, err_msg="torque")
    assert_close(x_dot, ref.dynamics(rrobot, x, u_ref), rtol=1e-9, err_msg="x_dot")
    assert_close(jaxsnake.link_positions(robot, x), ref.link_positions(rrobot, x), rtol=1e-10)


def test_linear_form_under_vmap_and_grad(monkeypatch):
    """The O(N) closed loop maps over rollouts like a loop, and its gradient with respect
    to the state and the robot's parameters equals that of the dense form."""
    n = 10
    robot, x, u_bar = _batch_minor_case(5, n, (4,))
    single = jax.tree_util.tree_map(lambda a: a[0] if eqx.is_array(a) else a, robot)

    def loss(robot, x, u_bar):
        x_dot, u = linearised_dynamics_batch_minor(robot, x, u_bar)
        return jnp.sum(jnp.sin(x_dot)) + jnp.sum(u**2)

    gradient = lambda *a: jax.jit(jax.grad(lambda *b: loss(*b), argnums=(0, 1)))(*a)
    monkeypatch.setattr(kin, "DENSE_PRODUCT_MAX_LINKS", 10**9)
    dense_grad = gradient(single, x[:, 0], u_bar[:, 0])
    monkeypatch.setattr(kin, "DENSE_PRODUCT_MAX_LINKS", 1)
    linear_grad = gradient(single, x[:, 0], u_bar[:, 0])
    for got, want in zip(
        jax.tree_util.tree_leaves(linear_grad), jax.tree_util.tree_leaves(dense_grad), strict=True
    ):
        assert_close(got, want, rtol=1e-11, atol=1e-12)

    # One rollout at a time under vmap = the batch-minor layout, both in the O(N) form.
    mapped = eqx.filter_vmap(linearised_dynamics_batch_minor, in_axes=(eqx.if_array(0), 1, 1))
    x_dot_mapped, u_mapped = eqx.filter_jit(mapped)(robot, x, u_bar)
    x_dot_minor, u_minor = jax.jit(lambda *a: linearised_dynamics_batch_minor(*a))(robot, x, u_bar)
    assert_close(x_dot_mapped.T, x_dot_minor, rtol=1e-12)
    assert_close(u_mapped.T, u_minor, rtol=1e-12)


# ----------------------------------------------------------------------------------------
# A large robot: a rollout without N x N matrices
# ----------------------------------------------------------------------------------------

LARGE_N = 20_000


@pytest.fixture
def no_dense_matrices(monkeypatch):
    """The builders of the constant matrices of Sect. 2.3 fail above 1000 links, wherever
    the physics modules hold them."""
    from jaxsnake import joint_space

    def refusing(builder):
        def build(n):
            if n > 1000:
                raise AssertionError(f"{builder.__name__}({n}) built a dense matrix")
            return builder(n)

        return build

    builders = ("_addition", "_difference", "_t_matrix", "_t_inverse", "_k_matrix")
    builders += ("_v_matrix", "_h_matrix", "_sigma_unit")
    for name in builders:
        refused = refusing(getattr(kin, name))
        for module in (kin, dyn, joint_space):
            if hasattr(module, name):
                monkeypatch.setattr(module, name, refused)


def test_large_robot_rollout_builds_no_dense_matrix(no_dense_matrices):
    """A 20 000-link robot under LinearisingPD: a short rollout and everything the simulate
    command computes from it (metrics, link positions, friction) run without building an
    N x N matrix, and the compiled vector field's working memory grows as N."""
    n = LARGE_N
    robot = jaxsnake.SnakeRobot(n, 0.07, 1.0, jaxsnake.ViscousFriction(1.0, 10.0))
    gait = jaxsnake.LateralUndulation(0.5, 3.0, 0.5)
    controller = jaxsnake.LinearisingPD(20.0, 5.0)
    t1 = 2e-3
    trajectory = jaxsnake.simulate(robot, gait, controller, t1, ts=jnp.linspace(0.0, t1, 3))
    assert bool(trajectory.success)
    assert trajectory.x.shape == (3, 2 * n + 4) and trajectory.u.shape == (3, n - 1)
    assert np.all(np.isfinite(np.asarray(trajectory.u)))
    metrics = jaxsnake.summary_metrics(trajectory)
    assert np.isfinite(metrics["average_forward_velocity"])
    X, Y = trajectory.link_positions()
    assert X.shape == (3, n)
    # Along the straight robot at rest the link CMs lie 2l apart (2.6).
    assert_close(X[0, -1] - X[0, 0], 2 * (n - 1) * 0.07, rtol=1e-9)
    f_x, _ = jaxsnake.friction_forces(robot, trajectory.x[-1])
    assert np.all(np.isfinite(np.asarray(f_x)))

    x = jnp.zeros((2 * n + 4, 1))
    u_bar = jnp.ones((n - 1, 1))
    batched = jax.tree_util.tree_map(lambda a: a[None] if eqx.is_array(a) else a, robot)
    compiled = jax.jit(linearised_dynamics_batch_minor).lower(batched, x, u_bar).compile()
    memory = compiled.memory_analysis()
    if memory is not None:  # on a backend that reports it: a few hundred vectors of N
        assert memory.temp_size_in_bytes < 200 * 8 * n


# ----------------------------------------------------------------------------------------
# The dense solve of (2.33a): refused above its limit
# ----------------------------------------------------------------------------------------


def test_dense_solve_refused_for_a_large_robot():
    """`dynamics` and `constraint_forces` solve with the dense M_theta: above
    `DENSE_SOLVE_MAX_LINKS` links they refuse, naming n_links and the limit, before
    allocating; so does a rollout under TorquePD."""
    n = dyn.DENSE_SOLVE_MAX_LINKS + 1
    robot = jaxsnake.SnakeRobot(n, 0.07, 1.0, jaxsnake.ViscousFriction(1.0, 10.0))
    x, u = jnp.zeros(2 * n + 4), jnp.zeros(n - 1)
    message = rf"n_links = {n} is more than {dyn.DENSE_SOLVE_MAX_LINKS}.*LinearisingPD"
    with pytest.raises(ValueError, match=message):
        jaxsnake.dynamics(robot, x, u)
    with pytest.raises(ValueError, match=message):
        jaxsnake.constraint_forces(robot, x, u)
    with pytest.raises(ValueError, match=message):
        jax.jit(jaxsnake.dynamics)(robot, x, u)
    gait = jaxsnake.LateralUndulation(0.5, 3.0, 0.5)
    with pytest.raises(ValueError, match=message):
        jaxsnake.simulate(robot, gait, jaxsnake.TorquePD(2.0, 0.2), 1e-3)


# ----------------------------------------------------------------------------------------
# Pictures of a long robot
# ----------------------------------------------------------------------------------------


def test_pictures_of_a_long_robot_draw_a_bounded_number_of_joints():
    """Per-joint panels draw at most 100 evenly spaced joints of a longer robot, the first
    and the last included, and say so in their titles."""
    from jaxsnake import plot
    from jaxsnake.plot._common import MAX_JOINT_CURVES

    n = MAX_JOINT_CURVES + 51
    robot = jaxsnake.SnakeRobot(n, 0.07, 1.0, jaxsnake.ViscousFriction(1.0, 10.0))
    gait = jaxsnake.LateralUndulation(0.5, 3.0, 0.5)
    trajectory = jaxsnake.simulate(
        robot, gait, jaxsnake.LinearisingPD(20.0, 5.0), 0.01, ts=jnp.linspace(0.0, 0.01, 4)
    )
    tracking = plot.plot_joint_tracking(trajectory, gait)
    error_axes = tracking.axes[1]
    assert len(error_axes.get_lines()) == MAX_JOINT_CURVES
    assert f"{MAX_JOINT_CURVES} of {n - 1} joints" in error_axes.get_title()
    torques = plot.plot_torques_and_power(trajectory)
    torque_axes = torques.axes[0]
    labels = [line.get_label() for line in torque_axes.get_lines()]
    assert len(labels) == MAX_JOINT_CURVES
    assert labels[0] == "joint 1" and labels[-1] == f"joint {n - 1}"
    u = np.asarray(trajectory.u)
    assert_close(torque_axes.get_lines()[-1].get_ydata(), u[:, -1], rtol=0, atol=0)


def test_a_torque_controller_on_a_huge_robot_is_refused_before_any_solve():
    robot = jaxsnake.SnakeRobot(5000, 0.07, 1.0, jaxsnake.ViscousFriction(1.0, 10.0))
    gait = jaxsnake.LateralUndulation(0.5, 2.0, 0.5)
    controller = jaxsnake.TorquePD(2.0, 0.2)
    with pytest.raises(ValueError, match=r"n_links = 5000 is more than 4000.*TorquePD"):
        jaxsnake.simulate(robot, gait, controller, 0.01, solver=diffrax.Tsit5())
