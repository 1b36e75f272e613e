"""A model defined outside the package is a first-class model: what a class declares in its
own body (`docs/architecture.md`) reaches configurations, rollouts, sweeps and fits.

The new friction law is isotropic quadratic drag, f = -c |v| v in each link's frame, whose
power -c |v|^3 is never positive.
"""

from __future__ import annotations

import tomllib
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jaxtyping import Array, Float

import jaxsnake as js
from jaxsnake import config as C
from jaxsnake._closed_loop_term import _is_batch_minor
from jaxsnake.checks import as_float_array, check_nonnegative


class QuadraticDrag(js.AbstractFriction):
    """Isotropic quadratic drag, f = -c |v| v."""

    supports_batch_minor: ClassVar[bool] = True
    config_name: ClassVar[str] = "quadratic_drag"
    config_parameters: ClassVar[tuple[js.Parameter, ...]] = (
        js.Parameter("c", "N s²/m²", "drag coefficient", default=2.0),
    )
    fitted_coefficients: ClassVar[tuple[str, ...]] = ("c",)

    c: Float[Array, "*batch"]

    def __init__(self, c):
        self.c = as_float_array("c", c)

    def __check_init__(self):
        check_nonnegative("c", self.c)

    def link_frame_force(self, mass, v_t, v_n):
        # |v| with a finite derivative at rest (the robot starts there): the derivative of
        # jnp.sqrt at 0 is infinite, and a forward-mode tangent through it is then NaN.
        squared = v_t**2 + v_n**2
        moving = squared > 0
        speed = jnp.where(moving, jnp.sqrt(jnp.where(moving, squared, 1.0)), 0.0)
        return -self.c * speed * v_t, -self.c * speed * v_n


class SteeperUndulation(js.LateralUndulation):
    """A subclass that changes nothing, and declares nothing."""


def test_a_new_friction_law_is_a_configuration_model(tmp_path):
    config = C.default_config()
    config["friction"] = {"model": "quadratic_drag"}
    checked = C.validate(C.merge(C.default_config(), {"friction": {"model": "quadratic_drag"}}))
    assert checked["friction"] == {"model": "quadratic_drag", "c": 2.0}  # its own default
    text = C.dump_config(checked)
    assert "c = 2.0 # N s²/m², drag coefficient" in text
    assert '"quadratic_drag"' in text.split("[friction]")[1].splitlines()[1]  # listed as a model
    assert tomllib.loads(text) == checked
    robot, _, _, _ = C.build(checked)
    assert isinstance(robot.friction, QuadraticDrag)
    bad = C.merge(C.default_config(), {"friction": {"model": "quadratic_drag", "c": -1.0}})
    try:
        C.validate(bad)
    except C.ConfigError as error:
        assert error.key == "friction.c"
    else:
        raise AssertionError("a negative drag coefficient was accepted")


def test_a_new_friction_law_rolls_out_dissipates_and_sweeps():
    robot = js.SnakeRobot(5, 0.1, 0.5, QuadraticDrag(3.0))
    gait = js.LateralUndulation(0.5, 2.0, 0.6)
    controller = js.LinearisingPD(20.0, 5.0)
    ts = jnp.linspace(0.0, 2.0, 21)
    trajectory = js.simulate(robot, gait, controller, 2.0, ts=ts, rtol=1e-8, atol=1e-10)
    assert bool(trajectory.success)
    # Friction power sum f . v = -c |v|^3 <= 0 at every save time.
    powers = []
    for x in trajectory.x:
        f_x, f_y = js.friction_forces(robot, x)
        (v_x, v_y) = js.link_velocities(robot, x)
        powers.append(float(jnp.sum(f_x * v_x + f_y * v_y)))
    assert max(powers) <= 0.0 and min(powers) < 0.0
    # A batch of it runs in the batch-minor layout, and matches its own rollouts.
    batch = js.sweep(
        js.SnakeRobot(5, 0.1, 0.5, QuadraticDrag(np.array([1.0, 3.0]))),
        gait,
        controller,
        2.0,
        ts=ts,
        rtol=1e-8,
        atol=1e-10,
    )
    np.testing.assert_allclose(batch.x[1], trajectory.x, rtol=0, atol=1e-6)
    two = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), (robot, gait, controller))
    assert _is_batch_minor(*two, 2)
    # grid_sweep records the coefficient's unit from the class.
    dataset = js.grid_sweep(robot, gait, controller, 1.0, {"c": [1.0, 2.0]})
    assert dataset["c"].attrs["units"] == "N s²/m²"


