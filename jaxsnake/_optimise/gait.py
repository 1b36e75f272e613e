r"""Gradient-based gait optimisation and friction identification through the rollout.

Both problems differentiate a whole closed-loop rollout of (2.35) with respect to its
parameters: the gait's (for `optimise_gait`) or the friction law's (for `fit_friction`).

**Gradients through the solve.** Diffrax differentiates the *discretised* solve: the
accepted step sizes are held fixed (its step-size controller stops their gradients), so
the gradient is exact for the steps taken, and agrees with finite differences of the
continuous solution to within the solver's tolerance. Two adjoints serve two shapes of
problem:

- `diffrax.RecursiveCheckpointAdjoint()` (the default everywhere here, as in
  `jaxsnake.simulate`): reverse mode with recursive (binomial) checkpointing of the
  solver's steps. One backward pass costs a few forward passes whatever the number of
  parameters, and memory grows only logarithmically with the number of steps. This is
  the right choice for `jax.grad` of a scalar objective with respect to many parameters
  (19 for `JointGait` on ten links).
- `diffrax.ForwardMode()`: forward-mode (tangent) propagation through the solve, with no
  stored trajectory. One forward pass per parameter, so it pays off for `jax.jacfwd`
  with a handful of parameters and many outputs, e.g. the Jacobian of every observed
  position with respect to two friction coefficients (the Gauss–Newton standard errors
  of `fit_friction`).

**Objectives and constraints** are equinox Modules called on a `Trajectory`. Each
declares the save times it reads (`times`), and the rollout saves at exactly the union of
those times and ends at the latest, so window ends are never interpolated. Objectives
are maximised and compose: `AverageSpeed(10, 20) - 0.1 * DistancePerEnergy(10, 20)` is
again an objective. A constraint returns $g(\text{trajectory})$, feasible iff $g \le 0$.

**Constraint handling** is the augmented Lagrangian method for inequality constraints
(Powell–Hestenes–Rockafellar; Nocedal and Wright, *Numerical Optimization*, 2nd ed.,
§17.4). With the constraints normalised by their limits, $\hat g_j = g_j / s_j$, each
step descends

$$\mathcal L(z) = -\frac{f}{|\bar f|} + \sum_j \frac{\rho}{2}\Big[\max\big(0,
\lambda_j/\rho + \hat g_j + m\big)^2 - (\lambda_j/\rho)^2\Big]$$

in the unconstrained parameters $z$ with the optax optimiser, where $|\bar f|$ is the
objective's magnitude at the current iterate held constant (so the objective enters
through its relative change and the weight $\rho$ means the same whatever the
objective's units; for a positive objective this is the gradient of $\log f$), and $m$ is
a small relative margin that keeps the iterates settling on a constraint boundary on its
feasible side. Beyond a relative violation $w$ (`AugmentedLagrangian.width`) the
penalty continues linearly with the slope $\lambda_j + \rho w$ it has there, which bounds
its gradient however far outside the feasible set a start begins. Every
`AugmentedLagrangian.update_every` steps the multipliers are updated,
$\lambda_j \leftarrow \max(0, \lambda_j + \rho\min(\hat g_j + m, 1))$ (the step capped at a
100% violation), and the penalty weight
grows, $\rho \leftarrow \min(\gamma\rho, \rho_{max})$, whenever the violation has not
halved since the previous update. The multipliers converge to the
Karush–Kuhn–Tucker multipliers, so the iterates settle on the constraint boundary rather
than just outside it (as a pure quadratic penalty would leave them). The iterate
returned is the best *feasible* one seen (every $g_j \le 0$), not the last one.

**Bounds** are kept by reparameterisation: a leaf bounded to $[a, b]$ is
$a + (b - a)\,\sigma(z)$ of an unconstrained $z$ (logistic $\sigma$), clipped to
$[a, b]$ so the bounds hold exactly in floating point. Leaves without bounds are
optimised as they are; a bound of `None` freezes a gait leaf; everything outside the
gait (robot, controller) is frozen.

**Friction identification** fits the logarithms of the friction coefficients, so they
stay positive, by least squares on the observed positions.
"""

from __future__ import annotations

import abc
import functools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

from ._checks import as_float_array
from ._engine import (
    SolveOptions,
    broadcast_batch_axis,
    check_times,
    initial_state,
    integrate,
    resolve_options,
)
from ._trajectory import Trajectory
from .control import AbstractController, LinearisingPD
from .friction import (
    AbstractFriction,
    CoulombFriction,
    DirectionalCoulombFriction,
    ViscousFriction,
)
from .gaits import AbstractGait, JointGait, LateralUndulation
from .robot import SnakeRobot

__all__ = [
    "AbstractObjective",
    "AbstractConstraint",
    "Objective",
    "Constraint",
    "AverageSpeed",
    "AverageForwardVelocity",
    "DistancePerEnergy",
    "MeanPowerLimit",
    "TorqueLimit",
    "JointAngleLimit",
    "AugmentedLagrangian",
    "OptimisationHistory",
    "OptimisationResult",
    "optimise_gait",
    "FitHistory",
    "FitResult",
    "fit_friction",
    "friction_coefficients",
    "benchmark_problem",
    "BENCHMARK_PROBLEMS",
    "gait_leaf_names",
    "rollout_metrics",
]


# ----------------------------------------------------------------------------------------
# Objectives
# ----------------------------------------------------------------------------------------


def _time(name: str, value) -> float:
    if value is None:
        raise TypeError(f"{name} must be a number (s), got None")
    try:
        out = float(value)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name} must be a number (s), got {value!r}") from error
    if not math.isfinite(out) or out < 0:
        raise ValueError(f"{name} must be a finite, non-negative time (s), got {out!r}")
    return out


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
        self._times = tuple(_time("times", t) for t in np.atleast_1d(np.asarray(times, float)))
        if not self._times:
            raise ValueError("times must name at least one save time")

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


# ----------------------------------------------------------------------------------------
# Constraints
# ----------------------------------------------------------------------------------------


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
        self._times = tuple(_time("times", t) for t in np.atleast_1d(np.asarray(times, float)))

    def value(self, trajectory):
        return self.fn(trajectory)

    @property
    def limit(self):
        return self._limit

    @property
    def times(self):
        return self._times


