"""`MoreauTimeStepping` on smoothed Coulomb friction: the log-cosh dissipation in the step,
by an outer Newton loop (jaxsnake/_solvers/smooth_impulse.py).

Checked against references written here, independent of the scheme: a general-purpose
minimiser (SciPy's BFGS) of the step's convex function written out in NumPy, the same
smoothed law integrated by Diffrax at tight tolerance (Tsit5 and `ClosedLoopRosenbrock`:
first-order convergence, under a linearising and a torque controller), central finite differences of the same discrete
scheme, and the exact law among pegs as the smoothing goes to zero.
"""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from helpers import gradient_and_central_differences

import jaxsnake as js
from jaxsnake._solvers.piecewise import _concatenate_pieces, _contact_pieces, _coulomb_pieces
from jaxsnake._solvers.smooth_impulse import smooth_impulse

HALF_LENGTH, MASS = 0.07, 1.0
GAIT = js.LateralUndulation(0.4, 2.0, 0.6)
SMOOTHING = 5e-3  # m/s


def _robot(friction, n=6, environment=None):
    return js.SnakeRobot(n, HALF_LENGTH, MASS, friction, environment=environment)


def _time_stepping(robot, gait, controller, t1, h, **kwargs):
    # A traced step: every step size shares one compilation.
    return js.simulate(
        robot, gait, controller, t1, solver=js.MoreauTimeStepping(), dt0=jnp.asarray(h), **kwargs
    )


# ----------------------------------------------------------------------------------------
# The step's minimiser
# ----------------------------------------------------------------------------------------


def test_the_step_minimises_its_convex_function_with_log_cosh_terms():
    """Four tanh components, two Coulomb ones (a stick band) and a contact's normal force,
    three unknowns with a full mass matrix: the outer Newton loop's minimiser is the one a
    general-purpose minimiser finds for the function written out here."""
    rng = np.random.default_rng(3)
    batch = 3
    n, smooth, sliding = 3, 4, 2
    k = smooth + sliding + 1
    jac = rng.normal(size=(n, k, batch))
    free = rng.normal(scale=0.05, size=(k, batch))
    a = rng.normal(size=(n, n, batch))
    metric = np.einsum("ijb,kjb->ikb", a, a) + 0.5 * np.eye(n)[..., None]
    momentum = rng.normal(scale=0.02, size=(n, batch))
    h, weight, eps = 1e-2, 2.0, 1e-3
    upper = np.array([1.0, 0.6])[:, None] * np.ones(batch)
    lower = np.array([0.4, 0.6])[:, None] * np.ones(batch)
    delta = 1e-6
    gap = np.full((1, batch), 0.002)
    stiffness, damping = 1e4, 50.0
    pieces = _concatenate_pieces(
        _coulomb_pieces(jnp.asarray(upper), jnp.asarray(lower), delta),
        _contact_pieces(jnp.asarray(gap), stiffness, damping, h),
    )

    def tanh_force(v):
        return -weight * jnp.tanh(v / eps), -weight / eps / jnp.cosh(v / eps) ** 2

    # Compiled as the scheme runs it: eagerly, each of its operations would compile alone.
    solve = jax.jit(smooth_impulse, static_argnums=(2, 3, 8, 9))
    impulse, force, _, converged = solve(
        tuple(jnp.asarray(jac)),
        jnp.asarray(free),
        tanh_force,
        smooth,
        pieces,
        jnp.asarray(metric),
        h,
        (jnp.zeros((n, batch)), jnp.full((k, batch), 2, jnp.int32)),
        delta,
        100,
        momentum=jnp.asarray(momentum),
    )
    assert np.all(converged)

    def potential_and_force(v, b):
        # log-cosh, written stably; the sliding law's Huber-like dissipation; the contact's
        # (its force max(0, -kappa (g + h v / 4) - c v)); and their forces, minus the
        # derivatives.
        vs, vc, vn = v[:smooth], v[smooth : smooth + sliding], v[-1]
        z = np.abs(vs) / eps
        log_cosh = z + np.log1p(np.exp(-2 * z)) - np.log(2.0)
        w = 0.5 * (upper[:, b] + lower[:, b])
        bias = 0.5 * (upper[:, b] - lower[:, b])
        stuck = np.abs(vc) < delta
        huber = np.where(stuck, vc**2 / (2 * delta), np.abs(vc) - delta / 2)
        rate = stiffness * h / 4 + damping
        offset = -stiffness * gap[0, b]
        edge = offset / rate
        pressing = vn < edge
        contact = np.where(pressing, 0.5 * rate * (vn - edge) ** 2, 0.0)
        value = weight * eps * np.sum(log_cosh) + np.sum(w * huber + bias * vc) + contact
        force = np.concatenate(
            [
                -weight * np.tanh(vs / eps),
                -w * np.where(stuck, vc / delta, np.sign(vc)) - bias,
                [np.where(pressing, offset - rate * vn, 0.0)],
            ]
        )
        return value, force

    for b in range(batch):

        def function(x, b=b):
            v = free[:, b] + jac[:, :, b].T @ x
            value, force = potential_and_force(v, b)
            inertial = metric[:, :, b] @ x - momentum[:, b]
            return 0.5 * x @ metric[:, :, b] @ x - momentum[:, b] @ x + h * value, (
                inertial - h * jac[:, :, b] @ force
            )

        found = scipy.optimize.minimize(
            function, np.zeros(n), jac=True, method="BFGS",
            options={"gtol": 1e-15, "maxiter": 10_000},
        )  # fmt: skip
        np.testing.assert_allclose(np.asarray(impulse[:, b]), found.x, rtol=0, atol=1e-9)
        # The forces are those of the laws at the minimiser's velocities.
        v = free[:, b] + jac[:, :, b].T @ np.asarray(impulse[:, b])
        np.testing.assert_allclose(
            np.asarray(force[:smooth, b]),
            -weight * np.tanh(v[:smooth] / eps),
            rtol=1e-9,
            atol=1e-12,
        )
        assert np.asarray(force[-1, b]) >= 0.0


