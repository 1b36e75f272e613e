r"""Objectives: the scalars `optimise_gait` maximises, each computed from a `Trajectory`.

An objective is an equinox Module called on one (unbatched) rollout. It declares the save
times it reads (`times`), and the rollout saves at exactly the union of the objective's
and the constraints' times and ends at the latest, so window ends are never interpolated.
Objectives compose: `AverageSpeed(10, 20) - 0.1 * DistancePerEnergy(10, 20)` is again an
objective.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable, Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import as_float_array, check_finite, refuse_non_numeric
from .._trajectory import Trajectory

__all__ = [
    "AbstractObjective",
    "AverageForwardVelocity",
    "AverageSpeed",
    "DistancePerEnergy",
    "Objective",
]


def _time(name: str, value) -> float:
    if value is None or isinstance(value, (bool, np.bool_, str, bytes)):
        raise TypeError(f"{name} must be a number (s), got {value!r}")
    try:
        out = float(value)
    except OverflowError:  # a Python integer beyond any float
        out = math.inf
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name} must be a number (s), got {value!r}") from error
    if not math.isfinite(out) or out < 0:
        raise ValueError(f"{name} must be a finite, non-negative time (s), got {out!r}")
    return out


def _times(times) -> tuple[float, ...]:
    refuse_non_numeric("times", times)
    # A boolean among numbers would be converted to 0.0 or 1.0 with the array.
    entries = times if isinstance(times, (list, tuple)) else [times]
    try:
        values = np.atleast_1d(np.asarray(times))
    except (TypeError, ValueError) as error:
        raise TypeError(f"times must be a sequence of numbers (s), got {times!r}") from error
    if values.dtype == bool or any(isinstance(t, (bool, np.bool_)) for t in entries):
        raise TypeError(f"times must be a sequence of numbers (s), got {times!r}")
    if values.ndim != 1:
        raise ValueError(f"times must be a sequence of numbers (s), got shape {values.shape}")
    if values.size == 0:
        raise ValueError("times must name at least one save time")
    return tuple(_time("times", t) for t in values.tolist())


def _window(t_start, t_end) -> tuple[float, float]:
    t_start, t_end = _time("t_start", t_start), _time("t_end", t_end)
    if not t_end > t_start:
        raise ValueError(f"t_end must be greater than t_start = {t_start}, got {t_end}")
    return t_start, t_end


def _safe_norm(d: Array) -> Array:
    # |d| with a finite (zero) gradient at d = 0, where the plain norm's gradient is NaN.
    squared = jnp.sum(d**2)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


class AbstractObjective(eqx.Module):
    """A scalar to maximise, computed from a `Trajectory`.

    Subclasses implement `__call__(trajectory) -> scalar` and `times` (the save times the
    value reads). Objectives compose with `+`, `-` and multiplication by numbers.
    """

    @abc.abstractmethod
    def __call__(self, trajectory: Trajectory) -> Float[Array, ""]:
        """The objective's value for one (unbatched) rollout."""

    @property
    @abc.abstractmethod
    def times(self) -> tuple[float, ...]:
        """The save times the value reads (s)."""

    def __add__(self, other):
        if isinstance(other, AbstractObjective):
            return _SumObjective((self, other))
        return NotImplemented

    def __mul__(self, weight):
        if isinstance(weight, AbstractObjective):
            return NotImplemented
        return _ScaledObjective(as_float_array("weight", weight), self)

    __rmul__ = __mul__

    def __neg__(self):
        return _ScaledObjective(as_float_array("weight", -1.0), self)

    def __sub__(self, other):
        if isinstance(other, AbstractObjective):
            return _SumObjective((self, -other))
        return NotImplemented


class _SumObjective(AbstractObjective):
    terms: tuple[AbstractObjective, ...]

    def __call__(self, trajectory):
        return sum(term(trajectory) for term in self.terms)

    @property
    def times(self):
        return tuple(t for term in self.terms for t in term.times)


class _ScaledObjective(AbstractObjective):
    weight: Float[Array, ""]
    term: AbstractObjective

    def __check_init__(self):
        check_finite("weight", self.weight)

    def __call__(self, trajectory):
        return self.weight * self.term(trajectory)

    @property
    def times(self):
        return self.term.times


class Objective(AbstractObjective):
    """Any function of a `Trajectory` as an objective to maximise.

    **Arguments:**

    - `fn`: `fn(trajectory) -> scalar`, a JAX-traceable function of one rollout.
    - `times`: the save times (s) that `fn` reads; the rollout ends at the latest.
    """

    fn: Callable
    _times: tuple[float, ...] = eqx.field(static=True)

    def __init__(self, fn: Callable, times: Sequence[float]):
        if not callable(fn):
            raise TypeError(f"fn must be a function of a Trajectory, got {type(fn).__name__}")
        self.fn = fn
        self._times = _times(times)

    def __call__(self, trajectory):
        return self.fn(trajectory)

    @property
    def times(self):
        return self._times


class AverageSpeed(AbstractObjective):
    r"""Mean CM speed over a window, $|\mathbf p(t_{end}) - \mathbf p(t_{start})| /
    (t_{end} - t_{start})$ (m/s), whatever the direction of travel.

    **Arguments:** `t_start`, `t_end` (s), $t_{end} > t_{start} \ge 0$.
    """

    t_start: float = eqx.field(static=True)
    t_end: float = eqx.field(static=True)

    def __init__(self, t_start, t_end):
        self.t_start, self.t_end = _window(t_start, t_end)

    def __call__(self, trajectory):
        d = trajectory.displacement(self.t_start, self.t_end)
        return _safe_norm(d) / (self.t_end - self.t_start)

    @property
    def times(self):
        return (self.t_start, self.t_end)


class AverageForwardVelocity(AbstractObjective):
    r"""Average forward velocity over a window (m/s): the CM displacement projected on the
    mean of the headings $\bar\theta$ (2.2) at the window's ends, divided by its length;
    the time average of $\bar v_t$ (2.5) while the heading is steady. Negative when the
    robot moves backwards.

    **Arguments:** `t_start`, `t_end` (s), $t_{end} > t_{start} \ge 0$.
    """

    t_start: float = eqx.field(static=True)
    t_end: float = eqx.field(static=True)

    def __init__(self, t_start, t_end):
        self.t_start, self.t_end = _window(t_start, t_end)

    def __call__(self, trajectory):
        return trajectory.average_forward_velocity(t_start=self.t_start, t_end=self.t_end)

    @property
    def times(self):
        return (self.t_start, self.t_end)


class DistancePerEnergy(AbstractObjective):
    r"""CM distance travelled per unit of absolute actuator energy over a window (m/J):
    $|\mathbf p(t_{end}) - \mathbf p(t_{start})| / \int\sum_i|u_i\dot\phi_i|\,dt$.

    The inverse of the cost of transport (`Trajectory.cost_of_transport`) up to the
    robot's constant weight $Nmg$, so maximising either is the same.

    **Arguments:** `t_start`, `t_end` (s), $t_{end} > t_{start} \ge 0$.
    """

    t_start: float = eqx.field(static=True)
    t_end: float = eqx.field(static=True)

    def __init__(self, t_start, t_end):
        self.t_start, self.t_end = _window(t_start, t_end)

    def __call__(self, trajectory):
        distance = _safe_norm(trajectory.displacement(self.t_start, self.t_end))
        energy = trajectory.actuator_energy(self.t_start, self.t_end)
        return distance / energy

    @property
    def times(self):
        return (self.t_start, self.t_end)
