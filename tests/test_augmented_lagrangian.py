r"""The augmented Lagrangian's updates against the formulas of
`jaxsnake._optimise.augmented_lagrangian` (Nocedal and Wright, §17.4):
$\lambda_j \leftarrow \max(0, \lambda_j + \rho\min(\hat g_j + m, 1))$ every
`update_every` steps, and $\rho \leftarrow \min(\gamma\rho, \rho_{max})$ while the largest
violation exceeds the margin and has not halved since the previous update.
"""

from __future__ import annotations

import numpy as np

from jaxsnake import AugmentedLagrangian

MARGIN = 1e-3
PENALTY = AugmentedLagrangian(
    weight=10.0, growth=2.0, max_weight=30.0, update_every=5, margin=MARGIN
)


def test_updates_come_every_update_every_steps():
    assert [step for step in range(20) if PENALTY.updates_at(step)] == [4, 9, 14, 19]


def test_shifted_violations_are_relative_plus_the_margin_and_zero_for_a_failed_rollout():
    g = np.array([[0.5, -2.0], [4.0, 1.0]])
    scales = np.array([1.0, 4.0])
    success = np.array([True, False])
    shifted = PENALTY.shifted_violations(g, scales, success)
    expected = np.array([[0.5 + MARGIN, -0.5 + MARGIN], [MARGIN, MARGIN]])
    np.testing.assert_allclose(shifted, expected, rtol=1e-15, atol=0)


def test_multiplier_update_against_the_formula():
    multipliers = np.array([[0.0, 1.0, 2.0], [0.5, 0.0, 3.0]])
    weight = np.array([10.0, 20.0])
    shifted = np.array([[0.05, -0.2, 3.0], [-0.01, 0.3, -1.0]])
    updated = PENALTY.update_multipliers(multipliers, weight, shifted)
    formula = [
        [max(0.0, multipliers[k, j] + weight[k] * min(shifted[k, j], 1.0)) for j in range(3)]
        for k in range(2)
    ]
    np.testing.assert_allclose(updated, formula, rtol=1e-15, atol=0)
    # a multiplier never goes negative, and the step is capped at a 100% violation
    np.testing.assert_allclose(updated, [[0.5, 0.0, 12.0], [0.3, 6.0, 0.0]], rtol=1e-12)


def test_penalty_weight_grows_while_the_violation_has_not_halved():
    weight = np.array([10.0, 10.0, 10.0, 20.0, 20.0])
    shifted = np.array([[0.4, -0.1], [0.1, 0.2], [0.5 * MARGIN, -1.0], [0.9, 0.0], [0.9, 0.0]])
    last_violation = np.array([0.5, 0.5, 1.0, 1.0, np.inf])
    updated, violation = PENALTY.update_penalty(weight, shifted, last_violation)
    # the largest violation of each start, max_j max(0, g_hat_j + m)
    np.testing.assert_array_equal(violation, [0.4, 0.2, 0.5 * MARGIN, 0.9, 0.9])
    # 0.4 has not halved from 0.5: grows; 0.2 has: stays; within the margin: stays;
    # the growth stops at max_weight; at the first update (no previous violation) it stays
    np.testing.assert_array_equal(updated, [20.0, 10.0, 10.0, 30.0, 20.0])
