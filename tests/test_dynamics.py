"""Dynamics, eqs. (2.26)-(2.35): against the first-principles reference, invariants,
energy balance, and transformations (jit, vmap, grad, float32)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref
from helpers import (
    FRICTION_NAMES,
    FRICTION_PARAMS,
    FRICTION_SPECS,
    HALF_LENGTH,
    MASS,
    N_VALUES,
    assert_close,
    assert_tree_allclose,
    check_float32,
    check_grad_wrt_arrays,
    friction_kind,
    friction_kwargs,
    make_pair,
    make_ref_robot,
    make_robot,
    make_robot_float32,
    random_state,
    random_torque,
)
from scipy.integrate import quad, solve_ivp

import jaxsnake


@jax.jit
def dyn_and_h(robot, x, u):
    return jaxsnake.dynamics(robot, x, u), jaxsnake.constraint_forces(robot, x, u)


def _cases(seed, n, count=5, **kwargs):
    rng = np.random.default_rng(seed)
    return [(random_state(rng, n, **kwargs), random_torque(rng, n)) for _ in range(count)]


# ----------------------------------------------------------------------------------------
# The reference itself against the book's closed form (NumPy only)
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", N_VALUES)
@pytest.mark.parametrize("name", ["viscous_aniso", "coulomb_exact"])
def test_reference_matches_book_closed_form(name, n):
    """Sanity check of the test oracle: the dense Newton-Euler solve of `reference` agrees
    with the book's (2.32)-(2.34), formed here explicitly with M_theta, W, K and V."""
    rrobot = make_ref_robot(n, name)
    l, m, J = rrobot.half_length, rrobot.mass, rrobot.J
    A = np.zeros((n - 1, n))
    D = np.zeros((n - 1, n))
    for i in range(n - 1):
        A[i, i] = A[i, i + 1] = 1.0
        D[i, i], D[i, i + 1] = 1.0, -1.0
    inv = np.linalg.inv(D @ D.T)
    K, V = A.T @ inv @ D, A.T @ inv @ A
    for x, u in _cases(200 + n, n, count=3):
        th, thd = x[:n], x[n + 2 : 2 * n + 2]
        S, C = np.diag(np.sin(th)), np.diag(np.cos(th))
        M = J * np.eye(n) + m * l**2 * (S @ V @ S + C @ V @ C)
        W = m * l**2 * (S @ V @ C - C @ V @ S)
        out = ref.solve_dynamics(rrobot, x, u)
        fx, fy = out["f_x"], out["f_y"]
        thdd = np.linalg.solve(M, D.T @ u - W @ thd**2 + l * S @ K @ fx - l * C @ K @ fy)
        pdd = np.array([fx.sum(), fy.sum()]) / (n * m)
        hx = inv @ (m * l * A @ (C @ thd**2 + S @ thdd) - D @ fx)
        hy = inv @ (m * l * A @ (S @ thd**2 - C @ thdd) - D @ fy)
        assert_close(out["x_dot"], np.concatenate([x[n + 2 :], thdd, pdd]), rtol=1e-11)
        assert_tree_allclose((out["h_x"], out["h_y"]), (hx, hy), rtol=1e-11)


# ----------------------------------------------------------------------------------------
# Against the reference
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", N_VALUES)
@pytest.mark.parametrize("name", FRICTION_NAMES)
def test_dynamics_matches_reference(name, n):
    robot, rrobot = make_pair(n, name)
    for k, (x, u) in enumerate(_cases(300 + n, n)):
        x_dot, (hx, hy) = dyn_and_h(robot, x, u)
        assert x_dot.shape == (2 * n + 4,)
        assert hx.shape == hy.shape == (n - 1,)
        expected = ref.solve_dynamics(rrobot, x, u)
        assert_close(x_dot, expected["x_dot"], rtol=1e-9, err_msg=f"x_dot, state {k}")
        assert_tree_allclose(
            (hx, hy), (expected["h_x"], expected["h_y"]), rtol=1e-9, err_msg=f"h, state {k}"
        )


@pytest.mark.parametrize("n", [3, 10])
@pytest.mark.parametrize("name", FRICTION_NAMES)
def test_dynamics_explicit_inertia_matches_reference(name, n):
    robot, rrobot = make_pair(n, name, inertia=0.021, half_length=0.31, mass=0.8)
    for x, u in _cases(400 + n, n, count=3):
        x_dot, h = dyn_and_h(robot, x, u)
        expected = ref.solve_dynamics(rrobot, x, u)
        assert_close(x_dot, expected["x_dot"], rtol=1e-9)
        assert_tree_allclose(h, (expected["h_x"], expected["h_y"]), rtol=1e-9)


