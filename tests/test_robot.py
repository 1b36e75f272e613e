"""SnakeRobot and friction-model construction: attributes, defaults, validation, tracing."""

from __future__ import annotations

import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    FRICTION_NAMES,
    FRICTION_PARAMS,
    FRICTION_SPECS,
    MASS,
    assert_close,
    friction_kind,
    friction_kwargs,
    make_friction,
    make_robot,
    random_state,
    random_torque,
)

import jaxsnake


def _names_parameter(message: str, name: str) -> bool:
    """`name` appears in the message as a whole identifier (so 'x' is not found in 'expected')."""
    return re.search(rf"(?<![A-Za-z0-9_]){re.escape(name)}(?![A-Za-z0-9_])", message) is not None


def assert_raises_naming(name, fn, exc=(ValueError, TypeError)):
    with pytest.raises(exc) as info:
        fn()
    assert _names_parameter(str(info.value), name), (
        f"error message does not name {name!r}: {info.value!r}"
    )


@pytest.fixture(scope="module")
def viscous():
    return jaxsnake.ViscousFriction(ct=0.5, cn=3.0)


# ----------------------------------------------------------------------------------------
# Attributes and defaults
# ----------------------------------------------------------------------------------------


def test_attributes(viscous):
    robot = jaxsnake.SnakeRobot(5, 0.25, 1.3, viscous, inertia=0.04)
    assert robot.n_links == 5
    assert isinstance(robot.n_links, int)
    assert_close(robot.half_length, 0.25, rtol=0, atol=1e-15)
    assert_close(robot.mass, 1.3, rtol=0, atol=1e-15)
    assert_close(robot.inertia, 0.04, rtol=0, atol=1e-15)
    assert robot.friction is viscous or eqx.tree_equal(robot.friction, viscous)


def test_keyword_construction(viscous):
    a = jaxsnake.SnakeRobot(n_links=4, half_length=0.2, mass=0.9, friction=viscous, inertia=0.01)
    b = jaxsnake.SnakeRobot(4, 0.2, 0.9, viscous, 0.01)
    assert a.n_links == b.n_links == 4
    assert_close(a.inertia, b.inertia, rtol=0, atol=0)


@pytest.mark.parametrize("l, m", [(0.25, 1.3), (0.07, 0.5), (1.0, 2.0)])
def test_default_inertia_is_ml2_over_3(viscous, l, m):
    robot = jaxsnake.SnakeRobot(5, l, m, viscous)
    assert_close(robot.inertia, m * l**2 / 3.0, rtol=1e-14, atol=0)


def test_default_inertia_follows_traced_parameters(viscous):
    l, m = 0.3, 1.7
    dJ_dm = jax.grad(lambda m_: jaxsnake.SnakeRobot(5, l, m_, viscous).inertia)(m)
    dJ_dl = jax.grad(lambda l_: jaxsnake.SnakeRobot(5, l_, m, viscous).inertia)(l)
    assert_close(dJ_dm, l**2 / 3.0, rtol=1e-12)
    assert_close(dJ_dl, 2.0 * m * l / 3.0, rtol=1e-12)


@pytest.mark.parametrize("name", FRICTION_NAMES)
def test_friction_attributes(name):
    fr = make_friction(name)
    for key, value in friction_kwargs(name).items():
        if value is None:
            continue
        assert_close(getattr(fr, key), value, rtol=0, atol=1e-15, err_msg=key)
    if friction_kind(name) != "viscous" and "g" not in FRICTION_SPECS[name][2]:
        assert_close(fr.g, 9.81, rtol=0, atol=1e-15, err_msg="default g")


def test_zero_friction_is_allowed():
    jaxsnake.ViscousFriction(0.0, 0.0)
    jaxsnake.CoulombFriction(0.0, 0.0)
    jaxsnake.DirectionalCoulombFriction(0.0, 0.0, 0.0)


def test_n_links_is_static(viscous):
    robot = jaxsnake.SnakeRobot(5, 0.25, 1.3, viscous)

    def f(r):
        assert isinstance(r.n_links, int), "n_links must be a static field, not a traced leaf"
        return r.mass * r.n_links

    assert_close(jax.jit(f)(robot), 5 * 1.3, rtol=1e-14)


def test_no_retrace_when_physical_numbers_change():
    """Physical numbers are array leaves: a new mass, length or friction must not retrace."""
    x = random_state(np.random.default_rng(1), 4)
    u = np.zeros(3)
    f = jax.jit(eqx.debug.assert_max_traces(jaxsnake.dynamics, max_traces=1))
    for k in range(3):
        robot = jaxsnake.SnakeRobot(
            4,
            jnp.asarray(0.2 + 0.01 * k),
            jnp.asarray(1.0 + k),
            jaxsnake.ViscousFriction(jnp.asarray(0.5 + k), jnp.asarray(3.0)),
            inertia=jnp.asarray(0.01 * (k + 1)),
        )
        f(robot, jnp.asarray(x + k), jnp.asarray(u + k))


