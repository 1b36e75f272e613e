"""Ground friction models, eqs. (2.15)-(2.25), and the directional Coulomb extension."""

from __future__ import annotations

import jax
import numpy as np
import pytest
import reference as ref
from helpers import (
    FRICTION_NAMES,
    FRICTION_SPECS,
    MASS,
    SMOOTH_FRICTION_NAMES,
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

friction_forces = jax.jit(jaxsnake.friction_forces)


def _link_frame(theta, fx, fy):
    c, s = np.cos(theta), np.sin(theta)
    return c * fx + s * fy, -s * fx + c * fy


# ----------------------------------------------------------------------------------------
# Against the reference
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 5, 10])
@pytest.mark.parametrize("name", FRICTION_NAMES)
def test_friction_matches_reference(name, n):
    robot, rrobot = make_pair(n, name)
    for k, x in enumerate(random_states(100 + n, n)):
        got = friction_forces(robot, x)
        assert len(got) == 2 and got[0].shape == (n,) and got[1].shape == (n,)
        assert_tree_allclose(got, ref.friction_forces(rrobot, x), rtol=1e-12, err_msg=f"state {k}")


@pytest.mark.parametrize("name", FRICTION_NAMES)
def test_friction_depends_on_mass_as_reference(name):
    """Coulomb-type forces scale with m g, viscous ones do not; both as in the reference."""
    n = 4
    robot, rrobot = make_pair(n, name, mass=3.1)
    for x in random_states(7, n, count=2):
        assert_tree_allclose(friction_forces(robot, x), ref.friction_forces(rrobot, x), rtol=1e-12)


def test_isotropic_viscous_is_minus_c_v():
    """(2.20)-(2.21): with ct == cn == c the force is -c times the global link velocity."""
    n = 5
    robot, rrobot = make_pair(n, "viscous_iso")
    c = FRICTION_SPECS["viscous_iso"][2]["ct"]
    for x in random_states(11, n):
        Xd, Yd = ref.link_velocities(rrobot, x)
        assert_tree_allclose(friction_forces(robot, x), (-c * Xd, -c * Yd), rtol=1e-12)


def test_anisotropic_viscous_matches_2_24():
    """(2.24), the global-frame matrix form written out element by element."""
    n = 5
    robot, rrobot = make_pair(n, "viscous_aniso")
    ct, cn = (FRICTION_SPECS["viscous_aniso"][2][k] for k in ("ct", "cn"))
    for x in random_states(12, n):
        th = x[:n]
        Xd, Yd = ref.link_velocities(rrobot, x)
        c, s = np.cos(th), np.sin(th)
        fx = -((ct * c**2 + cn * s**2) * Xd + (ct - cn) * s * c * Yd)
        fy = -((ct - cn) * s * c * Xd + (ct * s**2 + cn * c**2) * Yd)
        assert_tree_allclose(friction_forces(robot, x), (fx, fy), rtol=1e-12)


def test_exact_coulomb_link_frame_components():
    """(2.17): in the link frame each component is exactly -m g mu sgn(v)."""
    n = 6
    robot, rrobot = make_pair(n, "coulomb_exact")
    mu_t, mu_n = (FRICTION_SPECS["coulomb_exact"][2][k] for k in ("mu_t", "mu_n"))
    for x in random_states(13, n):
        fx, fy = (np.asarray(a) for a in friction_forces(robot, x))
        ft, fn = _link_frame(x[:n], fx, fy)
        vt, vn = ref.link_frame_velocities(rrobot, x)
        assert_close(ft, -MASS * 9.81 * mu_t * np.sign(vt), rtol=1e-12)
        assert_close(fn, -MASS * 9.81 * mu_n * np.sign(vn), rtol=1e-12)


@pytest.mark.parametrize("name", FRICTION_NAMES)
def test_friction_is_dissipative_link_by_link(name):
    n = 5
    robot, rrobot = make_pair(n, name)
    for x in random_states(14, n):
        fx, fy = (np.asarray(a) for a in friction_forces(robot, x))
        Xd, Yd = ref.link_velocities(rrobot, x)
        power = fx * Xd + fy * Yd
        assert np.all(power < 0), f"friction does positive work on some link: {power}"


@pytest.mark.parametrize("name", FRICTION_NAMES)
def test_zero_velocity_gives_zero_force(name):
    n = 4
    robot = make_robot(n, name)
    rng = np.random.default_rng(15)
    x = np.concatenate([rng.uniform(-3, 3, n), rng.normal(size=2), np.zeros(n + 2)])
    fx, fy = friction_forces(robot, x)
    assert_close(fx, np.zeros(n), rtol=0, atol=1e-15)
    assert_close(fy, np.zeros(n), rtol=0, atol=1e-15)


# ----------------------------------------------------------------------------------------
# Smoothing and the directional law
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["coulomb", "directional"])
def test_smoothed_coulomb_converges_to_exact(name):
    """tanh(v/eps) -> sgn(v): error non-increasing as eps -> 0, below 1e-6 at eps = 1e-6."""
    n = 5
    exact = make_robot(n, f"{name}_exact", smoothing=None)
    states = random_states(16, n, min_link_speed=0.05)
    f_exact = [np.concatenate([np.asarray(a) for a in friction_forces(exact, x)]) for x in states]
    errors = []
    for eps in [1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6]:
        smooth = make_robot(n, f"{name}_exact", smoothing=eps)
        err = 0.0
        for x, fe in zip(states, f_exact, strict=True):
            fs = np.concatenate([np.asarray(a) for a in friction_forces(smooth, x)])
            err = max(err, np.max(np.abs(fs - fe)) / np.max(np.abs(fe)))
        errors.append(err)
    assert errors[0] > 1e-3, f"smoothing 0.1 should visibly differ from sgn: {errors}"
    assert all(b <= a for a, b in zip(errors[:-1], errors[1:], strict=True)), (
        f"not monotone: {errors}"
    )
    assert errors[-1] < 1e-6, errors


