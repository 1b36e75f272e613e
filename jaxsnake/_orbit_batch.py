r"""Periodic orbits of a batch of gaits in one compiled program: `periodic_orbits`.

Each gait of the batch settles from rest for a few periods, Newton's method then runs
inside the program (`jaxsnake._fixed_point.newton_fixed_point`, a `lax.while_loop`), and
the map's Jacobian at the fixed point gives the Floquet multipliers, as
`jaxsnake.periodic_orbit` does for one gait on the host. The batch is `vmap`ped, so that a
map of the multipliers over a grid of gaits (the stability of lateral undulation across
amplitude and phase shift, say) is one call.
"""

from __future__ import annotations

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._engine import check_controller, check_robot, drop_batch_axis
from ._fixed_point import FixedPointSetup, newton_fixed_point
from ._periodic import (
    DEFAULT_SETTLE_PERIODS,
    DEFAULT_SOLVE_ATOL,
    DEFAULT_SOLVE_RTOL,
    PeriodicOrbit,
    check_newton_settings,
    map_jacobian_and_ends,
    one_period,
)
from ._reductions import check_reducible, heading_frame_displacement, reduction_of
from ._solve_options import SolveOptions, resolve_options
from .gaits import AbstractGait

__all__ = ["periodic_orbits"]


@eqx.filter_jit
def _orbits(robot, gaits, controller, options, setup, settle_periods):
    def one(gait):
        reduction = reduction_of(robot, gait)
        x = jnp.zeros(2 * robot.n_links + 4)
        if settle_periods:
            x = one_period(robot, gait, controller, x, options, settle_periods).x[-1]
        start = reduction.reduce(x)
        r, _, steps = newton_fixed_point(gait, start, robot, controller, setup)
        finite = jnp.all(jnp.isfinite(r))
        # Where Newton found nothing (r is NaN) the map is evaluated at the start instead, and
        # masked below: a rollout from a NaN state would reject every step up to the step
        # budget, and under vmap the whole batch would wait for it.
        jacobian, (mapped, (end, work, absolute_work), success) = map_jacobian_and_ends(
            jnp.where(finite, r, start), robot, gait, controller, setup.options
        )
        multipliers = jnp.linalg.eigvals(jacobian)
        multipliers = multipliers[jnp.argsort(-jnp.abs(multipliers))]
        state = reduction.lift(r)
        converged = finite & success
        found = dict(
            state=state,
            reduced=r,
            displacement=heading_frame_displacement(robot.n_links, state, end),
            work=work,
            absolute_work=absolute_work,
            multipliers=multipliers,
            jacobian=jacobian,
            residual=jnp.max(jnp.abs(mapped - r)),
        )
        # What Newton found is NaN where it found no orbit (or the period's rollout failed
        # there), so that no measure of a gait without an orbit reads as one.
        found = {k: jnp.where(converged, v, jnp.nan) for k, v in found.items()}
        return dict(found, period=gait.period, newton_steps=steps, converged=converged)

    return eqx.filter_vmap(one)(gaits)


def periodic_orbits(
    robot,
    gaits: AbstractGait,
    controller,
    *,
    settle_periods: int = DEFAULT_SETTLE_PERIODS,
    tolerance: float = 1e-9,
    max_newton_steps: int = 20,
    options: SolveOptions | None = None,
) -> PeriodicOrbit:
    """The periodic orbits of a batch of gaits, in one compiled program.

    **Arguments:** the robot; `gaits`, a gait whose every array leaf leads with the batch
    B (`LateralUndulation(A, W, D, np.zeros_like(A))` for arrays of B values, as for
    `jaxsnake.sweep`), of time alone or steered as `periodic_orbit` allows; the controller;
    `settle_periods`, the periods simulated from rest before Newton starts (0 starts from
    rest itself); `tolerance`, Newton's test (the step and the residual within tolerance
    (1 + |r|) in every component of the reduced state); `max_newton_steps`; `options`, a
    `SolveOptions` for each period (tolerances 1e-10 and 1e-12 by default, as for
    `periodic_orbit`; the adjoint is forward mode, for the Jacobian).

    **Returns:** a `PeriodicOrbit` whose fields (but `robot`) lead with B, and so do its
    measures (`forward_velocity`, `spectral_radius`, ...). `converged` is False where
    Newton did not find the orbit within `max_newton_steps`, or the period's rollout
    failed; there, and only there, what Newton finds (`state`, `reduced`, `displacement`,
    `work`, `absolute_work`, `multipliers`, `jacobian`, `residual`) and the measures read
    from it are NaN, while `period` and `newton_steps` keep their values.

    **Raises:** `ValueError` as `periodic_orbit` for ground or gaits without the plane's
    symmetry, and for gait leaves that do not share one leading batch axis.
    """
    robot = check_robot(robot)
    controller = check_controller(controller)
    if not isinstance(gaits, AbstractGait):
        raise TypeError(
            f"gaits must be a jaxsnake gait with batched leaves, got {type(gaits).__name__}"
        )
    leaves = [leaf for leaf in jax.tree_util.tree_leaves(gaits) if eqx.is_array(leaf)]
    sizes = {leaf.shape[0] if leaf.ndim else None for leaf in leaves}
    if len(sizes) != 1 or None in sizes:
        raise ValueError(
            "gaits must hold a batch: every array leaf leading with the same batch size B, "
            f"got leaves of shapes {sorted({tuple(leaf.shape) for leaf in leaves})}"
        )
    check_reducible(robot, drop_batch_axis(gaits))
    check_newton_settings(settle_periods, max_newton_steps)
    if not (0.0 < float(tolerance) < 1.0):
        raise ValueError(f"tolerance must lie in (0, 1), got {tolerance!r}")
    periods = np.asarray(gaits.period, float)
    if not np.all(np.isfinite(periods) & (periods > 0)):
        raise ValueError(
            "every gait must be periodic with a finite period (a zero angular frequency?)"
        )
    options = SolveOptions() if options is None else options
    if not isinstance(options, SolveOptions):
        raise TypeError(f"options must be a SolveOptions, got {type(options).__name__}")
    longest = float(np.max(periods)) * max(settle_periods, 1)
    options = resolve_options(
        robot, controller, options, horizon=(0.0, longest),
        default_rtol=DEFAULT_SOLVE_RTOL, default_atol=DEFAULT_SOLVE_ATOL,
    )  # fmt: skip
    map_options = dataclasses.replace(options, adjoint=diffrax.ForwardMode())
    setup = FixedPointSetup(map_options, float(tolerance), max_newton_steps)
    fields = _orbits(robot, gaits, controller, options, setup, settle_periods)
    return PeriodicOrbit(**fields, robot=robot)
