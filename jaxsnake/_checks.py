"""Input validation that stays out of the way of `jit`, `vmap` and `grad`.

Values are checked only when they are concrete: a traced value (inside `jax.jit`,
`jax.vmap` or `jax.grad`) carries no number to check, and the same object was
already checked when it was built from concrete numbers.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def is_traced(value) -> bool:
    return isinstance(value, jax.core.Tracer)


def as_float_array(name: str, value) -> jax.Array:
    """Convert `value` to a floating JAX array, naming `name` if that is impossible."""
    if is_traced(value):
        return value if jnp.issubdtype(value.dtype, jnp.floating) else value.astype(float)
    if isinstance(value, (str, bytes)) or value is None:
        raise TypeError(f"{name} must be a number or an array of numbers, got {value!r}")
    try:
        array = jnp.asarray(value)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name} must be a number or an array of numbers, got {value!r}") from error
    if not (jnp.issubdtype(array.dtype, jnp.floating) or jnp.issubdtype(array.dtype, jnp.integer)):
        raise TypeError(f"{name} must be real-valued, got dtype {array.dtype}")
    if not jnp.issubdtype(array.dtype, jnp.floating):
        array = array.astype(jnp.result_type(float))
    return array


def check_positive(name: str, value) -> None:
    """Raise `ValueError` naming `name` unless every concrete entry is finite and > 0."""
    if is_traced(value):
        return
    array = np.asarray(value)
    if not np.all(np.isfinite(array)) or not np.all(array > 0):
        raise ValueError(f"{name} must be positive and finite, got {_show(array)}")


def check_nonnegative(name: str, value) -> None:
    """Raise `ValueError` naming `name` unless every concrete entry is finite and >= 0."""
    if is_traced(value):
        return
    array = np.asarray(value)
    if not np.all(np.isfinite(array)) or not np.all(array >= 0):
        raise ValueError(f"{name} must be non-negative and finite, got {_show(array)}")


def check_shape(name: str, value, shape: tuple[int, ...], meaning: str) -> jax.Array:
    """Raise `ValueError` naming `name` unless `value` has exactly `shape`."""
    array = value if is_traced(value) else jnp.asarray(value)
    if tuple(array.shape) != tuple(shape):
        raise ValueError(
            f"{name} must have shape {tuple(shape)} ({meaning}), got shape {tuple(array.shape)}"
        )
    if not jnp.issubdtype(array.dtype, jnp.floating):
        array = array.astype(jnp.result_type(float))
    return array


def _show(array: np.ndarray) -> str:
    if array.size == 1:
        return repr(array.reshape(()).item())
    return f"an array of shape {array.shape} with min {array.min()!r} and max {array.max()!r}"
