"""Input validation that stays out of the way of `jit`, `vmap` and `grad`.

Values are checked only when they are concrete: a traced value (inside `jax.jit`,
`jax.vmap` or `jax.grad`) carries no number to check, and the same object was
already checked when it was built from concrete numbers.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np


def is_traced(value) -> bool:
    return isinstance(value, jax.core.Tracer)


# How deeply nested lists of numbers may be: deeper than any array this package takes.
_MAX_NESTING = 32


def _holds_only_numbers(value, depth: int = 0) -> bool:
    """Whether `value` is a number, an array of numbers, or (nested) lists or tuples of them.

    Booleans and complex numbers count as numbers here: the dtype check after conversion
    refuses them with its own message. Strings, bytes, None, dicts, sets and other objects
    do not, so they never reach NumPy's parser (which reads a string such as `','` as a
    dtype and raises a `SyntaxError`).
    """
    if isinstance(value, (str, bytes, np.str_, np.bytes_)) or value is None:
        return False
    if isinstance(value, (numbers.Number, np.bool_)):
        return True
    if isinstance(value, (np.ndarray, jax.Array)):
        if value.dtype == object:
            return depth < _MAX_NESTING and all(
                _holds_only_numbers(v, depth + 1) for v in np.asarray(value).flat
            )
        return value.dtype.kind in "biufc"
    if isinstance(value, Sequence):  # lists, tuples, ranges (strings were refused above)
        return depth < _MAX_NESTING and all(_holds_only_numbers(v, depth + 1) for v in value)
    if hasattr(value, "__array__") and not isinstance(value, type):
        # Another library's array (a pandas Series, an xarray DataArray): read its dtype.
        try:
            array = np.asarray(value)
        except Exception:  # its own conversion failed: whatever it raised, it is not numbers
            return False
        return _holds_only_numbers(array, depth + 1)
    return False


def refuse_non_numeric(name: str, value) -> None:
    """Raise `TypeError` naming `name` unless `value` holds only numbers (see
    `_holds_only_numbers`); traced values always pass."""
    if not is_traced(value) and not _holds_only_numbers(value):
        raise TypeError(f"{name} must be a number or an array of numbers, got {_describe(value)}")


def _describe(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else f"{text[:77]}..."


def as_float_array(name: str, value) -> jax.Array:
    """Convert `value` to a floating JAX array, naming `name` if that is impossible.

    Anything but numbers (strings, bytes, None, dicts, sets, objects, or lists holding
    them) is refused with a `TypeError` before any conversion is attempted.
    """
    if is_traced(value):
        return value if jnp.issubdtype(value.dtype, jnp.floating) else value.astype(float)
    refuse_non_numeric(name, value)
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


def as_flag(name: str, value) -> bool:
    """`value` as a Python bool: True or False (NumPy's booleans too), else a TypeError
    naming `name`."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)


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
    """Raise `ValueError` naming `name` unless `value` has exactly `shape` (and
    `TypeError` unless it holds numbers)."""
    array = value if is_traced(value) else as_float_array(name, value)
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