class MeanPowerLimit(AbstractConstraint):
    r"""Mean absolute actuator power over a window at most `max_power` (W):
    $\frac1T\int_{t_{start}}^{t_{end}}\sum_i|u_i\dot\phi_i|\,dt \le P_{max}$
    (`Trajectory.mean_power`, integrated beside the state).

    **Arguments:** `max_power` (W), positive; `t_start`, `t_end` (s).
    """

    max_power: Float[Array, ""]
    t_start: float = eqx.field(static=True)
    t_end: float = eqx.field(static=True)

    def __init__(self, max_power, t_start, t_end):
        self.max_power = as_float_array("max_power", max_power)
        self.t_start, self.t_end = _window(t_start, t_end)

    def __check_init__(self):
        from ._checks import check_positive

        check_positive("max_power", self.max_power)

    def value(self, trajectory):
        return trajectory.mean_power(self.t_start, self.t_end)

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
    if isinstance(num, bool) or int(num) != num or num < 2:
        raise ValueError(f"num must be an integer >= 2, got {num!r}")
    return tuple(float(t) for t in np.linspace(t_start, t_end, int(num)))


class _PeakLimit(AbstractConstraint):
    t_start: float | None = eqx.field(static=True)
    t_end: float | None = eqx.field(static=True)
    num: int | None = eqx.field(static=True)

    def _init_window(self, t_start, t_end, num):
        self.t_start = None if t_start is None else _time("t_start", t_start)
        self.t_end = None if t_end is None else _time("t_end", t_end)
        self.num = None if num is None else int(num)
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
        from ._checks import check_positive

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
        from ._checks import check_positive

        check_positive("max_angle", self.max_angle)

    def value(self, trajectory):
        phi, _ = trajectory.joint_angles()
        return self._peak(trajectory, phi)

    @property
    def limit(self):
        return self.max_angle


class AugmentedLagrangian(eqx.Module):
    r"""Settings of the augmented Lagrangian constraint handling (module docstring).

        **Arguments:**

        - `weight`: the initial penalty weight $
    ho_0 > 0$, in units of the objective per
          squared relative violation.
        - `growth`: the factor $\gamma \ge 1$ by which $
    ho$ grows at a multiplier update when
          the largest relative violation exceeds `margin` and has not halved since the
          previous update.
        - `max_weight`: the cap $
    ho_{max}$.
        - `update_every`: steps between multiplier updates (the inner iterations).
        - `margin`: the constraints are driven to $\hat g_j \le -$`margin` rather than to
          $\hat g_j \le 0$, so that the iterates that settle on a constraint boundary are
          feasible rather than feasible only half the time; a relative margin of 1e-3 costs
          about that fraction of the objective.
    - `width`: beyond this relative violation the penalty grows linearly, its gradient
      bounded by $\lambda + \rho w$; Adam's step scaling, which remembers past
      gradients, would otherwise shrink the steps that follow a large violation.
    """

    weight: float = eqx.field(static=True, default=10.0)
    growth: float = eqx.field(static=True, default=2.0)
    max_weight: float = eqx.field(static=True, default=1e3)
    update_every: int = eqx.field(static=True, default=10)
    margin: float = eqx.field(static=True, default=1e-3)
    width: float = eqx.field(static=True, default=0.1)

    def __check_init__(self):
        if not (self.weight > 0 and math.isfinite(self.weight)):
            raise ValueError(f"penalty weight must be positive and finite, got {self.weight!r}")
        if not self.growth >= 1:
            raise ValueError(f"penalty growth must be >= 1, got {self.growth!r}")
        if not self.max_weight >= self.weight:
            raise ValueError("penalty max_weight must be at least its initial weight")
        if isinstance(self.update_every, bool) or int(self.update_every) != self.update_every:
            raise ValueError(
                f"penalty update_every must be a positive integer, got {self.update_every!r}"
            )
        if self.update_every < 1:
            raise ValueError(
                f"penalty update_every must be a positive integer, got {self.update_every!r}"
            )
        if not (self.width > 0):
            raise ValueError(f"penalty width must be positive, got {self.width!r}")
        if not (0 <= self.margin < 1):
            raise ValueError(f"penalty margin must be in [0, 1), got {self.margin!r}")


# ----------------------------------------------------------------------------------------
# Parameters: names, bounds and the reparameterisation
# ----------------------------------------------------------------------------------------


def _path_name(path) -> str:
    parts = []
    for key in path:
        if isinstance(key, jax.tree_util.GetAttrKey):
            parts.append(key.name)
        elif isinstance(key, jax.tree_util.SequenceKey):
            parts.append(f"[{key.idx}]")
        elif isinstance(key, jax.tree_util.DictKey):
            parts.append(str(key.key))
        else:
            parts.append(str(key))
    return ".".join(parts).replace(".[", "[")


def gait_leaf_names(gait: AbstractGait) -> tuple[str, ...]:
    """The names of a gait's array leaves, as `bounds` keys them (`"gait.amplitude"` for a
    leaf of a nested gait)."""
    leaves, _ = jax.tree_util.tree_flatten_with_path(gait)
    return tuple(_path_name(path) for path, leaf in leaves if eqx.is_array(leaf))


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
            raise TypeError(f"gait leaf {_path_name(path)} is not an array: {leaf!r}")
        name = _path_name(path)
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
_TINY = 1e-12


def _to_unconstrained(spec: _Spec, values: Sequence[Array]) -> list[Array]:
    """The unconstrained parameters of the non-frozen leaves (values may be batched)."""
    out = []
    for mode, lo, hi, v in zip(spec.modes, spec.lows, spec.highs, values, strict=True):
        if mode == "free":
            out.append(v)
        elif mode == "bounded":
            width = hi - lo
            fraction = jnp.where(width > 0, (v - lo) / jnp.where(width > 0, width, 1.0), 0.5)
            fraction = jnp.clip(fraction, _EDGE, 1 - _EDGE)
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
            out.append(jnp.clip(lo + (hi - lo) * jax.nn.sigmoid(next(z)), lo, hi))
    return out


def _frozen_values(spec: _Spec, values: Sequence[Array]) -> list[Array]:
    return [v for mode, v in zip(spec.modes, values, strict=True) if mode == "frozen"]


def _strong(tree):
    # optimiser states start with weakly typed scalars that their updates return strongly
    # typed; fixing the types up front saves the step function a second compilation
    return jax.tree_util.tree_map(lambda a: jnp.array(a, dtype=jnp.asarray(a).dtype), tree)


