"""Joint coordinates and the partially linearised model, eqs. (2.36)-(2.48)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref
from helpers import (
    FRICTION_NAMES,
    MASS,
    N_VALUES,
    assert_close,
    check_float32,
    check_grad_wrt_arrays,
    check_jit_matches_eager,
    check_vmap_matches_loop,
    make_pair,
    make_robot,
    make_robot_float32,
    random_state,
    random_torque,
)

import jaxsnake

to_joint = jax.jit(jaxsnake.to_joint_coordinates)
from_joint = jax.jit(jaxsnake.from_joint_coordinates)

JS_N_VALUES = (2, 3, 5, 10)
# Every friction model at N = 5 (the friction laws themselves are covered link by link in
# test_friction and test_dynamics); anisotropic viscous friction at every N.
JS_GRID = [(name, 5) for name in FRICTION_NAMES] + [
    ("viscous_aniso", n) for n in JS_N_VALUES if n != 5
]
JS_IDS = [f"{name}-{n}" for name, n in JS_GRID]


@jax.jit
def js_bundle(robot, x, z, u, u_bar):
    """Everything the joint-space tests need from the implementation, in one compile."""
    M, W, G, B = jaxsnake.joint_space_model(robot, z)
    u_lin = jaxsnake.linearising_torque(robot, z, u_bar)
    f, g = jaxsnake.control_affine(robot, z)
    ld_x_dot, ld_u = jaxsnake.linearised_dynamics(robot, x, u_bar)
    return dict(
        ld_x_dot=ld_x_dot,
        ld_u=ld_u,
        M=M,
        W=W,
        G=G,
        B=B,
        fR=jnp.concatenate(jaxsnake.friction_forces(robot, x)),
        x_dot=jaxsnake.dynamics(robot, x, u),
        u_lin=u_lin,
        x_dot_lin=jaxsnake.dynamics(robot, x, u_lin),
        f=f,
        g=g,
    )


def _cases(seed, n, count=3, **kwargs):
    """(x, z, u, u_bar): a random state, its joint coordinates and two random inputs."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        x = random_state(rng, n, **kwargs)
        z = ref.to_joint_coordinates(ref.RefRobot(n, 0.25, 1.0, None), x)
        out.append((x, z, random_torque(rng, n), rng.normal(size=n - 1)))
    return out


def _bundle(robot, case):
    x, z, u, u_bar = case
    return jax.tree_util.tree_map(np.asarray, js_bundle(robot, x, z, u, u_bar))


# ----------------------------------------------------------------------------------------
# Coordinates
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", N_VALUES)
def test_joint_coordinates_definition_and_roundtrip(n):
    """z = [phi, theta_N, p, phi_dot, theta_N_dot, p_dot] with phi_i = theta_i - theta_{i+1}."""
    robot, rrobot = make_pair(n, "viscous_aniso")
    for x, z_ref, _, _ in _cases(800 + n, n):
        z = np.asarray(to_joint(robot, x))
        assert z.shape == (2 * n + 4,)
        assert_close(z, z_ref, rtol=1e-14)
        assert_close(z, ref.to_joint_coordinates(rrobot, x), rtol=1e-14)
        assert_close(from_joint(robot, z), x, rtol=1e-13)
        assert_close(to_joint(robot, from_joint(robot, z_ref)), z_ref, rtol=1e-13)
        assert_close(
            from_joint(robot, z_ref), ref.from_joint_coordinates(rrobot, z_ref), rtol=1e-13
        )