def test_the_batch_minor_declaration_is_not_inherited():
    robot = js.SnakeRobot(4, 0.1, 0.5, js.ViscousFriction(1.0, 5.0))
    controller = js.LinearisingPD(20.0, 5.0)
    declared = js.LateralUndulation(0.5, 2.0, 0.6)
    undeclared = SteeperUndulation(0.5, 2.0, 0.6)
    stack = lambda tree: jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), tree)
    assert _is_batch_minor(stack(robot), stack(declared), stack(controller), 2)
    assert not _is_batch_minor(stack(robot), stack(undeclared), stack(controller), 2)


def test_a_new_friction_law_is_fitted_by_its_declared_coefficients():
    robot = js.SnakeRobot(5, 0.1, 0.5, QuadraticDrag(3.0))
    gait = js.LateralUndulation(0.5, 2.0, 0.6)
    controller = js.LinearisingPD(20.0, 5.0)
    ts = jnp.linspace(0.0, 3.0, 31)
    observed = js.simulate(robot, gait, controller, 3.0, ts=ts, rtol=1e-9, atol=1e-11)
    guess = js.SnakeRobot(5, 0.1, 0.5, QuadraticDrag(1.5))
    result = js.fit_friction(guess, gait, controller, ts, observed.position, steps=60)
    assert set(result.coefficients) == {"c"}
    # Noise-free observations: the coefficient to the rollouts' accuracy.
    np.testing.assert_allclose(result.coefficients["c"], 3.0, rtol=1e-5)
    assert result.rms < 1e-6 and np.isfinite(result.standard_errors["c"])


class NaiveQuadraticDrag(QuadraticDrag):
    """The same law with |v| as jnp.sqrt(v_t**2 + v_n**2): its derivative is infinite at
    rest, where every rollout starts, so a forward-mode tangent through it is NaN."""

    def link_frame_force(self, mass, v_t, v_n):
        speed = jnp.sqrt(v_t**2 + v_n**2)
        return -self.c * speed * v_t, -self.c * speed * v_n


def test_a_law_without_a_derivative_at_rest_is_refused_by_the_fit_with_its_cause():
    gait, controller = js.LateralUndulation(0.5, 2.0, 0.6), js.LinearisingPD(20.0, 5.0)
    ts = jnp.linspace(0.0, 1.0, 5)
    guess = js.SnakeRobot(3, 0.1, 0.5, NaiveQuadraticDrag(1.5))
    observed = np.zeros((5, 2))
    with pytest.raises(ValueError, match="NaiveQuadraticDrag.*jnp.sqrt.*optax.lbfgs"):
        js.fit_friction(guess, gait, controller, ts, observed, steps=3)
    # An optax optimiser steps on the reverse-mode gradient, which the NaN does not reach
    # (it flows to the fixed start's cotangent): the fit stands, and its standard errors,
    # from the forward-mode Jacobian, are NaN with a warning that says why.
    with pytest.warns(RuntimeWarning, match="NaiveQuadraticDrag.*standard errors are NaN"):
        fit = js.fit_friction(
            guess, gait, controller, ts, observed, steps=2, optimizer=optax.sgd(1e-3)
        )
    assert np.isfinite(fit.rms) and np.isfinite(fit.coefficients["c"])
    assert np.isnan(fit.standard_errors["c"])
