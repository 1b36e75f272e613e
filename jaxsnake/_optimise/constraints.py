r"""Constraints: inequalities $g(\text{trajectory}) \le 0$ on a rollout.

A constraint is an equinox Module whose `value` is the constrained quantity (a mean
power, a peak torque, ...) and whose `limit` is its upper limit, so that
$g = \text{value} - \text{limit}$ is feasible iff $g \le 0$. Like an objective it declares
the save times it reads (`times`). The augmented Lagrangian
(`jaxsnake._optimise.augmented_lagrangian`) normalises each $g$ by its `scale`.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import as_count, as_flag, as_float_array, check_finite, check_positive, check_scalar
from .._trajectory import Trajectory
from .objectives import _time, _times, _window

__all__ = [
    "AbstractConstraint",
    "Constraint",
    "JointAngleLimit",
    "MeanPowerLimit",
    "TorqueLimit",
]


class AbstractConstraint(eqx.Module):
    """An inequality constraint $g(\\text{trajectory}) \\le 0$ on a rollout.

    Subclasses implement `value(trajectory)` (the constrained quantity, e.g. a power),
    `limit` (its upper limit) and `times`; `g = value - limit`. `scale` (the limit, or 1
    for a zero limit) normalises $g$ inside the augmented Lagrangian.
    """

    @abc.abstractmethod
    def value(self, trajectory: Trajectory) -> Float[Array, ""]:
        """The constrained quantity for one rollout."""

    @property
    @abc.abstractmethod
    def limit(self) -> Float[Array, ""]:
        """The quantity's upper limit."""

    @property
    @abc.abstractmethod
    def times(self) -> tuple[float, ...]:
        """The save times the value reads (s)."""

    @property
    def scale(self) -> Float[Array, ""]:
        limit = jnp.abs(self.limit)
        return jnp.where(limit > 0, limit, 1.0)

    def __call__(self, trajectory: Trajectory) -> Float[Array, ""]:
        """$g$ = value − limit: feasible iff $g \\le 0$."""
        return self.value(trajectory) - self.limit


class Constraint(AbstractConstraint):
    """Any function of a `Trajectory` as a constraint `fn(trajectory) <= limit`.

    **Arguments:**

    - `fn`: `fn(trajectory) -> scalar`, JAX-traceable.
    - `limit`: its upper limit (default 0).
    - `times`: the save times (s) that `fn` reads.
    """

    fn: Callable
    _limit: Float[Array, ""]
    _times: tuple[float, ...] = eqx.field(static=True)

    def __init__(self, fn: Callable, times: Sequence[float], limit=0.0):
        if not callable(fn):
            raise TypeError(f"fn must be a function of a Trajectory, got {type(fn).__name__}")
        self.fn = fn
        self._limit = as_float_array("limit", limit)
        self._times = _times(times)

    def __check_init__(self):
        check_scalar("limit", self._limit)
        check_finite("limit", self._limit)

    def value(self, trajectory):
        return self.fn(trajectory)

    @property
    def limit(self):
        return self._limit

    @property
    def times(self):
        return self._times


class MeanPowerLimit(AbstractConstraint):
    r"""Mean actuator power over a window at most `max_power` (W).

    By default the absolute power of every joint,
    $\frac1T\int_{t_{start}}^{t_{end}}\sum_i|u_i\dot\phi_i|\,dt \le P_{max}$: the cost of
    motors that cannot regenerate. With `absolute=False`, the net power
    $\frac1T\int\sum_i u_i\dot\phi_i\,dt$: what joints sharing one power bus draw from it,
    which over a steady gait equals the power the ground's friction dissipates (the
    kinetic energy returns each period). Both are integrated beside the state
    (`Trajectory.mean_power`).

    On exact Coulomb ground the absolute power is a poor constraint. A gait that glides
    along its own path slips sideways by fractions of a millimetre per second (at G3's
    start gait: median 0.1 mm/s, at most 1 mm/s, while the links slide forward at
    0.34 m/s), and which way each slip points decides the sign of that link's lateral
    friction force: the joint torques, and the absolute power with them, change by O(1)
    with slips that the net motion does not feel.
    `MoreauTimeStepping` resolves them only at steps far below its default (the
    absolute power of G3's start gait, exact Coulomb ground, falls 9.3, 7.2, 5.0, 4.3,
    4.2 W as the step halves from 2 ms, while the net power stays at 3.31 W to 0.1 %), and
    its gradient is not that of any smooth trend. The net power is resolved, and
    differentiable, at the default step. The benchmark problems G3C and G19C limit it.

    **Arguments:** `max_power` (W), positive; `t_start`, `t_end` (s); `absolute` (default
    True): the sum of the joints' absolute powers, or (False) their net power.
    """

    max_power: Float[Array, ""]
    t_start: float = eqx.field(static=True)
    t_end: float = eqx.field(static=True)
    absolute: bool = eqx.field(static=True, default=True)

    def __init__(self, max_power, t_start, t_end, *, absolute=True):
        self.max_power = as_float_array("max_power", max_power)
        self.t_start, self.t_end = _window(t_start, t_end)
        self.absolute = as_flag("absolute", absolute)

    def __check_init__(self):
        check_scalar("max_power", self.max_power)
        check_positive("max_power", self.max_power)

    def value(self, trajectory):
        return trajectory.mean_power(self.t_start, self.t_end, absolute=self.absolute)

    @property
    def limit(self):
        return self.max_power

    @property
    def times(self):
        return (self.t_start, self.t_end)


