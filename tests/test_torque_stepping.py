"""`MoreauTimeStepping` under torque controllers: one implicit step over all N + 2
velocities (jaxsnake/_solvers/torque_step.py).

Checked against references written here, independent of the scheme: a Rosenbrock
reference at tight tolerance on viscous ground (first-order convergence), the smoothed
Coulomb law at tight tolerance extrapolated to zero smoothing on exact ground, the
statics of a beam on two pegs (the bending moments from the forces' equilibrium alone),
central finite differences of the same discrete scheme, and `TorquePD` itself for a
torque controller written through the documented hook.
"""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsnake as js
from jaxsnake.control import joint_state
from jaxsnake.kinematics import link_positions

HALF_LENGTH, MASS = 0.07, 1.0
GAIT = js.LateralUndulation(0.4, 2.0, 0.6)


def _robot(friction, n=6, environment=None):
    return js.SnakeRobot(n, HALF_LENGTH, MASS, friction, environment=environment)


def _time_stepping(robot, gait, controller, t1, h, **kwargs):
    # A traced step: every step size shares one compilation.
    return js.simulate(
        robot, gait, controller, t1, solver=js.MoreauTimeStepping(), dt0=jnp.asarray(h), **kwargs
    )


# ----------------------------------------------------------------------------------------
# Every controller on exact ground and among obstacles, by default
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "friction",
    [js.CoulombFriction(0.1, 1.0), js.DirectionalCoulombFriction(0.1, 0.5, 1.0)],
    ids=["coulomb", "directional"],
)
@pytest.mark.parametrize(
    "controller", [js.TorquePD(5.0, 0.5), js.TorquePD(50.0, 5.0, max_torque=3.0)]
)
def test_exact_friction_under_torque_control_defaults_to_time_stepping(friction, controller):
    assert isinstance(js.default_solver(_robot(friction), controller), js.MoreauTimeStepping)


def test_obstacles_under_torque_control_default_to_time_stepping():
    environment = js.Environment(pegs=[[0.0, 0.2, 0.03]])
    robot = _robot(js.ViscousFriction(1.0, 10.0), environment=environment)
    assert isinstance(js.default_solver(robot, js.TorquePD(5.0, 0.5)), js.MoreauTimeStepping)


# ----------------------------------------------------------------------------------------
# Accuracy
# ----------------------------------------------------------------------------------------


def test_viscous_ground_converges_first_order_to_a_tight_reference():
    robot = _robot(js.ViscousFriction(1.0, 10.0))
    controller = js.TorquePD(5.0, 0.5)
    reference = js.simulate(
        robot, GAIT, controller, 3.0, solver=js.ClosedLoopRosenbrock(), rtol=1e-10, atol=1e-12,
        max_steps=100_000,
    )  # fmt: skip
    travelled = float(jnp.linalg.norm(reference.position[-1]))  # from rest at the origin
    assert travelled > 0.1
    errors, torque_errors = [], []
    for h in (2e-3, 1e-3):
        trajectory = _time_stepping(robot, GAIT, controller, 3.0, h)
        errors.append(float(jnp.max(jnp.abs(trajectory.position[-1] - reference.position[-1]))))
        torque_errors.append(float(jnp.max(jnp.abs(trajectory.u[-1] - reference.u[-1]))))
    assert errors[1] < 2e-3 * travelled
    assert 1.7 < errors[0] / errors[1] < 2.3  # first order
    assert 1.7 < torque_errors[0] / torque_errors[1] < 2.3


