"""The active-set walk of a batch: each rollout's walk is the walk it takes alone, whether the
batch walks all at once (fewer than `COMPACTING_MIN_BATCH` rollouts) or in compacted groups
of the rollouts still walking; and its result is the minimiser of the step's convex problem.

The problems are random convex ones of the kinds the scheme builds: sliding laws with their
stick band (number edges, as `friction_impulse` makes them), contacts' normal forces and
viscous components, with a diagonal or a full mass matrix and a momentum.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsnake._solvers import piecewise

N_UNKNOWNS = 5
BATCH = 40  # above COMPACTING_MIN_BATCH: walked in groups after the first iteration
STICK = 1e-6
ITERATIONS = 60


def random_problem(seed, batch_shape=(BATCH,), full_metric=True):
    """A `StepProblem` of `batch_shape` rollouts: 6 sliding laws (number band edges), 3
    contacts and 2 viscous components over 5 unknowns, and a warm start (zero impulse, a
    few components held on their middle piece)."""
    rng = np.random.default_rng(seed)
    sliding, contacts, viscous = 6, 3, 2
    components = sliding + contacts + viscous
    shape = (components, *batch_shape)
    jac = tuple(jnp.asarray(rng.normal(size=shape)) for _ in range(N_UNKNOWNS))
    free = jnp.asarray(rng.normal(scale=0.5, size=shape))
    h = 0.01
    upper = rng.uniform(0.5, 3.0, size=(sliding, *batch_shape))
    lower = upper * rng.uniform(0.2, 1.0, size=(sliding, *batch_shape))
    parts = [
        piecewise._coulomb_pieces(jnp.asarray(upper), jnp.asarray(lower), STICK),
        piecewise._contact_pieces(
            jnp.asarray(rng.uniform(-0.01, 0.01, size=(contacts, *batch_shape))), 1e4, 10.0, h
        ),
        piecewise._viscous_pieces(2.0, free[:viscous]),
    ]
    pieces = piecewise._concatenate_pieces(*parts)
    if full_metric:
        a = rng.normal(size=(N_UNKNOWNS, N_UNKNOWNS, *batch_shape))
        metric = np.einsum("ij...,kj...->ik...", a, a) + 2 * np.eye(N_UNKNOWNS).reshape(
            N_UNKNOWNS, N_UNKNOWNS, *(1,) * len(batch_shape)
        )
        metric = jnp.asarray(metric)
    else:
        metric = tuple(jnp.asarray(rng.uniform(0.5, 2.0, size=batch_shape)) for _ in jac)
    momentum = jnp.asarray(rng.normal(scale=0.1, size=(N_UNKNOWNS, *batch_shape)))
    problem = piecewise.StepProblem(jac, free, pieces, metric, momentum, h)
    held = rng.uniform(size=shape) < 0.3
    warm = (jnp.zeros((N_UNKNOWNS, *batch_shape)), jnp.where(held, 0, 2).astype(jnp.int32))
    return problem, warm


@functools.partial(jax.jit, static_argnums=(2,))
def walk(problem, warm, iterations=ITERATIONS):
    return piecewise.active_set_walk(problem, warm, STICK, iterations)


@functools.partial(jax.jit, static_argnums=(2,))
def walk_at_once(problem, warm, iterations=ITERATIONS):
    walked = piecewise._walk(problem, piecewise._walk_start(problem, *warm), STICK, iterations)
    return walked.x, walked.mode, walked.ended


def rollout(tree, k):
    """Rollout `k` of a problem or warm start of one batch axis, with no batch axis."""
    return jax.tree_util.tree_map(
        lambda a: a[..., k] if isinstance(a, jax.Array) and a.ndim else a, tree
    )


@pytest.mark.parametrize("full_metric", [True, False])
@pytest.mark.parametrize("seed", range(3))
def test_each_rollout_walks_as_it_would_alone(seed, full_metric):
    problem, warm = random_problem(seed, full_metric=full_metric)
    assert BATCH >= piecewise.COMPACTING_MIN_BATCH
    x, mode, converged = walk(problem, warm)
    assert bool(jnp.all(converged))
    # At once, one loop over the whole batch as below COMPACTING_MIN_BATCH: the walks that
    # ended take the iterations the slowest one needs more, which move them by rounding.
    x_once, mode_once, converged_once = walk_at_once(problem, warm)
    np.testing.assert_array_equal(mode, mode_once)
    np.testing.assert_allclose(x, x_once, rtol=1e-9, atol=1e-12)
    for k in range(0, BATCH, 7):
        x_alone, mode_alone, converged_alone = walk_at_once(*rollout((problem, warm), k))
        assert bool(converged_alone)
        np.testing.assert_array_equal(mode[:, k], mode_alone)
        np.testing.assert_allclose(x[:, k], x_alone, rtol=1e-11, atol=1e-13)
    # The minimiser: the gradient of the convex function, its forces taken on the pieces
    # the velocities lie on, vanishes.
    v = problem.velocity(x)
    gradient = jnp.stack(problem.gradient(x, problem.force(v, problem.classify(v))))
    assert float(jnp.max(jnp.abs(gradient))) < 1e-9
    np.testing.assert_array_equal(problem.classify(v)[6:], mode[6:])  # no band: exact


def test_a_walk_out_of_iterations_is_reported_as_it_would_be_alone():
    problem, warm = random_problem(7)
    x, mode, converged = walk(problem, warm, 2)
    x_once, mode_once, converged_once = walk_at_once(problem, warm, 2)
    # Some walks need more than two iterations, others end within them; each rollout's
    # verdict and iterate are those of its walk alone.
    assert 0 < int(jnp.sum(converged)) < BATCH
    np.testing.assert_array_equal(converged, converged_once)
    for k in range(BATCH):
        x_alone, mode_alone, converged_alone = walk_at_once(*rollout((problem, warm), k), 2)
        assert bool(converged_alone) == bool(converged[k])
        np.testing.assert_array_equal(mode[:, k], mode_alone)
        np.testing.assert_allclose(x[:, k], x_alone, rtol=1e-11, atol=1e-13)


def test_a_batch_of_several_axes_and_a_vmapped_batch_walk_as_one_flat_batch():
    problem, warm = random_problem(3, batch_shape=(2, 20))
    x, mode, converged = walk(problem, warm)
    assert x.shape == (N_UNKNOWNS, 2, 20) and mode.shape == problem.free.shape
    flat = jax.tree_util.tree_map(
        lambda a: a.reshape(*a.shape[:-2], 40) if isinstance(a, jax.Array) and a.ndim else a,
        (problem, warm),
    )
    x_flat, mode_flat, converged_flat = walk(*flat)
    np.testing.assert_array_equal(converged.reshape(40), converged_flat)
    np.testing.assert_array_equal(mode.reshape(mode_flat.shape), mode_flat)
    np.testing.assert_allclose(x.reshape(x_flat.shape), x_flat, rtol=1e-11, atol=1e-13)
    # vmap over the first batch axis: two batches of twenty, each walked in groups.
    in_axes = jax.tree_util.tree_map(
        lambda a: a.ndim - 2 if isinstance(a, jax.Array) and a.ndim else None, (problem, warm)
    )
    x_mapped, _, converged_mapped = jax.jit(
        jax.vmap(lambda p, w: piecewise.active_set_walk(p, w, STICK, ITERATIONS), in_axes)
    )(problem, warm)
    assert bool(jnp.all(converged_mapped))
    np.testing.assert_allclose(jnp.moveaxis(x_mapped, 0, -2), x, rtol=1e-11, atol=1e-13)


def test_one_quadratic_is_known_when_traced_and_minimised_in_one_iteration():
    from jaxsnake._solvers.torque_step import torque_pieces

    rng = np.random.default_rng(11)
    like = jnp.zeros((4, BATCH))
    torque = jnp.asarray(rng.normal(size=(3, BATCH)))
    slope = -jnp.asarray(rng.uniform(0.1, 1.0, size=(3, BATCH)))
    rate = jnp.asarray(rng.normal(size=(3, BATCH)))
    viscous = piecewise._viscous_pieces(2.0, like)
    unlimited = torque_pieces(torque, slope, None, rate)
    limited = torque_pieces(torque, slope, 0.5, rate)
    # Viscous ground and unlimited joint torques: one quadratic; a torque limit, a sliding
    # law or a contact gives the problem edges.
    assert piecewise.one_piece(piecewise._concatenate_pieces(viscous, unlimited))
    assert not piecewise.one_piece(piecewise._concatenate_pieces(viscous, limited))
    problem, warm = random_problem(5)
    assert not piecewise.one_piece(problem.pieces)
    pieces = piecewise._concatenate_pieces(viscous, unlimited)
    quadratic = piecewise.StepProblem(
        tuple(j[:7] for j in problem.jac), problem.free[:7], pieces, problem.metric,
        problem.momentum, problem.h,
    )  # fmt: skip
    start = (warm[0], warm[1][:7])
    x, mode, converged = walk(quadratic, start)  # walked at once, as one_piece says
    assert bool(jnp.all(converged)) and not bool(jnp.any(mode))
    x_first, _, converged_first = walk(quadratic, start, 1)  # ended in the first iteration
    assert bool(jnp.all(converged_first))
    np.testing.assert_array_equal(x_first, x)
    v = quadratic.velocity(x)
    gradient = jnp.stack(quadratic.gradient(x, quadratic.force(v, mode)))
    assert float(jnp.max(jnp.abs(gradient))) < 1e-10
