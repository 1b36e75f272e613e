r"""Anderson acceleration of a fixed-point iteration, inside one compiled program.

For a map $\mathbf g$ with a fixed point $\mathbf r^* = \mathbf g(\mathbf r^*)$, plain
(Picard) iteration $\mathbf r_{k+1} = \mathbf g(\mathbf r_k)$ converges at the rate of
the Jacobian's largest eigenvalue, a gait's spectral radius $\rho$: $\lceil\log
\varepsilon / \log\rho\rceil$ periods to $\varepsilon$, what a plain rollout waits for.
Anderson acceleration (Anderson 1965; Walker and Ni, SIAM J. Numer. Anal. 49(4), 2011)
keeps the last $m$ iterates and their residuals $\mathbf f_k = \mathbf g(\mathbf r_k) -
\mathbf r_k$ and steps to the combination of them whose linearised residual is least:

$$\gamma = \arg\min_\gamma \|\mathbf f_k - \Delta\mathbf F_k\gamma\|_2, \qquad
\mathbf r_{k+1} = \mathbf g(\mathbf r_k) - \Delta\mathbf G_k\gamma,$$

with $\Delta\mathbf F_k$, $\Delta\mathbf G_k$ the differences of consecutive residuals and
map values. On a linear map it is equivalent to GMRES on $(\mathbf I - \mathbf J)\mathbf r
= \mathbf b$ (Walker and Ni), so it converges in about as many iterations as the map has
eigenvalues that matter, whatever their size: a gait whose slow settling comes from one
complex pair of multipliers near the unit circle is found in a handful of periods, with
no Jacobian. Each iteration costs one evaluation of the map.

The loop is a `lax.while_loop` over fixed-size histories, so that it compiles once, runs
without a return to Python per iteration (what a host loop of one-period rollouts pays in
dispatch), and can be `vmap`ped.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

__all__ = ["ANDERSON_DEPTH", "anderson_fixed_point"]

# The iterates kept: a gait's map has a few slow multipliers (a steering gait's cross-track
# and heading errors) and many fast ones, so a short history does.
ANDERSON_DEPTH = 6


def anderson_fixed_point(
    mapping: Callable,
    r0,
    *,
    rtol: float,
    atol: float,
    max_iterations: int,
    depth: int = ANDERSON_DEPTH,
    active=True,
):
    """The fixed point of `mapping` from `r0` by Anderson acceleration (traceable).

    `mapping(r) -> (g(r), aux)`. The test: the residual g(r) - r within atol + rtol |r| in
    every component (Newton's residual test in `jaxsnake.periodic_orbit`), at an iterate
    whose map was evaluated, so that its `aux` comes back with it. `active` False (a
    traced flag) runs no iteration at all, not even the first evaluation: under `vmap` the
    loop then costs nothing unless some member of the batch is active.

    **Returns:** `(r, aux, iterations, converged)`: the last iterate, the `aux` of its
    evaluation (zeros where none was made), the map evaluations, and whether the test
    passed (False also where an iterate stops being finite; the last finite one is
    returned).
    """
    r0 = jnp.asarray(r0)
    size = r0.shape[-1]
    history = jnp.zeros((depth + 1, size), r0.dtype)
    aux0 = jax.tree_util.tree_map(
        lambda leaf: jnp.zeros(leaf.shape, leaf.dtype), jax.eval_shape(lambda r: mapping(r)[1], r0)
    )

    def accelerated(r, g, maps, residuals, count):
        """The next iterate from the newest evaluation (r, g) and the histories."""
        maps = jnp.roll(maps, 1, axis=0).at[0].set(g)
        residuals = jnp.roll(residuals, 1, axis=0).at[0].set(g - r)
        # Column j is the difference of entries j and j + 1, valid where both are stored.
        valid = jnp.arange(depth) + 1 < jnp.minimum(count, depth + 1)
        d_residuals = jnp.where(valid[:, None], residuals[:-1] - residuals[1:], 0.0)
        d_maps = jnp.where(valid[:, None], maps[:-1] - maps[1:], 0.0)
        # Least squares by the pseudo-inverse: columns not yet stored are zero and drop out
        # as rank-deficient (and none stored gives gamma = 0, a plain step).
        gamma = jnp.linalg.pinv(d_residuals.T) @ residuals[0]
        return g - d_maps.T @ gamma, maps, residuals

    def searching(carry):
        *_, count, finite, converged = carry
        return active & ~converged & finite & (count < max_iterations)

    def iteration(carry):
        r, g, aux, maps, residuals, count, _, _ = carry
        # The first evaluation is at r0 itself; each later one at the accelerated iterate.
        stepped, stepped_maps, stepped_residuals = accelerated(r, g, maps, residuals, count)
        first = count == 0
        r_next = jnp.where(first, r, stepped)
        maps = jnp.where(first, maps, stepped_maps)
        residuals = jnp.where(first, residuals, stepped_residuals)
        g_next, aux_next = mapping(r_next)
        residual = g_next - r_next
        finite = jnp.all(jnp.isfinite(residual))
        converged = finite & jnp.all(jnp.abs(residual) < atol + rtol * jnp.abs(r_next))
        # A non-finite iterate stops the loop; the last finite one is kept.
        keep = lambda new, old: jnp.where(finite, new, old)
        r, g = keep(r_next, r), keep(g_next, g)
        aux = jax.tree_util.tree_map(keep, aux_next, aux)
        return r, g, aux, maps, residuals, count + 1, finite, converged

    start = (
        r0, jnp.zeros_like(r0), aux0, history, history,
        jnp.zeros((), int), jnp.ones((), bool), jnp.zeros((), bool),
    )  # fmt: skip
    r, _, aux, _, _, count, _, converged = jax.lax.while_loop(searching, iteration, start)
    return r, aux, count, converged