def _grid(t_start, t_end, num) -> tuple[float, ...]:
    if num is None:
        return ()
    if t_start is None or t_end is None:
        raise ValueError("num save times need both t_start and t_end")
    t_start, t_end = _window(t_start, t_end)
    num = as_count("num", num, minimum=2)
    return tuple(float(t) for t in np.linspace(t_start, t_end, num))


class _PeakLimit(AbstractConstraint):
    t_start: float | None = eqx.field(static=True)
    t_end: float | None = eqx.field(static=True)
    num: int | None = eqx.field(static=True)

    def _init_window(self, t_start, t_end, num):
        self.t_start = None if t_start is None else _time("t_start", t_start)
        self.t_end = None if t_end is None else _time("t_end", t_end)
        self.num = None if num is None else as_count("num", num, minimum=2)
        _grid(self.t_start, self.t_end, self.num)

    def _peak(self, trajectory, values):
        # max |values| over the save times inside the window (all save times by default)
        ts = trajectory.ts
        inside = jnp.ones(ts.shape, bool)
        if self.t_start is not None:
            inside &= ts >= self.t_start
        if self.t_end is not None:
            inside &= ts <= self.t_end
        return jnp.max(jnp.where(inside[:, None], jnp.abs(values), 0.0))

    @property
    def times(self):
        return _grid(self.t_start, self.t_end, self.num)


class TorqueLimit(_PeakLimit):
    r"""Peak joint torque at most `max_torque` (N m): $\max_{k,i} |u_i(t_k)|$ over the save
    times $t_k$ (within `[t_start, t_end]` when given).

    **Arguments:**

    - `max_torque`: the limit (N m), positive.
    - `t_start`, `t_end`: an optional window (s).
    - `num`: if given, ask the rollout for `num` evenly spaced save times over the window,
      so the peak is taken over a dense grid rather than the objective's few times.
    """

    max_torque: Float[Array, ""]

    def __init__(self, max_torque, t_start=None, t_end=None, num=None):
        self.max_torque = as_float_array("max_torque", max_torque)
        self._init_window(t_start, t_end, num)

    def __check_init__(self):
        check_scalar("max_torque", self.max_torque)
        check_positive("max_torque", self.max_torque)

    def value(self, trajectory):
        return self._peak(trajectory, trajectory.u)

    @property
    def limit(self):
        return self.max_torque


class JointAngleLimit(_PeakLimit):
    r"""Peak joint angle at most `max_angle` (rad): $\max_{k,i}|\phi_i(t_k)|$ over the save
    times (within `[t_start, t_end]` when given). Arguments as `TorqueLimit`."""

    max_angle: Float[Array, ""]

    def __init__(self, max_angle, t_start=None, t_end=None, num=None):
        self.max_angle = as_float_array("max_angle", max_angle)
        self._init_window(t_start, t_end, num)

    def __check_init__(self):
        check_scalar("max_angle", self.max_angle)
        check_positive("max_angle", self.max_angle)

    def value(self, trajectory):
        phi, _ = trajectory.joint_angles()
        return self._peak(trajectory, phi)

    @property
    def limit(self):
        return self.max_angle