def _save_times(terms, t1, ts) -> tuple[np.ndarray, float]:
    times = [t for term in terms for t in getattr(term, "times", ())]
    if ts is not None:
        times.extend(float(t) for t in np.atleast_1d(np.asarray(ts, float)))
    if t1 is not None:
        times.append(_time("t1", t1))
    if not times:
        raise ValueError(
            "the objective and constraints declare no save times; give t1 or ts explicitly"
        )
    grid = np.unique(np.asarray(times, float))
    if grid[-1] <= 0:
        raise ValueError("the rollout must end after t = 0; give a positive t1")
    return grid, float(grid[-1])


class _Rollout(eqx.Module):
    """A batched rollout of fixed robot, controller, initial states and save times.

    Everything but the gait (or the friction) that the engine's `integrate` needs; its
    leaves are arguments of the jitted functions below, its settings their static
    structure, so repeated optimisations of the same shape of problem reuse one
    compilation.
    """

    robot: SnakeRobot
    controller: AbstractController
    x0: Array
    t0: Array
    t1: Array
    ts: Array
    options: SolveOptions

    @property
    def batch(self) -> int:
        return self.x0.shape[0]

    def __call__(self, gait: AbstractGait, robot: SnakeRobot | None = None) -> Trajectory:
        """The batched trajectory of `gait` (leaves leading with the batch), on `robot`
        (default the fixed one; unbatched)."""
        robot = self.robot if robot is None else robot
        return integrate(
            broadcast_batch_axis(robot, self.batch),
            gait,
            broadcast_batch_axis(self.controller, self.batch),
            self.x0,
            self.t0,
            self.t1,
            self.ts,
            self.options,
            throw=False,
        )


def _make_rollout(
    robot, controller, x0, batch, t0, t1, ts, solver, rtol, atol, max_steps, adjoint
) -> _Rollout:
    t0, t1, ts = check_times(t0, t1, ts)
    x0 = initial_state(robot, x0, ts.dtype)
    x0 = jnp.broadcast_to(x0, (batch,) + x0.shape)
    options = resolve_options(
        robot,
        controller,
        solver=solver,
        rtol=rtol,
        atol=atol,
        max_steps=max_steps,
        adjoint=adjoint,
    )
    t0 = jnp.asarray(t0, ts.dtype)
    t1 = jnp.asarray(t1, ts.dtype)
    return _Rollout(robot, controller, x0, t0, t1, ts, options)


# ----------------------------------------------------------------------------------------
# optimise_gait
# ----------------------------------------------------------------------------------------


def _evaluate_terms(objective, constraints, trajectory):
    """Objective (B,) and constraints (B, C) of a batched trajectory."""
    f = eqx.filter_vmap(lambda tr: objective(tr))(trajectory)
    batch = f.shape[0]
    if constraints:
        g = jnp.stack([eqx.filter_vmap(lambda tr, c=c: c(tr))(trajectory) for c in constraints], -1)
    else:
        g = jnp.zeros((batch, 0), f.dtype)
    return f, g


@eqx.filter_jit
def _gait_value_and_grad(
    z, frozen, spec, rollout, objective, constraints, multipliers, weight, margin, width
):
    """The augmented-Lagrangian loss's gradient per start, with the objective, constraints,
    success flags and the gait leaves at `z`.

    `z` and `frozen` lead with the K starts; the K rollouts are integrated together as one
    system by the engine, and the step sizes carry no gradient, so start k's gradient is
    that of its own loss.
    """
    batch = rollout.batch
    scales = jnp.stack([c.scale for c in constraints]) if constraints else jnp.zeros((0,))

    def loss(z):
        leaves = _from_unconstrained(spec, z, frozen)
        trajectory = rollout(jax.tree_util.tree_unflatten(spec.treedef, leaves))
        f, g = _evaluate_terms(objective, constraints, trajectory)
        g_hat = g / scales + margin
        penalty = jnp.sum(_penalty(g_hat, multipliers, weight[:, None], width), -1)
        # -f / |f| (its value held fixed): the objective's relative change, so the penalty
        # weight is relative too, whatever the objective's units and size
        size = jax.lax.stop_gradient(jnp.maximum(jnp.abs(f), _TINY))
        per_start = -f / size + penalty
        success = trajectory.success & jnp.isfinite(per_start)
        return jnp.sum(jnp.where(success, per_start, 0.0)), (f, g, success)

    (_, (f, g, success)), grads = eqx.filter_value_and_grad(loss, has_aux=True)(z)
    # a failed rollout contributes no step (its gradient may hold NaN or inf)
    grads = [jnp.where(_expand(success, a) & jnp.isfinite(a), a, 0.0) for a in grads]
    squared = sum(jnp.sum(a.reshape(batch, -1) ** 2, axis=1) for a in grads)
    grad_norm = jnp.sqrt(squared) if grads else jnp.zeros((batch,), f.dtype)
    return f, g, success, grads, grad_norm, _from_unconstrained(spec, z, frozen)


def _penalty(g_hat, lam, rho, width):
    r"""The augmented Lagrangian's penalty term, continued linearly beyond `width`.

    Up to a relative violation `width` it is the classical
    $\frac{\rho}{2}\max(0, \lambda/\rho + \hat g)^2 - \lambda^2/(2\rho)$; beyond, it
    grows with the slope $\lambda + \rho w$ it has there. The gradient is then bounded, so
    that a start far outside the feasible set does not fill Adam's second-moment
    estimates with gradients that dwarf the objective's (and shrink its steps) long
    after it has become feasible.
    """
    inner = jnp.minimum(g_hat, width)
    classical = 0.5 * rho * jnp.maximum(0.0, lam / rho + inner) ** 2 - 0.5 * lam**2 / rho
    return classical + (lam + rho * width) * jnp.maximum(g_hat - width, 0.0)


def _expand(mask, a):
    return mask.reshape(mask.shape + (1,) * (a.ndim - 1))


class OptimisationHistory(eqx.Module):
    """Per-step record of `optimise_gait`, for every start (steps S, starts K, constraints C).

    Row `k` is the iterate at which the k-th gradient was taken (so S = the number of
    forward+backward rollouts per start).

    **Fields:**

    - `objective`: (S, K), the objective (NaN where the rollout failed, see `success`).
    - `constraints`: (S, K, C), each constraint's $g$ (feasible iff <= 0).
    - `grad_norm`: (S, K), the Euclidean norm of the augmented-Lagrangian loss's
      gradient with respect to the unconstrained parameters.
    - `feasible`: (S, K), every $g_j \\le 0$ and the rollout succeeded.
    - `success`: (S, K), the rollout reached its end with a finite state.
    - `penalty_weight`: (S, K), $\\rho$; `multipliers`: (S, K, C), $\\lambda$.
    - `gaits`: the iterates, a gait whose leaves lead with (S, K).
    - `wall_time`: (S,), seconds since the start when each row was recorded.
    """

    objective: np.ndarray
    constraints: np.ndarray
    grad_norm: np.ndarray
    feasible: np.ndarray
    success: np.ndarray
    penalty_weight: np.ndarray
    multipliers: np.ndarray
    gaits: AbstractGait
    wall_time: np.ndarray

    @property
    def steps(self) -> int:
        return self.objective.shape[0]


