r"""The convex problem of one `MoreauTimeStepping` step, and its minimiser.

Each component of the step's problem (a link's tangential or normal ground friction, a
contact's normal force or its friction) is a scalar velocity $v_k = a_k + \mathbf j_k
\cdot\Delta\nu$ with a convex, piecewise-quadratic dissipation (`Pieces`): a sliding law
(`_coulomb_pieces`, stuck within a stiff band), a linear one (`_viscous_pieces`) or a
contact's normal force (`_contact_pieces`), or a joint's torque (`jaxsnake._solvers.torque_step`).
`piecewise_impulse` minimises their sum plus the kinetic term over the step's unknowns, the
three velocities $\Delta\nu = (\Delta\dot\theta_N, \Delta\dot{\mathbf p})$ of (2.45b)
under a linearising controller or all N + 2 under a torque controller, by an active-set
walk (see `jaxsnake._solvers.moreau_time_stepping` for the scheme).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg
from jaxtyping import Array

__all__ = ["Pieces", "friction_impulse", "piecewise_impulse"]


# The ground and contact components of the step's convex problem. Each is a scalar
# velocity v_k = a_k + j_k . dnu with a convex, piecewise-quadratic dissipation whose force
# -dD/dv is constant below `lo` (mode -1, force `outer_mean - outer_half`), affine within
# [lo, hi] (mode 0, `offset + slope v`, slope <= 0) and constant above `hi` (mode 1,
# `outer_mean + outer_half`).
class Pieces(eqx.Module):
    lo: Array
    hi: Array
    offset: Array
    slope: Array
    outer_mean: Array
    outer_half: Array


def _coulomb_pieces(upper, lower, delta):
    """A sliding law of force -F+ for v > 0 and +F- for v < 0, stuck (a stiff linear force)
    within |v| < delta."""
    weight, bias = 0.5 * (upper + lower), 0.5 * (upper - lower)
    # The edges are numbers, not arrays, so that a walk over sliding laws alone compares
    # with constants.
    return Pieces(
        lo=-delta,
        hi=delta,
        offset=-bias,
        slope=-weight / delta,
        outer_mean=-bias,
        outer_half=-weight,
    )


def _viscous_pieces(coefficient, like):
    """A linear force -c v: one piece over the whole line (its edges numbers, as
    `one_piece` reads them)."""
    c = coefficient * jnp.ones_like(like)
    zero = jnp.zeros_like(c)
    return Pieces(
        lo=-math.inf, hi=math.inf, offset=zero, slope=-c, outer_mean=zero, outer_half=zero
    )


def one_piece(pieces: Pieces) -> bool:
    """Whether every component has one piece over the whole line, known when the program is
    traced (its edges the numbers -inf and inf): the step's problem is then one quadratic,
    whose minimiser the walk's first Newton step reaches."""
    return (
        isinstance(pieces.lo, float)
        and isinstance(pieces.hi, float)
        and pieces.lo == -math.inf
        and pieces.hi == math.inf
    )


def _contact_pieces(gap_average, stiffness, damping, h):
    r"""The normal force $\max(0, -\kappa(\tilde g + \tfrac h4 v) - c v)$ of a contact whose
    averaged gap is $\tilde g + \tfrac h4 v$: active (mode 0) below the velocity `hi` at
    which it vanishes, zero above."""
    rate = stiffness * h / 4 + damping
    offset = -stiffness * gap_average
    zero = jnp.zeros_like(offset)
    return Pieces(
        lo=jnp.full_like(offset, -jnp.inf),
        hi=offset / rate,
        offset=offset,
        slope=-rate * jnp.ones_like(offset),
        outer_mean=zero,
        outer_half=zero,
    )


def piece_force(pieces: Pieces, v, mode):
    """The components' forces $-D_k'(v)$ at velocities `v`, each on its piece `mode`."""
    outer = pieces.outer_mean + mode.astype(v.dtype) * pieces.outer_half
    return jnp.where(mode == 0, pieces.offset + pieces.slope * v, outer)


def piece_of(pieces: Pieces, v):
    """The piece each velocity of `v` lies on: -1 below, 0 on the middle piece, 1 above."""
    return jnp.where(v >= pieces.hi, 1, jnp.where(v <= pieces.lo, -1, 0)).astype(jnp.int32)


