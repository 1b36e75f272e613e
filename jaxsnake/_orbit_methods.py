r"""How `jaxsnake.periodic_orbit` solves $\mathbf P(\mathbf r) = \mathbf r$ for a gait's
reduced state: Newton's method with chord steps, or Anderson acceleration.

- **`"newton"`** (the default): Newton's method with the exact Jacobian of the period map
  (forward mode, a tangent per reduced coordinate), on the host. The steps are chord
  steps: the Jacobian is kept while the residual shrinks by the given contraction a step,
  and a chord step costs one plain period. It converges quadratically from near the orbit
  whatever the multipliers, unstable orbits included.
- **`"anderson"`**: Anderson acceleration of the plain iteration, inside one compiled
  program (`jaxsnake._anderson`): no Jacobian at all, one plain period an iteration. A gait
  that settles slowly because of a few multipliers near the unit circle (a steering gait's
  ringing cross-track offset) is found in about as many periods as it has such
  multipliers plus a few, where a plain rollout waits $\log\varepsilon/\log\rho$ periods.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._anderson import anderson_fixed_point
from ._period_map import map_and_ends

__all__ = ["METHOD_NAMES", "anderson_orbit", "chord_newton"]

METHOD_NAMES = {"newton": "Newton's method", "anderson": "Anderson acceleration"}


def _newton_step(jacobian, residual, newton_steps: int):
    """Newton's step on P(r) - r = 0: the solution of (J - I) s = -(P(r) - r).

    **Raises:** `RuntimeError`, saying why, where the Jacobian is not finite or J - I is
    singular (a multiplier of exactly 1: a direction in which the period map is neutral).
    """
    if not (np.all(np.isfinite(jacobian)) and np.all(np.isfinite(residual))):
        raise RuntimeError(
            f"periodic_orbit: the period map or its Jacobian is not finite at Newton step "
            f"{newton_steps}; the gait may not settle to a periodic orbit from this start"
        )
    try:
        return np.linalg.solve(jacobian - np.eye(residual.size), -residual)
    except np.linalg.LinAlgError:
        raise RuntimeError(
            f"periodic_orbit: at Newton step {newton_steps} the period map's Jacobian has a "
            "multiplier of exactly 1 (J - I is singular), so Newton's step is undefined: "
            "the period map has a neutral direction there, as when a steering gait does not "
            "feed its error back (gain 0, or its offset held at max_offset); give the gait "
            "a gain, or start nearer its orbit (settle_periods, x0)"
        ) from None


def chord_newton(
    map_at: Callable,
    map_only: Callable,
    r0,
    *,
    contraction: float,
    rtol: float,
    atol: float,
    max_steps: int,
):
    """Newton on P(r) - r = 0 from `r0`, on the host, with optimistix.Newton's test: the
    step and the residual both within atol + rtol |r| in every component.

    `map_at(r) -> (P(r), J, ends)` and `map_only(r) -> (P(r), ends)`. Written here rather
    than through optimistix.root_find, which compiles its own loop around the Jacobian: the
    multipliers at the end would then need a second compilation of the forward-mode
    rollout, the costliest program of the solve. The Jacobian is kept from step to step
    while the residual shrinks by at least `contraction` a step (chord steps, one plain
    period each); a slower step takes it afresh.

    **Returns:** `(r, steps, jacobians)`, with r None where Newton did not converge.
    """
    r = np.asarray(r0)
    steps, jacobian, last, jacobians = 0, None, np.inf, 0
    while steps < max_steps:
        steps += 1
        if jacobian is None:
            mapped, jacobian, _ = map_at(r)
            jacobians += 1
        else:
            mapped = map_only(r)[0]
        residual = mapped - r
        scale = atol + rtol * np.abs(r)
        size = float(np.max(np.abs(residual))) if np.all(np.isfinite(residual)) else np.inf
        within = np.all(np.abs(residual) < scale)
        if steps > 1 and size > contraction * last and not within:
            # Too slow a contraction for the kept Jacobian: take it afresh here.
            mapped, jacobian, _ = map_at(r)
            jacobians += 1
            residual = mapped - r
        last = size
        step = _newton_step(jacobian, residual, steps)
        r = r + step
        if not np.all(np.isfinite(r)):
            break
        if np.max(np.abs(step) / scale) < 1 and np.max(np.abs(residual) / scale) < 1:
            return r, steps, jacobians
    return None, steps, jacobians


@eqx.filter_jit
def _anderson(r0, robot, gait, controller, options, rtol, atol, max_steps):
    def mapping(r):
        mapped, ends, success = map_and_ends(r, robot, gait, controller, options)
        # A failed period's rollout stops the iteration as a non-finite map would.
        return jnp.where(success, mapped, jnp.nan), (mapped, ends)

    return anderson_fixed_point(mapping, r0, rtol=rtol, atol=atol, max_iterations=max_steps)


def anderson_orbit(r0, robot, gait, controller, options, *, rtol, atol, max_steps):
    """Anderson acceleration of the period map from `r0`, in one compiled program.

    **Returns:** `(r, (P(r), ends), iterations)`, with r None where it did not converge
    within `max_steps` map evaluations.
    """
    r, aux, iterations, converged = _anderson(
        jnp.asarray(r0), robot, gait, controller, options, rtol, atol, max_steps
    )
    return (np.asarray(r) if bool(converged) else None), aux, int(iterations)