def test_exact_coulomb_with_a_torque_limit_matches_the_smoothed_limit():
    # WR's robot: TorquePD(50, 5, max_torque=3) on exact Coulomb ground. The reference is
    # the smoothed law at tight tolerance for eps = 4e-3, 2e-3, 1e-3, extrapolated to zero
    # smoothing by Aitken's process (its error falls geometrically here, by about 5 per
    # halving; `benchmarks/torque_stepping.py` reports it over many gaits), and the
    # smallest eps is within the target of the limit too.
    exact = _robot(js.CoulombFriction(0.1, 1.0), n=10)
    controller = js.TorquePD(50.0, 5.0, max_torque=3.0)
    ts = jnp.linspace(0.0, 6.0, 61)

    def speed(trajectory):
        return float(trajectory.average_forward_velocity(t_start=3.0))

    smoothed = [
        speed(
            js.simulate(
                _robot(js.CoulombFriction(0.1, 1.0, smoothing=eps), n=10),
                GAIT,
                controller,
                6.0,
                ts=ts,
                rtol=1e-8,
                atol=1e-10,
                max_steps=1_000_000,
            )
        )  # fmt: skip
        for eps in (4e-3, 2e-3, 1e-3)
    ]
    d1, d2 = smoothed[1] - smoothed[0], smoothed[2] - smoothed[1]
    assert 0 < d2 < 0.5 * d1  # converging, geometrically
    reference = smoothed[2] - d2**2 / (d2 - d1)
    assert abs(smoothed[2] - reference) < 1e-3 * reference
    trajectory = _time_stepping(exact, GAIT, controller, 6.0, 1e-3, ts=ts)
    assert bool(trajectory.success)
    assert reference > 0.3
    assert abs(speed(trajectory) - reference) < 3e-3 * reference
    # The limit binds, and the scheme's torques never pass it.
    largest = float(jnp.max(jnp.abs(trajectory.u)))
    assert 3.0 - 1e-9 < largest <= 3.0 + 1e-12


# ----------------------------------------------------------------------------------------
# Statics: bent by the pegs against the controller
# ----------------------------------------------------------------------------------------


def test_a_beam_on_two_pegs_bends_by_its_moments_over_kp():
    # The robot lies straight across a slope, downhill -y, carried by two pegs below its
    # end links. At rest, joint j's torque balances the moment about the joint of the
    # forces on links 1..j (u_j = -M_j: link j feels +u_j through D^T u), and TorquePD's
    # deflection is u / kp. The reactions come from the whole body's balance (vertical
    # force and moment), along the normals from the pegs' centres, in the final
    # configuration: statics alone, nothing from the scheme but the rest state.
    n, slope, radius, width = 6, 0.2, 0.02, 0.03
    centres = (2 * np.arange(1, n + 1) - n - 1) * HALF_LENGTH
    pegs = np.array(
        [[centres[0], -(width + radius), radius], [centres[-1], -(width + radius), radius]]
    )
    environment = js.Environment(slope=slope, downhill=-np.pi / 2, pegs=pegs, link_half_width=width)
    robot = _robot(js.ViscousFriction(1.0, 10.0), n=n, environment=environment)
    kp = 50.0
    controller = js.TorquePD(kp, 5.0, max_torque=3.0)
    still = js.LateralUndulation(0.0, 1.0, 0.0)
    trajectory = js.simulate(robot, still, controller, 3.0, ts=jnp.linspace(0.0, 3.0, 31))
    x = np.asarray(trajectory.x[-1])
    assert np.max(np.abs(x[n + 2 :])) < 1e-9  # at rest
    theta = x[:n]
    c, s = np.cos(theta), np.sin(theta)
    link_x, link_y = (np.asarray(a) for a in link_positions(robot, trajectory.x[-1]))

    def cross(r, f):
        return r[0] * f[1] - r[1] * f[0]

    def normal(i, peg):
        axis, centre = np.array([c[i], s[i]]), peg[:2]
        cm = np.array([link_x[i], link_y[i]])
        point = cm + np.clip((centre - cm) @ axis, -HALF_LENGTH, HALF_LENGTH) * axis
        return (point - centre) / np.linalg.norm(point - centre)

    weight = MASS * 9.81 * np.sin(slope)
    normals = [normal(0, pegs[0]), normal(n - 1, pegs[1])]
    cm = np.array([link_x.mean(), link_y.mean()])
    balance = np.array(
        [[normals[0][1], normals[1][1]], [cross(pegs[k, :2] - cm, normals[k]) for k in (0, 1)]]
    )
    reactions = np.linalg.solve(balance, [n * weight, 0.0])
    moments = []
    for j in range(n - 1):
        joint = np.array([link_x[j] + HALF_LENGTH * c[j], link_y[j] + HALF_LENGTH * s[j]])
        moment = cross(pegs[0, :2] - joint, reactions[0] * normals[0])
        moment += sum(
            cross(np.array([link_x[i], link_y[i]]) - joint, [0.0, -weight]) for i in range(j + 1)
        )
        moments.append(moment)
    moments = np.array(moments)
    phi, _ = joint_state(robot, trajectory.x[-1])
    assert np.max(np.abs(moments)) > 0.5  # a real load: the beam sags
    np.testing.assert_allclose(np.asarray(trajectory.u[-1]), -moments, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.asarray(phi), moments / kp, rtol=1e-6, atol=1e-9)
    assert float(jnp.max(jnp.abs(trajectory.u))) <= 3.0


