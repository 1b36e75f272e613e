"""The vectorisable sin/cos against NumPy, in value and derivative."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxsnake._trig import sincos


def test_sincos_matches_numpy_to_a_few_ulp():
    rng = np.random.default_rng(0)
    x = np.concatenate(
        [
            rng.uniform(-10, 10, 20000),
            rng.uniform(-1e5, 1e5, 20000),
            np.arange(-64, 65) * np.pi / 4,  # quadrant boundaries
            [0.0, -0.0, 1e-300, 1e-8],
        ]
    )
    sin, cos = sincos(jnp.asarray(x))
    assert np.max(np.abs(np.asarray(sin) - np.sin(x))) <= 4 * np.finfo(float).eps
    assert np.max(np.abs(np.asarray(cos) - np.cos(x))) <= 4 * np.finfo(float).eps


def test_sincos_derivatives():
    x = jnp.linspace(-7.0, 7.0, 101)
    d_sin = jax.vmap(jax.grad(lambda v: sincos(v)[0]))(x)
    d_cos = jax.vmap(jax.grad(lambda v: sincos(v)[1]))(x)
    np.testing.assert_allclose(d_sin, np.cos(x), atol=4e-16)
    np.testing.assert_allclose(d_cos, -np.sin(x), atol=4e-16)
    second = jax.vmap(jax.grad(jax.grad(lambda v: sincos(v)[0])))(x)
    np.testing.assert_allclose(second, -np.sin(x), atol=4e-16)


def test_sincos_float32():
    x = jnp.linspace(-20.0, 20.0, 1001, dtype=jnp.float32)
    sin, cos = sincos(x)
    assert sin.dtype == cos.dtype == jnp.float32
    np.testing.assert_allclose(sin, np.sin(np.asarray(x, np.float64)), atol=1e-6)
    np.testing.assert_allclose(cos, np.cos(np.asarray(x, np.float64)), atol=1e-6)
