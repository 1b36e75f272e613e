"""Helpers shared by the jaxsnake tests: the robots and friction laws every physics test
runs over, in the implementation and in the independent reference (`reference.py`),
random states and torques, and comparisons (`assert_close`, jit/vmap/grad checks).

`conftest.py` switches float64 on before any test module imports JAX and puts this folder
on `sys.path`, so tests import these with `from helpers import ...`.
"""

from __future__ import annotations

import jax
import numpy as np
import reference as ref

# ----------------------------------------------------------------------------------------
# Robot and friction descriptions (shared by the implementation and the reference)
# ----------------------------------------------------------------------------------------

HALF_LENGTH = 0.25
MASS = 1.3
N_VALUES = (2, 3, 5, 10, 20)

# name -> (jaxsnake class name, reference kind, keyword arguments)
FRICTION_SPECS: dict[str, tuple[str, str, dict]] = {
    "viscous_aniso": ("ViscousFriction", "viscous", dict(ct=0.5, cn=3.0)),
    "viscous_iso": ("ViscousFriction", "viscous", dict(ct=1.7, cn=1.7)),
    "coulomb_exact": ("CoulombFriction", "coulomb", dict(mu_t=0.3, mu_n=0.7)),
    "coulomb_smooth": ("CoulombFriction", "coulomb", dict(mu_t=0.3, mu_n=0.7, smoothing=0.05)),
    "directional_exact": (
        "DirectionalCoulombFriction",
        "directional",
        dict(mu_forward=0.2, mu_backward=0.45, mu_normal=0.8, g=7.5),
    ),
    "directional_smooth": (
        "DirectionalCoulombFriction",
        "directional",
        dict(mu_forward=0.2, mu_backward=0.45, mu_normal=0.8, smoothing=0.05),
    ),
}
FRICTION_NAMES = tuple(FRICTION_SPECS)
SMOOTH_FRICTION_NAMES = ("viscous_aniso", "viscous_iso", "coulomb_smooth", "directional_smooth")

# Coefficients of each friction class that must be differentiable.
FRICTION_PARAMS = {
    "viscous": ("ct", "cn"),
    "coulomb": ("mu_t", "mu_n"),
    "directional": ("mu_forward", "mu_backward", "mu_normal"),
}


def friction_kind(name: str) -> str:
    return FRICTION_SPECS[name][1]


def friction_kwargs(name: str, **overrides) -> dict:
    _, _, kwargs = FRICTION_SPECS[name]
    return {**kwargs, **overrides}


def make_friction(name: str, **overrides):
    """The jaxsnake friction model `name`, optionally with some coefficients replaced."""
    import jaxsnake

    cls_name, _, _ = FRICTION_SPECS[name]
    return getattr(jaxsnake, cls_name)(**friction_kwargs(name, **overrides))


def make_ref_friction(name: str, **overrides) -> ref.RefFriction:
    _, kind, _ = FRICTION_SPECS[name]
    params = friction_kwargs(name, **overrides)
    params = {k: (None if v is None else float(v)) for k, v in params.items()}
    return ref.RefFriction(kind, params)


def make_robot(n, friction_name, half_length=HALF_LENGTH, mass=MASS, inertia=None, **fr_over):
    import jaxsnake

    return jaxsnake.SnakeRobot(
        n_links=n,
        half_length=half_length,
        mass=mass,
        friction=make_friction(friction_name, **fr_over),
        inertia=inertia,
    )


def make_ref_robot(n, friction_name, half_length=HALF_LENGTH, mass=MASS, inertia=None, **fr_over):
    return ref.RefRobot(
        n_links=n,
        half_length=float(half_length),
        mass=float(mass),
        friction=make_ref_friction(friction_name, **fr_over),
        inertia=None if inertia is None else float(inertia),
    )


def make_pair(n, friction_name, **kwargs):
    """(jaxsnake robot, reference robot) with identical parameters."""
    return make_robot(n, friction_name, **kwargs), make_ref_robot(n, friction_name, **kwargs)


# ----------------------------------------------------------------------------------------
# Random states
# ----------------------------------------------------------------------------------------


def random_state(rng, n, *, min_link_speed=0.02, angle_spread=3.0, l=HALF_LENGTH):
    """A random state x = [theta, p, theta_dot, p_dot] with O(1) velocities.

    Link angles are spread over several radians. Every link-frame velocity component is
    kept at least `min_link_speed` away from zero, so that exact (sign) Coulomb friction
    is evaluated away from its discontinuity.
    """
    probe = ref.RefRobot(n, l, 1.0, ref.RefFriction("viscous", dict(ct=1.0, cn=1.0)))
    for _ in range(10_000):
        theta = rng.uniform(-angle_spread, angle_spread, size=n)
        p = rng.normal(size=2)
        theta_dot = rng.normal(size=n)
        p_dot = rng.normal(size=2)
        x = np.concatenate([theta, p, theta_dot, p_dot])
        vt, vn = ref.link_frame_velocities(probe, x)
        if min(np.abs(vt).min(), np.abs(vn).min()) > min_link_speed:
            return x
    raise RuntimeError("could not draw a generic state")