# ----------------------------------------------------------------------------------------
# The documented hook, and gradients
# ----------------------------------------------------------------------------------------


class WrittenPD(js.AbstractTorqueController):
    """PD on the joint angles, written as a user would: `torque` only."""

    kp: float
    kd: float

    def torque(self, robot, x, reference):
        phi, phi_dot = joint_state(robot, x)
        phi_ref, phi_ref_dot, _ = reference
        return self.kp * (phi_ref - phi) + self.kd * (phi_ref_dot - phi_dot)


def test_a_torque_controller_of_ones_own_runs_implicitly_through_the_hook():
    # The hook's default slope is the derivative of `torque` along each joint's rate,
    # which for a PD law is TorquePD's own -(kp h / 2 + kd): the same scheme, to rounding,
    # at gains for which an explicit torque would diverge at this step.
    robot = _robot(js.CoulombFriction(0.1, 1.0))
    assert isinstance(js.default_solver(robot, WrittenPD(500.0, 50.0)), js.MoreauTimeStepping)
    ours = js.simulate(robot, GAIT, WrittenPD(500.0, 50.0), 1.0, dt0=2e-3)
    theirs = js.simulate(robot, GAIT, js.TorquePD(500.0, 50.0), 1.0, dt0=2e-3)
    assert bool(ours.success)
    np.testing.assert_allclose(ours.x, theirs.x, rtol=0, atol=1e-10)
    np.testing.assert_allclose(ours.u, theirs.u, rtol=0, atol=1e-7)


def test_gradient_through_the_scheme_matches_finite_differences():
    robot = _robot(js.ViscousFriction(1.0, 10.0), n=4)
    controller = js.TorquePD(5.0, 0.5)

    def final_x(amplitude):
        gait = js.LateralUndulation(amplitude, 2.0, 0.6)
        trajectory = js.simulate(
            robot, gait, controller, 0.5, ts=jnp.asarray([0.5]), solver=js.MoreauTimeStepping(),
            dt0=1e-3, adjoint=diffrax.RecursiveCheckpointAdjoint(),
        )  # fmt: skip
        return trajectory.x[-1, 4] + trajectory.work[-1]

    amplitude, step = 0.4, 1e-5
    gradient = float(jax.grad(final_x)(amplitude))
    central = float((final_x(amplitude + step) - final_x(amplitude - step)) / (2 * step))
    assert abs(gradient) > 1e-3
    assert abs(gradient - central) < 1e-5 * max(1.0, abs(central))


# ----------------------------------------------------------------------------------------
# Obstacle-aided locomotion with a compliant body
# ----------------------------------------------------------------------------------------


