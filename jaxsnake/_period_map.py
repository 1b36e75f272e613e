"""The one-period map of a gait's reduced state (`jaxsnake._reductions`), traceable: the
rollout over a period, the map, and the map with its forward-mode Jacobian, which
`jaxsnake.periodic_orbit`, `jaxsnake.periodic_orbits` and the steady objectives share."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from ._engine import add_batch_axis, drop_batch_axis, integrate
from ._reductions import reduction_of
from ._solve_options import SolveOptions
from ._trajectory import Trajectory

__all__ = ["map_and_ends", "map_jacobian_and_ends", "one_period", "period_map"]


def one_period(robot, gait, controller, x, options: SolveOptions, periods=1) -> Trajectory:
    """`periods` gait periods from the state `x` at t = 0, saved at both ends (one rollout,
    unbatched); the period may be traced. `options` are resolved (`resolve_options`), with
    a step budget that covers the horizon. Its states, work and success are read; its
    torques `u` are not evaluated (NaN), unless the solver carries them."""
    t1 = periods * gait.period
    ts = jnp.stack([0.0 * t1, t1])
    trajectory = integrate(
        add_batch_axis(robot), add_batch_axis(gait), add_batch_axis(controller), x[None],
        jnp.zeros((), x.dtype), t1, ts, options, throw=False, torques=False,
    )  # fmt: skip
    return drop_batch_axis(trajectory)


def period_map(robot, gait, controller, options: SolveOptions) -> Callable:
    """The one-period map of the reduced state, `r -> P(r)` (traceable)."""
    reduction = reduction_of(robot, gait)

    def mapped(r):
        return reduction.reduce(
            one_period(robot, gait, controller, reduction.lift(r), options).x[-1]
        )

    return mapped


def map_and_ends(r, robot, gait, controller, options):
    """The period map at `r`, without the Jacobian: one period's plain rollout, and its end
    state, net and absolute work and success (traceable)."""
    reduction = reduction_of(robot, gait)
    trajectory = one_period(robot, gait, controller, reduction.lift(r), options)
    ends = (trajectory.x[-1], trajectory.work[-1], trajectory.absolute_work[-1])
    return reduction.reduce(trajectory.x[-1]), ends, trajectory.success


def map_jacobian_and_ends(r, robot, gait, controller, options):
    """The period map at `r`, its Jacobian (forward mode, one tangent a component of `r`)
    and, as `map_and_ends`, the map, the rollout's ends and success (traceable)."""

    def with_ends(r):
        reduced, ends, success = map_and_ends(r, robot, gait, controller, options)
        return reduced, (reduced, ends, success)

    return jax.jacfwd(with_ends, has_aux=True)(r)