def random_states(seed, n, count=5, **kwargs):
    rng = np.random.default_rng(seed)
    return [random_state(rng, n, **kwargs) for _ in range(count)]


def random_torque(rng, n, scale=0.5):
    return scale * rng.normal(size=n - 1)


# ----------------------------------------------------------------------------------------
# Comparison helpers
# ----------------------------------------------------------------------------------------


def _as_np(a):
    return np.asarray(a, dtype=np.float64)


def assert_close(actual, expected, rtol=1e-9, atol=1e-12, err_msg=""):
    """max|actual - expected| <= atol + rtol * max|expected| (norm-wise relative error).

    Norm-wise rather than element-wise so that entries that happen to be near zero do not
    demand absurd precision, while a sign error in any entry of O(scale) still fails.
    """
    a, e = _as_np(actual), _as_np(expected)
    assert a.shape == e.shape, f"shape {a.shape} != expected {e.shape}. {err_msg}"
    assert np.all(np.isfinite(a)), f"non-finite values in {a}. {err_msg}"
    scale = np.max(np.abs(e)) if e.size else 0.0
    err = np.max(np.abs(a - e)) if e.size else 0.0
    tol = atol + rtol * scale
    assert err <= tol, (
        f"max abs error {err:.3e} > tol {tol:.3e} (scale {scale:.3e}). {err_msg}\n"
        f"actual:   {np.array2string(a, precision=12)}\n"
        f"expected: {np.array2string(e, precision=12)}"
    )


def assert_tree_allclose(actual, expected, rtol=1e-9, atol=1e-12, err_msg=""):
    """Leaf-by-leaf `assert_close` over two pytrees with the same number of leaves.

    Tuples and lists are treated alike (the implementation returns tuples, the reference
    may return lists).
    """
    la = jax.tree_util.tree_leaves(actual)
    le = jax.tree_util.tree_leaves(expected)
    assert len(la) == len(le), f"{len(la)} leaves != expected {len(le)}. {err_msg}"
    for k, (a, e) in enumerate(zip(la, le, strict=True)):
        assert_close(a, e, rtol=rtol, atol=atol, err_msg=f"leaf {k}. {err_msg}")


# ----------------------------------------------------------------------------------------
# Transform checks
# ----------------------------------------------------------------------------------------


def check_jit_matches_eager(fn, *args, rtol=1e-12, atol=1e-13):
    eager = fn(*args)
    jitted = jax.jit(fn)(*args)
    assert_tree_allclose(jitted, eager, rtol=rtol, atol=atol, err_msg="jit != eager")
    return eager


def check_vmap_matches_loop(fn, fixed, batched, rtol=1e-12, atol=1e-13):
    """fn(*fixed, *batched_i) for a list of batched argument tuples, vmapped vs looped.

    Both sides are jitted (jit == eager is checked separately), to keep compile time low.
    """
    stacked = [np.stack([b[k] for b in batched]) for k in range(len(batched[0]))]
    in_axes = (None,) * len(fixed) + (0,) * len(stacked)
    vm = jax.jit(jax.vmap(fn, in_axes=in_axes))(*fixed, *stacked)
    single_fn = jax.jit(fn)
    for i, b in enumerate(batched):
        single = single_fn(*fixed, *b)
        sl = jax.tree_util.tree_map(lambda a, i=i: a[i], vm)
        assert_tree_allclose(sl, single, rtol=rtol, atol=atol, err_msg=f"vmap != loop at {i}")


def scalarise(out, seed=0):
    """A fixed random linear functional of every leaf of `out` (a scalar to differentiate)."""
    total = 0.0
    for k, leaf in enumerate(jax.tree_util.tree_leaves(out)):
        w = np.random.default_rng(seed + k).normal(size=np.shape(leaf))
        total = total + jax.numpy.sum(jax.numpy.asarray(w) * leaf)
    return total