def test_pegs_bend_a_torque_controlled_body_where_the_linearising_one_is_pierced():
    # The peg field of docs/examples/peg-field.toml at amplitude 0.5 rad: its shape does
    # not fit between the rows. The linearising controller holds the shape and presses the
    # pegs centimetres deep; TorquePD(50, 5, max_torque=3) gives way: its joints leave
    # their reference where a peg presses, its torques stay within the limit, and the
    # pegs are pressed less than a millimetre deep.
    import tomllib
    from pathlib import Path

    example = Path(__file__).parent.parent / "docs" / "examples" / "peg-field.toml"
    table = tomllib.loads(example.read_text())
    environment = js.Environment(**table["environment"])
    robot = js.SnakeRobot(10, 0.07, 1.0, js.ViscousFriction(3.0, 3.0), environment=environment)
    gait = js.LateralUndulation(0.5, 2.0, 0.6)
    ts = jnp.linspace(0.0, 1.0, 201)
    out = {}
    for name, controller in (
        ("rigid", js.LinearisingPD(20.0, 5.0)),
        ("compliant", js.TorquePD(50.0, 5.0, max_torque=3.0)),
    ):
        trajectory = js.simulate(robot, gait, controller, 1.0, ts=ts)
        assert bool(trajectory.success)
        gaps = jax.vmap(lambda x: js.kinematics.contact_gaps(robot, x))(trajectory.x)
        phi, _ = jax.vmap(lambda x: joint_state(robot, x))(trajectory.x)
        reference = jax.vmap(lambda t, x: gait.reference(t, robot, x)[0])(ts, trajectory.x)
        impulse = np.asarray(trajectory.contact_impulse)  # (T, N, K, 2), accumulated
        force = np.linalg.norm(np.diff(impulse, axis=0), axis=-1).sum(axis=-1) / (ts[1] - ts[0])
        out[name] = dict(
            penetration=float(max(0.0, -float(jnp.min(gaps)))),
            deviation=np.abs(np.asarray(phi - reference))[1:],  # (T-1, N-1)
            force=force,  # (T-1, N): the pegs' mean force on each link per save interval
            torque=float(jnp.max(jnp.abs(trajectory.u))),
        )
    rigid, compliant = out["rigid"], out["compliant"]
    assert rigid["penetration"] > 0.01  # centimetres deep
    assert compliant["penetration"] < 1e-3
    assert compliant["torque"] <= 3.0 + 1e-12
    assert rigid["torque"] > 100.0
    # Where a peg presses a link (over 5 N), the joints at its ends leave their reference
    # further than where none does: the pegs bend the body.
    pressed = compliant["force"][50:] > 5.0  # after 0.25 s, past the start-up
    assert 0.1 < pressed.mean() < 0.9
    neighbour = np.maximum(
        np.pad(compliant["deviation"][50:], ((0, 0), (0, 1))),
        np.pad(compliant["deviation"][50:], ((0, 0), (1, 0))),
    )  # (T-51, N): the larger deviation of the joints at each link's ends
    assert np.median(neighbour[pressed]) > 0.05
    assert np.median(neighbour[pressed]) > 1.4 * np.median(neighbour[~pressed])
    assert compliant["force"].max() < rigid["force"].max() / 10


@pytest.mark.parametrize("n", [3, 12, 30])
def test_the_steps_cholesky_solve_unrolled_and_stacked(n):
    # Up to UNROLLED_MAX_UNKNOWNS the factorisation is unrolled; above it (a long robot
    # under a torque controller) the batch is solved as stacked matrices. Both against
    # NumPy's dense solve.
    from jaxsnake._solvers import piecewise as _piecewise

    rng = np.random.default_rng(n)
    batch = 4
    a = rng.normal(size=(batch, n, n))
    matrices = a @ a.transpose(0, 2, 1) + n * np.eye(n)
    rhs = rng.normal(size=(batch, n))
    hessian = [[jnp.asarray(matrices[:, i, j]) for j in range(i + 1)] for i in range(n)]
    solution = _piecewise._solve_symmetric(hessian, [jnp.asarray(rhs[:, i]) for i in range(n)])
    expected = np.linalg.solve(matrices, rhs[..., None])[..., 0].T
    np.testing.assert_allclose(np.asarray(solution), expected, rtol=1e-10, atol=1e-12)
    assert (n > _piecewise.UNROLLED_MAX_UNKNOWNS) == (n == 30)