# ----------------------------------------------------------------------------------------
# Validation at construction
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 0, -3])
def test_bad_n_links(viscous, n):
    assert_raises_naming("n_links", lambda: jaxsnake.SnakeRobot(n, 0.25, 1.3, viscous))


@pytest.mark.parametrize("value", [0.0, -0.1])
def test_bad_half_length(viscous, value):
    assert_raises_naming("half_length", lambda: jaxsnake.SnakeRobot(5, value, 1.3, viscous))


@pytest.mark.parametrize("value", [0.0, -1.0])
def test_bad_mass(viscous, value):
    assert_raises_naming("mass", lambda: jaxsnake.SnakeRobot(5, 0.25, value, viscous))


@pytest.mark.parametrize("value", [0.0, -0.01])
def test_bad_inertia(viscous, value):
    assert_raises_naming(
        "inertia", lambda: jaxsnake.SnakeRobot(5, 0.25, 1.3, viscous, inertia=value)
    )


def test_bad_value_given_as_concrete_array(viscous):
    assert_raises_naming("mass", lambda: jaxsnake.SnakeRobot(5, 0.25, jnp.asarray(-1.0), viscous))
    assert_raises_naming("ct", lambda: jaxsnake.ViscousFriction(np.float64(-1.0), 1.0))


BAD_FRICTION = [
    ("ct", lambda: jaxsnake.ViscousFriction(ct=-0.1, cn=1.0)),
    ("cn", lambda: jaxsnake.ViscousFriction(ct=0.1, cn=-1.0)),
    ("mu_t", lambda: jaxsnake.CoulombFriction(mu_t=-0.1, mu_n=0.5)),
    ("mu_n", lambda: jaxsnake.CoulombFriction(mu_t=0.1, mu_n=-0.5)),
    ("smoothing", lambda: jaxsnake.CoulombFriction(mu_t=0.1, mu_n=0.5, smoothing=0.0)),
    ("smoothing", lambda: jaxsnake.CoulombFriction(mu_t=0.1, mu_n=0.5, smoothing=-1e-3)),
    ("mu_forward", lambda: jaxsnake.DirectionalCoulombFriction(-0.1, 0.2, 0.5)),
    ("mu_backward", lambda: jaxsnake.DirectionalCoulombFriction(0.1, -0.2, 0.5)),
    ("mu_normal", lambda: jaxsnake.DirectionalCoulombFriction(0.1, 0.2, -0.5)),
    ("smoothing", lambda: jaxsnake.DirectionalCoulombFriction(0.1, 0.2, 0.5, smoothing=0.0)),
    ("smoothing", lambda: jaxsnake.DirectionalCoulombFriction(0.1, 0.2, 0.5, smoothing=-0.1)),
]


@pytest.mark.parametrize(
    "name, build", BAD_FRICTION, ids=[f"{n}-{i}" for i, (n, _) in enumerate(BAD_FRICTION)]
)
def test_bad_friction_coefficients(name, build):
    assert_raises_naming(name, build)


# ----------------------------------------------------------------------------------------
# Validation of state and input shapes at the call
# ----------------------------------------------------------------------------------------

N_SHAPE = 4


@pytest.fixture(scope="module")
def shape_case():
    robot = make_robot(N_SHAPE, "viscous_aniso")
    rng = np.random.default_rng(3)
    return robot, random_state(rng, N_SHAPE), random_torque(rng, N_SHAPE)


X_FUNCTIONS = {
    "dynamics": lambda r, x, u: jaxsnake.dynamics(r, x, u),
    "constraint_forces": lambda r, x, u: jaxsnake.constraint_forces(r, x, u),
    "link_positions": lambda r, x, u: jaxsnake.link_positions(r, x),
    "link_velocities": lambda r, x, u: jaxsnake.link_velocities(r, x),
    "friction_forces": lambda r, x, u: jaxsnake.friction_forces(r, x),
    "heading": lambda r, x, u: jaxsnake.heading(r, x),
    "forward_velocity": lambda r, x, u: jaxsnake.forward_velocity(r, x),
    "to_joint_coordinates": lambda r, x, u: jaxsnake.to_joint_coordinates(r, x),
    "link_velocities_sigma": lambda r, x, u: jaxsnake.kinematics.link_velocities_sigma(r, x),
}
U_FUNCTIONS = {k: X_FUNCTIONS[k] for k in ("dynamics", "constraint_forces")}

BAD_X_SHAPES = [(2 * N_SHAPE + 3,), (2 * N_SHAPE + 5,), (N_SHAPE + 2,), (2, 2 * N_SHAPE + 4)]
BAD_U_SHAPES = [(N_SHAPE,), (N_SHAPE - 2,), (2, N_SHAPE - 1)]


@pytest.mark.parametrize("shape", BAD_X_SHAPES, ids=str)
@pytest.mark.parametrize("fname", list(X_FUNCTIONS))
def test_bad_state_shape(shape_case, fname, shape):
    robot, _, u = shape_case
    bad = np.zeros(shape)
    assert_raises_naming("x", lambda: X_FUNCTIONS[fname](robot, bad, u), exc=ValueError)


