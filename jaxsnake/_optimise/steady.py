r"""Objectives and constraints on a gait's periodic orbit, differentiated through the
fixed point by the implicit function theorem.

A steady term (`SteadyVelocity`, `SteadyCostOfTransport`, `SteadyPowerLimit`) reads one
period of motion *on the orbit*, not a window of a long rollout after its transient: for
each gait the optimisers evaluate, `SteadyRollout` finds the fixed point
$\mathbf r^*(\vartheta) = \mathbf P(\mathbf r^*, \vartheta)$ of the one-period map of the
reduced state (`jaxsnake._periodic`; $\vartheta$ the gait's parameters) by Newton's
method from the state after a few periods from rest, and integrates one period from it.

**The gradient** goes through the fixed point by the implicit function theorem
(`jaxsnake._fixed_point`), so the steady terms serve reverse mode (`jax.grad`, Adam,
SLSQP's `jax.jacrev`) and forward mode alike, whatever adjoint the measured period's
rollout uses; the settling periods and Newton's iterates carry no gradient.

**The cost.** An evaluation integrates `SETTLE_PERIODS` periods, then one period with
$2N+1$ tangents per Newton step (a warm start from the settled state converges in one or
two), one with a tangent per gait parameter, and the measured period. Where a gait settles
within a few periods (lateral undulation under `LinearisingPD`, whose shape relaxes as
$e^{\lambda T}$), a fixed horizon of whole periods measures the same speed, often for
less; where it settles slowly (a multiplier near 1: exact Coulomb ground at some gaits,
path following), the steady terms measure what no fixed horizon does.
"""

from __future__ import annotations

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._checks import as_flag, as_float_array, check_positive, check_scalar
from .._engine import add_batch_axis, drop_batch_axis, initial_state
from .._fixed_point import FixedPointSetup, fixed_point
from .._period_map import one_period
from .._reductions import check_reducible, heading_frame_displacement, reduction_of
from .._solve_options import SolveOptions, resolve_options
from .._trajectory import STANDARD_GRAVITY, Trajectory
from ..control import AbstractController
from ..robot import SnakeRobot
from .constraints import AbstractConstraint
from .objectives import AbstractObjective, _ScaledObjective, _SumObjective

__all__ = [
    "SteadyCostOfTransport",
    "SteadyPowerLimit",
    "SteadyRollout",
    "SteadyVelocity",
    "is_steady",
    "make_steady_rollout",
    "steady_terms",
]

# Periods simulated from rest before Newton starts, and Newton's test: its step and its
# residual within NEWTON_TOLERANCE (1 + |r|) in every component of the reduced state.
SETTLE_PERIODS = 3
NEWTON_TOLERANCE = 1e-7
MAX_NEWTON_STEPS = 10
# The period map's tolerances when the options leave them out: an order below Newton's,
# so that the map is smooth at the scale Newton resolves.
DEFAULT_TOLERANCES = (1e-8, 1e-10)
# The step budget covers periods up to this many times the start gait's.
PERIOD_HEADROOM = 4.0


class _SteadyTerm:
    """Marks a term read from one period on the orbit (see `is_steady`)."""

    steady = True

    @property
    def times(self) -> tuple[float, ...]:
        return ()


def is_steady(term) -> bool:
    """Whether `term` (an objective, a sum or scaling of them, or a constraint) is read on
    the periodic orbit."""
    if isinstance(term, _SumObjective):
        flags = {is_steady(t) for t in term.terms}
        if len(flags) > 1:
            raise ValueError(
                "an objective cannot add steady terms (read on the periodic orbit) to terms "
                "read over a window of a rollout"
            )
        return flags.pop()
    if isinstance(term, _ScaledObjective):
        return is_steady(term.term)
    return bool(getattr(term, "steady", False))


def steady_terms(objective, constraints) -> bool:
    """Whether the terms are read on the periodic orbit (all of them) or over windows of a
    rollout (none of them); a ValueError for a mixture."""
    flags = {is_steady(term) for term in (objective, *constraints)}
    if len(flags) > 1:
        raise ValueError(
            "the objective and the constraints must all be steady (SteadyVelocity, "
            "SteadyPowerLimit, ...: read on the periodic orbit) or all read over windows of "
            "a rollout (AverageSpeed, MeanPowerLimit, ...), not a mixture"
        )
    return flags.pop()


def _period_of(trajectory: Trajectory) -> Array:
    return trajectory.ts[-1] - trajectory.ts[0]


class SteadyVelocity(_SteadyTerm, AbstractObjective):
    r"""The steady average forward velocity (m/s): the CM's displacement over one period
    of the periodic orbit, along the heading $\bar\theta$ (2.2) at the period's start,
    divided by the period; `PeriodicOrbit.forward_velocity`, with its gradient through
    the fixed point."""

    def __call__(self, trajectory):
        n = trajectory.n_links
        shift = heading_frame_displacement(n, trajectory.x[0], trajectory.x[-1])
        return shift[0] / _period_of(trajectory)


