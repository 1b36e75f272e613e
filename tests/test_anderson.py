"""Anderson acceleration (`jaxsnake._anderson`) on maps whose fixed point is known.

On an affine map g(r) = A r + b, Anderson's iteration with a history at least the
dimension d is equivalent to GMRES on (I - A) r = b (Walker and Ni, 2011), so it reaches
the fixed point (I - A)^{-1} b in at most d + 1 evaluations in exact arithmetic, however
slowly the plain iteration converges, and even where it diverges.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxsnake._anderson import anderson_fixed_point


def _affine(radius, size=5, seed=0):
    """g(r) = A r + b with A's eigenvalues of modulus up to `radius`, and its fixed point."""
    rng = np.random.default_rng(seed)
    basis = np.linalg.qr(rng.normal(size=(size, size)))[0]
    eigenvalues = radius * np.linspace(1.0, 0.1, size)
    a = basis @ np.diag(eigenvalues) @ basis.T
    b = rng.normal(size=size)
    return jnp.asarray(a), jnp.asarray(b), np.linalg.solve(np.eye(size) - a, b)


def test_an_affine_map_is_solved_in_its_dimension_plus_one_evaluations():
    a, b, fixed = _affine(0.99)
    mapping = lambda r: (a @ r + b, jnp.sum(r))
    r, aux, evaluations, converged = jax.jit(
        lambda r0: anderson_fixed_point(mapping, r0, rtol=1e-12, atol=1e-12, max_iterations=50)
    )(jnp.zeros(5))
    assert bool(converged)
    assert int(evaluations) <= 5 + 2  # d + 1, and one for rounding
    np.testing.assert_allclose(r, fixed, atol=1e-10)
    np.testing.assert_allclose(aux, np.sum(np.asarray(r)), rtol=1e-12)  # aux of the last r
    # Plain iteration needs log(1e-12) / log(0.99), about 2750 evaluations, to get there.


def test_a_map_whose_plain_iteration_diverges_is_still_solved():
    a, b, fixed = _affine(1.5, seed=1)  # eigenvalues up to 1.5: Picard diverges
    mapping = lambda r: (a @ r + b, None)
    r, _, _, converged = anderson_fixed_point(
        mapping, jnp.zeros(5), rtol=1e-12, atol=1e-12, max_iterations=50
    )
    assert bool(converged)
    np.testing.assert_allclose(r, fixed, atol=1e-9)


def test_a_map_that_stops_being_finite_stops_the_iteration_unconverged():
    a, b, _ = _affine(0.9)
    # Finite for the first two evaluations' iterates only.
    mapping = lambda r: (jnp.where(jnp.sum(jnp.abs(r)) > 0.0, jnp.nan, 1.0) * (a @ r + b), None)
    r, _, evaluations, converged = anderson_fixed_point(
        mapping, jnp.zeros(5), rtol=1e-12, atol=1e-12, max_iterations=50
    )
    assert not bool(converged)
    assert int(evaluations) == 2
    np.testing.assert_array_equal(r, np.zeros(5))  # the last finite iterate


def test_an_inactive_member_makes_no_evaluation_and_a_batch_solves_the_active_ones():
    a, b, fixed = _affine(0.95, seed=2)
    calls = []

    def mapping(r):
        jax.debug.callback(lambda: calls.append(1))
        return a @ r + b, None

    r, _, evaluations, converged = anderson_fixed_point(
        mapping, jnp.ones(5), rtol=1e-12, atol=1e-12, max_iterations=50, active=False
    )
    assert (int(evaluations), bool(converged), len(calls)) == (0, False, 0)
    np.testing.assert_array_equal(r, np.ones(5))
    solve = lambda r0, active: anderson_fixed_point(
        mapping, r0, rtol=1e-12, atol=1e-12, max_iterations=50, active=active
    )
    r, _, evaluations, converged = jax.vmap(solve)(jnp.zeros((2, 5)), jnp.array([True, False]))
    np.testing.assert_array_equal(converged, [True, False])
    np.testing.assert_allclose(r[0], fixed, atol=1e-10)
    np.testing.assert_array_equal(r[1], np.zeros(5))
    assert int(evaluations[1]) == 0