class OptimisationResult(eqx.Module):
    """What `optimise_gait` found.

    **Fields:**

    - `gait`: the best feasible gait (same class as the initial one); if no start found a
      feasible iterate, the least-violating one, with `feasible=False`.
    - `objective`: its objective value; `constraints`: its constraint values $g$, (C,).
    - `feasible`: whether it satisfies every constraint.
    - `best_start`, `best_step`: where it was found.
    - `start_gaits`: the K initial gaits (leaves lead with K).
    - `best_gaits`, `best_objectives` (K,), `best_constraints` (K, C), `best_feasible`
      (K,): the best iterate of each start.
    - `history`: an `OptimisationHistory`.
    """

    gait: AbstractGait
    objective: float
    constraints: np.ndarray
    feasible: bool
    best_start: int
    best_step: int
    start_gaits: AbstractGait
    best_gaits: AbstractGait
    best_objectives: np.ndarray
    best_constraints: np.ndarray
    best_feasible: np.ndarray
    history: OptimisationHistory

    @property
    def starts(self) -> int:
        return int(self.best_objectives.shape[0])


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


def _as_penalty(penalty) -> AugmentedLagrangian:
    if isinstance(penalty, AugmentedLagrangian):
        return penalty
    try:
        return AugmentedLagrangian(weight=float(penalty))
    except (TypeError, ValueError) as error:
        raise TypeError(
            f"penalty must be a positive number or an AugmentedLagrangian, got {penalty!r}"
        ) from error


def _check_terms(objective, constraints):
    if not isinstance(objective, AbstractObjective):
        if callable(objective):
            raise TypeError(
                "objective must be an AbstractObjective; wrap a plain function as "
                "jaxsnake.optimise.Objective(fn, times)"
            )
        raise TypeError(f"objective must be an AbstractObjective, got {type(objective).__name__}")
    if isinstance(constraints, AbstractConstraint):
        constraints = (constraints,)
    constraints = tuple(constraints)
    for c in constraints:
        if not isinstance(c, AbstractConstraint):
            raise TypeError(
                f"constraints must be AbstractConstraints (MeanPowerLimit, ...), got {type(c).__name__}"
            )
    return objective, constraints


def _index(tree, *index):
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[index], tree)