def check_grad_wrt_arrays(fn, args, argnums, h=1e-6, rtol=1e-6, seed=0):
    """jax.grad of a random linear functional of fn wrt args[k], k in argnums, against
    central finite differences. One compile: value_and_grad serves both."""
    args = list(args)
    argnums = tuple(argnums)

    def scalar(*diff_args):
        a = list(args)
        for k, v in zip(argnums, diff_args, strict=True):
            a[k] = v
        return scalarise(fn(*a), seed=seed)

    vg = jax.jit(jax.value_and_grad(scalar, argnums=tuple(range(len(argnums)))))
    v0 = [jax.numpy.asarray(np.asarray(args[k], dtype=np.float64)) for k in argnums]
    value, grads = vg(*v0)
    f_scale = max(abs(float(value)), 1.0)
    for j, k in enumerate(argnums):

        def f_of(v, j=j):
            vs = list(v0)
            vs[j] = jax.numpy.asarray(v)
            return vg(*vs)[0]

        fd = central_difference_grad(f_of, np.asarray(v0[j]), h=h)
        # atol: the rounding error of the central difference, ~ eps |f| / h.
        assert_close(
            grads[j],
            fd,
            rtol=rtol,
            atol=1e3 * np.finfo(float).eps * f_scale / h,
            err_msg=f"grad wrt argument {k} vs finite differences",
        )


def gradient_and_central_differences(measure, point, step, *, mode="reverse"):
    """The gradient of the scalar `measure` at the vector `point`, by automatic
    differentiation (`mode` "reverse": `jax.value_and_grad`; "forward": `jax.jacfwd`) and
    by central differences of step `step`, from one compiled program: the differences take
    the value that the program computes beside the gradient, so that a rollout is compiled
    once, not once for its value and again for its derivative. Returns both as arrays."""
    if mode == "reverse":
        program = jax.jit(jax.value_and_grad(measure))
    elif mode == "forward":

        def value_and_jacobian(p):
            jacobian, value = jax.jacfwd(lambda q: 2 * (measure(q),), has_aux=True)(p)
            return value, jacobian

        program = jax.jit(value_and_jacobian)
    else:
        raise ValueError(f"mode must be 'reverse' or 'forward', got {mode!r}")
    point = np.asarray(point, dtype=np.float64)
    _, gradient = program(point)
    central = central_difference_grad(lambda p: program(p)[0], point, h=step)
    return np.asarray(gradient), central


def central_difference_grad(f, v, h=1e-6):
    """Central finite-difference gradient of scalar f at the vector v."""
    v = _as_np(v)
    g = np.zeros_like(v)
    for k in range(v.size):
        e = np.zeros_like(v)
        e[k] = h
        g[k] = (float(f(v + e)) - float(f(v - e))) / (2 * h)
    return g


def make_robot_float32(n, friction_name, inertia=None, **fr_over):
    """A robot whose every physical number is an explicit float32 scalar."""
    import jaxsnake

    f32 = np.float32
    kwargs = {
        k: (None if v is None else f32(v))
        for k, v in friction_kwargs(friction_name, **fr_over).items()
    }
    # g is given explicitly too, so that no float64 default sneaks in via a strong type.
    if friction_kind(friction_name) != "viscous":
        kwargs.setdefault("g", f32(ref.G_DEFAULT))
    friction = getattr(jaxsnake, FRICTION_SPECS[friction_name][0])(**kwargs)
    return jaxsnake.SnakeRobot(
        n_links=n,
        half_length=f32(HALF_LENGTH),
        mass=f32(MASS),
        friction=friction,
        inertia=None if inertia is None else f32(inertia),
    )


def check_float32(fn32, fn64, rtol=1e-4):
    """fn32() returns float32 leaves that agree with fn64() to a loose tolerance.

    fn64 should evaluate at the float32-rounded inputs, so that only the arithmetic differs.
    """
    out32 = fn32()
    out64 = fn64()
    for a in jax.tree_util.tree_leaves(out32):
        assert a.dtype == np.float32, f"float32 inputs gave {a.dtype} output"
    assert_tree_allclose(out32, out64, rtol=rtol, atol=1e-5, err_msg="float32 vs float64")


def short_rollout(n_links: int = 4, half_length: float = 0.07):
    """`(trajectory, gait)`: 2.5 s of lateral undulation (period 1 s) on viscous ground under
    `LinearisingPD`, saved every 0.1 s; the rollout the pictures and the metrics are shown on."""
    import jaxsnake

    robot = jaxsnake.SnakeRobot(n_links, half_length, 1.0, jaxsnake.ViscousFriction(1.0, 10.0))
    gait = jaxsnake.LateralUndulation(0.5, 2 * np.pi, 0.6)
    controller = jaxsnake.LinearisingPD(20.0, 5.0)
    trajectory = jaxsnake.simulate(robot, gait, controller, 2.5, ts=np.linspace(0.0, 2.5, 26))
    return trajectory, gait