@pytest.mark.parametrize("fname", list(U_FUNCTIONS))
def test_bad_state_shape_under_jit(shape_case, fname):
    robot, _, u = shape_case
    bad = np.zeros(2 * N_SHAPE + 3)
    fn = jax.jit(U_FUNCTIONS[fname])
    assert_raises_naming("x", lambda: fn(robot, bad, u), exc=ValueError)


@pytest.mark.parametrize("shape", BAD_U_SHAPES, ids=str)
@pytest.mark.parametrize("fname", list(U_FUNCTIONS))
def test_bad_torque_shape(shape_case, fname, shape):
    robot, x, _ = shape_case
    bad = np.zeros(shape)
    assert_raises_naming("u", lambda: U_FUNCTIONS[fname](robot, x, bad), exc=ValueError)
    fn = jax.jit(U_FUNCTIONS[fname])
    assert_raises_naming("u", lambda: fn(robot, x, bad), exc=ValueError)


# ----------------------------------------------------------------------------------------
# Construction with traced values (checks must not need concrete values)
# ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def traced_case():
    n = 3
    rng = np.random.default_rng(4)
    return n, random_state(rng, n), random_torque(rng, n)


def test_construct_under_jit(traced_case, viscous):
    n, x, u = traced_case

    def f(l, m, J, ct, cn):
        robot = jaxsnake.SnakeRobot(n, l, m, jaxsnake.ViscousFriction(ct, cn), inertia=J)
        return jaxsnake.dynamics(robot, x, u)

    args = (0.25, 1.3, 0.04, 0.5, 3.0)
    concrete = jaxsnake.SnakeRobot(n, 0.25, 1.3, jaxsnake.ViscousFriction(0.5, 3.0), inertia=0.04)
    assert_close(jax.jit(f)(*args), jax.jit(jaxsnake.dynamics)(concrete, x, u), rtol=1e-12)


def test_construct_under_vmap_over_mass(traced_case, viscous):
    n, x, u = traced_case
    masses = np.array([0.5, 1.0, 2.0, 3.5])
    out = jax.vmap(lambda m: jaxsnake.dynamics(jaxsnake.SnakeRobot(n, 0.25, m, viscous), x, u))(
        masses
    )
    for k, m in enumerate(masses):
        single = jaxsnake.dynamics(jaxsnake.SnakeRobot(n, 0.25, float(m), viscous), x, u)
        assert_close(out[k], single, rtol=1e-12)


def test_construct_under_grad_wrt_mass(traced_case, viscous):
    n, x, u = traced_case
    g = jax.grad(
        lambda m: jnp.sum(jaxsnake.dynamics(jaxsnake.SnakeRobot(n, 0.25, m, viscous), x, u) ** 2)
    )(1.3)
    assert np.isfinite(float(g)) and float(g) != 0.0


@pytest.mark.parametrize("name", [n for n in FRICTION_NAMES if n != "viscous_iso"])
def test_construct_friction_under_vmap_and_grad(traced_case, name):
    """Every coefficient (and the smoothing) of every friction law can be traced."""
    n, x, u = traced_case
    keys = list(FRICTION_PARAMS[friction_kind(name)])
    if friction_kwargs(name).get("smoothing") is not None:
        keys.append("smoothing")
    base = friction_kwargs(name)

    def f(params):
        return jaxsnake.dynamics(make_robot(n, name, **params), x, u)

    scales = np.array([0.5, 1.0, 2.0])
    batch = {k: base[k] * scales for k in keys}
    out = jax.jit(jax.vmap(f))(batch)
    f_jit = jax.jit(f)
    for j in range(len(scales)):
        single = {k: float(batch[k][j]) for k in keys}
        assert_close(out[j], f_jit(single), rtol=1e-12)
        assert_close(out[j], f(single), rtol=1e-12)  # eager, concrete values
    grads = jax.jit(jax.grad(lambda p: jnp.sum(f(p)[n + 2 :] ** 2)))({k: base[k] for k in keys})
    for k in keys:
        assert np.isfinite(float(grads[k])), k


def test_construct_robot_under_vmap_over_geometry(traced_case, viscous):
    n, x, u = traced_case
    ls = np.array([0.1, 0.25, 0.4])
    Js = np.array([0.01, 0.02, 0.05])
    out = jax.jit(
        jax.vmap(
            lambda l, J: jaxsnake.dynamics(
                jaxsnake.SnakeRobot(n, l, MASS, viscous, inertia=J), x, u
            )
        )
    )(ls, Js)
    dyn = jax.jit(jaxsnake.dynamics)
    for k in range(3):
        single = dyn(
            jaxsnake.SnakeRobot(n, float(ls[k]), MASS, viscous, inertia=float(Js[k])), x, u
        )
        assert_close(out[k], single, rtol=1e-12)
