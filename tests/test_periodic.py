"""Steady gaits as periodic orbits (`jaxsnake.periodic_orbit`, jaxsnake/_periodic.py).

Checked against references written here: a long rollout from rest, which settles onto
the orbit (its per-period net motion and its reduced state); the analytic multipliers of
the shape under the linearising controller, whose tracking error obeys
e'' + kd e' + kp e = 0 whatever the friction (2.45a), so that 2(N-1) of the period map's
multipliers are exp(lambda T) with lambda the roots of s^2 + kd s + kp; the contraction
of a long rollout towards the orbit, against the largest multiplier; and central finite
differences of the period map.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsnake as js
from jaxsnake._reductions import reduced_state, state_of_reduced

N = 5
GAIT = js.LateralUndulation(0.4, 2.0, 0.6)
PERIOD = 2 * np.pi / 2.0
CONTROLLER = js.LinearisingPD(20.0, 5.0)


def _robot(friction=None, environment=None):
    friction = js.ViscousFriction(1.0, 10.0) if friction is None else friction
    return js.SnakeRobot(N, 0.07, 1.0, friction, environment=environment)


def _rotation(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def _per_period(robot, gait, controller, periods, **kwargs):
    """A long rollout from rest saved at every period: the reduced states and, per
    period, the net motion in the heading frame at its start."""
    ts = PERIOD * np.arange(periods + 1)
    trajectory = js.simulate(robot, gait, controller, ts[-1], ts=jnp.asarray(ts), **kwargs)
    x = np.asarray(trajectory.x)
    heading = x[:, :N].mean(axis=1)
    moves = []
    for k in range(periods):
        d = _rotation(-heading[k]) @ (x[k + 1, N : N + 2] - x[k, N : N + 2])
        moves.append([d[0], d[1], heading[k + 1] - heading[k]])
    reduced = np.stack([np.asarray(reduced_state(robot, jnp.asarray(s))) for s in x])
    return reduced, np.asarray(moves)


@pytest.fixture(scope="module")
def viscous_orbit():
    return js.periodic_orbit(_robot(), GAIT, CONTROLLER)


def test_the_reduced_state_round_trips_and_drops_the_plane_symmetry():
    rng = np.random.default_rng(0)
    robot = _robot()
    r = jnp.asarray(rng.normal(size=2 * N + 1))
    x = state_of_reduced(robot, r)
    np.testing.assert_allclose(reduced_state(robot, x), r, atol=1e-12)
    assert abs(float(jnp.mean(x[:N]))) < 1e-12
    # A turned and shifted copy has the same reduced state.
    angle = 0.7
    turned = np.asarray(x).copy()
    turned[:N] += angle
    turned[N : N + 2] = _rotation(angle) @ turned[N : N + 2] + [1.0, -2.0]
    turned[2 * N + 2 :] = _rotation(angle) @ turned[2 * N + 2 :]
    np.testing.assert_allclose(reduced_state(robot, jnp.asarray(turned)), r, atol=1e-12)


def test_the_orbit_is_where_a_long_rollout_settles(viscous_orbit):
    orbit = viscous_orbit
    assert float(orbit.residual) < 1e-8
    reduced, moves = _per_period(_robot(), GAIT, CONTROLLER, 16, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(reduced[-1], orbit.reduced, atol=1e-7)
    np.testing.assert_allclose(moves[-1], orbit.displacement, atol=1e-8)
    assert float(orbit.forward_velocity) > 0.01
    assert abs(float(orbit.turning_rate)) < 0.1 * abs(float(orbit.forward_velocity)) / 0.07
    # The steady mean power is the last period's mean power of the long rollout.
    assert float(orbit.mean_power) > 0 and float(orbit.mean_power) >= float(orbit.mean_net_power)


def test_the_shape_multipliers_are_those_of_the_tracking_error(viscous_orbit):
    kp, kd = 20.0, 5.0
    roots = np.roots([1.0, kd, kp])
    expected = np.exp(roots * PERIOD)
    multipliers = np.asarray(viscous_orbit.multipliers)
    for value in expected:  # each with multiplicity N - 1
        close = np.abs(multipliers - value) < 1e-6 * max(1.0, abs(value)) + 1e-9
        assert close.sum() >= N - 1, (value, multipliers)
    assert bool(viscous_orbit.is_stable)


def test_the_largest_multiplier_is_the_rate_a_rollout_approaches_the_orbit(viscous_orbit):
    orbit = viscous_orbit
    reduced, _ = _per_period(_robot(), GAIT, CONTROLLER, 4, rtol=1e-10, atol=1e-12)
    distance = np.linalg.norm(reduced - np.asarray(orbit.reduced), axis=1)
    # The next multipliers are far smaller, so from the second period on the distance
    # falls by the largest one per period (until it meets the solve's tolerance).
    ratios = distance[2:4] / distance[1:3]
    radius = float(orbit.spectral_radius)
    assert 0.0 < radius < 1.0
    assert distance[3] > 1e-6
    np.testing.assert_allclose(ratios, radius, rtol=0.1)


def test_the_period_map_jacobian_matches_finite_differences(viscous_orbit):
    orbit = viscous_orbit
    robot = _robot()

    def period_map(r):
        x = js.simulate(
            robot, GAIT, CONTROLLER, PERIOD, x0=state_of_reduced(robot, r),
            ts=jnp.asarray([PERIOD]), rtol=1e-11, atol=1e-13,
        ).x[-1]  # fmt: skip
        return np.asarray(reduced_state(robot, x))

    step = 1e-5
    for column in (0, N, 2 * N - 1, 2 * N):  # a joint angle and rate, a velocity, the turn
        e = np.zeros(2 * N + 1)
        e[column] = step
        central = (period_map(orbit.reduced + e) - period_map(orbit.reduced - e)) / (2 * step)
        np.testing.assert_allclose(np.asarray(orbit.jacobian)[:, column], central, atol=1e-5)


def test_orbits_on_exact_coulomb_ground_under_both_controllers():
    # Exact Coulomb friction through MoreauTimeStepping: the discrete scheme's own period
    # map, with a period of whole steps so that a long rollout repeats it exactly.
    robot = _robot(js.CoulombFriction(0.1, 1.0))
    step = PERIOD / 1600

    # Under LinearisingPD one mode relaxes slowly on rate-independent ground: its
    # multiplier lies just inside the unit circle, and a long rollout from rest creeps
    # towards the orbit at exactly that rate.
    orbit = js.periodic_orbit(robot, GAIT, CONTROLLER, dt0=step)
    assert float(orbit.residual) < 1e-9
    radius = float(orbit.spectral_radius)
    assert 0.99 < radius < 1.0 and bool(orbit.is_stable)
    reduced, moves = _per_period(robot, GAIT, CONTROLLER, 30, dt0=step)
    distance = np.linalg.norm(reduced - np.asarray(orbit.reduced), axis=1)
    rate = (distance[30] / distance[3]) ** (1 / 27)
    assert abs(rate - radius) < 2e-4
    assert float(orbit.forward_velocity) > 0.1

    # Under soft TorquePD the links come to rest within each period: the map forgets its
    # start, its multipliers vanish, and a rollout from rest is on the orbit at once.
    controller = js.TorquePD(5.0, 0.5)
    orbit = js.periodic_orbit(robot, GAIT, controller, dt0=step)
    assert float(orbit.spectral_radius) < 1e-2
    _, moves = _per_period(robot, GAIT, controller, 4, dt0=step)
    np.testing.assert_allclose(moves[-1], orbit.displacement, atol=1e-9)
    assert float(orbit.forward_velocity) > 1e-3


def test_path_following_on_a_straight_path_is_an_exponentially_stable_orbit():
    # The orbit keeps the cross-track offset and the heading; on it both are periodic
    # about the path. A robot started off the path rings onto it (a complex pair of
    # multipliers), and near the orbit each period's deviation is the Jacobian times the
    # last: the multipliers describe how the guidance converges (Liljebaeck et al., 2011).
    path = jnp.asarray([[-1.0, 0.2], [9.0, 0.2]])
    gait = js.PathFollowing(GAIT, path, look_ahead=1.0, gain=0.2)
    robot = _robot()
    orbit = js.periodic_orbit(robot, gait, CONTROLLER)
    n = N
    assert orbit.reduced.shape == (2 * n + 3,)
    assert float(orbit.residual) < 1e-8
    assert 0.5 < float(orbit.spectral_radius) < 1.0
    leading = np.asarray(orbit.multipliers)[:2]
    assert abs(leading[0].imag) > 0.05 and np.isclose(leading[0], np.conj(leading[1]))
    assert abs(float(orbit.turning_rate)) < 1e-8  # along the path, on average
    assert abs(float(orbit.reduced[n])) < 0.05  # the CM near the path at the period's start
    assert float(orbit.forward_velocity) > 0.01
    # From 5 cm off the path, at rest.
    start = jnp.zeros(2 * n + 4).at[n + 1].set(0.25)
    ts = PERIOD * np.arange(0, 31)
    trajectory = js.simulate(
        robot, gait, CONTROLLER, ts[-1], x0=start, ts=jnp.asarray(ts), rtol=1e-10, atol=1e-12
    )
    x = np.asarray(trajectory.x)
    reduced = np.concatenate([x[:, :n], x[:, n + 1 : n + 2] - 0.2, x[:, n + 2 :]], axis=1)
    deviation = reduced - np.asarray(orbit.reduced)
    distance = np.linalg.norm(deviation, axis=1)
    assert distance[30] < 0.1 * distance[1]
    jacobian = np.asarray(orbit.jacobian)
    for k in range(20, 30):
        predicted = jacobian @ deviation[k]
        assert np.linalg.norm(deviation[k + 1] - predicted) < 0.05 * distance[k + 1]


def test_heading_control_keeps_the_heading_on_its_orbit():
    gait = js.HeadingControl(GAIT, 0.2, 0.3)
    orbit = js.periodic_orbit(_robot(), gait, CONTROLLER)
    assert orbit.reduced.shape == (2 * N + 2,)
    assert float(orbit.residual) < 1e-8
    assert bool(orbit.is_stable)
    assert abs(float(orbit.turning_rate)) < 1e-8
    # Steered to 0.3 rad: the CM moves along that heading (to within the gait's drift).
    shift = np.asarray(orbit.displacement[:2])
    heading = float(jnp.mean(orbit.state[:N]))
    direction = heading + np.arctan2(shift[1], shift[0])
    assert abs(direction - 0.3) < 0.1


@pytest.mark.parametrize(
    "robot, gait, match",
    [
        (_robot(environment=js.Environment(slope=0.1)), GAIT, "level ground"),
        (_robot(environment=js.Environment(pegs=[[0.0, 0.3, 0.03]])), GAIT, "open ground"),
        (
            _robot(),
            js.PathFollowing(GAIT, [[0.0, 0.0], [1.0, 0.0], [2.0, 1.0]], 1.0, 0.2),
            "straight path",
        ),
        (_robot(), js.CallableGait(lambda t: GAIT(t, N - 1)), "periodic"),
    ],
)
def test_ground_and_gaits_without_the_symmetry_are_refused(robot, gait, match):
    with pytest.raises(ValueError, match=match):
        js.periodic_orbit(robot, gait, CONTROLLER)


def test_newton_that_does_not_converge_says_so():
    with pytest.raises(RuntimeError, match="did not converge"):
        js.periodic_orbit(_robot(), GAIT, CONTROLLER, settle_periods=0, max_newton_steps=1)


def test_chord_steps_reach_newtons_orbit_with_fewer_jacobians(monkeypatch):
    """The chord steps keep the period map's Jacobian while the residual contracts; with
    `CHORD_CONTRACTION` 0 every step takes a fresh one (Newton's method). Both find the
    same orbit and multipliers, the chord steps with fewer forward-mode rollouts."""
    from jaxsnake import _periodic

    path = jnp.asarray([[-1.0, 0.2], [9.0, 0.2]])
    gait = js.PathFollowing(GAIT, path, look_ahead=1.0, gain=0.2)
    x0 = jnp.zeros(2 * N + 4).at[N + 1].set(0.7)  # 0.5 m off the path
    jacobians = []
    original = _periodic._map_jacobian_and_ends

    def counted(*args):
        jacobians.append(1)
        return original(*args)

    monkeypatch.setattr(_periodic, "_map_jacobian_and_ends", counted)
    chord = js.periodic_orbit(_robot(), gait, CONTROLLER, x0=x0)
    chord_jacobians = len(jacobians)
    jacobians.clear()
    monkeypatch.setattr(_periodic, "CHORD_CONTRACTION", 0.0)
    newton = js.periodic_orbit(_robot(), gait, CONTROLLER, x0=x0)
    assert int(newton.newton_steps) >= 2
    assert chord_jacobians < len(jacobians)
    # What the orbit reports: its steps' Jacobians, the multipliers' one not counted; with
    # no chord steps a fresh one at every step but the last, whose residual passed the test.
    assert int(chord.jacobians) == chord_jacobians - 1
    assert int(newton.jacobians) == len(jacobians) - 1 == int(newton.newton_steps) - 1
    np.testing.assert_allclose(chord.reduced, newton.reduced, atol=1e-8)
    np.testing.assert_allclose(
        np.sort(np.abs(chord.multipliers)), np.sort(np.abs(newton.multipliers)), atol=1e-8
    )


def test_a_neutral_direction_stops_newton_with_the_reason():
    # Without a gain the guidance never feeds the cross-track offset back: the period map
    # moves the offset by the same amount wherever it starts, a multiplier of exactly 1,
    # and Newton's system J - I is singular at its first step.
    path = jnp.asarray([[-1.0, 0.0], [9.0, 0.0]])
    gait = js.PathFollowing(GAIT, path, look_ahead=1.0, gain=0.0)
    with pytest.raises(RuntimeError, match="at Newton step 1 .* multiplier of exactly 1"):
        js.periodic_orbit(_robot(), gait, CONTROLLER)


def test_a_batch_of_orbits_is_each_orbit_found_alone():
    """`periodic_orbits`, Newton inside one vmapped program, against `periodic_orbit`'s
    Newton on the host, gait by gait."""
    robot = _robot()
    amplitudes, shifts = np.array([0.3, 0.5]), np.array([0.6, 0.8])
    gaits = js.LateralUndulation(amplitudes, np.full(2, 2.0), shifts, np.zeros(2))
    batch = js.periodic_orbits(robot, gaits, CONTROLLER)
    assert np.all(np.asarray(batch.converged))
    for k in range(2):
        alone = js.periodic_orbit(
            robot, js.LateralUndulation(amplitudes[k], 2.0, shifts[k]), CONTROLLER
        )
        np.testing.assert_allclose(batch.reduced[k], alone.reduced, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(batch.forward_velocity[k], alone.forward_velocity, rtol=1e-9)
        np.testing.assert_allclose(batch.spectral_radius[k], alone.spectral_radius, rtol=1e-6)
        by_size = lambda m: np.sort_complex(np.round(np.asarray(m), 8))
        np.testing.assert_allclose(
            by_size(batch.multipliers[k]), by_size(alone.multipliers), atol=1e-6
        )
    with pytest.raises(ValueError, match="every array leaf leading with the same batch size"):
        js.periodic_orbits(robot, js.LateralUndulation(amplitudes, 2.0, 0.6), CONTROLLER)


def test_a_batch_takes_chord_steps_to_newtons_orbits(monkeypatch):
    """The batch's chord steps (kept Jacobians, refreshed batch-wide where a gait's
    residual contracts too slowly) find the orbits and multipliers that a fresh Jacobian
    at every step finds (`CHORD_CONTRACTION` 0: Newton's method), with fewer Jacobians."""
    from jaxsnake import _orbit_batch

    robot = _robot()
    # From rest (no settling) Newton takes several steps to these orbits.
    gaits = js.LateralUndulation(
        np.array([0.3, 0.5]), np.full(2, 2.0), np.array([0.6, 0.8]), np.zeros(2)
    )
    chord = js.periodic_orbits(robot, gaits, CONTROLLER, settle_periods=0)
    monkeypatch.setattr(_orbit_batch, "CHORD_CONTRACTION", 0.0)
    newton = js.periodic_orbits(robot, gaits, CONTROLLER, settle_periods=0)
    assert np.all(np.asarray(chord.converged)) and np.all(np.asarray(newton.converged))
    # A fresh Jacobian at every step but the last, whose residual passed the test.
    assert np.all(np.asarray(newton.newton_steps) >= 3)
    np.testing.assert_array_equal(newton.jacobians, np.asarray(newton.newton_steps) - 1)
    assert np.all(np.asarray(chord.jacobians) < np.asarray(newton.jacobians))
    np.testing.assert_allclose(chord.reduced, newton.reduced, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(chord.forward_velocity, newton.forward_velocity, rtol=1e-9)
    np.testing.assert_allclose(
        np.sort(np.abs(chord.multipliers), -1), np.sort(np.abs(newton.multipliers), -1),
        atol=1e-8,
    )  # fmt: skip


def test_a_batch_marks_the_gaits_whose_orbit_newton_did_not_find():
    """From rest with one Newton step, a gait of zero amplitude has its orbit (rest maps to
    rest) and an undulating one has not: the batch says so, and what Newton found is NaN
    for that gait alone."""
    gaits = js.LateralUndulation(
        np.array([0.0, 0.5]), np.full(2, 2.0), np.full(2, 0.6), np.zeros(2)
    )
    batch = js.periodic_orbits(_robot(), gaits, CONTROLLER, settle_periods=0, max_newton_steps=1)
    np.testing.assert_array_equal(batch.converged, [True, False])
    np.testing.assert_array_equal(batch.newton_steps, [1, 1])
    np.testing.assert_array_equal(batch.jacobians, [1, 1])
    np.testing.assert_allclose(batch.period, 2 * np.pi / 2.0)
    for name in ("state", "reduced", "displacement", "work", "absolute_work", "multipliers",
                 "jacobian", "residual"):  # fmt: skip
        value = np.asarray(getattr(batch, name))
        assert np.all(np.isfinite(value[0])), name
        assert np.all(np.isnan(value[1])), name
    np.testing.assert_allclose(batch.reduced[0], 0.0, atol=1e-14)
    assert np.isfinite(batch.spectral_radius[0]) and np.isnan(batch.spectral_radius[1])
    assert np.isnan(batch.forward_velocity[1])


def test_anderson_finds_newtons_orbit_with_no_jacobian():
    """Anderson acceleration of the plain period map (no Jacobian, one compiled program)
    finds the orbit Newton finds, for a steering gait whose cross-track offset rings
    (multipliers near 0.8) from 0.5 m off the path; without the multipliers it evaluates no
    Jacobian at all, and says so with NaN."""
    path = jnp.asarray([[-1.0, 0.2], [9.0, 0.2]])
    gait = js.PathFollowing(GAIT, path, look_ahead=2.0, gain=0.05, max_offset=0.3)
    x0 = jnp.zeros(2 * N + 4).at[N + 1].set(0.7)  # 0.5 m off the path
    newton = js.periodic_orbit(_robot(), gait, CONTROLLER, x0=x0)
    anderson = js.periodic_orbit(_robot(), gait, CONTROLLER, x0=x0, method="anderson")
    assert float(newton.spectral_radius) > 0.5  # a slowly settling orbit
    # A plain rollout would take log(1e-9) / log(rho) periods; Anderson takes far fewer.
    assert int(anderson.newton_steps) < 0.5 * newton.settling_periods(1e-9)
    assert int(anderson.jacobians) == 0
    np.testing.assert_allclose(anderson.reduced, newton.reduced, atol=1e-8)
    np.testing.assert_allclose(anderson.displacement, newton.displacement, atol=1e-9)
    np.testing.assert_allclose(
        np.sort(np.abs(anderson.multipliers)), np.sort(np.abs(newton.multipliers)), atol=1e-8
    )
    bare = js.periodic_orbit(
        _robot(), gait, CONTROLLER, x0=x0, method="anderson", multipliers=False
    )
    np.testing.assert_array_equal(bare.reduced, anderson.reduced)
    np.testing.assert_allclose(bare.work, newton.work, rtol=1e-7)
    assert np.all(np.isnan(np.asarray(bare.multipliers)))
    assert np.all(np.isnan(np.asarray(bare.jacobian)))
    assert float(bare.residual) < 1e-9


def test_the_orbit_methods_refuse_bad_settings_and_say_when_they_do_not_converge():
    with pytest.raises(ValueError, match="method must be one of 'newton', 'anderson'"):
        js.periodic_orbit(_robot(), GAIT, CONTROLLER, method="picard")
    with pytest.raises(TypeError, match="multipliers must be True or False"):
        js.periodic_orbit(_robot(), GAIT, CONTROLLER, multipliers="yes")
    with pytest.raises(RuntimeError, match="Anderson acceleration did not converge within"):
        js.periodic_orbit(_robot(), GAIT, CONTROLLER, method="anderson", max_newton_steps=2)


def test_where_newton_does_not_converge_anderson_finds_the_orbit_and_its_jacobian():
    """The fixed point inside the steady terms' program (`newton_fixed_point`) falls back
    on Anderson acceleration where Newton's steps run out: from rest with one Newton step
    it still finds the orbit, with the period map's Jacobian there for the derivative."""
    import diffrax

    from jaxsnake._fixed_point import FixedPointSetup, newton_fixed_point
    from jaxsnake._solve_options import SolveOptions, resolve_options

    robot = _robot()
    orbit = js.periodic_orbit(robot, GAIT, CONTROLLER)
    options = resolve_options(
        robot, CONTROLLER, SolveOptions(rtol=1e-10, atol=1e-12, adjoint=diffrax.ForwardMode()),
        horizon=(0.0, PERIOD),
    )  # fmt: skip
    rest = jnp.zeros(2 * N + 1)
    # As inside the steady terms' program, under jit: one compiled program serves both step
    # budgets (an array leaf of the setup), where eager loops would compile each anew.
    fixed_point = jax.jit(lambda setup: newton_fixed_point(GAIT, rest, robot, CONTROLLER, setup))
    for max_steps, rescued in ((1, True), (20, False)):
        r, jacobian, steps = fixed_point(FixedPointSetup(options, 1e-10, max_steps))
        assert int(steps) == max_steps if rescued else int(steps) < max_steps
        np.testing.assert_allclose(r, orbit.reduced, atol=1e-8)
        np.testing.assert_allclose(jacobian, orbit.jacobian, atol=1e-6)


def test_a_steady_grid_sweep_is_the_orbits_of_its_gaits_as_a_dataset(tmp_path):
    """`steady_grid_sweep` over amplitude x phase shift: one dimension per parameter, each
    cell the orbit `periodic_orbit` finds for that gait alone; a parameter that is not the
    gait's is refused by name."""
    import xarray as xr

    robot = _robot()
    # Two gaits, as in the batch tests above, whose compiled program this one shares: the
    # leaves that the grid does not sweep are NumPy values, typed as the batch tests' are
    # (a Python number is weakly typed, and a weak leaf compiles a program of its own).
    grid = {"amplitude": [0.3, 0.5], "phase_shift": [0.8]}
    path = tmp_path / "steady.nc"
    base = js.LateralUndulation(*np.array([0.4, 2.0, 0.6, 0.0]))
    dataset = js.steady_grid_sweep(robot, base, CONTROLLER, grid, out=path)
    assert dataset["forward_velocity"].dims == ("amplitude", "phase_shift")
    assert dataset["forward_velocity"].shape == (2, 1)
    assert bool(dataset["converged"].all())
    assert dataset["spectral_radius"].attrs["units"] == "1"
    alone = js.periodic_orbit(robot, js.LateralUndulation(0.5, 2.0, 0.8), CONTROLLER)
    cell = dataset.sel(amplitude=0.5, phase_shift=0.8)
    np.testing.assert_allclose(cell["forward_velocity"], alone.forward_velocity, rtol=1e-9)
    np.testing.assert_allclose(cell["mean_net_power"], alone.mean_net_power, rtol=1e-8)
    # |u phi'| has a kink at every velocity reversal, which the batch's shared adaptive
    # steps resolve differently from the gait's own: up to 2.5e-5 relative, measured (and
    # about 1e-4 in `benchmarks/results/optimisation.md`).
    np.testing.assert_allclose(cell["mean_power"], alone.mean_power, rtol=1e-4)
    np.testing.assert_allclose(cell["spectral_radius"], alone.spectral_radius, rtol=1e-6)
    # The same gait shape at a larger amplitude moves faster.
    assert float(dataset["forward_velocity"][1, 0]) > float(dataset["forward_velocity"][0, 0])
    saved = xr.load_dataset(path)
    np.testing.assert_array_equal(saved["forward_velocity"], dataset["forward_velocity"])
    with pytest.raises(ValueError, match="sweeps gait parameters only .* robot.friction.cn"):
        js.steady_grid_sweep(robot, GAIT, CONTROLLER, {"cn": [5.0, 10.0]})