def _concatenate_pieces(*parts: Pieces) -> Pieces:
    def concatenate(*fields):
        if all(isinstance(f, float) for f in fields) and len(set(fields)) == 1:
            return fields[0]  # the same number edge for every part stays a number
        shapes = [jnp.shape(part.offset) for part in parts]
        return jnp.concatenate(
            [jnp.broadcast_to(f, shape) for f, shape in zip(fields, shapes, strict=True)]
        )

    return jax.tree_util.tree_map(concatenate, *parts)


# ----------------------------------------------------------------------------------------
# The convex step
# ----------------------------------------------------------------------------------------


# Up to this many unknowns the step's Cholesky factorisation is unrolled into elementwise
# arithmetic over the batch (n^3 / 6 operations in the program); above it, the batch is
# factorised as stacked matrices, so that a long robot's program stays small.
UNROLLED_MAX_UNKNOWNS = 24


def _solve_symmetric(hessian, rhs):
    """Solve a symmetric positive-definite n x n system by Cholesky, elementwise over a
    batch: `hessian[i][j]` (j <= i) and `rhs[i]` are arrays of the batch's shape. Returns
    the solution, an array `(n, *B)`."""
    n = len(rhs)
    if n > UNROLLED_MAX_UNKNOWNS:
        lower = jnp.stack(
            [
                jnp.stack([hessian[i][j] if j <= i else hessian[j][i] for j in range(n)])
                for i in range(n)
            ]
        )  # (n, n, *B)
        matrices = jnp.moveaxis(lower, (0, 1), (-2, -1))
        vectors = jnp.moveaxis(jnp.stack(rhs), 0, -1)[..., None]
        factor = jnp.linalg.cholesky(matrices)
        solution = jax.scipy.linalg.cho_solve((factor, True), vectors)[..., 0]
        return jnp.moveaxis(solution, -1, 0)
    low = [[None] * n for _ in range(n)]
    for j in range(n):
        low[j][j] = jnp.sqrt(hessian[j][j] - sum(low[j][k] ** 2 for k in range(j)))
        for i in range(j + 1, n):
            low[i][j] = (hessian[i][j] - sum(low[i][k] * low[j][k] for k in range(j))) / low[j][j]
    z = []
    for i in range(n):
        z.append((rhs[i] - sum(low[i][k] * z[k] for k in range(i))) / low[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (z[i] - sum(low[k][i] * x[k] for k in range(i + 1, n))) / low[i][i]
    return jnp.stack(x)


def friction_impulse(jac, free, upper, lower, metric, h, warm_start, stick_velocity, iterations):
    r"""The minimiser $\Delta\nu$ of
    $\tfrac12\Delta\nu^T\mathbf M\Delta\nu + h\sum_k D_k(a_k + \mathbf j_k\cdot\Delta\nu)$
    for sliding laws alone: `piecewise_impulse` with the pieces of
    $D_k(v) = w_k\,\mathrm{huber}_\delta(v) + b_k v$, $w = (F^+ + F^-)/2$, $b = (F^+ - F^-)/2$,
    the dissipation of the sliding law, exact outside $|v| < \delta$.

    **Arguments:** `jac`, three arrays `(K, *B)`: the rows of $\mathbf j_k$; `free`, the
    friction-free component velocities $a_k$; `upper`, `lower`: $F_k^+$ and $F_k^-$;
    `metric`: the diagonal of $\mathbf M$ (three arrays `*B`); `h`; `warm_start`, the
    previous step's impulse `(3, *B)` and stuck components `(K, *B)`; `stick_velocity`
    $\delta$; `iterations`, the most iterations.

    **Returns:** `(impulse (3, *B), force (K, *B), stuck (K, *B), converged (*B))`.
    """
    impulse, stuck = warm_start
    pieces = _coulomb_pieces(upper, lower, stick_velocity)
    modes = jnp.where(stuck, 0, 2).astype(jnp.int32)
    impulse, force, modes, converged = piecewise_impulse(
        jac, free, pieces, metric, h, (impulse, modes), stick_velocity, iterations
    )
    return impulse, force, modes == 0, converged


def piecewise_impulse(
    jac, free, pieces, metric, h, warm_start, stick_velocity, iterations, momentum=None
):
    r"""The minimiser $\Delta\nu$ of
    $\tfrac12\Delta\nu^T\mathbf M\Delta\nu - \Delta\nu^T\mathbf r
    + h\sum_k D_k(a_k + \mathbf j_k\cdot\Delta\nu)$,
    each $D_k$ convex and piecewise quadratic (`Pieces`: its force $-D_k'$ constant below and
    above a middle piece, affine on it).

    **Arguments:** `jac`, n arrays `(K, *B)`: the columns of the components' Jacobian, one
    per unknown; `free`, the component velocities $a_k$ without the impulse; `pieces`;
    `metric`: $\mathbf M$, its diagonal (a tuple of n arrays `*B`) or the whole symmetric
    positive-definite matrix (an array `(n, n, *B)`); `h`; `warm_start`, the previous
    step's impulse `(n, *B)` and each component's piece `(K, *B)` (held there at the start
    when 0, the middle piece; classified by its velocity otherwise), where the walk starts;
    `stick_velocity`, the scale of the tolerance with which a velocity lies on a piece;
    `iterations`, the most iterations; `momentum`, $\mathbf r$ `(n, *B)`, or None for
    zero.

    **Returns:** `(impulse (n, *B), force (K, *B), modes (K, *B), converged (*B))`: the
    components' forces $-D_k'$ and pieces at the minimiser.
    """
    problem = StepProblem(jac, free, pieces, metric, momentum, h)
    x, mode, converged = active_set_walk(
        without_gradients(problem), warm_start, stick_velocity, iterations
    )
    impulse, force = at_minimiser(problem, x, mode)
    return impulse, force, mode, converged


class StepProblem(eqx.Module):
    r"""The step's convex problem
    $\tfrac12\Delta\nu^T\mathbf M\Delta\nu - \Delta\nu^T\mathbf r
    + h\sum_k D_k(a_k + \mathbf j_k\cdot\Delta\nu)$ (see `piecewise_impulse` for the
    fields), with its component velocities, forces, gradient and Newton step."""

    jac: tuple
    free: Array
    pieces: Pieces
    metric: tuple | Array
    momentum: Array | None
    h: Array | float

    @property
    def n_unknowns(self) -> int:
        return len(self.jac)

    def velocity(self, x):
        return self.free + sum(self.jac[a] * x[a] for a in range(self.n_unknowns))

    def direction_velocity(self, d):
        """The change of the component velocities along a change `d` of the unknowns."""
        return sum(self.jac[a] * d[a] for a in range(self.n_unknowns))

    def force(self, v, mode):
        return piece_force(self.pieces, v, mode)

    def classify(self, v):
        return piece_of(self.pieces, v)

    def _mass(self, a, b):
        if isinstance(self.metric, tuple):
            return self.metric[a] if a == b else 0.0
        return self.metric[a, b]

    def gradient(self, x, f):
        """The gradient in the unknowns at `x`, where the components' forces are `f`."""
        n = self.n_unknowns
        gradient = []
        for a in range(n):
            if isinstance(self.metric, tuple):
                inertial = self.metric[a] * x[a]
            else:
                inertial = sum(self.metric[a, b] * x[b] for b in range(n))
            if self.momentum is not None:
                inertial = inertial - self.momentum[a]
            gradient.append(inertial - self.h * jnp.sum(self.jac[a] * f, axis=0))
        return gradient

    def newton_step(self, x, v, mode):
        """The Newton step of the quadratic on the pieces `mode`, from `x`."""
        n = self.n_unknowns
        gradient = self.gradient(x, self.force(v, mode))
        k = jnp.where(mode == 0, -self.h * self.pieces.slope, 0.0)
        kj = [k * self.jac[a] for a in range(n)]
        hessian = [
            [self._mass(a, b) + jnp.sum(kj[a] * self.jac[b], axis=0) for b in range(a + 1)]
            for a in range(n)
        ]
        return _solve_symmetric(hessian, [-g for g in gradient])


def without_gradients(tree):
    """`tree` with its arrays cut from differentiation; its numbers (a sliding law's band
    edges, a step) stay numbers, so that the walk compares with constants."""
    return jax.tree_util.tree_map(
        lambda a: a if isinstance(a, (int, float)) else jax.lax.stop_gradient(a), tree
    )


# A batch's walk is one loop over all its rollouts, which runs until the slowest one's walk
# ends: a batch of rollouts that each need one or two iterations pays, per step, for the
# most any of them needs (`benchmarks/results/step-anatomy.json` counts them). From this
# many rollouts on, the walk takes its first iteration over the whole batch (most walks end
# there), then goes on over groups of a COMPACTED_GROUP_FRACTION-th of the batch (at least
# two rollouts), gathered from those still walking, so that an iteration costs only those.
COMPACTING_MIN_BATCH = 16
COMPACTED_GROUP_FRACTION = 32


def active_set_walk(problem: StepProblem, warm_start, stick_velocity, iterations):
    """The minimiser of a `StepProblem` (without gradients) and its pieces, by the active-set
    walk, from `warm_start` (see `piecewise_impulse`): `(x (n, *B), modes (K, *B),
    converged (*B))`.

    Each rollout of the batch `*B` walks as it would alone, for at most `iterations`
    iterations; a batch of at least `COMPACTING_MIN_BATCH` rollouts walks them in compacted
    groups after the first iteration (same minimisers, to rounding), unless the problem is
    one quadratic (`one_piece`), where every walk ends in that iteration."""
    batch_shape = problem.free.shape[1:]
    size = math.prod(batch_shape)
    if size < COMPACTING_MIN_BATCH or iterations < 2 or one_piece(problem.pieces):
        walked = _walk(problem, _walk_start(problem, *warm_start), stick_velocity, iterations)
        return walked.x, walked.mode, walked.ended
    flat = _flat_batch(problem)
    x0, modes0 = warm_start
    x0 = jnp.broadcast_to(x0, (problem.n_unknowns, *batch_shape)).reshape(-1, size)
    modes0 = jnp.broadcast_to(modes0, problem.free.shape).reshape(-1, size)
    walked = _walk(flat, _walk_start(flat, x0, modes0), stick_velocity, 1)
    group = max(2, size // COMPACTED_GROUP_FRACTION)

    def take(tree, index):
        return jax.tree_util.tree_map(
            lambda a: a[..., index] if isinstance(a, jax.Array) and a.ndim else a, tree
        )

    def walk_a_group(carry):
        walk, done = carry
        waiting = ~walk.ended & ~done
        # A group short of rollouts still walking is filled with the first of them again.
        (index,) = jnp.nonzero(waiting, size=group, fill_value=jnp.argmax(waiting))
        walked = _walk(take(flat, index), take(walk, index), stick_velocity, iterations - 1)
        walk = jax.tree_util.tree_map(lambda a, b: a.at[..., index].set(b), walk, walked)
        return walk, done.at[index].set(True)

    def any_waiting(carry):
        walk, done = carry
        return jnp.any(~walk.ended & ~done)

    # Each rollout still walking after the first iteration goes on, in one group, for the
    # rest of its iterations, from where it was: it ends then, or runs out of iterations
    # (not converged).
    carry = (walked, jnp.zeros_like(walked.ended))
    walked, _ = jax.lax.while_loop(any_waiting, walk_a_group, carry)
    return (
        walked.x.reshape(-1, *batch_shape),
        walked.mode.reshape(problem.free.shape),
        walked.ended.reshape(batch_shape),
    )


def _flat_batch(problem: StepProblem) -> StepProblem:
    """`problem` with every array at its full shape and the batch `*B` as one last axis;
    numbers (a sliding law's band edges, a step) stay numbers."""
    components, *batch_shape = problem.free.shape
    n = problem.n_unknowns

    def flat(a, leading):
        if isinstance(a, (int, float)):
            return a
        return jnp.broadcast_to(a, (*leading, *batch_shape)).reshape(*leading, -1)

    metric = (
        tuple(flat(m, ()) for m in problem.metric)
        if isinstance(problem.metric, tuple)
        else flat(problem.metric, (n, n))
    )
    return StepProblem(
        jac=tuple(flat(j, (components,)) for j in problem.jac),
        free=flat(problem.free, (components,)),
        pieces=jax.tree_util.tree_map(lambda a: flat(a, (components,)), problem.pieces),
        metric=metric,
        momentum=None if problem.momentum is None else flat(problem.momentum, (n,)),
        h=problem.h if jnp.ndim(problem.h) == 0 else flat(problem.h, ()),
    )


class Walk(eqx.Module):
    """Where an active-set walk stands: the unknowns `x`, the component velocities `v`,
    each component's piece `mode`, and whether the walk has `ended`."""

    x: Array
    v: Array
    mode: Array
    ended: Array


def _walk_start(problem: StepProblem, x0, modes0) -> Walk:
    """The walk from the previous step's impulse `x0`, with the components that were on
    their middle piece (stuck, or a contact pressing) held there (`modes0` 0) and the others
    classified by their velocity."""
    x0, modes0 = jax.lax.stop_gradient((x0, modes0))
    v0 = problem.velocity(x0)
    mode0 = jnp.where(modes0 == 0, 0, problem.classify(v0))
    return Walk(x0, v0, mode0, jnp.zeros(problem.free.shape[1:], bool))


def _walk(problem: StepProblem, start: Walk, stick_velocity, iterations) -> Walk:
    """The active-set walk of `active_set_walk` from `start`, over the whole batch at once,
    for at most `iterations` more iterations. A rollout whose walk ended sits at the Newton
    point of its own piece: the minimiser."""
    free = problem.free
    component = jnp.arange(free.shape[0]).reshape((-1,) + (1,) * (free.ndim - 1))
    lo, hi = problem.pieces.lo, problem.pieces.hi

    def tolerance(edge):
        if isinstance(edge, float):
            return 1e-6 * stick_velocity + 1e-12 * (abs(edge) if math.isfinite(edge) else 0.0)
        return 1e-6 * stick_velocity + 1e-12 * jnp.where(jnp.isfinite(edge), jnp.abs(edge), 0.0)

    tol_lo, tol_hi = tolerance(lo), tolerance(hi)

    def on_own_piece(v, mode):
        return jnp.where(
            mode == 0,
            (v >= lo - tol_lo) & (v <= hi + tol_hi),
            jnp.where(mode > 0, v >= hi - tol_hi, v <= lo + tol_lo),
        )

    def walk(carry):
        i, x, v, mode, _ = carry
        d = problem.newton_step(x, v, mode)
        q = problem.direction_velocity(d)
        inverse_q = 1.0 / jnp.where(q == 0, 1.0, q)
        to_upper = (hi - v) * inverse_q
        to_lower = (lo - v) * inverse_q
        # A component above or below the middle piece moving towards it enters it at the
        # near edge; one on the middle piece leaves it at the edge it moves towards.
        entering = ((mode == 1) & (q < 0)) | ((mode == -1) & (q > 0))
        leaving = (mode == 0) & (q != 0)
        t_edge = jnp.where(
            entering,
            jnp.where(mode == 1, to_upper, to_lower),
            jnp.where(leaving, jnp.where(q > 0, to_upper, to_lower), jnp.inf),
        )
        t_edge = jnp.maximum(t_edge, 0.0)
        first = jnp.min(t_edge, axis=0)
        reached = first >= 1.0  # the Newton point of this piece, with no edge before it
        t = jnp.minimum(first, 1.0)
        x = x + t * d
        v = v + t * q
        switch = (component == jnp.argmin(t_edge, axis=0)) & ~reached
        new_mode = jnp.where(mode == 0, jnp.sign(q).astype(mode.dtype), 0)
        mode = jnp.where(switch, new_mode, mode)
        # The Newton point is the minimiser when it lies on its own piece. It may not when
        # the walk started off its piece (a component held stuck that now slides); then
        # every component is classified by its velocity there and the walk goes on, from
        # its own piece, decreasing the function.
        ended = reached & jnp.all(on_own_piece(v, mode), axis=0)
        mode = jnp.where(reached & ~ended, problem.classify(v), mode)
        return i + 1, x, v, mode, ended

    def running(carry):
        i, _, _, _, ended = carry
        return (i < iterations) & ~jnp.all(ended)

    carry = (0, start.x, start.v, start.mode, start.ended)
    _, x, v, mode, ended = jax.lax.while_loop(running, walk, carry)
    return Walk(x, v, mode, ended)


def at_minimiser(problem: StepProblem, x, mode):
    """The minimiser `x` (found without gradients, on the pieces `mode`) and the components'
    forces there, with the derivative of the optimality conditions on that piece: the
    derivative of one Newton step there, whose value is the minimiser itself (the step is
    zero). Taken only when differentiated, so a forward pass solves no extra system.

    **Returns:** `(impulse (n, *B), force (K, *B))`."""

    @jax.custom_jvp
    def minimiser(x, mode, problem):
        return x

    @minimiser.defjvp
    def _(primals, tangents):
        x, mode, problem = primals

        def newton_point(problem):
            return x + problem.newton_step(x, problem.velocity(x), mode)

        _, tangent = jax.jvp(newton_point, (problem,), (tangents[2],))
        return x, tangent

    differentiable = eqx.tree_at(lambda p: p.pieces, problem, _differentiable(problem.pieces))
    impulse = minimiser(jax.lax.stop_gradient(x), mode, differentiable)
    return impulse, problem.force(problem.velocity(impulse), mode)


def _differentiable(pieces: Pieces) -> Pieces:
    """The pieces with number edges (a sliding law's band) as arrays, as a custom
    derivative's arguments must be."""
    return jax.tree_util.tree_map(jnp.asarray, pieces)