# ----------------------------------------------------------------------------------------
# The joint-space model (2.39)-(2.40)
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name, n", JS_GRID, ids=JS_IDS)
def test_joint_space_model_matches_reference(name, n):
    """M_bar is the kinetic-energy metric, G_bar = -(d[X;Y]/dq)^T, B_bar = [I; 0], and
    W_bar whatever balances the first-principles dynamics."""
    robot, rrobot = make_pair(n, name)
    for case in _cases(810 + n, n):
        b = _bundle(robot, case)
        assert b["M"].shape == (n + 2, n + 2)
        assert b["W"].shape == (n + 2,)
        assert b["G"].shape == (n + 2, 2 * n)
        assert b["B"].shape == (n + 2, n - 1)
        Mr, Wr, Gr, Br, _ = ref.joint_space_model(rrobot, case[1])
        assert_close(b["M"], Mr, rtol=1e-10, err_msg="M_bar")
        assert_close(b["W"], Wr, rtol=1e-9, err_msg="W_bar")
        assert_close(b["G"], Gr, rtol=1e-10, err_msg="G_bar")
        assert_close(b["B"], Br, rtol=0, atol=0, err_msg="B_bar")


@pytest.mark.parametrize("n", JS_N_VALUES)
def test_mass_matrix_symmetric_positive_definite(n):
    robot = make_robot(n, "viscous_aniso")
    for case in _cases(820 + n, n):
        M = _bundle(robot, case)["M"]
        assert_close(M, M.T, rtol=1e-14)
        eig = np.linalg.eigvalsh(0.5 * (M + M.T))
        assert eig.min() > 0, eig
        # The CM block is N m I_2, decoupled from the angles (2.40b).
        assert_close(M[n:, n:], n * MASS * np.eye(2), rtol=1e-14)
        assert_close(M[:n, n:], np.zeros((n, 2)), rtol=0, atol=1e-14)


@pytest.mark.parametrize("n", JS_N_VALUES)
def test_mass_matrix_independent_of_theta_n_and_p(n):
    """Remark 2.3: theta_N (and p) are cyclic; M_bar depends on q_a only."""
    robot, rrobot = make_pair(n, "viscous_aniso")
    for case in _cases(830 + n, n, count=2):
        x, z, u, u_bar = case
        M0 = _bundle(robot, case)["M"]
        for dtheta in (0.4, -2.1, 3.0):
            z2 = z.copy()
            z2[n - 1] += dtheta
            z2[n : n + 2] += np.array([5.0, -3.0])
            z2[n + 2 :] = np.random.default_rng(1).normal(size=n + 2)  # velocities too
            x2 = ref.from_joint_coordinates(rrobot, z2)
            assert_close(_bundle(robot, (x2, z2, u, u_bar))["M"], M0, rtol=1e-12)


@pytest.mark.parametrize("name, n", JS_GRID, ids=JS_IDS)
def test_joint_space_model_consistent_with_dynamics(name, n):
    """(2.39): M_bar q_dd + W_bar + G_bar f_R == B_bar u, with q_dd from `dynamics`
    (transformed to joint coordinates) and f_R = [f_x; f_y] from `friction_forces`."""
    robot, rrobot = make_pair(n, name)
    for case in _cases(840 + n, n):
        x, z, u, _ = case
        b = _bundle(robot, case)
        M, W, G, B, fR = b["M"], b["W"], b["G"], b["B"], b["fR"]
        assert_close(fR, np.concatenate(ref.friction_forces(rrobot, x)), rtol=1e-12)
        qdd = ref.to_joint_coordinates(rrobot, b["x_dot"])[n + 2 :]
        lhs = M @ qdd + W + G @ fR
        scale = np.max(np.abs(M @ qdd)) + np.max(np.abs(W)) + np.max(np.abs(G @ fR))
        assert_close(lhs, B @ u, rtol=0, atol=1e-10 * scale)
        # and the accelerations themselves against the reference
        assert_close(qdd, ref.joint_accelerations(rrobot, z, u), rtol=1e-9)


