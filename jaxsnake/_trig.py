"""sin and cos together, from multiplies and adds only.

XLA's CPU backend evaluates float64 `sin` and `cos` element by element without
vectorising them, at 10-15 ns an element, and copies them into every fusion that uses
them; in the batched vector field they cost more than all the matrix products together.
`sincos` uses the fdlibm kernels instead: Cody-Waite reduction by pi/2 and the minimax
polynomials of fdlibm's `__kernel_sin`/`__kernel_cos` on [-pi/4, pi/4], which vectorise
like any arithmetic. It agrees with `jnp.sin`/`jnp.cos` to within 2 ulp for |x| < 1e5 (a
link angle of 16,000 turns); its derivative is defined exactly by `jax.custom_jvp`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["sincos"]

_PIO2_HIGH = 1.57079632673412561417e00  # the first 33 bits of pi/2: k * this is exact
_PIO2_LOW = 6.07710050650619224932e-11  # pi/2 - _PIO2_HIGH
_SIN = (
    -1.66666666666666324348e-01,
    8.33333333332248946124e-03,
    -1.98412698298579493134e-04,
    2.75573137070700676789e-06,
    -2.50507602534068634195e-08,
    1.58969099521155010221e-10,
)
_COS = (
    4.16666666666666019037e-02,
    -1.38888888888741095749e-03,
    2.48015872894767294178e-05,
    -2.75573143513906633035e-07,
    2.08757232129817482790e-09,
    -1.13596475577881948265e-11,
)


def _horner(coefficients, z):
    result = coefficients[-1]
    for coefficient in coefficients[-2::-1]:
        result = result * z + coefficient
    return result


def sincos(x):
    """`(sin(x), cos(x))` for a floating array `x`: the fdlibm polynomials in float64,
    `jnp.sin`/`jnp.cos` in other precisions (whose reduction constants would not be exact)."""
    x = jnp.asarray(x)
    if x.dtype != jnp.float64:
        return jnp.sin(x), jnp.cos(x)
    return _sincos64(x)


@jax.custom_jvp
def _sincos64(x):
    return _sincos64_values(x)


# Compiled as a function of its own: a rollout evaluates sin and cos at many places, and JAX
# then traces the polynomials once per shape.
@jax.jit
def _sincos64_values(x):
    quadrant = jnp.round(x * (2 / np.pi))
    r = (x - quadrant * _PIO2_HIGH) - quadrant * _PIO2_LOW
    z = r * r
    s = r + r * z * _horner(_SIN, z)
    c = 1 - 0.5 * z + z * z * _horner(_COS, z)
    q = jnp.mod(quadrant, 4)
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos


@_sincos64.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    sin, cos = _sincos64(x)
    return (sin, cos), (cos * dx, -sin * dx)
