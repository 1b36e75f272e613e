"""The steady objectives and constraints (`SteadyVelocity`, `SteadyCostOfTransport`,
`SteadyPowerLimit`; jaxsnake/_optimise/steady.py), read on the periodic orbit and
differentiated through its fixed point by the implicit function theorem.

Checked against `jaxsnake.periodic_orbit`, an independent path to the same orbit (Newton
on the host with the Jacobian by forward mode, against the rollout's own Newton loop
under `jit`): the terms' values, and the gradient against central differences of
`periodic_orbit` itself; and the optimiser against the amplitude at which the orbit's
net power meets its limit.
"""

from __future__ import annotations

import dataclasses

import diffrax
import equinox as eqx
import jax
import numpy as np
import pytest

import jaxsnake as js
from jaxsnake._engine import add_batch_axis
from jaxsnake._optimise.rollout import evaluate_terms
from jaxsnake._optimise.steady import is_steady, make_steady_rollout

N = 5
ROBOT = js.SnakeRobot(N, 0.07, 1.0, js.ViscousFriction(1.0, 10.0))
GAIT = js.LateralUndulation(0.4, 2.0, 0.6)
CONTROLLER = js.LinearisingPD(20.0, 5.0)
TERMS = (js.SteadyVelocity(), -js.SteadyCostOfTransport())
POWER = js.SteadyPowerLimit(1.0, absolute=False)
# Tsit5 rather than the default Dopri8: a program of 7 stages rather than 13 compiles in
# about half the time, and the checks are of the fixed point's derivative, not the solver.
OPTIONS = js.SolveOptions(solver=diffrax.Tsit5())


def _orbit(gait):
    return js.periodic_orbit(ROBOT, gait, CONTROLLER, options=OPTIONS)


@pytest.fixture(scope="module")
def steady_terms():
    """The steady velocity (with its reverse-mode gradient), cost of transport and net
    power of a gait, through one jitted rollout."""
    rollout = make_steady_rollout(ROBOT, GAIT, CONTROLLER, None, 1, OPTIONS)

    @eqx.filter_jit
    def velocity_and_grad(gait):
        def velocity(gait):
            trajectory = rollout(add_batch_axis(gait))
            f, g = evaluate_terms(TERMS[0], (POWER,), trajectory)
            cost = eqx.filter_vmap(TERMS[1])(trajectory)
            return f[0], (cost[0], g[0, 0], trajectory.success[0])

        return eqx.filter_value_and_grad(velocity, has_aux=True)(gait)

    return velocity_and_grad


def test_the_steady_terms_are_those_of_the_periodic_orbit(steady_terms):
    (velocity, (negative_cost, g, success)), _ = steady_terms(GAIT)
    orbit = _orbit(GAIT)
    assert bool(success)
    np.testing.assert_allclose(float(velocity), float(orbit.forward_velocity), rtol=1e-8)
    # the net work is integrated under step-size control, the absolute work beside it
    np.testing.assert_allclose(float(g) + 1.0, float(orbit.mean_net_power), rtol=1e-6)
    np.testing.assert_allclose(-float(negative_cost), float(orbit.cost_of_transport()), rtol=2e-3)
    assert float(orbit.mean_net_power) < 1.0 and float(g) < 0


def test_the_steady_velocity_gradient_is_that_of_periodic_orbit(steady_terms):
    """Reverse mode through the fixed point against central differences of the orbit."""
    _, gradient = steady_terms(GAIT)
    for name in ("amplitude", "angular_frequency", "phase_shift"):
        h = 1e-5
        values = []
        for sign in (1.0, -1.0):
            moved = eqx.tree_at(
                lambda g, n=name: getattr(g, n), GAIT, getattr(GAIT, name) + sign * h
            )
            values.append(float(_orbit(moved).forward_velocity))
        central = (values[0] - values[1]) / (2 * h)
        np.testing.assert_allclose(float(getattr(gradient, name)), central, rtol=1e-6, atol=1e-9)
    # the offset breaks the mirror symmetry only to second order: no first-order speed
    assert abs(float(gradient.offset)) < 1e-3 * abs(float(gradient.amplitude))


def test_slsqp_on_steady_terms_stops_where_the_orbit_power_meets_its_limit():
    """Speed grows with amplitude here, so the optimum is the amplitude at which the
    orbit's net power meets the limit; the limit is set at amplitude 0.3's power."""
    limit = float(_orbit(js.LateralUndulation(0.3, 2.0, 0.6)).mean_net_power)
    slower = float(_orbit(js.LateralUndulation(0.25, 2.0, 0.6)).forward_velocity)
    assert slower < float(_orbit(js.LateralUndulation(0.3, 2.0, 0.6)).forward_velocity)
    result = js.optimise_gait(
        ROBOT,
        js.LateralUndulation(0.15, 2.0, 0.6),
        CONTROLLER,
        js.SteadyVelocity(),
        constraints=[js.SteadyPowerLimit(limit, absolute=False)],
        bounds={
            "amplitude": (0.05, 0.6),
            "angular_frequency": None,
            "phase_shift": None,
            "offset": None,
        },
        steps=15,
        method="slsqp",
        options=dataclasses.replace(OPTIONS, adjoint=diffrax.ForwardMode()),
    )
    assert result.feasible
    np.testing.assert_allclose(float(result.gait.amplitude), 0.3, atol=2e-3)
    orbit = _orbit(result.gait)
    np.testing.assert_allclose(result.objective, float(orbit.forward_velocity), rtol=1e-8)
    assert float(orbit.mean_net_power) <= limit


def test_steady_terms_compose_and_refuse_a_mixture():
    assert is_steady(js.SteadyVelocity() - 0.1 * js.SteadyCostOfTransport())
    assert not is_steady(js.AverageSpeed(1.0, 2.0))
    with pytest.raises(ValueError, match="steady terms"):
        is_steady(js.SteadyVelocity() + js.AverageSpeed(1.0, 2.0))
    with pytest.raises(ValueError, match="not a mixture"):
        js.optimise_gait(
            ROBOT, GAIT, CONTROLLER, js.SteadyVelocity(), steps=1,
            constraints=[js.MeanPowerLimit(1.0, 1.0, 2.0)],
        )  # fmt: skip
    with pytest.raises(ValueError, match="t1 and ts do not apply"):
        js.optimise_gait(ROBOT, GAIT, CONTROLLER, js.SteadyVelocity(), steps=1, t1=5.0)
    with pytest.raises(ValueError, match="max_power"):
        js.SteadyPowerLimit(-1.0)
    with pytest.raises(TypeError, match="absolute"):
        js.SteadyPowerLimit(1.0, absolute="no")


def test_steady_terms_need_ground_with_the_plane_symmetry():
    pegs = js.SnakeRobot(
        N, 0.07, 1.0, js.ViscousFriction(1.0, 10.0),
        environment=js.Environment(pegs=[[0.5, 0.2, 0.03]]),
    )  # fmt: skip
    with pytest.raises(ValueError, match="open ground"):
        js.optimise_gait(pegs, GAIT, CONTROLLER, js.SteadyVelocity(), steps=1)


def test_a_differentiated_robot_is_refused_by_name():
    rollout = make_steady_rollout(ROBOT, GAIT, CONTROLLER, None, 1, OPTIONS)

    def velocity(robot):
        trajectory = rollout(add_batch_axis(GAIT), robot)
        return evaluate_terms(TERMS[0], (), trajectory)[0][0]

    with pytest.raises(ValueError, match="with respect to the gait only"):
        jax.grad(lambda mass: velocity(eqx.tree_at(lambda r: r.mass, ROBOT, mass)))(ROBOT.mass)