def optimise_gait(
    robot: SnakeRobot,
    gait: AbstractGait,
    controller: AbstractController,
    objective: AbstractObjective,
    *,
    steps: int,
    optimizer: optax.GradientTransformation | None = None,
    bounds: Mapping[str, tuple[float, float] | None] | None = None,
    constraints: Sequence[AbstractConstraint] = (),
    starts: int = 1,
    key=None,
    learning_rate: float = 0.1,
    penalty: float | AugmentedLagrangian = 10.0,
    progress: bool = False,
    callback: Callable | None = None,
    x0=None,
    t1=None,
    ts=None,
    solver: diffrax.AbstractSolver | None = None,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    max_steps: int | None = None,
    adjoint: diffrax.AbstractAdjoint | None = None,
) -> OptimisationResult:
    r"""Maximise `objective` over the gait's parameters, subject to `constraints` and bounds.

    Gradients come from reverse-mode differentiation through the whole rollout (module
    docstring); the constraints are handled by the augmented Lagrangian method, the
    bounds by reparameterisation, and K starts are optimised together, their K rollouts
    integrated as one system.

    **Arguments:**

    - `robot`, `gait`, `controller`: the closed loop; only the gait's leaves change.
    - `objective`: an `AbstractObjective` to maximise (`AverageSpeed`, ...).
    - `steps`: the number of gradient evaluations per start ($\ge 1$); the optimiser
      updates the parameters after each but the last.
    - `optimizer`: an optax `GradientTransformation`; default Adam whose learning rate
      decays from `learning_rate` to 1% of it over the steps (cosine schedule), so the
      iterates settle instead of circling the optimum at a fixed step length.
    - `bounds`: `{leaf name: (lo, hi)}` for gait leaves (`gait_leaf_names(gait)`); a vector
      leaf takes scalar bounds elementwise (or arrays of its shape); `None` freezes a
      leaf. Leaves not named are optimised unbounded.
    - `constraints`: `AbstractConstraint`s, each feasible iff $g \le 0$.
    - `starts`: K. With K > 1 the initial gaits are drawn uniformly inside the bounds
      (unbounded and frozen leaves keep the given gait's values); with K = 1 the given
      gait is the start.
    - `key`: a `jax.random` key for the draws (default `PRNGKey(0)`).
    - `learning_rate`: for the default optimiser, in the unconstrained parameters.
    - `penalty`: the initial penalty weight $\rho_0$ (other settings at their defaults), or
      an `AugmentedLagrangian`.
    - `progress`: show a tqdm progress bar with the objective and the worst constraint.
    - `callback`: `callback(step, info)` after each step, with `info` a dict of the
      step's `objective` (K,), `constraints` (K, C), `grad_norm` (K,) and `gait`
      (leaves lead with K); returning True stops early.
    - `x0`: the initial state (default: at rest, straight).
    - `t1`, `ts`: extra save times; the rollout ends at the latest of these and the
      objective's and constraints' times.
    - `solver`, `rtol`, `atol`, `max_steps`, `adjoint`: as for `jaxsnake.simulate`.

    **Returns:** an `OptimisationResult`.
    """
    if not isinstance(robot, SnakeRobot):
        raise TypeError(f"robot must be a SnakeRobot, got {type(robot).__name__}")
    if not isinstance(gait, AbstractGait):
        raise TypeError(f"gait must be a jaxsnake gait, got {type(gait).__name__}")
    if not isinstance(controller, AbstractController):
        raise TypeError(
            f"controller must be a jaxsnake controller, got {type(controller).__name__}"
        )
    objective, constraints = _check_terms(objective, constraints)
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    if isinstance(starts, bool) or not isinstance(starts, (int, np.integer)) or starts < 1:
        raise ValueError(f"starts must be a positive integer, got {starts!r}")
    steps, starts = int(steps), int(starts)
    penalty = _as_penalty(penalty)
    if optimizer is None:
        if not (learning_rate > 0):
            raise ValueError(f"learning_rate must be positive, got {learning_rate!r}")
        optimizer = optax.adam(optax.cosine_decay_schedule(learning_rate, max(steps - 1, 1), 0.01))

    spec, values = _make_spec(gait, bounds)
    if all(mode == "frozen" for mode in spec.modes):
        raise ValueError("every gait leaf is frozen: nothing to optimise")
    grid, t_end = _save_times((objective, *constraints), t1, ts)
    dtype = values[0].dtype
    rollout = _make_rollout(
        robot,
        controller,
        x0,
        starts,
        0.0,
        t_end,
        jnp.asarray(grid, dtype),
        solver,
        rtol,
        atol,
        max_steps,
        adjoint,
    )

    start_leaves = _draw_starts(spec, values, starts, key)
    frozen = _frozen_values(spec, start_leaves)
    z = _to_unconstrained(spec, start_leaves)
    opt_state = _strong(jax.vmap(optimizer.init)(z))
    update = jax.jit(jax.vmap(optimizer.update))

    n_con = len(constraints)
    weight = np.full((starts,), penalty.weight)
    multipliers = np.zeros((starts, n_con))
    last_violation = np.full((starts,), np.inf)

    rows: dict[str, list] = {k: [] for k in ("f", "g", "norm", "ok", "feasible", "rho", "lam", "t")}
    gait_rows = []
    best_value = np.full((starts,), -np.inf)
    best_violation = np.full((starts,), np.inf)
    best_is_feasible = np.zeros((starts,), bool)
    best_step = np.zeros((starts,), int)
    best_leaves = [np.array(v) for v in start_leaves]
    best_g = np.zeros((starts, n_con))

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, desc="optimise", unit="step")
    t_begin = time.perf_counter()
    try:
        for step in range(steps):
            f, g, success, grads, grad_norm, leaves = _gait_value_and_grad(
                z,
                frozen,
                spec,
                rollout,
                objective,
                constraints,
                jnp.asarray(multipliers, dtype),
                jnp.asarray(weight, dtype),
                jnp.asarray(penalty.margin, dtype),
                jnp.asarray(penalty.width, dtype),
            )
            f, g, success = np.asarray(f), np.asarray(g), np.asarray(success)
            grad_norm = np.asarray(grad_norm)
            leaves_np = [np.asarray(a) for a in leaves]
            f = np.where(success, f, np.nan)
            feasible = success & np.all(g <= 0, axis=1)
            violation = np.where(
                success, np.sum(np.maximum(g / _np_scales(constraints), 0), 1), np.inf
            )

            rows["f"].append(f)
            rows["g"].append(g)
            rows["norm"].append(grad_norm)
            rows["ok"].append(success)
            rows["feasible"].append(feasible)
            rows["rho"].append(weight.copy())
            rows["lam"].append(multipliers.copy())
            rows["t"].append(time.perf_counter() - t_begin)
            gait_rows.append(leaves_np)

            # best so far per start: feasible beats infeasible; then the objective, or the
            # violation while nothing feasible has been found
            better = np.where(
                feasible,
                ~best_is_feasible | (f > best_value),
                ~best_is_feasible & success & (violation < best_violation),
            )
            for k in np.flatnonzero(better):
                best_value[k] = f[k]
                best_violation[k] = violation[k]
                best_is_feasible[k] = feasible[k]
                best_step[k] = step
                best_g[k] = g[k]
                for j, leaf in enumerate(leaves_np):
                    best_leaves[j][k] = leaf[k]

            if bar is not None:
                k = int(np.nanargmax(np.where(success, f, -np.inf))) if np.any(success) else 0
                postfix = {"objective": f"{f[k]:.5g}"}
                if n_con:
                    postfix["constraint"] = f"{np.max(g[k]):.3g}"
                bar.set_postfix(postfix)
                bar.update(1)
            stop = False
            if callback is not None:
                info = {
                    "objective": f,
                    "constraints": g,
                    "grad_norm": grad_norm,
                    "gait": jax.tree_util.tree_unflatten(spec.treedef, leaves_np),
                }
                stop = bool(callback(step, info))
            if stop or step == steps - 1:
                break

            # augmented Lagrangian: multiplier and weight updates
            if n_con and (step + 1) % penalty.update_every == 0:
                g_hat = (
                    np.where(success[:, None], g / _np_scales(constraints), 0.0) + penalty.margin
                )
                # the step is capped at a violation of 100%, so that a start far outside
                # the feasible set does not build a multiplier that then drives it deep inside
                step_g = np.minimum(g_hat, 1.0)
                multipliers = np.maximum(0.0, multipliers + weight[:, None] * step_g)
                violation_now = np.max(np.maximum(g_hat, 0.0), 1)
                grow = (violation_now > penalty.margin) & (violation_now > 0.5 * last_violation)
                weight = np.where(
                    grow, np.minimum(weight * penalty.growth, penalty.max_weight), weight
                )
                last_violation = violation_now

            updates, opt_state = update(grads, opt_state, z)
            z = optax.apply_updates(z, updates)
    finally:
        if bar is not None:
            bar.close()

    history = OptimisationHistory(
        objective=np.stack(rows["f"]),
        constraints=np.stack(rows["g"]),
        grad_norm=np.stack(rows["norm"]),
        feasible=np.stack(rows["feasible"]),
        success=np.stack(rows["ok"]),
        penalty_weight=np.stack(rows["rho"]),
        multipliers=np.stack(rows["lam"]),
        gaits=jax.tree_util.tree_unflatten(
            spec.treedef, [np.stack([row[j] for row in gait_rows]) for j in range(len(values))]
        ),
        wall_time=np.asarray(rows["t"]),
    )
    if not np.any(np.isfinite(best_value)) and not np.any(best_is_feasible):
        raise RuntimeError(
            "optimise_gait: every rollout failed (non-finite state or step budget exhausted); "
            "check the bounds, the gains and max_steps"
        )
    if np.any(best_is_feasible):
        k = int(np.argmax(np.where(best_is_feasible, best_value, -np.inf)))
    else:
        k = int(np.argmin(best_violation))
    best_gaits = jax.tree_util.tree_unflatten(spec.treedef, [jnp.asarray(a) for a in best_leaves])
    return OptimisationResult(
        gait=jax.tree_util.tree_unflatten(spec.treedef, [jnp.asarray(a[k]) for a in best_leaves]),
        objective=float(best_value[k]),
        constraints=best_g[k].copy(),
        feasible=bool(best_is_feasible[k]),
        best_start=k,
        best_step=int(best_step[k]),
        start_gaits=jax.tree_util.tree_unflatten(
            spec.treedef, [jnp.asarray(a) for a in start_leaves]
        ),
        best_gaits=best_gaits,
        best_objectives=best_value.copy(),
        best_constraints=best_g.copy(),
        best_feasible=best_is_feasible.copy(),
        history=history,
    )