@pytest.mark.parametrize("smoothing", [None, 0.05, 0.3])
def test_directional_symmetric_equals_coulomb(smoothing):
    n = 5
    mu, mu_n = 0.35, 0.9
    coul = jaxsnake.SnakeRobot(
        n, 0.25, MASS, jaxsnake.CoulombFriction(mu, mu_n, smoothing=smoothing)
    )
    dire = jaxsnake.SnakeRobot(
        n, 0.25, MASS, jaxsnake.DirectionalCoulombFriction(mu, mu, mu_n, smoothing=smoothing)
    )
    for x in random_states(17, n):
        assert_tree_allclose(friction_forces(dire, x), friction_forces(coul, x), rtol=1e-13)


# With the exact sign, a rounding-level normal velocity would switch the normal force, so
# the exact law is checked along the x axis only, where the normal velocity is exactly 0.
@pytest.mark.parametrize("smoothing, alpha", [(None, 0.0), (1e-3, 0.0), (1e-3, 0.7), (1e-3, -2.4)])
def test_directional_forward_backward(smoothing, alpha):
    """A straight snake sliding along its axis: forward (towards the head, the links' +x
    axis) is resisted by mu_forward, backward by mu_backward; the normal law is Coulomb."""
    n = 4
    mu_f, mu_b, mu_n, g = 0.2, 0.45, 0.8, 7.5
    robot = jaxsnake.SnakeRobot(
        n,
        0.25,
        MASS,
        jaxsnake.DirectionalCoulombFriction(mu_f, mu_b, mu_n, g=g, smoothing=smoothing),
    )
    t_hat = np.array([np.cos(alpha), np.sin(alpha)])
    n_hat = np.array([-np.sin(alpha), np.cos(alpha)])
    for v, mu_expected in [(1.5, mu_f), (-1.5, mu_b)]:
        x = np.concatenate([np.full(n, alpha), [0.3, -0.2], np.zeros(n), v * t_hat])
        fx, fy = (np.asarray(a) for a in friction_forces(robot, x))
        f = np.stack([fx, fy], axis=1)
        expected = -np.sign(v) * MASS * g * mu_expected * t_hat
        for i in range(n):
            assert_close(f[i], expected, rtol=1e-9, atol=1e-12, err_msg=f"v={v}, link {i}")
    fwd = np.asarray(
        friction_forces(robot, np.concatenate([np.full(n, alpha), [0, 0], np.zeros(n), t_hat]))[0]
    )
    bwd = np.asarray(
        friction_forces(robot, np.concatenate([np.full(n, alpha), [0, 0], np.zeros(n), -t_hat]))[0]
    )
    assert np.all(np.abs(fwd) <= np.abs(bwd))
    # Add a sideways velocity: the normal force is -m g mu_n sgn(v_n) on top.
    x = np.concatenate([np.full(n, alpha), [0, 0], np.zeros(n), 1.5 * t_hat + 0.8 * n_hat])
    fx, fy = (np.asarray(a) for a in friction_forces(robot, x))
    expected = -MASS * g * (mu_f * t_hat + mu_n * n_hat)
    for i in range(n):
        assert_close(np.array([fx[i], fy[i]]), expected, rtol=1e-9, atol=1e-12)


def test_directional_forward_smaller_at_random_states():
    """Per link, |f_t| = m g mu_forward where v_t > 0 and m g mu_backward where v_t < 0."""
    n = 8
    robot, rrobot = make_pair(n, "directional_exact")
    spec = FRICTION_SPECS["directional_exact"][2]
    for x in random_states(18, n):
        fx, fy = (np.asarray(a) for a in friction_forces(robot, x))
        ft, _ = _link_frame(x[:n], fx, fy)
        vt, _ = ref.link_frame_velocities(rrobot, x)
        mg = MASS * spec["g"]
        expected = np.where(vt > 0, -mg * spec["mu_forward"], mg * spec["mu_backward"])
        assert_close(ft, expected, rtol=1e-12)


# ----------------------------------------------------------------------------------------
# Transformations
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", FRICTION_NAMES)
def test_friction_jit_vmap(name):
    n = 4
    robot = make_robot(n, name)
    states = random_states(19, n, count=3)
    check_jit_matches_eager(jaxsnake.friction_forces, robot, states[0])
    check_vmap_matches_loop(jaxsnake.friction_forces, (robot,), [(x,) for x in states])


@pytest.mark.parametrize("name", SMOOTH_FRICTION_NAMES)
def test_friction_grad_wrt_state(name):
    n = 4
    robot = make_robot(n, name)
    x = random_states(20, n, count=1)[0]
    check_grad_wrt_arrays(jaxsnake.friction_forces, (robot, x), argnums=(1,))


@pytest.mark.parametrize("name", FRICTION_NAMES)
def test_friction_float32(name):
    n = 4
    robot32 = make_robot_float32(n, name)
    robot64 = make_robot(n, name)
    x = random_states(21, n, count=1, min_link_speed=0.1)[0]
    check_float32(
        lambda: jaxsnake.friction_forces(robot32, x.astype(np.float32)),
        lambda: jaxsnake.friction_forces(robot64, x.astype(np.float32).astype(np.float64)),
    )
