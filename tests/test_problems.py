"""The two benchmark gait-optimisation problems."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from jaxsnake._optimise import benchmark_problem, gait_leaf_names


def leaves(gait):
    return dict(zip(gait_leaf_names(gait), jax.tree_util.tree_leaves(gait), strict=True))


def test_benchmark_problems():
    for name, n_free in (("G3", 3), ("G19", 19)):
        robot, gait, controller, objective, constraints, bounds = benchmark_problem(name)
        assert robot.n_links == 10 and float(robot.friction.cn) == 10.0
        assert objective.times == (10.0, 20.0)
        assert float(constraints[0].max_power) == 1.0
        sizes = {n: np.size(leaf) for n, leaf in leaves(gait).items()}
        assert sum(s for n, s in sizes.items() if bounds.get(n, ()) is not None) == n_free
    with pytest.raises(ValueError, match="G4"):
        benchmark_problem("G4")