def _np_scales(constraints) -> np.ndarray:
    if not constraints:
        return np.ones((0,))
    return np.asarray([float(c.scale) for c in constraints])


# ----------------------------------------------------------------------------------------
# fit_friction
# ----------------------------------------------------------------------------------------

_FITTED = {
    ViscousFriction: ("ct", "cn"),
    CoulombFriction: ("mu_t", "mu_n"),
    DirectionalCoulombFriction: ("mu_forward", "mu_backward", "mu_normal"),
}


def friction_coefficients(friction: AbstractFriction) -> tuple[str, ...]:
    """The coefficients `fit_friction` identifies for a friction law: `(ct, cn)` for
    `ViscousFriction`, `(mu_t, mu_n)` for `CoulombFriction`, and the three coefficients of
    `DirectionalCoulombFriction` (gravity and smoothing are held fixed)."""
    for cls, names in _FITTED.items():
        if type(friction) is cls:
            return names
    raise TypeError(
        "fit_friction identifies ViscousFriction, CoulombFriction or "
        f"DirectionalCoulombFriction coefficients, got {type(friction).__name__}"
    )


def _with_coefficients(friction, names, values):
    return eqx.tree_at(lambda fr: tuple(getattr(fr, n) for n in names), friction, tuple(values))


def _observation_arrays(observe: str, observed, n_links: int, n_times: int):
    """(cm (T,2) or None, links (T,N,2) or None), checked."""
    if observe not in ("cm", "links", "both"):
        raise ValueError(f"observe must be 'cm', 'links' or 'both', got {observe!r}")

    def cm_array(value):
        a = np.asarray(value, float)
        if a.shape != (n_times, 2):
            raise ValueError(f"observed CM positions must have shape ({n_times}, 2), got {a.shape}")
        return a

    def link_array(value):
        if isinstance(value, (tuple, list)) and len(value) == 2:
            a = np.stack([np.asarray(value[0], float), np.asarray(value[1], float)], -1)
        else:
            a = np.asarray(value, float)
        if a.shape != (n_times, n_links, 2):
            raise ValueError(
                f"observed link positions must be (X, Y) each of shape ({n_times}, {n_links}) "
                f"or one array of shape ({n_times}, {n_links}, 2), got {a.shape}"
            )
        return a

    if observe == "cm":
        cm, links = cm_array(observed), None
    elif observe == "links":
        cm, links = None, link_array(observed)
    else:
        try:
            cm_value, link_value = observed
        except (TypeError, ValueError) as error:
            raise ValueError("observe='both' needs observed = (cm, (X, Y))") from error
        cm, links = cm_array(cm_value), link_array(link_value)
    for name, a in (("CM", cm), ("link", links)):
        if a is not None and not np.all(np.isfinite(a)):
            raise ValueError(f"observed {name} positions must be finite")
    return cm, links


def _predicted(trajectory: Trajectory, with_cm: bool, with_links: bool) -> Array:
    parts = []
    if with_cm:
        parts.append(trajectory.position.reshape(-1))
    if with_links:
        x, y = trajectory.link_positions()
        parts.append(jnp.stack([x, y], -1).reshape(-1))
    return jnp.concatenate(parts)


class _FitProblem(eqx.Module):
    """The fixed parts of a friction fit: the rollout (batch of one), gait and target."""

    rollout: _Rollout
    gait: AbstractGait
    target: Array
    names: tuple[str, ...] = eqx.field(static=True)
    with_cm: bool = eqx.field(static=True)
    with_links: bool = eqx.field(static=True)

    def trajectory(self, coefficients) -> Trajectory:
        """The (unbatched) rollout with the friction coefficients `coefficients` (P,)."""
        robot = self.rollout.robot
        friction = _with_coefficients(robot.friction, self.names, tuple(coefficients))
        robot = eqx.tree_at(lambda r: r.friction, robot, friction)
        trajectory = self.rollout(broadcast_batch_axis(self.gait, 1), robot)
        return jax.tree_util.tree_map(lambda a: a[0] if eqx.is_array(a) else a, trajectory)

    def residual(self, coefficients) -> tuple[Array, Array]:
        trajectory = self.trajectory(coefficients)
        return _predicted(
            trajectory, self.with_cm, self.with_links
        ) - self.target, trajectory.success


def _fit_loss(log_c, problem: _FitProblem):
    residual, _ = problem.residual(jnp.exp(log_c))
    return jnp.mean(residual**2)


@eqx.filter_jit
def _fit_step(log_c, opt_state, problem: _FitProblem, optimizer, uses_value: bool):
    """One optimiser step: the loss and its gradient at `log_c`, then the update.

    Optimisers that take the loss (`optax.lbfgs`, whose line search evaluates it again)
    get `value`, `grad` and `value_fn`; the loss and gradient at the current point are
    then read back from the line search's state where it holds them.
    """
    loss = lambda lc: _fit_loss(lc, problem)
    if uses_value:
        value, grad = optax.value_and_grad_from_state(loss)(log_c, state=opt_state)
        updates, opt_state = optimizer.update(
            grad, opt_state, log_c, value=value, grad=grad, value_fn=loss
        )
    else:
        value, grad = jax.value_and_grad(loss)(log_c)
        updates, opt_state = optimizer.update(grad, opt_state, log_c)
    return value, optax.apply_updates(log_c, updates), opt_state


@eqx.filter_jit
def _fit_jacobian(coefficients, problem: _FitProblem):
    """The residual, its forward-mode Jacobian in the coefficients, and the trajectory."""

    def residual(c):
        trajectory = problem.trajectory(c)
        r = _predicted(trajectory, problem.with_cm, problem.with_links) - problem.target
        return r, (r, trajectory)

    jac, (r, trajectory) = jax.jacfwd(residual, has_aux=True)(coefficients)
    return r, jac, trajectory


