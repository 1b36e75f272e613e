r"""The step's convex problem with smooth terms: a smoothed friction law in
`MoreauTimeStepping`.

A smoothed Coulomb law's link-frame force $f(v) = -mg\mu\tanh(v/\varepsilon)$ is minus the
derivative of the smooth convex dissipation $mg\mu\varepsilon\log\cosh(v/\varepsilon)$. It
is not piecewise quadratic, so the active-set walk of `jaxsnake._solvers.piecewise` cannot
minimise it alone; it takes it inside an outer Newton loop (a proximal Newton method):

1. at the iterate $\Delta\nu_k$, each smooth component's force is replaced by its tangent,
   $f(v_k) + f'(v_k)(v - v_k)$, a one-piece quadratic dissipation;
2. the walk minimises that model exactly, with the other components (joint torques,
   contacts) piecewise quadratic as they are: $\hat{\Delta\nu}$;
3. $\Delta\nu_{k+1} = \Delta\nu_k + t(\hat{\Delta\nu} - \Delta\nu_k)$, with $t = 1$ unless
   the true function rises before the model's minimiser. The function is convex along the
   line, so its slope there is non-decreasing, and $t$ is the slope's root found by the
   Illinois method: no dissipation needs to be evaluated, only forces.

Newton's model is exact to second order, so the loop converges quadratically once near
the minimiser, which the previous step's impulse usually is: two or three iterations.
It ends when no smooth component's velocity changes by more than `SMOOTH_TOLERANCE`, or
when the function's gradient says the iterate is about that close to the minimiser. The
minimiser's derivative is that of the optimality conditions on the final pieces with
the smooth forces' tangents at the minimiser, which is the exact derivative of the
discrete step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .piecewise import (
    Pieces,
    StepProblem,
    _concatenate_pieces,
    active_set_walk,
    at_minimiser,
    piece_force,
    piece_of,
    without_gradients,
)

__all__ = ["smooth_impulse"]

# The loop ends when no smooth component's velocity changes by more than this (m/s);
# Newton's last iteration then leaves an error far below it.
SMOOTH_TOLERANCE = 1e-10
MAX_NEWTON_ITERATIONS = 40
# The Illinois iterations for the slope's root along a step, where a full step would
# overshoot.
LINE_SEARCH_ITERATIONS = 4


def smooth_impulse(
    jac,
    free,
    smooth_force,
    n_smooth,
    pieces,
    metric,
    h,
    warm_start,
    stick_velocity,
    iterations,
    momentum=None,
):
    r"""The minimiser $\Delta\nu$ of the step's problem (`piecewise_impulse`) whose first
    `n_smooth` components have the smooth forces `smooth_force(v) -> (f, df/dv)` (each
    component's force depends on its own velocity alone and does not increase with it),
    and whose others have the piecewise-quadratic `pieces` (None when there are none).

    The arguments and the result are those of `jaxsnake._solvers.piecewise.piecewise_impulse`;
    `iterations` bounds each walk. `converged` is False where the Newton loop or a walk did
    not end.
    """
    n = len(jac)

    def linearised(x, jac, free, smooth_force, pieces, metric, momentum, h):
        # The problem whose smooth components are replaced by their tangents at x.
        v = free[:n_smooth] + sum(jac[a][:n_smooth] * x[a] for a in range(n))
        f, df = smooth_force(v)
        inf = jnp.full_like(f, jnp.inf)
        zero = jnp.zeros_like(f)
        tangent = Pieces(
            lo=-inf, hi=inf, offset=f - df * v, slope=df, outer_mean=zero, outer_half=zero
        )
        every = tangent if pieces is None else _concatenate_pieces(tangent, pieces)
        return StepProblem(jac, free, every, metric, momentum, h)

    frozen = without_gradients((jac, free, pieces, metric, momentum, h))
    frozen_jac, frozen_free, frozen_pieces, frozen_metric, frozen_momentum, frozen_h = frozen
    frozen_force = lambda v: jax.tree_util.tree_map(jax.lax.stop_gradient, smooth_force(v))

    def model(x):
        return linearised(
            x,
            frozen_jac,
            frozen_free,
            frozen_force,
            frozen_pieces,
            frozen_metric,
            frozen_momentum,
            frozen_h,
        )

    def true_gradient(problem, x):
        # The true function's gradient at x: the smooth forces exact, the others on the
        # pieces their velocities lie on.
        v = problem.velocity(x)
        f = frozen_force(v[:n_smooth])[0]
        if frozen_pieces is not None:
            v_rest = v[n_smooth:]
            f = jnp.concatenate(
                [f, piece_force(frozen_pieces, v_rest, piece_of(frozen_pieces, v_rest))]
            )
        return jnp.stack(problem.gradient(x, f))

    def line_search(problem, x, d, slope0, slope1):
        # The root of the slope along d in (0, 1), where it changes sign, by the Illinois
        # method; the slope is non-decreasing, the function being convex.
        lo, f_lo = jnp.zeros_like(slope0), slope0
        hi, f_hi = jnp.ones_like(slope0), slope1
        side = jnp.zeros(slope0.shape, jnp.int32)
        t = hi
        for _ in range(LINE_SEARCH_ITERATIONS):
            gap = f_hi - f_lo
            t = (lo * f_hi - hi * f_lo) / jnp.where(gap == 0, 1.0, gap)
            t = jnp.clip(t, lo, hi)
            f_t = jnp.sum(d * true_gradient(problem, x + t * d), axis=0)
            above = f_t > 0
            f_lo = jnp.where(above & (side == 1), 0.5 * f_lo, f_lo)
            f_hi = jnp.where(~above & (side == -1), 0.5 * f_hi, f_hi)
            hi, f_hi = jnp.where(above, t, hi), jnp.where(above, f_t, f_hi)
            lo, f_lo = jnp.where(above, lo, t), jnp.where(above, f_lo, f_t)
            side = jnp.where(above, 1, -1)
        return t

    # The function's curvature is at least the mass matrix's, so a gradient entry this
    # small against its unknown's mass (kg, or kg m^2 for an angle) is a velocity error of
    # about SMOOTH_TOLERANCE: the minimiser, with no confirming iteration.
    if isinstance(frozen_metric, tuple):
        masses = jnp.stack([jnp.broadcast_to(m, free.shape[1:]) for m in frozen_metric])
    else:
        masses = jnp.stack([frozen_metric[a, a] for a in range(n)])
    gradient_tolerance = SMOOTH_TOLERANCE * masses

    def newton(carry):
        i, x, gradient, modes, done, walked = carry
        problem = model(x)
        if frozen_pieces is None:
            # One quadratic: its minimiser is one Newton step away, with no walk.
            modes_hat, ended = jnp.zeros_like(modes), jnp.ones_like(done)
            d = problem.newton_step(x, problem.velocity(x), modes_hat)
        else:
            x_hat, modes_hat, ended = active_set_walk(
                problem, (x, modes), stick_velocity, iterations
            )
            d = x_hat - x
        d = jnp.where(done, 0.0, d)
        slope0 = jnp.sum(d * gradient, axis=0)
        gradient1 = true_gradient(problem, x + d)
        slope1 = jnp.sum(d * gradient1, axis=0)
        overshoots = (slope0 < 0) & (slope1 > 0)

        def searched():
            t = jnp.where(overshoots, line_search(problem, x, d, slope0, slope1), 1.0)
            return t, jnp.where(overshoots, true_gradient(problem, x + t * d), gradient1)

        t, gradient = jax.lax.cond(
            jnp.any(overshoots), searched, lambda: (jnp.ones_like(slope0), gradient1)
        )
        change = problem.direction_velocity(t * d)[:n_smooth]
        x = x + t * d
        modes = jnp.where(done, modes, modes_hat)
        walked = jnp.where(done, walked, ended)
        done = (
            done
            | (jnp.max(jnp.abs(change), axis=0) <= SMOOTH_TOLERANCE)
            | jnp.all(jnp.abs(gradient) <= gradient_tolerance, axis=0)
        )
        return i + 1, x, gradient, modes, done, walked

    def running(carry):
        i, _, _, _, done, _ = carry
        return (i < MAX_NEWTON_ITERATIONS) & ~jnp.all(done)

    x0, modes0 = jax.lax.stop_gradient(warm_start)
    start = jnp.zeros(free.shape[1:], bool)
    carry = (0, x0, true_gradient(model(x0), x0), modes0, start, start)
    _, x, _, modes, done, walked = jax.lax.while_loop(running, newton, carry)

    # The derivative: the optimality conditions at the minimiser, with the smooth forces'
    # tangents taken there (the minimiser held, everything else differentiable).
    # Every smooth component lies on its tangent's one piece, even where no iteration ran.
    x = jax.lax.stop_gradient(x)
    modes = modes.at[:n_smooth].set(0)
    problem = linearised(x, jac, free, smooth_force, pieces, metric, momentum, h)
    impulse, force = at_minimiser(problem, x, modes)
    return impulse, force, modes, done & walked