class SteadyCostOfTransport(_SteadyTerm, AbstractObjective):
    r"""The steady cost of transport $E/(Nmg\,d)$ over one period of the orbit: actuator
    energy per weight and CM distance (`PeriodicOrbit.cost_of_transport`). Lower is
    better, so maximise its negative: `objective=-SteadyCostOfTransport()`.

    **Arguments:** `absolute` (default True): the absolute energy $\int\sum_i|u_i\dot
    \phi_i|\,dt$, or (False) the net work, which on exact Coulomb ground is the usable one
    (see `MeanPowerLimit`); `gravity` (m/s²).
    """

    absolute: bool = eqx.field(static=True)
    gravity: float = eqx.field(static=True)

    def __init__(self, *, absolute=True, gravity=STANDARD_GRAVITY):
        checked = as_float_array("gravity", gravity)
        check_scalar("gravity", checked)
        check_positive("gravity", checked)
        self.absolute, self.gravity = as_flag("absolute", absolute), float(checked)

    def __call__(self, trajectory):
        work = trajectory.absolute_work if self.absolute else trajectory.work
        distance = jnp.linalg.norm(trajectory.position[-1] - trajectory.position[0])
        weight = trajectory.robot.total_mass * self.gravity
        return (work[-1] - work[0]) / (weight * distance)


class SteadyPowerLimit(_SteadyTerm, AbstractConstraint):
    r"""The steady mean actuator power over one period of the orbit at most `max_power`
    (W): absolute by default, net with `absolute=False` (as `MeanPowerLimit`, whose
    remarks on exact Coulomb ground apply)."""

    max_power: Float[Array, ""]
    absolute: bool = eqx.field(static=True, default=True)

    def __init__(self, max_power, *, absolute=True):
        self.max_power = as_float_array("max_power", max_power)
        self.absolute = as_flag("absolute", absolute)

    def __check_init__(self):
        check_scalar("max_power", self.max_power)
        check_positive("max_power", self.max_power)

    def value(self, trajectory):
        work = trajectory.absolute_work if self.absolute else trajectory.work
        return (work[-1] - work[0]) / _period_of(trajectory)

    @property
    def limit(self):
        return self.max_power


class SteadyRollout(eqx.Module):
    """One period on each start gait's periodic orbit, batched over the starts: what the
    optimisers call in place of `Rollout` when the terms are steady (`is_steady`).

    Calling it with a batch of gaits gives a batched `Trajectory` of one period each,
    saved at its ends, whose `success` is False where the orbit was not found.
    """

    robot: SnakeRobot
    controller: AbstractController
    x0: Array
    options: SolveOptions
    map_options: SolveOptions

    @property
    def batch(self) -> int:
        return self.x0.shape[0]

    def __call__(self, gait, robot: SnakeRobot | None = None) -> Trajectory:
        robot = self.robot if robot is None else robot
        setup = FixedPointSetup(self.map_options, NEWTON_TOLERANCE, MAX_NEWTON_STEPS)

        def one_start(gait, x0):
            reduction = reduction_of(robot, gait)
            frozen = jax.lax.stop_gradient(gait)
            settled = one_period(robot, frozen, self.controller, x0, self.options, SETTLE_PERIODS)
            r0 = jax.lax.stop_gradient(reduction.reduce(settled.x[-1]))
            r = fixed_point(gait, r0, robot, self.controller, setup=setup)
            trajectory = one_period(robot, gait, self.controller, reduction.lift(r), self.options)
            found = settled.success & jnp.all(jnp.isfinite(r))
            return eqx.tree_at(lambda t: t.success, trajectory, trajectory.success & found)

        if self.batch == 1:
            # One start: no vmap, whose tracing of the solves would cost more than it saves.
            return add_batch_axis(one_start(drop_batch_axis(gait), self.x0[0]))
        return eqx.filter_vmap(one_start)(gait, self.x0)


def make_steady_rollout(robot, gait, controller, x0, batch, options: SolveOptions) -> SteadyRollout:
    """The `SteadyRollout` of B = `batch` starts from `x0` (default at rest), the period
    map integrated as `options` (fields left out filled in; the tolerances by
    `DEFAULT_TOLERANCES`; the budget for periods up to `PERIOD_HEADROOM` times `gait`'s,
    over the settling periods)."""
    check_reducible(robot, gait)
    period = float(gait.period)
    dtype = jnp.result_type(float)
    x0 = initial_state(robot, x0, dtype)
    x0 = jnp.broadcast_to(x0, (batch,) + x0.shape)
    horizon = (0.0, PERIOD_HEADROOM * SETTLE_PERIODS * period)
    options = resolve_options(
        robot, controller, options, horizon=horizon,
        default_rtol=DEFAULT_TOLERANCES[0], default_atol=DEFAULT_TOLERANCES[1],
    )  # fmt: skip
    map_options = dataclasses.replace(options, adjoint=diffrax.ForwardMode())
    return SteadyRollout(robot, controller, x0, options, map_options)