@eqx.filter_jit
def _fit_trajectory(coefficients, problem: _FitProblem):
    return problem.trajectory(coefficients)


@functools.cache
def _default_fit_optimizer() -> optax.GradientTransformationExtraArgs:
    # one object, so that fits of the same shape reuse one compilation of `_fit_step`
    return optax.lbfgs()


def _takes_value(optimizer, opt_state) -> bool:
    if not isinstance(optimizer, optax.GradientTransformationExtraArgs):
        return False
    try:
        optax.tree_utils.tree_get(opt_state, "value")
        optax.tree_utils.tree_get(opt_state, "grad")
    except (KeyError, ValueError):
        return False
    return True


class FitHistory(eqx.Module):
    """Per-step record of `fit_friction`: `rms` (S,) the RMS position residual (m) and
    `coefficients` (S, P) the coefficients at each step, with `names` their names."""

    rms: np.ndarray
    coefficients: np.ndarray
    names: tuple[str, ...] = eqx.field(static=True)


class FitResult(eqx.Module):
    r"""What `fit_friction` found.

    **Fields:**

    - `friction`: the fitted friction law; `robot`: the robot with it.
    - `coefficients`: `{name: value}` of the fitted coefficients.
    - `rms`: the RMS position residual at the fit (m).
    - `standard_errors`: `{name: value}`, the Gauss–Newton standard errors
      $\sqrt{\mathrm{diag}(\hat\sigma^2 (J^TJ)^{-1})}$ with
      $\hat\sigma^2 = \|r\|^2/(m - p)$, or None when not requested.
    - `history`: a `FitHistory`.
    - `trajectory`: the rollout with the fitted friction, saved at the observation times.
    """

    friction: AbstractFriction
    robot: SnakeRobot
    coefficients: dict
    rms: float
    standard_errors: dict | None
    history: FitHistory
    trajectory: Trajectory


def fit_friction(
    robot: SnakeRobot,
    gait: AbstractGait,
    controller: AbstractController,
    ts,
    observed,
    *,
    observe: str = "cm",
    steps: int = 100,
    optimizer: optax.GradientTransformation | None = None,
    initial: AbstractFriction | Mapping[str, float] | None = None,
    xtol: float = 1e-9,
    standard_errors: bool = True,
    progress: bool = False,
    x0=None,
    t0=0.0,
    solver: diffrax.AbstractSolver | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    max_steps: int | None = None,
    adjoint: diffrax.AbstractAdjoint | None = None,
) -> FitResult:
    r"""Identify the friction coefficients from observed positions by least squares through
    the rollout.

    Minimises the mean squared position residual
    $\frac1m\sum_k |\hat{\mathbf r}_k(c) - \mathbf r_k|^2$ over the observed positions
    $\mathbf r_k$ (CM positions $\mathbf p(t)$, and/or link positions (2.11)) in the
    logarithms of the coefficients $c$ (so they stay positive), by a gradient-based optax
    optimiser, the gradient taken through the rollout in reverse mode. The friction law's
    class, its gravity and its smoothing are those of `robot.friction` (or `initial`);
    see `friction_coefficients` for which coefficients are fitted.

    The default optimiser is `optax.lbfgs()` (limited-memory BFGS with a zoom line
    search): the loss is a narrow curved valley, the overall friction scale being much
    less observable than the ratio $c_n/c_t$ that propels the robot, and the curvature
    information L-BFGS builds from successive gradients crosses it in about ten steps,
    where Adam's diagonal scaling needs hundreds.

    **Arguments:**

    - `robot`, `gait`, `controller`: the closed loop that produced the observations.
    - `ts`: the observation times (s), shape (T,), non-decreasing, in `[t0, ...]`.
    - `observed`: for `observe="cm"` the CM positions, (T, 2); for `"links"` the link
      positions as `(X, Y)` each (T, N) or one (T, N, 2) array; for `"both"` the pair
      `(cm, links)`.
    - `observe`: which positions were observed.
    - `steps`: the most optimiser steps.
    - `optimizer`: an optax optimiser (e.g. `optax.adam(0.05)`); default `optax.lbfgs()`.
    - `initial`: the first guess, a friction law of the robot's class or `{name: value}`;
      default the robot's own coefficients.
    - `xtol`: stop once a step changes no log-coefficient by more than this.
    - `standard_errors`: also compute the Gauss–Newton standard errors (one forward-mode
      Jacobian with `diffrax.ForwardMode`).
    - `progress`: show a tqdm progress bar.
    - `x0`, `t0`, `solver`, `rtol`, `atol`, `max_steps`, `adjoint`: the rollout, as for
      `jaxsnake.simulate` (tolerances tighter by default, so the solver's error stays
      well below the observations' noise).

    **Returns:** a `FitResult`.
    """
    if not isinstance(robot, SnakeRobot):
        raise TypeError(f"robot must be a SnakeRobot, got {type(robot).__name__}")
    if not isinstance(gait, AbstractGait):
        raise TypeError(f"gait must be a jaxsnake gait, got {type(gait).__name__}")
    if not isinstance(controller, AbstractController):
        raise TypeError(
            f"controller must be a jaxsnake controller, got {type(controller).__name__}"
        )
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    if isinstance(initial, AbstractFriction):
        robot = eqx.tree_at(lambda r: r.friction, robot, initial)
    elif initial is not None and not isinstance(initial, Mapping):
        raise TypeError(
            f"initial must be a friction law or a mapping of coefficients, got {initial!r}"
        )
    friction = robot.friction
    names = friction_coefficients(friction)
    start = {n: float(getattr(friction, n)) for n in names}
    if isinstance(initial, Mapping):
        unknown = sorted(set(initial) - set(names))
        if unknown:
            raise ValueError(
                f"initial names {unknown} that {type(friction).__name__} does not fit; it fits {list(names)}"
            )
        start.update({n: float(v) for n, v in initial.items()})
    for n, v in start.items():
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(
                f"initial {n} must be positive (the fit is in its logarithm), got {v!r}"
            )

    ts_np = np.atleast_1d(np.asarray(ts, float))
    if ts_np.ndim != 1 or ts_np.size < 2:
        raise ValueError(
            f"ts must be a 1-d array of at least two observation times, got {ts_np.shape}"
        )
    if not ts_np[-1] > float(t0):
        raise ValueError(f"ts must end after t0 = {float(t0)}")
    dtype = jnp.result_type(float)
    cm, links = _observation_arrays(observe, observed, robot.n_links, ts_np.size)
    target = jnp.asarray(
        np.concatenate([a.reshape(-1) for a in (cm, links) if a is not None]), dtype
    )
    rollout = _make_rollout(
        robot,
        controller,
        x0,
        1,
        t0,
        ts_np[-1],
        jnp.asarray(ts_np, dtype),
        solver,
        rtol,
        atol,
        max_steps,
        adjoint,
    )
    problem = _FitProblem(rollout, gait, target, names, cm is not None, links is not None)

    optimizer = _default_fit_optimizer() if optimizer is None else optimizer
    if not isinstance(optimizer, optax.GradientTransformation):
        raise TypeError(f"optimizer must be an optax GradientTransformation, got {optimizer!r}")
    log_c = jnp.log(jnp.asarray([start[n] for n in names], dtype))
    opt_state = _strong(optimizer.init(log_c))
    uses_value = _takes_value(optimizer, opt_state)

    rms_rows, coefficient_rows = [], []
    best = (np.inf, log_c)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, desc="fit", unit="step")
    try:
        for _ in range(steps):
            value, new_log_c, opt_state = _fit_step(
                log_c, opt_state, problem, optimizer, uses_value
            )
            value = float(value)
            if not math.isfinite(value):
                raise RuntimeError(
                    "fit_friction: the rollout failed at coefficients "
                    f"{dict(zip(names, np.exp(np.asarray(log_c)).tolist(), strict=True))}; "
                    "try a closer initial guess or another optimizer"
                )
            rms = math.sqrt(value)
            rms_rows.append(rms)
            coefficient_rows.append(np.exp(np.asarray(log_c)))
            if rms < best[0]:
                best = (rms, log_c)
            if bar is not None:
                bar.set_postfix(rms=f"{rms:.3g}")
                bar.update(1)
            change = float(jnp.max(jnp.abs(new_log_c - log_c)))
            log_c = new_log_c
            if not math.isfinite(change):
                break
            if change <= xtol:
                break
    finally:
        if bar is not None:
            bar.close()

    rms, log_c = best
    coefficients = jnp.exp(log_c)
    fitted = _with_coefficients(robot.friction, names, tuple(coefficients))
    errors = None
    if standard_errors:
        forward = eqx.tree_at(lambda p: p.rollout.options.adjoint, problem, diffrax.ForwardMode())
        r, jac, trajectory = _fit_jacobian(coefficients, forward)
        r, jac = np.asarray(r), np.asarray(jac)
        sigma2 = float(r @ r) / max(r.size - len(names), 1)
        try:
            covariance = sigma2 * np.linalg.inv(jac.T @ jac)
            errors = {n: float(np.sqrt(max(covariance[i, i], 0.0))) for i, n in enumerate(names)}
        except np.linalg.LinAlgError:
            errors = {n: math.inf for n in names}
    else:
        trajectory = _fit_trajectory(coefficients, problem)
    return FitResult(
        friction=fitted,
        robot=eqx.tree_at(lambda r: r.friction, robot, fitted),
        coefficients={n: float(c) for n, c in zip(names, np.asarray(coefficients), strict=True)},
        rms=float(rms),
        standard_errors=errors,
        history=FitHistory(np.asarray(rms_rows), np.stack(coefficient_rows), names),
        trajectory=trajectory,
    )