def test_default_inertia_same_as_explicit():
    n = 5
    a = make_robot(n, "viscous_aniso")
    b = make_robot(n, "viscous_aniso", inertia=MASS * HALF_LENGTH**2 / 3.0)
    for x, u in _cases(450, n, count=2):
        assert_tree_allclose(dyn_and_h(a, x, u), dyn_and_h(b, x, u), rtol=1e-14)


@pytest.mark.parametrize("n", [2, 5])
def test_state_derivative_copies_velocities(n):
    robot = make_robot(n, "coulomb_smooth")
    for x, u in _cases(460 + n, n, count=2):
        x_dot, _ = dyn_and_h(robot, x, u)
        assert_close(np.asarray(x_dot)[: n + 2], x[n + 2 :], rtol=0, atol=0)


@pytest.mark.parametrize("n", [2, 5, 20])
def test_isotropic_viscous_cm_decay(n):
    """With f_i = -c v_i, N m p_dd = -c N p_dot, so p_dd = -(c/m) p_dot for any state and input."""
    robot = make_robot(n, "viscous_iso")
    c = FRICTION_SPECS["viscous_iso"][2]["ct"]
    for x, u in _cases(470 + n, n):
        x_dot, _ = dyn_and_h(robot, x, u)
        assert_close(np.asarray(x_dot)[2 * n + 2 :], -(c / MASS) * x[2 * n + 2 :], rtol=1e-12)


def test_no_friction_no_torque_cm_unaccelerated():
    n = 5
    robot = jaxsnake.SnakeRobot(n, HALF_LENGTH, MASS, jaxsnake.ViscousFriction(0.0, 0.0))
    for x, u in _cases(480, n, count=3):
        x_dot, _ = dyn_and_h(robot, x, u)
        assert_close(np.asarray(x_dot)[2 * n + 2 :], np.zeros(2), rtol=0, atol=1e-14)


@pytest.mark.parametrize("name", FRICTION_NAMES)
def test_rigid_motion_equivariance(name):
    """Rotating the whole snake (and its velocities) by alpha and translating it leaves the
    angular accelerations and constraint-force magnitudes unchanged and rotates p_dd."""
    n = 5
    robot = make_robot(n, name)
    alpha, shift = 0.83, np.array([3.0, -1.2])
    Rm = np.array([[np.cos(alpha), -np.sin(alpha)], [np.sin(alpha), np.cos(alpha)]])
    for x, u in _cases(490, n, count=3):
        th, p, thd, pd = x[:n], x[n : n + 2], x[n + 2 : 2 * n + 2], x[2 * n + 2 :]
        x2 = np.concatenate([th + alpha, Rm @ p + shift, thd, Rm @ pd])
        (xd1, (hx1, hy1)), (xd2, (hx2, hy2)) = dyn_and_h(robot, x, u), dyn_and_h(robot, x2, u)
        xd1, xd2 = np.asarray(xd1), np.asarray(xd2)
        assert_close(xd2[n + 2 : 2 * n + 2], xd1[n + 2 : 2 * n + 2], rtol=1e-10)
        assert_close(xd2[2 * n + 2 :], Rm @ xd1[2 * n + 2 :], rtol=1e-10)
        h1 = np.stack([hx1, hy1])
        h2 = np.stack([hx2, hy2])
        assert_close(h2, Rm @ h1, rtol=1e-10)


# ----------------------------------------------------------------------------------------
# Energy and momentum
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [3, 5])
@pytest.mark.parametrize("name", FRICTION_NAMES)
def test_energy_rate_equals_power(name, n):
    """dE/dt = sum m v.a + J thd thdd (a from the implementation's x_dot via the chain walk)
    equals u . phi_dot + sum f.v: constraint forces do no work."""
    robot, rrobot = make_pair(n, name)
    for x, u in _cases(500 + n, n, count=6):
        x_dot, _ = dyn_and_h(robot, x, u)
        rate = ref.energy_rate(rrobot, x, np.asarray(x_dot))
        phi_dot = x[n + 2 : 2 * n + 1] - x[n + 3 : 2 * n + 2]
        p_act = float(u @ phi_dot)
        p_fric = ref.friction_power(rrobot, x)
        assert_close(ref.actuator_power(rrobot, x, u), p_act, rtol=1e-14)
        scale = abs(p_act) + abs(p_fric)
        assert abs(rate - (p_act + p_fric)) <= 1e-9 * scale, (rate, p_act, p_fric)


