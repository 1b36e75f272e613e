"""`SolveOptions`, the one options object of every rollout: the same rollout as its keyword
shortcuts, the calling function's own default tolerances, and misuse refused by name."""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsnake as js
from jaxsnake import _fit
from jaxsnake._optimise import gait as optimise_module
from jaxsnake._optimise.rollout import make_rollout
from jaxsnake._solve_options import resolve_options, solve_options

ROBOT = js.SnakeRobot(3, 0.07, 1.0, js.ViscousFriction(1.0, 10.0))
GAIT = js.LateralUndulation(0.4, 2.0, 0.6)
CONTROLLER = js.LinearisingPD(20.0, 5.0)
TS = jnp.linspace(0.0, 0.5, 3)
TIGHT = js.SolveOptions(rtol=1e-9, atol=1e-11, max_steps=4096)


def test_options_and_their_shortcuts_give_the_same_rollout_and_sweep():
    by_options = js.simulate(ROBOT, GAIT, CONTROLLER, 0.5, ts=TS, options=TIGHT)
    by_keywords = js.simulate(
        ROBOT, GAIT, CONTROLLER, 0.5, ts=TS, rtol=1e-9, atol=1e-11, max_steps=4096
    )
    np.testing.assert_array_equal(by_options.x, by_keywords.x)
    batch = js.LateralUndulation(jnp.asarray([0.3, 0.4]), 2.0, 0.6)
    swept = js.sweep(ROBOT, batch, CONTROLLER, 0.5, ts=TS, options=TIGHT)
    np.testing.assert_allclose(swept.x[1], by_options.x, rtol=0, atol=1e-9)
    # Looser tolerances are a different rollout: the options are not ignored.
    loose = js.simulate(ROBOT, GAIT, CONTROLLER, 0.5, ts=TS, rtol=1e-3, atol=1e-3)
    assert float(jnp.max(jnp.abs(loose.x - by_options.x))) > 1e-9


def test_fields_left_out_take_the_calling_functions_defaults():
    resolved = resolve_options(ROBOT, CONTROLLER, js.SolveOptions(max_steps=100))
    assert (float(resolved.rtol), float(resolved.atol)) == (1e-6, 1e-8)
    assert resolved.max_steps == 100 and isinstance(resolved.solver, diffrax.Dopri8)
    assert isinstance(resolved.adjoint, diffrax.RecursiveCheckpointAdjoint)
    # The identification's rollouts are tighter unless told otherwise; the optimiser's not.
    for module, options, expected in (
        (_fit, None, (1e-8, 1e-10)),
        (optimise_module, None, (1e-6, 1e-8)),
        (_fit, js.SolveOptions(atol=1e-7), (1e-8, 1e-7)),
    ):
        rollout = make_rollout(
            ROBOT, CONTROLLER, None, 1, 0.0, 0.5, TS, solve_options(options),
            default_tolerances=module.DEFAULT_TOLERANCES,
        )  # fmt: skip
        assert (float(rollout.options.rtol), float(rollout.options.atol)) == expected
    # A constant-step solver's budget covers its horizon.
    moreau = resolve_options(ROBOT, CONTROLLER, js.SolveOptions(solver=js.MoreauTimeStepping(),
                             max_steps=10), horizon=(0.0, 2.0))  # fmt: skip
    assert moreau.max_steps == 2001


def test_misuse_is_refused_by_name():
    with pytest.raises(TypeError, match="not both: got options and rtol, dt0"):
        js.simulate(ROBOT, GAIT, CONTROLLER, 0.5, options=TIGHT, dt0=1e-3, rtol=1e-8)
    with pytest.raises(TypeError, match="options must be a jaxsnake.SolveOptions, got dict"):
        js.sweep(ROBOT, GAIT, CONTROLLER, 0.5, options={"rtol": 1e-9})
    with pytest.raises(ValueError, match="rtol"):
        js.simulate(ROBOT, GAIT, CONTROLLER, 0.5, options=js.SolveOptions(rtol=-1.0))
    with pytest.raises(TypeError, match="unknown solve options: rtl"):
        solve_options(None, rtl=1e-6)
    # The public functions take the shortcuts as `**shortcuts`: a misspelt one is named.
    for run in (js.simulate, js.sweep):
        with pytest.raises(TypeError, match=r"unknown solve options: rtl \(the keyword shortcuts"):
            run(ROBOT, GAIT, CONTROLLER, 0.5, rtl=1e-6)
    with pytest.raises(js.SolverRefusal, match="cannot resolve obstacle contacts"):
        robot = js.SnakeRobot(3, 0.07, 1.0, js.ViscousFriction(1.0, 10.0),
                              environment=js.Environment(pegs=[[0.0, 0.2, 0.03]]))  # fmt: skip
        js.simulate(robot, GAIT, CONTROLLER, 0.5, options=js.SolveOptions(solver=diffrax.Tsit5()))


def test_a_grid_sweep_records_the_options_it_ran_with(tmp_path):
    grid = {"amplitude": [0.3, 0.4]}
    dataset = js.grid_sweep(ROBOT, GAIT, CONTROLLER, 0.5, grid, options=TIGHT)
    assert (dataset.attrs["rtol"], dataset.attrs["atol"]) == (1e-9, 1e-11)
    assert dataset.attrs["max_steps"] == 4096 and dataset.attrs["solver"] == "Dopri8"


def test_periodic_orbit_takes_the_options_too():
    with pytest.raises(TypeError, match="not both: got options and solve_rtol"):
        js.periodic_orbit(ROBOT, GAIT, CONTROLLER, options=TIGHT, solve_rtol=1e-8)
    # The options reach the period's rollouts: a budget of two steps cannot settle.
    with pytest.raises(eqx.EquinoxRuntimeError, match="maximum number of solver steps"):
        js.periodic_orbit(ROBOT, GAIT, CONTROLLER, options=js.SolveOptions(max_steps=2))


def test_rollouts_that_differ_only_in_tolerances_or_step_share_one_compilation():
    # A convergence study in the tolerances or in h compiles once: both are array leaves
    # once resolved, the step given as a plain number too. (`_cached` is equinox's jitted
    # function behind `filter_jit`; its cache holds one entry per compilation.)
    from jaxsnake._simulate import _simulate_one

    def compilations():
        return _simulate_one._cached._cache_size()

    ts = jnp.linspace(0.0, 0.2, 3)
    js.simulate(ROBOT, GAIT, CONTROLLER, 0.2, ts=ts, rtol=1e-6, atol=1e-8)
    before = compilations()
    for rtol, atol in ((1e-8, 1e-10), (1e-4, 1e-6)):
        js.simulate(ROBOT, GAIT, CONTROLLER, 0.2, ts=ts, rtol=rtol, atol=atol)
    assert compilations() == before
    coulomb = js.SnakeRobot(3, 0.07, 1.0, js.CoulombFriction(0.1, 1.0))
    runs = {h: js.simulate(coulomb, GAIT, CONTROLLER, 0.2, ts=ts, dt0=h) for h in (1e-3, 2e-3)}
    default = js.simulate(coulomb, GAIT, CONTROLLER, 0.2, ts=ts)  # MoreauTimeStepping's step
    assert compilations() == before + 1
    # The step is not ignored: 2 ms is another rollout; the default is 1 ms's.
    assert float(jnp.max(jnp.abs(runs[2e-3].x - runs[1e-3].x))) > 1e-9
    np.testing.assert_array_equal(default.x, runs[1e-3].x)
