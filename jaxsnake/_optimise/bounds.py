r"""Bounds on the gait's parameters, kept by reparameterisation.

A leaf bounded to $[a, b]$ is $a + (b - a)\,\sigma(z)$ of an unconstrained $z$ (logistic
$\sigma$), clipped to $[a, b]$ so the bounds hold exactly in floating point. Leaves
without bounds are optimised as they are; a bound of `None` freezes a gait leaf;
everything outside the gait (robot, controller) is frozen. A leaf is named by its path
within the gait (`jaxsnake._parameters.array_leaf_paths`): `"amplitude"`, or
`"gait.amplitude"` for the gait inside a `HeadingControl`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._checks import as_float_array
from .._parameters import array_leaf_paths, path_name
from ..gaits import AbstractGait

__all__ = ["gait_leaf_names"]


def gait_leaf_names(gait: AbstractGait) -> tuple[str, ...]:
    """The names of a gait's array leaves, as `bounds` keys them (`"gait.amplitude"` for a
    leaf of a nested gait)."""
    return array_leaf_paths(gait)


class _Spec(eqx.Module):
    """How each array leaf of a gait is optimised: frozen, free, or bounded to [lo, hi]."""

    names: tuple[str, ...] = eqx.field(static=True)
    modes: tuple[str, ...] = eqx.field(static=True)
    treedef: Any = eqx.field(static=True)
    lows: tuple[Array, ...]
    highs: tuple[Array, ...]


def _make_spec(gait: AbstractGait, bounds: Mapping | None) -> tuple[_Spec, list[Array]]:
    bounds = {} if bounds is None else dict(bounds)
    if not isinstance(bounds, dict):
        raise TypeError("bounds must be a mapping of gait leaf names to (lo, hi) or None")
    flat, treedef = jax.tree_util.tree_flatten_with_path(gait)
    names, modes, lows, highs, values = [], [], [], [], []
    for path, leaf in flat:
        if not eqx.is_array(leaf):
            raise TypeError(f"gait leaf {path_name(path)} is not an array: {leaf!r}")
        name = path_name(path)
        leaf = jnp.asarray(leaf)
        names.append(name)
        values.append(leaf)
        if name not in bounds:
            modes.append("free")
            lows.append(jnp.zeros_like(leaf))
            highs.append(jnp.zeros_like(leaf))
            continue
        bound = bounds[name]
        if bound is None:
            modes.append("frozen")
            lows.append(jnp.zeros_like(leaf))
            highs.append(jnp.zeros_like(leaf))
            continue
        try:
            lo, hi = bound
        except (TypeError, ValueError) as error:
            raise TypeError(
                f"bounds[{name!r}] must be a pair (lo, hi) or None, got {bound!r}"
            ) from error
        lo = jnp.broadcast_to(as_float_array(f"bounds[{name!r}] lower", lo), leaf.shape).astype(
            leaf.dtype
        )
        hi = jnp.broadcast_to(as_float_array(f"bounds[{name!r}] upper", hi), leaf.shape).astype(
            leaf.dtype
        )
        lo_np, hi_np, leaf_np = np.asarray(lo), np.asarray(hi), np.asarray(leaf)
        if not (np.all(np.isfinite(lo_np)) and np.all(np.isfinite(hi_np))):
            raise ValueError(f"bounds[{name!r}] must be finite, got ({lo_np}, {hi_np})")
        if np.any(hi_np < lo_np):
            raise ValueError(f"bounds[{name!r}] must have lo <= hi, got ({lo_np}, {hi_np})")
        if np.any(leaf_np < lo_np) or np.any(leaf_np > hi_np):
            raise ValueError(
                f"the initial gait's {name} = {leaf_np} lies outside its bounds ({lo_np}, {hi_np})"
            )
        modes.append("bounded")
        lows.append(lo)
        highs.append(hi)
    unknown = sorted(set(bounds) - set(names))
    if unknown:
        raise ValueError(
            f"bounds names {unknown} that are not leaves of the gait; its leaves are {names}"
        )
    spec = _Spec(tuple(names), tuple(modes), treedef, tuple(lows), tuple(highs))
    return spec, values


_EDGE = 1e-6


def _fraction_of_bounds(lo, hi, v):
    """Where `v` lies in [lo, hi], as a fraction (0.5 where lo == hi)."""
    width = hi - lo
    return jnp.where(width > 0, (v - lo) / jnp.where(width > 0, width, 1.0), 0.5)


def _at_fraction(lo, hi, fraction):
    """The value at `fraction` of [lo, hi], clipped so the bounds hold in floating point."""
    return jnp.clip(lo + (hi - lo) * fraction, lo, hi)


def _to_unconstrained(spec: _Spec, values: Sequence[Array]) -> list[Array]:
    """The unconstrained parameters of the non-frozen leaves (values may be batched)."""
    out = []
    for mode, lo, hi, v in zip(spec.modes, spec.lows, spec.highs, values, strict=True):
        if mode == "free":
            out.append(v)
        elif mode == "bounded":
            fraction = jnp.clip(_fraction_of_bounds(lo, hi, v), _EDGE, 1 - _EDGE)
            out.append(jnp.log(fraction) - jnp.log1p(-fraction))
    return out


def _from_unconstrained(spec: _Spec, z: Sequence[Array], frozen: Sequence[Array]) -> list[Array]:
    """All gait leaves from the unconstrained parameters and the frozen leaves."""
    z, frozen = iter(z), iter(frozen)
    out = []
    for mode, lo, hi in zip(spec.modes, spec.lows, spec.highs, strict=True):
        if mode == "frozen":
            out.append(next(frozen))
        elif mode == "free":
            out.append(next(z))
        else:
            out.append(_at_fraction(lo, hi, jax.nn.sigmoid(next(z))))
    return out


def _frozen_values(spec: _Spec, values: Sequence[Array]) -> list[Array]:
    return [v for mode, v in zip(spec.modes, values, strict=True) if mode == "frozen"]


def _draw_starts(spec: _Spec, values, starts: int, key) -> list[Array]:
    """K initial leaves: uniform inside the bounds for bounded leaves, else the given value."""
    if starts == 1:
        return [v[None] for v in values]
    key = jax.random.PRNGKey(0) if key is None else key
    keys = jax.random.split(key, len(values))
    out = []
    for mode, lo, hi, v, k in zip(spec.modes, spec.lows, spec.highs, values, keys, strict=True):
        if mode == "bounded":
            u = jax.random.uniform(k, (starts,) + v.shape, dtype=v.dtype)
            out.append(lo + (hi - lo) * u)
        else:
            out.append(jnp.broadcast_to(v, (starts,) + v.shape))
    return out
