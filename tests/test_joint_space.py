"""Joint coordinates and the partially linearised model, eqs. (2.36)-(2.48)."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from conftest import (
    FRICTION_NAMES,
    N_VALUES,
    SMOOTH_FRICTION_NAMES,
    assert_close,
    assert_tree_allclose,
    check_float32,
    check_grad_wrt_array,
    check_jit_matches_eager,
    check_vmap_matches_loop,
    make_pair,
    make_robot,
    make_robot_float32,
    random_state,
    random_torque,
)

import jaxsnake
import reference as ref

to_joint = jax.jit(jaxsnake.to_joint_coordinates)
from_joint = jax.jit(jaxsnake.from_joint_coordinates)
joint_space_model = jax.jit(jaxsnake.joint_space_model)
linearising_torque = jax.jit(jaxsnake.linearising_torque)
control_affine = jax.jit(jaxsnake.control_affine)
dynamics = jax.jit(jaxsnake.dynamics)
friction_forces = jax.jit(jaxsnake.friction_forces)

JS_N_VALUES = (2, 3, 5, 10)


def _cases(seed, n, count=4, **kwargs):
    """(x, z, u) triples: a random state, its joint coordinates and a random input."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        x = random_state(rng, n, **kwargs)
        z = ref.to_joint_coordinates(ref.RefRobot(n, 0.25, 1.0, None), x)
        out.append((x, z, random_torque(rng, n)))
    return out