# ----------------------------------------------------------------------------------------
# The rollout against the same law by Diffrax
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "controller, reference_solver",
    [
        (js.LinearisingPD(20.0, 5.0), diffrax.Tsit5()),
        (js.TorquePD(50.0, 5.0, max_torque=3.0), js.ClosedLoopRosenbrock()),
    ],
    ids=["linearising", "torque-limited"],
)
def test_smoothed_ground_converges_first_order_to_the_same_law_by_diffrax(
    controller, reference_solver
):
    robot = _robot(js.CoulombFriction(0.1, 1.0, smoothing=SMOOTHING))
    t1 = 1.5
    reference = js.simulate(
        robot, GAIT, controller, t1, solver=reference_solver, rtol=1e-10, atol=1e-12,
        max_steps=2**20,
    )  # fmt: skip
    errors, work_errors = [], []
    for h in (2e-3, 1e-3):
        trajectory = _time_stepping(robot, GAIT, controller, t1, h)
        assert bool(trajectory.success)
        errors.append(float(jnp.max(jnp.abs(trajectory.position[-1] - reference.position[-1]))))
        # The actuators' work, from the scheme's own torques.
        work_errors.append(abs(float(trajectory.work[-1] - reference.work[-1])))
    travelled = float(jnp.linalg.norm(reference.position[-1]))  # from rest at the origin
    assert travelled > 0.02
    assert errors[1] < 5e-3 * travelled
    assert 1.6 < errors[0] / errors[1] < 2.5
    assert float(reference.work[-1]) > 0.1
    assert work_errors[1] < 2e-3 * float(reference.work[-1])
    assert 1.5 < work_errors[0] / work_errors[1] < 2.5


# ----------------------------------------------------------------------------------------
# Gradients
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "controller, mode",
    [(js.LinearisingPD(20.0, 5.0), "reverse"), (js.TorquePD(50.0, 5.0, max_torque=3.0), "forward")],
    ids=["linearising-reverse", "torque-limited-forward"],
)  # fmt: skip
def test_gradient_through_the_smoothed_step_matches_finite_differences(controller, mode):
    robot = _robot(js.CoulombFriction(0.1, 1.0, smoothing=SMOOTHING))
    adjoint = diffrax.ForwardMode() if mode == "forward" else None

    def measure(parameters):
        amplitude, mu_t = parameters
        smoothed = robot.__class__(
            robot.n_links, robot.half_length, robot.mass,
            js.CoulombFriction(mu_t, 1.0, smoothing=SMOOTHING),
        )  # fmt: skip
        gait = js.LateralUndulation(amplitude, 2.0, 0.6)
        trajectory = _time_stepping(smoothed, gait, controller, 0.5, 1e-3, adjoint=adjoint)
        return trajectory.position[-1, 0] + 0.1 * trajectory.work[-1]

    gradient, central = gradient_and_central_differences(measure, [0.4, 0.1], 1e-5, mode=mode)
    np.testing.assert_allclose(gradient, central, rtol=1e-5, atol=1e-9)


# ----------------------------------------------------------------------------------------
# Among obstacles
# ----------------------------------------------------------------------------------------


def test_smoothed_friction_among_pegs_tends_to_the_exact_law():
    environment = js.Environment(pegs=[[0.25, 0.06, 0.03], [0.45, -0.08, 0.03]])
    controller = js.TorquePD(50.0, 5.0, max_torque=3.0)
    t1 = 1.5
    exact = js.simulate(
        _robot(js.CoulombFriction(0.1, 1.0), environment=environment), GAIT, controller, t1
    )
    assert bool(exact.success)
    distances = []
    for eps in (4e-3, 1e-3, 2.5e-4):
        robot = _robot(js.CoulombFriction(0.1, 1.0, smoothing=eps), environment=environment)
        assert isinstance(js.default_solver(robot, controller), js.MoreauTimeStepping)
        trajectory = js.simulate(robot, GAIT, controller, t1)
        assert bool(trajectory.success)
        # The pegs press the body.
        assert float(jnp.max(jnp.abs(trajectory.contact_impulse[-1]))) > 1e-3
        distances.append(float(jnp.max(jnp.abs(trajectory.position[-1] - exact.position[-1]))))
    # The smoothed rollouts approach the exact one as the smoothing shrinks.
    assert distances[0] > distances[1] > distances[2]
    assert distances[2] < 0.05 * float(jnp.linalg.norm(exact.position[-1]))