# ----------------------------------------------------------------------------------------
# The benchmark problems
# ----------------------------------------------------------------------------------------

BENCHMARK_PROBLEMS = ("G3", "G19")


def benchmark_problem(name: str = "G3"):
    r"""One of the two benchmark gait-optimisation problems, shared by the command line, the
    benchmark and the notebooks.

    Both: a robot of N = 10 links, half-length 0.07 m, mass 1 kg, viscous friction
    $c_t = 1$, $c_n = 10$ N s/m, tracked by `LinearisingPD(kp=20, kd=5)` from rest, straight.
    Maximise the average speed $v = |\mathbf p(20) - \mathbf p(10)| / 10$ subject to a mean
    absolute actuator power over [10, 20] s of at most 1 W.

    - `"G3"`: `LateralUndulation` with amplitude in [0, 1.2] rad, angular frequency in
      [0.5, 4] rad/s, phase shift in [0.1, 1.5] rad and offset fixed at 0 (3 parameters).
    - `"G19"`: `JointGait` with a per-joint amplitude in [0, 1.2] rad and a free phase per
      joint (9 + 9), one angular frequency in [0.5, 4] rad/s, offsets fixed at 0 (19
      parameters).

    **Returns:** `(robot, gait0, controller, objective, constraints, bounds)`, ready for
    `optimise_gait(robot, gait0, controller, objective, constraints=constraints,
    bounds=bounds, steps=...)`.
    """
    if name not in BENCHMARK_PROBLEMS:
        raise ValueError(f"problem must be one of {BENCHMARK_PROBLEMS}, got {name!r}")
    robot = SnakeRobot(10, 0.07, 1.0, ViscousFriction(1.0, 10.0))
    controller = LinearisingPD(20.0, 5.0)
    objective = AverageSpeed(10.0, 20.0)
    constraints = (MeanPowerLimit(1.0, 10.0, 20.0),)
    lateral = LateralUndulation(0.5, 1.5, 0.6, 0.0)
    if name == "G3":
        bounds = {
            "amplitude": (0.0, 1.2),
            "angular_frequency": (0.5, 4.0),
            "phase_shift": (0.1, 1.5),
            "offset": None,
        }
        return robot, lateral, controller, objective, constraints, bounds
    gait = JointGait.from_lateral_undulation(lateral, robot.n_links - 1)
    bounds = {"amplitudes": (0.0, 1.2), "angular_frequency": (0.5, 4.0), "offsets": None}
    return robot, gait, controller, objective, constraints, bounds


def rollout_metrics(robot, gait, controller, objective, constraints, **simulate_kwargs):
    """The objective and each constraint's $g$ for one gait, by `jaxsnake.simulate` at the
    terms' save times (for reports and checks).

    **Returns:** `(objective, constraints (C,), trajectory)`.
    """
    from ._simulate import simulate

    objective, constraints = _check_terms(objective, constraints)
    grid, t_end = _save_times((objective, *constraints), None, None)
    trajectory = simulate(robot, gait, controller, t_end, ts=grid, **simulate_kwargs)
    g = np.asarray([float(c(trajectory)) for c in constraints])
    return float(objective(trajectory)), g, trajectory