def _rollout(robot, x0, u_of_t, t1, dense=False):
    f = jax.jit(lambda x, u: jaxsnake.dynamics(robot, x, u))

    def rhs(t, y):
        return np.asarray(f(y, u_of_t(t)))

    sol = solve_ivp(rhs, (0.0, t1), x0, method="DOP853", rtol=1e-11, atol=1e-12, dense_output=dense)
    assert sol.success, sol.message
    return sol


def test_conservation_without_friction():
    """No friction, no torque: linear momentum, angular momentum and kinetic energy are
    conserved along a DOP853 rollout of the implementation's dynamics."""
    n = 5
    fr = jaxsnake.ViscousFriction(0.0, 0.0)
    robot = jaxsnake.SnakeRobot(n, HALF_LENGTH, MASS, fr)
    rrobot = ref.RefRobot(n, HALF_LENGTH, MASS, ref.RefFriction("viscous", dict(ct=0.0, cn=0.0)))
    x0 = random_state(np.random.default_rng(600), n)
    zero = np.zeros(n - 1)
    sol = _rollout(robot, x0, lambda t: zero, t1=3.0)
    E0 = ref.kinetic_energy(rrobot, x0)
    P0 = ref.linear_momentum(rrobot, x0)
    L0 = ref.angular_momentum(rrobot, x0)
    Lscale = ref.angular_momentum_scale(rrobot, x0)
    # The shape must actually change, otherwise conservation is trivial.
    assert np.max(np.abs(sol.y[:n, -1] - x0[:n])) > 0.3
    for y in sol.y.T:
        assert abs(ref.kinetic_energy(rrobot, y) - E0) <= 1e-8 * E0
        assert_close(ref.linear_momentum(rrobot, y), P0, rtol=1e-8)
        assert abs(ref.angular_momentum(rrobot, y) - L0) <= 1e-8 * Lscale


def test_internal_torques_conserve_momenta():
    """Joint torques are internal: without friction both momenta stay constant while the
    kinetic energy changes by the work of the torques."""
    n = 4
    fr = jaxsnake.ViscousFriction(0.0, 0.0)
    robot = jaxsnake.SnakeRobot(n, HALF_LENGTH, MASS, fr)
    rrobot = ref.RefRobot(n, HALF_LENGTH, MASS, ref.RefFriction("viscous", dict(ct=0.0, cn=0.0)))
    x0 = random_state(np.random.default_rng(610), n)
    phase = np.arange(n - 1)

    def u_of_t(t):
        return 0.3 * np.sin(2.0 * t + phase)

    sol = _rollout(robot, x0, u_of_t, t1=1.5, dense=True)
    P0 = ref.linear_momentum(rrobot, x0)
    L0 = ref.angular_momentum(rrobot, x0)
    Lscale = ref.angular_momentum_scale(rrobot, x0)
    for y in sol.y.T:
        assert_close(ref.linear_momentum(rrobot, y), P0, rtol=1e-8)
        assert abs(ref.angular_momentum(rrobot, y) - L0) <= 1e-8 * Lscale

    def power(t):
        return ref.actuator_power(rrobot, sol.sol(t), u_of_t(t))

    work, _ = quad(power, 0.0, 1.5, limit=200, epsabs=1e-13, epsrel=1e-12)
    dE = ref.kinetic_energy(rrobot, sol.y[:, -1]) - ref.kinetic_energy(rrobot, x0)
    assert abs(work) > 1e-3, "the torques should do visible work"
    assert abs(dE - work) <= 1e-7 * max(abs(work), 1.0), (dE, work)


