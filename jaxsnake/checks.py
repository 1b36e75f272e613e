"""Input checks for the models you add: friction laws, gaits and controllers of your own.

Each takes the parameter's name, so that bad input is refused at the constructor with a
message that names it, and each lets a traced value through untouched (inside
`jax.jit`, `jax.vmap` or `jax.grad` there is no number to check, and the same object was
checked when it was built from concrete numbers). The models of jaxsnake use exactly
these; `docs/architecture.md` shows them in a new friction law.

- `as_float_array(name, value)`: a floating JAX array, or `TypeError` naming `name` for
  anything but numbers (strings, None, dicts, objects, lists holding them).
- `check_positive`, `check_nonnegative`, `check_finite`: `ValueError` naming `name`
  unless every entry is so.
- `check_scalar(name, value)`: `ValueError` unless `value` is a single number.
- `as_count(name, value, minimum=1, maximum=None)`: a Python `int` in range.
- `as_positive_float(name, value)`: a positive, finite Python `float`.
- `refuse_non_numeric(name, value)`: the `TypeError` of `as_float_array`, alone.
- `is_traced(value)`: whether `value` is a JAX tracer.
"""

from ._checks import (
    as_count,
    as_float_array,
    as_positive_float,
    check_finite,
    check_nonnegative,
    check_positive,
    check_scalar,
    is_traced,
    refuse_non_numeric,
)

__all__ = [
    "as_count",
    "as_float_array",
    "as_positive_float",
    "check_finite",
    "check_nonnegative",
    "check_positive",
    "check_scalar",
    "is_traced",
    "refuse_non_numeric",
]
