"""The benchmark gait-optimisation problems, and their configurations for the command line."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import jaxsnake as js
from jaxsnake import config as C
from jaxsnake._optimise import benchmark_problem, gait_leaf_names
from jaxsnake.commands.optimise import load_optimise_config, problem_config

# name: (free parameters, friction law, power limit (W))
PROBLEMS = {
    "G3": (3, js.ViscousFriction, 1.0),
    "G19": (19, js.ViscousFriction, 1.0),
    "G3C": (3, js.CoulombFriction, 5.0),
    "G19C": (19, js.CoulombFriction, 5.0),
}


def leaves(gait):
    return dict(zip(gait_leaf_names(gait), jax.tree_util.tree_leaves(gait), strict=True))


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_benchmark_problems(name):
    n_free, friction, max_power = PROBLEMS[name]
    robot, gait, controller, objective, constraints, bounds = benchmark_problem(name)
    assert robot.n_links == 10 and type(robot.friction) is friction
    if friction is js.CoulombFriction:  # the book's ground, exact: stick and slip resolved
        assert (float(robot.friction.mu_t), float(robot.friction.mu_n)) == (0.1, 1.0)
        assert robot.friction.smoothing is None
        assert isinstance(js.default_solver(robot, controller), js.MoreauTimeStepping)
    else:
        assert (float(robot.friction.ct), float(robot.friction.cn)) == (1.0, 10.0)
    assert objective.times == (10.0, 20.0)
    assert float(constraints[0].max_power) == max_power
    sizes = {n: np.size(leaf) for n, leaf in leaves(gait).items()}
    assert sum(s for n, s in sizes.items() if bounds.get(n, ()) is not None) == n_free


def test_an_unknown_problem_is_refused():
    with pytest.raises(ValueError, match="G4"):
        benchmark_problem("G4")


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_a_problem_configuration_builds_the_problem(name):
    """`jaxsnake optimise --problem NAME` solves the same problem as the Python API."""
    robot, gait, controller, objective, constraints, _ = benchmark_problem(name)
    config = load_optimise_config(None, problem=name)
    built_robot, built_gait, built_controller, _ = C.build(config)
    assert type(built_robot.friction) is type(robot.friction)
    for a, b in zip(jax.tree_util.tree_leaves(built_robot), jax.tree_util.tree_leaves(robot), strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(jax.tree_util.tree_leaves(built_gait), jax.tree_util.tree_leaves(gait), strict=True):
        np.testing.assert_array_equal(a, b)
    assert config["optimise"]["max_power"] == float(constraints[0].max_power)
    assert problem_config(name)["optimise"]["problem"] == name


def test_the_command_line_refuses_an_unknown_problem_naming_the_choices():
    with pytest.raises(C.ConfigError, match="G19C"):
        load_optimise_config(None, problem="G5")