# ----------------------------------------------------------------------------------------
# Partial feedback linearisation (2.44)-(2.48)
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name, n", JS_GRID, ids=JS_IDS)
def test_linearising_torque_gives_phi_ddot_equal_u_bar(name, n):
    """(2.45a): under u = linearising_torque(z, u_bar), the dynamics give phi_dd = u_bar,
    checked with both the implementation's and the reference's dynamics."""
    robot, rrobot = make_pair(n, name)
    for case in _cases(850 + n, n):
        _, z, _, u_bar = case
        b = _bundle(robot, case)
        u = b["u_lin"]
        assert u.shape == (n - 1,)
        assert_close(u, ref.linearising_torque(rrobot, z, u_bar), rtol=1e-9, err_msg="u vs ref")
        x_dot = b["x_dot_lin"]
        phi_dd = x_dot[n + 2 : 2 * n + 1] - x_dot[n + 3 : 2 * n + 2]
        assert_close(phi_dd, u_bar, rtol=1e-9, atol=1e-10)
        phi_dd_ref = ref.joint_accelerations(rrobot, z, u)[: n - 1]
        assert_close(phi_dd_ref, u_bar, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("name, n", JS_GRID, ids=JS_IDS)
def test_control_affine_matches_dynamics(name, n):
    """(2.47): f + g u_bar equals z_dot from `dynamics` under the linearising torque, and
    (f, g) equal the reference's drift and control fields."""
    robot, rrobot = make_pair(n, name)
    for case in _cases(860 + n, n):
        _, z, _, u_bar = case
        b = _bundle(robot, case)
        f, g = b["f"], b["g"]
        assert f.shape == (2 * n + 4,)
        assert g.shape == (2 * n + 4, n - 1)
        fr, gr = ref.control_affine(rrobot, z)
        assert_close(f, fr, rtol=1e-9, err_msg="drift f")
        assert_close(g, gr, rtol=1e-9, err_msg="control g")
        z_dot = ref.to_joint_coordinates(rrobot, b["x_dot_lin"])
        assert_close(f + g @ u_bar, z_dot, rtol=1e-9)


@pytest.mark.parametrize("name, n", JS_GRID, ids=JS_IDS)
def test_linearised_dynamics_matches_reference(name, n):
    """`linearised_dynamics(x, u_bar)` returns the torque (2.44) and the closed-loop x_dot:
    both against the reference, and phi_dd = u_bar (2.45a)."""
    robot, rrobot = make_pair(n, name)
    for case in _cases(865 + n, n):
        x, z, _, u_bar = case
        b = _bundle(robot, case)
        u_ref = ref.linearising_torque(rrobot, z, u_bar)
        assert_close(b["ld_u"], u_ref, rtol=1e-9, err_msg="torque")
        assert_close(b["ld_x_dot"], ref.dynamics(rrobot, x, u_ref), rtol=1e-9, err_msg="x_dot")
        x_dot = b["ld_x_dot"]
        assert_close(x_dot[n + 2 : 2 * n + 1] - x_dot[n + 3 : 2 * n + 2], u_bar, rtol=1e-9)


@pytest.mark.parametrize("n", JS_N_VALUES)
def test_control_affine_structure(n):
    """(2.48): g = [0_{(N+2) x (N-1)}; I_{N-1}; B(x_1)], f = [x_3; x_4; 0; A(x)], and
    B(x_1) = -M22^{-1} M21 depends on the joint angles only."""
    robot, rrobot = make_pair(n, "viscous_aniso")
    for case in _cases(870 + n, n):
        x, z, u, u_bar = case
        b = _bundle(robot, case)
        f, g, M = b["f"], b["g"], b["M"]
        assert_close(g[: n + 2], np.zeros((n + 2, n - 1)), rtol=0, atol=0)
        assert_close(g[n + 2 : 2 * n + 1], np.eye(n - 1), rtol=0, atol=0)
        calB = -np.linalg.solve(M[n - 1 :, n - 1 :], M[n - 1 :, : n - 1])
        assert_close(g[2 * n + 1 :], calB, rtol=1e-10)
        assert_close(f[: n + 2], z[n + 2 :], rtol=0, atol=0)
        assert_close(f[n + 2 : 2 * n + 1], np.zeros(n - 1), rtol=0, atol=0)
        z2 = z.copy()
        z2[n - 1 :] = np.random.default_rng(2).normal(size=n + 5)  # all but q_a
        x2 = ref.from_joint_coordinates(rrobot, z2)
        assert_close(_bundle(robot, (x2, z2, u, u_bar))["g"], g, rtol=1e-12)


# ----------------------------------------------------------------------------------------
# Transformations
# ----------------------------------------------------------------------------------------

JS_FUNCTIONS = {
    "to_joint_coordinates": (jaxsnake.to_joint_coordinates, "x"),
    "from_joint_coordinates": (jaxsnake.from_joint_coordinates, "z"),
    "joint_space_model": (jaxsnake.joint_space_model, "z"),
    "linearising_torque": (jaxsnake.linearising_torque, "zu"),
    "control_affine": (jaxsnake.control_affine, "z"),
    "linearised_dynamics": (jaxsnake.linearised_dynamics, "xu"),
}


def _js_args(kind, x, z, u):
    return {"x": (x,), "z": (z,), "zu": (z, u), "xu": (x, u)}[kind]


@pytest.mark.parametrize("fname", list(JS_FUNCTIONS))
def test_joint_space_transforms(fname):
    fn, kind = JS_FUNCTIONS[fname]
    n = 4
    robot = make_robot(n, "coulomb_smooth")
    batched = [_js_args(kind, *c[:3]) for c in _cases(880, n)]
    if fname in ("to_joint_coordinates", "from_joint_coordinates", "control_affine"):
        # (joint_space_model and linearising_torque run inside control_affine)
        check_jit_matches_eager(fn, robot, *batched[0], rtol=1e-11, atol=1e-12)
    check_vmap_matches_loop(fn, (robot,), batched, rtol=1e-11, atol=1e-12)
    check_grad_wrt_arrays(fn, (robot, *batched[0]), argnums=tuple(range(1, 1 + len(batched[0]))))


@pytest.mark.parametrize("fname", list(JS_FUNCTIONS))
def test_joint_space_float32(fname):
    fn, kind = JS_FUNCTIONS[fname]
    n = 4
    x, z, u, _ = _cases(890, n, count=1)[0]
    args32 = tuple(a.astype(np.float32) for a in _js_args(kind, x, z, u))
    args64 = tuple(a.astype(np.float64) for a in args32)
    jfn = jax.jit(fn)
    check_float32(
        lambda: jfn(make_robot_float32(n, "viscous_aniso"), *args32),
        lambda: jfn(make_robot(n, "viscous_aniso"), *args64),
        rtol=2e-4,
    )


def test_linearising_torque_parameter_gradient():
    """grad of the linearising torque wrt the mass and the friction matches central
    differences, and its value matches the reference."""
    n = 4
    name = "directional_smooth"
    _, z, _, u_bar = _cases(895, n, count=1)[0]
    w = np.random.default_rng(897).normal(size=n - 1)

    def f(m, mu_n):
        robot = make_robot(n, name, mass=m, inertia=0.02, mu_normal=mu_n)
        return jnp.dot(w, jaxsnake.linearising_torque(robot, z, u_bar))

    vg = jax.jit(jax.value_and_grad(f, argnums=(0, 1)))
    m0, mu0, h = 1.3, 0.8, 1e-6
    value, (gm, gmu) = vg(m0, mu0)
    fd_m = (float(vg(m0 + h, mu0)[0]) - float(vg(m0 - h, mu0)[0])) / (2 * h)
    fd_mu = (float(vg(m0, mu0 + h)[0]) - float(vg(m0, mu0 - h)[0])) / (2 * h)
    atol = 1e3 * np.finfo(float).eps * max(abs(float(value)), 1.0) / h
    assert_close(gm, fd_m, rtol=1e-6, atol=atol)
    assert_close(gmu, fd_mu, rtol=1e-6, atol=atol)
    rrobot = make_pair(n, name, mass=m0, inertia=0.02)[1]
    assert_close(value, float(w @ ref.linearising_torque(rrobot, z, u_bar)), rtol=1e-9)
