r"""The fixed point of a gait's period map inside a compiled program, and its derivative.

`newton_fixed_point` runs Newton's method on $\mathbf P(\mathbf r) - \mathbf r = 0$ for
the reduced state (`jaxsnake._reductions`) as a `lax.while_loop`, each step one period
with $2N+1$ forward-mode tangents (`jaxsnake._period_map.period_map`), so that it can sit
inside an objective (`jaxsnake._optimise.steady`) and be vmapped over its starts. Where
Newton does not converge, Anderson acceleration of the plain map takes over
(`jaxsnake._anderson`): on exact ground the scheme's period map is piecewise smooth, and
Newton's full steps can cycle between its pieces where the plain iteration, accelerated,
follows the orbit's contraction.

`fixed_point` is that solve, differentiable in the gait. Its derivative is that of the
implicit function theorem,

$$\frac{\partial\mathbf r^*}{\partial\vartheta} = (\mathbf I - \mathbf J)^{-1}
\frac{\partial\mathbf P}{\partial\vartheta}, \qquad \mathbf J =
\frac{\partial\mathbf P}{\partial\mathbf r}\Big|_{\mathbf r^*},$$

with $\mathbf J$ the Jacobian Newton's last step already computed and
$\partial\mathbf P/\partial\vartheta$ one more forward-mode Jacobian, one tangent per
entry of each differentiated gait leaf. Only the linear map $\dot\vartheta \mapsto
(\mathbf I - \mathbf J)^{-1}(\partial\mathbf P/\partial\vartheta)\,\dot\vartheta$ meets
the tangents, so JAX transposes it: reverse mode works as well as forward mode, whatever
adjoint the rest of the program uses. The path to the fixed point (Newton's iterates, and
wherever its start came from) carries no gradient: the orbit does not depend on it.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu

from ._anderson import anderson_fixed_point
from ._period_map import period_map
from ._solve_options import SolveOptions

__all__ = ["FixedPointSetup", "fixed_point", "newton_fixed_point"]

# Anderson acceleration's map evaluations where Newton did not converge.
ANDERSON_FALLBACK_ITERATIONS = 100


class FixedPointSetup(eqx.Module):
    """What the fixed point's solve holds fixed: the period map's options (with a
    forward-mode adjoint, for the Jacobian), Newton's tolerance and its step budget, and
    the contraction per step below which a batch's chord steps take a fresh Jacobian
    (`jaxsnake._orbit_batch`; 0, a Jacobian every step).

    The tolerance and the step budget are array leaves, read only inside the loops' tests,
    so that a change of either does not compile the program again."""

    options: SolveOptions
    tolerance: jax.Array = eqx.field(converter=jnp.asarray)
    max_steps: jax.Array = eqx.field(converter=jnp.asarray)
    # An array leaf too, for the same reason.
    chord_contraction: float | jax.Array = 0.0


def newton_fixed_point(gait, r0, robot, controller, setup: FixedPointSetup):
    """The fixed point of the period map from `r0` by Newton's method (its test: the step
    and the residual within `setup.tolerance` (1 + |r|) in every component, within
    `setup.max_steps` steps), or where Newton does not converge by Anderson acceleration
    from `r0` (the residual within `setup.tolerance` (1 + |r|), within
    `ANDERSON_FALLBACK_ITERATIONS` periods); NaN where neither finds it. Also the map's
    Jacobian at the fixed point (at Newton's last iterate), and Newton's steps.
    Traceable: the loops are `lax.while_loop`s."""
    mapped_by = period_map(robot, gait, controller, setup.options)
    map_and_jacobian = jax.jacfwd(lambda r: (mapped_by(r),) * 2, has_aux=True)
    eye = jnp.eye(r0.size, dtype=r0.dtype)

    def searching(carry):
        r, _, steps, done = carry
        return ~done & (steps < setup.max_steps) & jnp.all(jnp.isfinite(r))

    def newton_step(carry):
        r, _, steps, _ = carry
        # Under `vmap` the loop steps every rollout of a batch until the last is done, the
        # finished ones' steps discarded; one whose iterate is no longer finite is mapped
        # from its start instead, since a rollout from a NaN state would reject every step
        # up to its step budget.
        r = jnp.where(jnp.all(jnp.isfinite(r)), r, r0)
        jacobian, mapped = map_and_jacobian(r)
        residual = mapped - r
        step = jnp.linalg.solve(jacobian - eye, -residual)
        scale = setup.tolerance * (1.0 + jnp.abs(r))
        done = jnp.all(jnp.abs(step) < scale) & jnp.all(jnp.abs(residual) < scale)
        return r + step, jacobian, steps + 1, done

    start = (r0, jnp.zeros_like(eye), jnp.zeros((), int), jnp.zeros((), bool))
    r, jacobian, steps, done = jax.lax.while_loop(searching, newton_step, start)
    done = done & jnp.all(jnp.isfinite(r))

    # Where Newton did not converge (on exact ground its full steps can cycle between the
    # pieces of the scheme's period map), Anderson acceleration of the plain map from the
    # start, which follows the contraction of a stable orbit; and there the Jacobian at
    # its fixed point, for the derivative. Both loops run no iteration where Newton
    # converged, under `vmap` too, unless some member of the batch needs them.
    fallback, _, _, found = anderson_fixed_point(
        lambda r: (mapped_by(r), None), r0, rtol=setup.tolerance, atol=setup.tolerance,
        max_iterations=ANDERSON_FALLBACK_ITERATIONS, active=~done,
    )  # fmt: skip
    rescued = ~done & found

    def jacobian_at_fallback(carry):
        return jnp.zeros((), bool), map_and_jacobian(fallback)[0]

    _, jacobian = jax.lax.while_loop(lambda c: c[0], jacobian_at_fallback, (rescued, jacobian))
    r = jnp.where(done, r, jnp.where(rescued, fallback, jnp.nan))
    return r, jacobian, steps


@eqx.filter_custom_jvp
def fixed_point(gait, r0, robot, controller, *, setup: FixedPointSetup):
    r"""`newton_fixed_point`'s fixed point, differentiable in the gait by the implicit
    function theorem: $\dot{\mathbf r}^* = (\mathbf I - \mathbf J)^{-1}
    (\partial\mathbf P/\partial\vartheta)\,\dot\vartheta$ (module docstring)."""
    return newton_fixed_point(gait, r0, robot, controller, setup)[0]


@fixed_point.def_jvp
def _fixed_point_jvp(primals, tangents, *, setup):
    gait, r0, robot, controller = primals
    gait_tangent, _, robot_tangent, controller_tangent = tangents
    if jtu.tree_leaves((robot_tangent, controller_tangent)):
        raise ValueError(
            "the steady terms differentiate with respect to the gait only, not the robot "
            "or the controller"
        )
    r, jacobian, _ = newton_fixed_point(gait, r0, robot, controller, setup)
    leaves, treedef = jtu.tree_flatten(gait)
    tangent_leaves = jtu.tree_leaves(gait_tangent, is_leaf=lambda t: t is None)
    moving = [k for k, t in enumerate(tangent_leaves) if t is not None]
    if not moving:
        return r, None

    def map_of(selected):
        replaced = list(leaves)
        for k, leaf in zip(moving, selected, strict=True):
            replaced[k] = leaf
        moved = jtu.tree_unflatten(treedef, replaced)
        return period_map(robot, moved, controller, setup.options)(r)

    # dP/dθ (one forward tangent a gait parameter), then the linear map of the tangents.
    by_gait = jax.jacfwd(map_of)([leaves[k] for k in moving])
    driven = sum(
        jnp.tensordot(block, tangent_leaves[k], axes=jnp.ndim(tangent_leaves[k]))
        for block, k in zip(by_gait, moving, strict=True)
    )
    eye = jnp.eye(r.size, dtype=r.dtype)
    return r, jnp.linalg.solve(eye - jacobian, driven)