def test_energy_balance_with_torque_and_viscous_friction():
    """E(t1) - E(t0) equals the integral of u . phi_dot + sum f.v along a rollout."""
    n = 5
    robot, rrobot = make_pair(n, "viscous_aniso")
    x0 = random_state(np.random.default_rng(620), n)
    phase = 0.7 * np.arange(n - 1)

    def u_of_t(t):
        return 0.4 * np.sin(3.0 * t + phase)

    t1 = 2.0
    sol = _rollout(robot, x0, u_of_t, t1=t1, dense=True)

    def power(t):
        y = sol.sol(t)
        return ref.actuator_power(rrobot, y, u_of_t(t)) + ref.friction_power(rrobot, y)

    def abs_power(t):
        y = sol.sol(t)
        return abs(ref.actuator_power(rrobot, y, u_of_t(t))) + abs(ref.friction_power(rrobot, y))

    work, _ = quad(power, 0.0, t1, limit=400, epsabs=1e-13, epsrel=1e-12)
    scale, _ = quad(abs_power, 0.0, t1, limit=400, epsrel=1e-6)
    dE = ref.kinetic_energy(rrobot, sol.y[:, -1]) - ref.kinetic_energy(rrobot, x0)
    assert scale > 1e-2
    assert abs(dE - work) <= 1e-7 * scale, (dE, work, scale)


# ----------------------------------------------------------------------------------------
# Transformations
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["viscous_aniso"])
def test_dynamics_jit_and_vmap(name):
    n = 5
    robot = make_robot(n, name)
    cases = _cases(700, n, count=4)
    x, u = cases[0]
    eager = (jaxsnake.dynamics(robot, x, u), jaxsnake.constraint_forces(robot, x, u))
    assert_tree_allclose(dyn_and_h(robot, x, u), eager, rtol=1e-11, atol=1e-12, err_msg="jit")
    xs = np.stack([c[0] for c in cases])
    us = np.stack([c[1] for c in cases])
    batched = jax.jit(jax.vmap(dyn_and_h, in_axes=(None, 0, 0)))(robot, xs, us)
    for k, (x, u) in enumerate(cases):
        single = dyn_and_h(robot, x, u)
        got = jax.tree_util.tree_map(lambda a, k=k: a[k], batched)
        assert_tree_allclose(got, single, rtol=1e-11, atol=1e-12, err_msg=f"vmap, case {k}")


def test_dynamics_vmap_over_stacked_robots():
    """A batch of robots (same structure, different numbers) vmaps like a loop."""
    n = 4
    robots = [
        jaxsnake.SnakeRobot(
            n, 0.2 + 0.05 * k, 1.0 + k, jaxsnake.ViscousFriction(0.5 * (k + 1), 3.0)
        )
        for k in range(3)
    ]
    arrays = [eqx.filter(r, eqx.is_array_like) for r in robots]
    _, static = eqx.partition(robots[0], eqx.is_array_like)
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *arrays)
    x, u = _cases(710, n, count=1)[0]
    out = jax.jit(jax.vmap(lambda arr: dyn_and_h(eqx.combine(arr, static), x, u)))(stacked)
    for k, r in enumerate(robots):
        single = dyn_and_h(r, x, u)
        assert_tree_allclose(jax.tree_util.tree_map(lambda a, k=k: a[k], out), single, rtol=1e-12)


def _param_names(name):
    names = ["half_length", "mass", "inertia", *FRICTION_PARAMS[friction_kind(name)]]
    if friction_kwargs(name).get("smoothing") is not None:
        names.append("smoothing")
    return names


def _build_from_params(n, name, params, default_inertia=False):
    fr_kwargs = friction_kwargs(name)
    fr_kwargs.update({k: params[k] for k in params if k in fr_kwargs})
    cls = getattr(jaxsnake, FRICTION_SPECS[name][0])
    return jaxsnake.SnakeRobot(
        n,
        params["half_length"],
        params["mass"],
        cls(**fr_kwargs),
        inertia=None if default_inertia else params["inertia"],
    )


def _build_ref_from_params(n, name, params, default_inertia=False):
    over = {k: float(params[k]) for k in params if k in friction_kwargs(name)}
    return make_ref_robot(
        n,
        name,
        half_length=float(params["half_length"]),
        mass=float(params["mass"]),
        inertia=None if default_inertia else float(params["inertia"]),
        **over,
    )


GRAD_CASES = [(name, False) for name in FRICTION_NAMES if name != "viscous_iso"] + [
    ("viscous_aniso", True)
]


