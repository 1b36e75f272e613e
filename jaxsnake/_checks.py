"""Input validation that stays out of the way of `jit`, `vmap` and `grad`.

Values are checked only when they are concrete: a traced value (inside `jax.jit`,
`jax.vmap` or `jax.grad`) carries no number to check, and the same object was
already checked when it was built from concrete numbers.
"""

from __future__ import annotations

import math
import numbers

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
    except OverflowError:
        # Python integers beyond 64 bits (10**30): JAX has no integer type for them.
        array = _large_integers_as_float(name, value)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name} must be a number or an array of numbers, got {value!r}") from error
    if not (jnp.issubdtype(array.dtype, jnp.floating) or jnp.issubdtype(array.dtype, jnp.integer)):
        raise TypeError(f"{name} must be real-valued, got dtype {array.dtype}")
    if not jnp.issubdtype(array.dtype, jnp.floating):
        array = array.astype(jnp.result_type(float))
    return array


def _large_integers_as_float(name: str, value) -> jax.Array:
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):
        array = np.asarray(None)
    numeric = array.dtype.kind in "iuf" or (
        array.dtype == object
        and all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in array.flat)
    )
    if not numeric:
        raise TypeError(f"{name} must be a number or an array of numbers, got {value!r}")
    try:
        array = array.astype(np.float64)
    except OverflowError:
        raise ValueError(
            f"{name} must be finite, got an integer too large for a floating-point number"
        ) from None
    return jnp.asarray(array, dtype=jnp.result_type(float))


def _check(name: str, value, ok, requirement: str) -> None:
    if is_traced(value):
        return
    array = np.asarray(value)
    if array.size == 0:
        raise ValueError(f"{name} must be {requirement}, got an empty array")
    if not np.all(ok(array)):
        raise ValueError(f"{name} must be {requirement}, got {_show(array)}")


def check_positive(name: str, value) -> None:
    """Raise `ValueError` naming `name` unless every concrete entry is finite and > 0."""
    _check(name, value, lambda a: np.isfinite(a) & (a > 0), "positive and finite")


def check_nonnegative(name: str, value) -> None:
    """Raise `ValueError` naming `name` unless every concrete entry is finite and >= 0."""
    _check(name, value, lambda a: np.isfinite(a) & (a >= 0), "non-negative and finite")


def check_finite(name: str, value) -> None:
    """Raise `ValueError` naming `name` unless every concrete entry is finite (not NaN or ±inf)."""
    _check(name, value, np.isfinite, "finite")


def check_scalar(name: str, value) -> None:
    """Raise `ValueError` naming `name` unless `value` is a single number (shape `()`)."""
    if jnp.ndim(value) != 0:
        raise ValueError(f"{name} must be a single number, got shape {jnp.shape(value)}")


def largest_integer() -> int:
    """The largest value of JAX's default integer type (int32, or int64 with x64 enabled):
    the bound of a count that becomes an array size or a loop counter."""
    return int(np.iinfo(jnp.result_type(int)).max)


def as_count(name: str, value, minimum: int = 1, maximum: int | None = None) -> int:
    """`value` as a Python `int` in `[minimum, maximum]` (`maximum` defaults to
    `largest_integer()`), or `TypeError`/`ValueError` naming `name`.

    Integers and whole floating-point numbers are accepted; booleans, strings and other
    objects are not.
    """
    maximum = largest_integer() if maximum is None else maximum
    if isinstance(value, (bool, np.bool_, str, bytes)) or value is None:
        raise TypeError(f"{name} must be an integer, got {value!r}")
    try:
        number = float(value)
    except OverflowError:  # a Python integer beyond any float
        number = math.inf
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be an integer, got {value!r}") from None
    if isinstance(value, numbers.Integral):
        count = int(value)
    elif math.isfinite(number) and number.is_integer():
        count = int(number)
    else:
        raise ValueError(f"{name} must be a whole number, got {value!r}")
    if count < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {count}")
    if count > maximum:
        raise ValueError(f"{name} must be at most {maximum}, got {value!r}")
    return count


def as_positive_float(name: str, value) -> float:
    """`value` as a positive, finite Python `float`, or `TypeError`/`ValueError` naming `name`.

    A real number or a 0-d real array is accepted; booleans, strings and other objects are not.
    """
    is_number = isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
    is_scalar_array = (
        isinstance(value, (np.ndarray, jax.Array))
        and value.ndim == 0
        and (jnp.issubdtype(value.dtype, jnp.floating) or jnp.issubdtype(value.dtype, jnp.integer))
    )
    if not (is_number or is_scalar_array):
        raise TypeError(f"{name} must be a number, got {value!r}")
    try:
        number = float(value)
    except OverflowError:  # a Python integer beyond any float
        number = math.inf
    if not (math.isfinite(number) and number > 0):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return number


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
    return f"an array of shape {array.shape} with min {array.min().item()!r} and max {array.max().item()!r}"