def _np(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


# ----------------------------------------------------------------------------------------
# Coordinates
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", N_VALUES)
def test_joint_coordinates_definition_and_roundtrip(n):
    """z = [phi, theta_N, p, phi_dot, theta_N_dot, p_dot] with phi_i = theta_i - theta_{i+1}."""
    robot, rrobot = make_pair(n, "viscous_aniso")
    for x, z_ref, _ in _cases(800 + n, n):
        z = np.asarray(to_joint(robot, x))
        assert z.shape == (2 * n + 4,)
        assert_close(z, z_ref, rtol=1e-14)
        assert_close(z, ref.to_joint_coordinates(rrobot, x), rtol=1e-14)
        assert_close(from_joint(robot, z), x, rtol=1e-13)
        assert_close(to_joint(robot, from_joint(robot, z_ref)), z_ref, rtol=1e-13)
        assert_close(from_joint(robot, z_ref), ref.from_joint_coordinates(rrobot, z_ref), rtol=1e-13)


# ----------------------------------------------------------------------------------------
# The joint-space model (2.39)-(2.40)
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", JS_N_VALUES)
@pytest.mark.parametrize("name", ["viscous_aniso", "coulomb_exact", "directional_smooth"])
def test_joint_space_model_matches_reference(name, n):
    """M_bar is the kinetic-energy metric, G_bar = -(d[X;Y]/dq)^T, B_bar = [I; 0], and
    W_bar whatever balances the first-principles dynamics."""
    robot, rrobot = make_pair(n, name)
    for _, z, _ in _cases(810 + n, n, count=3):
        M, W, G, B = _np(joint_space_model(robot, z))
        assert M.shape == (n + 2, n + 2)
        assert W.shape == (n + 2,)
        assert G.shape == (n + 2, 2 * n)
        assert B.shape == (n + 2, n - 1)
        Mr, Wr, Gr, Br, _ = ref.joint_space_model(rrobot, z)
        assert_close(M, Mr, rtol=1e-10, err_msg="M_bar")
        assert_close(W, Wr, rtol=1e-9, err_msg="W_bar")
        assert_close(G, Gr, rtol=1e-10, err_msg="G_bar")
        assert_close(B, Br, rtol=0, atol=0, err_msg="B_bar")


@pytest.mark.parametrize("n", JS_N_VALUES)
def test_mass_matrix_symmetric_positive_definite(n):
    robot = make_robot(n, "viscous_aniso")
    for _, z, _ in _cases(820 + n, n, count=3):
        M = np.asarray(joint_space_model(robot, z)[0])
        assert_close(M, M.T, rtol=1e-14)
        eig = np.linalg.eigvalsh(0.5 * (M + M.T))
        assert eig.min() > 0, eig
        # The CM block is N m I_2, decoupled from the angles (2.40b).
        assert_close(M[n:, n:], n * robot.mass * np.eye(2), rtol=1e-14)
        assert_close(M[:n, n:], np.zeros((n, 2)), rtol=0, atol=1e-14)


@pytest.mark.parametrize("n", JS_N_VALUES)
def test_mass_matrix_independent_of_theta_n_and_p(n):
    """Remark 2.3: theta_N (and p) are cyclic; M_bar depends on q_a only."""
    robot = make_robot(n, "viscous_aniso")
    for _, z, _ in _cases(830 + n, n, count=3):
        M0 = np.asarray(joint_space_model(robot, z)[0])
        for dtheta in (0.4, -2.1, 3.0):
            z2 = z.copy()
            z2[n - 1] += dtheta
            z2[n : n + 2] += np.array([5.0, -3.0])
            z2[n + 2 :] = np.random.default_rng(1).normal(size=n + 2)  # velocities too
            assert_close(joint_space_model(robot, z2)[0], M0, rtol=1e-12)


@pytest.mark.parametrize("n", JS_N_VALUES)
@pytest.mark.parametrize("name", FRICTION_NAMES)
def test_joint_space_model_consistent_with_dynamics(name, n):
    """(2.39): M_bar q_dd + W_bar + G_bar f_R == B_bar u, with q_dd from `dynamics`
    (transformed to joint coordinates) and f_R = [f_x; f_y] from `friction_forces`."""
    robot, rrobot = make_pair(n, name)
    for x, z, u in _cases(840 + n, n, count=3):
        M, W, G, B = _np(joint_space_model(robot, z))
        fR = np.concatenate(_np(friction_forces(robot, x)))
        assert_close(fR, np.concatenate(ref.friction_forces(rrobot, x)), rtol=1e-12)
        x_dot = np.asarray(dynamics(robot, x, u))
        qdd = ref.to_joint_coordinates(rrobot, x_dot)[n + 2 :]
        lhs = M @ qdd + W + G @ fR
        scale = np.max(np.abs(M @ qdd)) + np.max(np.abs(W)) + np.max(np.abs(G @ fR))
        assert_close(lhs, B @ u, rtol=0, atol=1e-10 * scale)
        # and with the reference accelerations
        qdd_ref = ref.joint_accelerations(rrobot, z, u)
        assert_close(qdd, qdd_ref, rtol=1e-9)


# ----------------------------------------------------------------------------------------
# Partial feedback linearisation (2.44)-(2.48)
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", JS_N_VALUES)
@pytest.mark.parametrize("name", FRICTION_NAMES)
def test_linearising_torque_gives_phi_ddot_equal_u_bar(name, n):
    """(2.45a): under u = linearising_torque(z, u_bar), the dynamics give phi_dd = u_bar,
    checked with both the implementation's and the reference's dynamics."""
    robot, rrobot = make_pair(n, name)
    rng = np.random.default_rng(850 + n)
    for x, z, _ in _cases(850 + n, n, count=3):
        u_bar = rng.normal(size=n - 1)
        u = np.asarray(linearising_torque(robot, z, u_bar))
        assert u.shape == (n - 1,)
        assert_close(u, ref.linearising_torque(rrobot, z, u_bar), rtol=1e-9, err_msg="u vs ref")
        x_dot = np.asarray(dynamics(robot, x, u))
        phi_dd = x_dot[n + 2 : 2 * n + 1] - x_dot[n + 3 : 2 * n + 2]
        assert_close(phi_dd, u_bar, rtol=1e-9, atol=1e-10)
        phi_dd_ref = ref.joint_accelerations(rrobot, z, u)[: n - 1]
        assert_close(phi_dd_ref, u_bar, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("n", JS_N_VALUES)
@pytest.mark.parametrize("name", FRICTION_NAMES)
def test_control_affine_matches_dynamics(name, n):
    """(2.47): f + g u_bar equals z_dot from `dynamics` under the linearising torque, and
    (f, g) equal the reference's drift and control fields."""
    robot, rrobot = make_pair(n, name)
    rng = np.random.default_rng(860 + n)
    for x, z, _ in _cases(860 + n, n, count=3):
        f, g = _np(control_affine(robot, z))
        assert f.shape == (2 * n + 4,)
        assert g.shape == (2 * n + 4, n - 1)
        fr, gr = ref.control_affine(rrobot, z)
        assert_close(f, fr, rtol=1e-9, err_msg="drift f")
        assert_close(g, gr, rtol=1e-9, err_msg="control g")
        u_bar = rng.normal(size=n - 1)
        u = np.asarray(linearising_torque(robot, z, u_bar))
        z_dot = ref.to_joint_coordinates(rrobot, np.asarray(dynamics(robot, x, u)))
        assert_close(f + g @ u_bar, z_dot, rtol=1e-9)


@pytest.mark.parametrize("n", JS_N_VALUES)
def test_control_affine_structure(n):
    """(2.48): g = [0_{(N+2) x (N-1)}; I_{N-1}; B(x_1)], f = [x_3; x_4; 0; A(x)], and
    B(x_1) = -M22^{-1} M21 depends on the joint angles only."""
    robot = make_robot(n, "coulomb_smooth")
    for _, z, _ in _cases(870 + n, n, count=3):
        f, g = _np(control_affine(robot, z))
        assert_close(g[: n + 2], np.zeros((n + 2, n - 1)), rtol=0, atol=0)
        assert_close(g[n + 2 : 2 * n + 1], np.eye(n - 1), rtol=0, atol=0)
        M = np.asarray(joint_space_model(robot, z)[0])
        calB = -np.linalg.solve(M[n - 1 :, n - 1 :], M[n - 1 :, : n - 1])
        assert_close(g[2 * n + 1 :], calB, rtol=1e-10)
        assert_close(f[: n + 2], z[n + 2 :], rtol=0, atol=0)
        assert_close(f[n + 2 : 2 * n + 1], np.zeros(n - 1), rtol=0, atol=0)
        z2 = z.copy()
        z2[n - 1 :] = np.random.default_rng(2).normal(size=n + 5)  # all but q_a
        assert_close(control_affine(robot, z2)[1], g, rtol=1e-12)


# ----------------------------------------------------------------------------------------
# Transformations
# ----------------------------------------------------------------------------------------

JS_FUNCTIONS = {
    "to_joint_coordinates": (jaxsnake.to_joint_coordinates, "x"),
    "from_joint_coordinates": (jaxsnake.from_joint_coordinates, "z"),
    "joint_space_model": (jaxsnake.joint_space_model, "z"),
    "linearising_torque": (jaxsnake.linearising_torque, "zu"),
    "control_affine": (jaxsnake.control_affine, "z"),
}


def _js_args(kind, x, z, u):
    return {"x": (x,), "z": (z,), "zu": (z, u)}[kind]


@pytest.mark.parametrize("fname", list(JS_FUNCTIONS))
@pytest.mark.parametrize("name", ["viscous_aniso", "coulomb_smooth"])
def test_joint_space_transforms(fname, name):
    fn, kind = JS_FUNCTIONS[fname]
    n = 4
    robot = make_robot(n, name)
    cases = _cases(880, n, count=3)
    batched = [_js_args(kind, *c) for c in cases]
    check_jit_matches_eager(fn, robot, *batched[0], rtol=1e-11, atol=1e-12)
    check_vmap_matches_loop(fn, (robot,), batched, rtol=1e-11, atol=1e-12)
    for argnum in range(1, 1 + len(batched[0])):
        check_grad_wrt_array(fn, (robot, *batched[0]), argnum=argnum, rtol=1e-6)


@pytest.mark.parametrize("fname", list(JS_FUNCTIONS))
def test_joint_space_float32(fname):
    fn, kind = JS_FUNCTIONS[fname]
    n = 4
    x, z, u = _cases(890, n, count=1)[0]
    args32 = tuple(a.astype(np.float32) for a in _js_args(kind, x, z, u))
    args64 = tuple(a.astype(np.float64) for a in args32)
    check_float32(
        lambda: fn(make_robot_float32(n, "viscous_aniso"), *args32),
        lambda: fn(make_robot(n, "viscous_aniso"), *args64),
        rtol=2e-4,
    )


@pytest.mark.parametrize("name", SMOOTH_FRICTION_NAMES)
def test_linearising_torque_parameter_gradient(name):
    """grad of the linearising torque wrt the mass matches central differences."""
    n = 4
    _, z, _ = _cases(895, n, count=1)[0]
    u_bar = np.random.default_rng(896).normal(size=n - 1)
    w = np.random.default_rng(897).normal(size=n - 1)

    def f(m):
        robot = make_robot(n, name, mass=m, inertia=0.02)
        return jax.numpy.dot(w, jaxsnake.linearising_torque(robot, z, u_bar))

    m0, h = 1.3, 1e-6
    fd = (float(f(m0 + h)) - float(f(m0 - h))) / (2 * h)
    assert_close(jax.grad(f)(m0), fd, rtol=1e-6, atol=1e-9)
    assert_tree_allclose(f(m0), float(w @ ref.linearising_torque(make_pair(n, name, mass=m0, inertia=0.02)[1], z, u_bar)), rtol=1e-9)