@pytest.mark.parametrize(
    "name, default_inertia",
    GRAD_CASES,
    ids=[f"{n}{'-default_J' if d else ''}" for n, d in GRAD_CASES],
)
def test_dynamics_parameter_gradients(name, default_inertia):
    """jax.grad wrt every physical parameter (through the constructors) matches central
    differences of the implementation and of the reference."""
    n = 4
    x, u = _cases(720, n, count=1)[0]
    names = _param_names(name)
    if default_inertia:
        names.remove("inertia")
    base = {"half_length": 0.27, "mass": 1.1, "inertia": 0.019}
    base.update({k: v for k, v in friction_kwargs(name).items() if k in names})
    params0 = {k: base[k] for k in names}
    rng = np.random.default_rng(721)
    w_x = rng.normal(size=n + 2)
    w_h = rng.normal(size=2 * (n - 1))

    def scalar(params):
        robot = _build_from_params(n, name, params, default_inertia)
        x_dot = jaxsnake.dynamics(robot, x, u)
        hx, hy = jaxsnake.constraint_forces(robot, x, u)
        return jnp.dot(w_x, x_dot[n + 2 :]) + jnp.dot(w_h, jnp.concatenate([hx, hy]))

    def ref_scalar(params):
        out = ref.solve_dynamics(_build_ref_from_params(n, name, params, default_inertia), x, u)
        return float(w_x @ out["x_dot"][n + 2 :] + w_h @ np.concatenate([out["h_x"], out["h_y"]]))

    # One compile: the value of value_and_grad also serves the finite differences.
    vg = jax.jit(jax.value_and_grad(scalar))
    value, grads = vg({k: jnp.asarray(v) for k, v in params0.items()})

    def jscalar(params):
        return vg({k: jnp.asarray(v) for k, v in params.items()})[0]

    # Central differences carry a rounding error of about eps |f| / h.
    f_scale = max(abs(float(value)), 1.0)
    failures = []
    for k in names:
        h = 1e-5 * max(abs(params0[k]), 1e-2)
        plus = {**params0, k: params0[k] + h}
        minus = {**params0, k: params0[k] - h}
        fd = (float(jscalar(plus)) - float(jscalar(minus))) / (2 * h)
        fd_ref = (ref_scalar(plus) - ref_scalar(minus)) / (2 * h)
        g = float(grads[k])
        tol = 1e-6 * abs(fd) + 1e2 * np.finfo(float).eps * f_scale / h
        if not (abs(g - fd) <= tol and abs(g - fd_ref) <= 10 * tol):
            failures.append(f"{k}: grad {g:.10e}, fd {fd:.10e}, fd(reference) {fd_ref:.10e}")
    assert not failures, "\n".join(failures)


def test_dynamics_grad_via_tree_at():
    """Differentiating wrt leaves of an existing robot (eqx.tree_at) works too."""
    n = 4
    robot = make_robot(n, "coulomb_smooth", inertia=0.02)
    x, u = _cases(730, n, count=1)[0]
    w = np.random.default_rng(731).normal(size=n + 2)

    def f(v):
        r = eqx.tree_at(lambda r: (r.mass, r.friction.mu_n, r.friction.smoothing), robot, tuple(v))
        return jnp.dot(w, jaxsnake.dynamics(r, x, u)[n + 2 :])

    vg = jax.jit(jax.value_and_grad(f))
    v0 = np.array([MASS, 0.7, 0.05])
    value, g = vg(jnp.asarray(v0))
    fd = []
    for k in range(3):
        h = 1e-6 * v0[k]
        e = np.zeros(3)
        e[k] = h
        fd.append((float(vg(jnp.asarray(v0 + e))[0]) - float(vg(jnp.asarray(v0 - e))[0])) / (2 * h))
    atol = 1e3 * np.finfo(float).eps * max(abs(float(value)), 1.0) / 1e-8
    assert_close(g, np.array(fd), rtol=1e-6, atol=atol)


@pytest.mark.parametrize("name", ["viscous_aniso", "directional_smooth"])
def test_dynamics_grad_wrt_state_and_input(name):
    n = 4
    robot = make_robot(n, name)
    x, u = _cases(740, n, count=1)[0]
    check_grad_wrt_arrays(dyn_and_h, (robot, x, u), argnums=(1, 2))


@pytest.mark.parametrize("name", ["viscous_aniso", "coulomb_exact", "directional_smooth"])
def test_dynamics_float32(name):
    n = 5
    robot32 = make_robot_float32(n, name)
    robot64 = make_robot(n, name)
    x, u = _cases(750, n, count=1, min_link_speed=0.1)[0]
    x32, u32 = x.astype(np.float32), u.astype(np.float32)
    check_float32(
        lambda: dyn_and_h(robot32, x32, u32),
        # float64 evaluated at the float32-rounded inputs: only the arithmetic differs.
        lambda: dyn_and_h(robot64, x32.astype(np.float64), u32.astype(np.float64)),
        rtol=2e-4,
    )
