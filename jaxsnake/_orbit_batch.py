r"""Periodic orbits of a batch of gaits in one compiled program: `periodic_orbits`.

Each gait of the batch settles from rest for a few periods, Newton's method then runs
inside the program (a `lax.while_loop` over the whole batch), and the map's Jacobian at
the fixed point gives the Floquet multipliers, as `jaxsnake.periodic_orbit` does for one
gait on the host. Each period's rollout is `vmap`ped over the batch, so that a map of the
multipliers over a grid of gaits (the stability of lateral undulation across amplitude and
phase shift, say) is one call.

**Chord steps, batch-wide.** As in `periodic_orbit`, Newton's steps keep each gait's
Jacobian while its residual shrinks by `_periodic.CHORD_CONTRACTION` a step, and a step then costs
one plain period. Inside a vmapped loop a per-gait choice between the plain period and the
forward-mode one would run both (`lax.cond` under `vmap` is a select), so the loop runs
outside the `vmap`: a step integrates the batch's plain period, and only where some gait's
contraction was too slow does it integrate the batch's Jacobian as well, kept for those
gaits alone.
"""

from __future__ import annotations

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._engine import check_controller, check_robot, drop_batch_axis
from ._fixed_point import FixedPointSetup
from ._period_map import map_jacobian_and_ends, one_period, period_map
from ._periodic import (
    CHORD_CONTRACTION,
    DEFAULT_SETTLE_PERIODS,
    DEFAULT_SOLVE_ATOL,
    DEFAULT_SOLVE_RTOL,
    PeriodicOrbit,
    check_newton_settings,
)
from ._reductions import check_reducible, heading_frame_displacement, reduction_of
from ._solve_options import SolveOptions, resolve_options
from .gaits import AbstractGait

__all__ = ["periodic_orbits"]


def _chord_newton(robot, gaits, controller, starts, setup: FixedPointSetup):
    """Newton's method with chord steps on P(r) - r = 0 for every gait of the batch at
    once (traceable): the fixed points (NaN where Newton did not find one within
    `setup.max_steps` steps; its test, the step and the residual within `setup.tolerance`
    (1 + |r|) in every component), each gait's steps and the Jacobians they took."""

    def plain(gait, r):
        return period_map(robot, gait, controller, setup.options)(r)

    def with_jacobian(gait, r):
        mapped = period_map(robot, gait, controller, setup.options)
        return jax.jacfwd(lambda r: (mapped(r),) * 2, has_aux=True)(r)

    plain_of_batch = eqx.filter_vmap(plain)
    jacobian_of_batch = eqx.filter_vmap(with_jacobian)
    eye = jnp.eye(starts.shape[-1], dtype=starts.dtype)

    def active_of(r, steps, converged):
        finite = jnp.all(jnp.isfinite(r), -1)
        return ~converged & finite & (steps < setup.max_steps)

    def newton(r, mapped, jacobian, steps, converged, active):
        """One step for the `active` gaits; the others are kept as they are."""
        residual = mapped - r
        step = jnp.linalg.solve(jacobian - eye, -residual[..., None])[..., 0]
        scale = setup.tolerance * (1.0 + jnp.abs(r))
        within = jnp.all(jnp.abs(step) < scale, -1) & jnp.all(jnp.abs(residual) < scale, -1)
        size = jnp.max(jnp.abs(residual), -1)
        r = jnp.where(active[:, None], r + step, r)
        return r, size, steps + active, converged | (active & within)

    def searching(carry):
        r, _, _, steps, converged, _ = carry
        return jnp.any(active_of(r, steps, converged))

    def chord_step(carry):
        r, jacobian, last, steps, converged, jacobians = carry
        active = active_of(r, steps, converged)
        # An iterate that is no longer finite (it stops) is mapped from its start instead:
        # a rollout from a NaN state would reject every step up to its budget, and the
        # whole batch would wait for it.
        r_safe = jnp.where(jnp.all(jnp.isfinite(r), -1)[:, None], r, starts)
        mapped = plain_of_batch(gaits, r_safe)
        residual = mapped - r_safe
        within = jnp.all(jnp.abs(residual) < setup.tolerance * (1.0 + jnp.abs(r_safe)), -1)
        stale = active & ~within & (jnp.max(jnp.abs(residual), -1) > setup.chord_contraction * last)

        def refresh():
            fresh, fresh_mapped = jacobian_of_batch(gaits, r_safe)
            return (
                jnp.where(stale[:, None, None], fresh, jacobian),
                jnp.where(stale[:, None], fresh_mapped, mapped),
            )

        jacobian, mapped = jax.lax.cond(jnp.any(stale), refresh, lambda: (jacobian, mapped))
        stepped, size, steps, converged = newton(r_safe, mapped, jacobian, steps, converged, active)
        r = jnp.where(active[:, None], stepped, r)
        return r, jacobian, size, steps, converged, jacobians + stale

    # The first step takes every gait's Jacobian; the loop keeps them while they serve.
    batch = starts.shape[0]
    jacobian, mapped = jacobian_of_batch(gaits, starts)
    steps, converged = jnp.zeros(batch, int), jnp.zeros(batch, bool)
    active = active_of(starts, steps, converged)
    r, last, steps, converged = newton(starts, mapped, jacobian, steps, converged, active)
    jacobians = active.astype(int)
    r, _, _, steps, converged, jacobians = jax.lax.while_loop(
        searching, chord_step, (r, jacobian, last, steps, converged, jacobians)
    )
    found = converged & jnp.all(jnp.isfinite(r), -1)
    return jnp.where(found[:, None], r, jnp.nan), steps, jacobians, found


@eqx.filter_jit
def _orbits(robot, gaits, controller, options, setup, settle: bool, settle_periods):
    """The batch's orbits; `settle` (static) whether to settle from rest first, over
    `settle_periods` (an array leaf: another count compiles nothing again)."""

    def settle_from_rest(gait):
        reduction = reduction_of(robot, gait)
        x = jnp.zeros(2 * robot.n_links + 4)
        if settle:
            x = one_period(robot, gait, controller, x, options, settle_periods).x[-1]
        return reduction.reduce(x)

    starts = eqx.filter_vmap(settle_from_rest)(gaits)
    fixed_points, steps, jacobians, found = _chord_newton(robot, gaits, controller, starts, setup)

    def measure(gait, r, start, found):
        reduction = reduction_of(robot, gait)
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
        converged = found & finite & success
        measured = dict(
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
        measured = {k: jnp.where(converged, v, jnp.nan) for k, v in measured.items()}
        return dict(measured, period=gait.period, converged=converged)

    fields = eqx.filter_vmap(measure)(gaits, fixed_points, starts, found)
    return dict(fields, newton_steps=steps, jacobians=jacobians)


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
    measures (`forward_velocity`, `spectral_radius`, ...). Newton's steps are chord steps,
    batch-wide (module docstring); `jacobians` counts, per gait, the Jacobians its steps
    used. `converged` is False where Newton did not find the orbit within
    `max_newton_steps`, or the period's rollout failed; there, and only there, what Newton
    finds (`state`, `reduced`, `displacement`, `work`, `absolute_work`, `multipliers`,
    `jacobian`, `residual`) and the measures read from it are NaN, while `period`,
    `newton_steps` and `jacobians` keep their values.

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
    contraction = jnp.asarray(CHORD_CONTRACTION, float)
    setup = FixedPointSetup(map_options, float(tolerance), max_newton_steps, contraction)
    fields = _orbits(
        robot, gaits, controller, options, setup, settle_periods > 0, jnp.asarray(settle_periods)
    )
    return PeriodicOrbit(**fields, robot=robot)
