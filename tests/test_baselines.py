"""The benchmark baselines against jaxsnake: the NumPy/SciPy program must agree with
`jaxsnake.simulate` to solver tolerance, the MuJoCo chain only qualitatively.

What is comparable with MuJoCo: the chain's masses, inertias and kinematics, the planar
free base, the gait (the same joint references) and, at one normal link speed v*, the
friction coefficients. What is not: MuJoCo's drag is linear tangentially but linear plus
quadratic normally (equal to c_n v only at v*), it adds an angular drag torque per link,
and its joints follow the references through PD servos, not through the linearising
controller (2.44). So the test asks for the same direction of travel and a speed within a
factor of 2, not for equal trajectories.
"""

from __future__ import annotations

import ast
import dataclasses
import os
import sys

import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jaxsnake  # noqa: E402
from benchmarks.baselines import numpy_scipy  # noqa: E402

N = 5
HALF_LENGTH, MASS = 0.07, 1.0
GAIT = dict(amplitude=0.4, angular_frequency=2.0, phase_shift=0.6)
T_COMPARE, T_MUJOCO = 2.0, 6.0


def _jaxsnake_robot(friction=None):
    friction = jaxsnake.ViscousFriction(1.0, 10.0) if friction is None else friction
    return jaxsnake.SnakeRobot(N, HALF_LENGTH, MASS, friction)


@pytest.fixture(scope="module")
def jaxsnake_trajectory():
    """One tight-tolerance jaxsnake rollout, saved at the times both comparisons use."""
    return jaxsnake.simulate(
        _jaxsnake_robot(),
        jaxsnake.LateralUndulation(**GAIT),
        jaxsnake.LinearisingPD(20.0, 5.0),
        T_MUJOCO,
        ts=jnp.asarray([T_COMPARE, T_MUJOCO / 2, T_MUJOCO]),
        rtol=1e-10,
        atol=1e-12,
    )


# ----------------------------------------------------------------------------------------
# NumPy + SciPy
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("friction", ["viscous", "coulomb"])
def test_numpy_closed_loop_matches_jaxsnake(friction):
    """The hand-written right-hand side and torques equal jaxsnake's at random states."""
    rng = np.random.default_rng(3)
    kwargs = dict(friction=friction, smoothing=0.05, mu_t=0.3, mu_n=0.8, ct=0.7, cn=6.0)
    r = numpy_scipy.Rollout(N, 0.25, 1.3, 0.5, 1.7, 0.4, offset=0.1, kp=7.0, kd=2.0, **kwargs)
    law = (
        jaxsnake.ViscousFriction(r.ct, r.cn)
        if friction == "viscous"
        else jaxsnake.CoulombFriction(r.mu_t, r.mu_n, smoothing=r.smoothing)
    )
    robot = jaxsnake.SnakeRobot(N, r.half_length, r.mass, law)
    gait = jaxsnake.LateralUndulation(r.amplitude, r.angular_frequency, r.phase_shift, r.offset)
    controller = jaxsnake.LinearisingPD(r.kp, r.kd)
    for _ in range(4):
        x = np.concatenate(
            [rng.uniform(-2, 2, N), rng.normal(size=2), rng.normal(size=N), rng.normal(size=2)]
        )
        t = float(rng.uniform(0, 5))
        x_dot, u = numpy_scipy.closed_loop(t, x, r)
        expected_x_dot, expected_u = controller.closed_loop(
            robot, jnp.asarray(x), gait.reference(t, robot, jnp.asarray(x))
        )
        np.testing.assert_allclose(x_dot, expected_x_dot, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(u, expected_u, rtol=1e-9, atol=1e-9)


def test_numpy_rollout_matches_jaxsnake(jaxsnake_trajectory):
    """solve_ivp on the NumPy closed loop reaches jaxsnake's state to 1e-6."""
    r = numpy_scipy.Rollout(N, HALF_LENGTH, MASS, **GAIT)
    result = numpy_scipy.simulate(r, T_COMPARE, rtol=1e-10, atol=1e-12)
    expected = np.asarray(jaxsnake_trajectory.x[0])
    np.testing.assert_allclose(result.y[:, -1], expected, rtol=0, atol=1e-6)
    # The robot has moved: the comparison is not between two states at rest.
    assert np.linalg.norm(expected[N : N + 2]) > 0.02


def test_numpy_baseline_is_independent_of_jaxsnake():
    """No import of jaxsnake, so agreement with it is an independent check."""
    with open(numpy_scipy.__file__) as file:
        tree = ast.parse(file.read())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add((node.module or "").split(".")[0])
    assert "numpy" in imported
    assert "jaxsnake" not in imported


# ----------------------------------------------------------------------------------------
# MuJoCo
# ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def chain():
    # mujoco is a test dependency: a missing install fails here rather than skipping.
    from benchmarks.baselines import mujoco_chain

    spec = mujoco_chain.ChainSpec(n_links=N, half_length=HALF_LENGTH, mass=MASS, timestep=0.005)
    return mujoco_chain, spec, mujoco_chain.build_model(spec)


def test_mujoco_chain_matches_the_robot(chain):
    mujoco_chain, spec, model = chain
    import mujoco

    assert model.nq == model.nv == N + 2 and model.nu == 2 * (N - 1)
    np.testing.assert_allclose(model.opt.gravity, 0.0)
    np.testing.assert_allclose(model.body_mass[1:], MASS)
    # About z, the book's J = m l^2 / 3 (Sect. 2.3).
    np.testing.assert_allclose(model.body_inertia[1:, 2], MASS * HALF_LENGTH**2 / 3)
    # Links 2l apart along x, the CM of the straight chain at the origin (2.4), (2.6).
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(np.diff(data.xipos[1:, 0]), 2 * HALF_LENGTH, atol=1e-12)
    np.testing.assert_allclose(mujoco_chain.cm_positions(model, data.qpos[None])[0], 0, atol=1e-12)
    np.testing.assert_allclose(data.xipos[1:, :2].mean(axis=0), 0, atol=1e-12)
    # A bent chain: cm_positions agrees with MuJoCo's own body positions.
    data.qpos[:] = [0.3, -0.2, 0.7, 0.4, -0.5, 0.2, 0.6]
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(
        mujoco_chain.cm_positions(model, data.qpos[None])[0], data.xipos[1:, :2].mean(axis=0)
    )


def test_mujoco_fluid_drag_is_calibrated(chain):
    """Straight chain: drag ~ c_t v along the links and c_n v* across them at v = v*."""
    mujoco_chain, spec, model = chain
    import mujoco

    data = mujoco.MjData(model)
    v = spec.normal_speed
    for axis, coefficient in ((0, spec.ct), (1, spec.cn)):
        data.qvel[:] = 0
        data.qvel[axis] = v
        mujoco.mj_forward(model, data)
        force = -data.qfrc_fluid[axis]  # the drag on the slide joint: the sum over links
        np.testing.assert_allclose(force, N * coefficient * v, rtol=0.01)
    # At half the speed the normal drag is weaker than viscous: c_t v + (c_n - c_t) v^2/v*.
    data.qvel[:] = 0
    data.qvel[1] = v / 2
    mujoco.mj_forward(model, data)
    expected = N * (spec.ct * v / 2 + (spec.cn - spec.ct) * (v / 2) ** 2 / v)
    np.testing.assert_allclose(-data.qfrc_fluid[1], expected, rtol=0.01)


def test_mujoco_moves_like_jaxsnake(chain, jaxsnake_trajectory):
    """Same direction of travel, forward speed within a factor of 2 (qualitative only)."""
    mujoco_chain, spec, _ = chain
    out = mujoco_chain.run(
        dataclasses.replace(spec),
        [GAIT["amplitude"]],
        [GAIT["angular_frequency"]],
        [GAIT["phase_shift"]],
        T_MUJOCO,
        times=(T_MUJOCO / 2, T_MUJOCO),
        nthread=1,
    )
    assert out["finite"].all()
    p_mj = out["positions"][0]
    p_jax = np.asarray(jaxsnake_trajectory.position[1:])
    d_mj, d_jax = p_mj[1] - p_mj[0], p_jax[1] - p_jax[0]
    assert d_jax[0] > 0.05  # jaxsnake moves along +x
    cos_angle = d_mj @ d_jax / (np.linalg.norm(d_mj) * np.linalg.norm(d_jax))
    assert cos_angle > 0.9
    assert 0.5 < np.linalg.norm(d_mj) / np.linalg.norm(d_jax) < 2.0


# ----------------------------------------------------------------------------------------
# MuJoCo on a ground plane: the Coulomb workload WC
# ----------------------------------------------------------------------------------------
# Comparable: the chain, the gait, and the Coulomb coefficients along (mu_t) and across
# (mu_n) each link, (2.17). Not: MuJoCo's contacts are soft and regularised, its elliptic
# cone differs from the book's law under oblique slip, and the solver shares the weight
# among the contacts (benchmarks/baselines/mujoco_contact.py). So the friction is checked
# where the two laws agree, a link sliding straight along or across itself, and the gait
# only for the direction of travel and a speed within a factor of 2.

MU_T, MU_N, G = 0.1, 1.0, 9.81
CONTACT_DT = 0.002


@pytest.fixture(scope="module")
def contact():
    from benchmarks.baselines import mujoco_contact

    spec = mujoco_contact.ContactSpec(
        n_links=N, half_length=HALF_LENGTH, mass=MASS, mu_t=MU_T, mu_n=MU_N, g=G,
        timestep=CONTACT_DT,
    )  # fmt: skip
    return mujoco_contact, spec, mujoco_contact.build_model(spec)


@pytest.fixture(scope="module")
def contact_rollout(contact):
    mujoco_contact, spec, model = contact
    return mujoco_contact.run(
        spec,
        [GAIT["amplitude"]],
        [GAIT["angular_frequency"]],
        [GAIT["phase_shift"]],
        T_MUJOCO,
        times=(T_MUJOCO / 2, T_MUJOCO),
        nthread=1,
        model=model,
    )


def _bend(model, data, heading=0.3, angles=(0.4, -0.5, 0.2, 0.6)):
    """A bent chain: heading of the tail link and the hinge angles."""
    data.qpos[model.joint("rz").qposadr[0]] = heading
    data.qpos[[model.joint(f"j{i}").qposadr[0] for i in range(1, N)]] = angles


def test_mujoco_contact_model_matches_the_robot(contact):
    mujoco_contact, spec, model = contact
    import mujoco

    # x, y, z and rz at the base, then N - 1 hinges; two servos a joint.
    assert model.nq == model.nv == N + 3 and model.nu == 2 * (N - 1)
    np.testing.assert_allclose(model.opt.gravity, [0, 0, -G])
    assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    np.testing.assert_allclose(model.body_mass[1:], MASS)
    np.testing.assert_allclose(model.body_inertia[1:, 2], MASS * HALF_LENGTH**2 / 3)
    # One frictional pair per link with the floor, mu_t first.
    assert model.npair == N and np.all(model.pair_dim == 3)
    np.testing.assert_allclose(model.pair_friction[:, :2], [[MU_T, MU_N]] * N)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(
        mujoco_contact.cm_positions(model, data.qpos[None])[0], 0, atol=1e-12
    )
    # A bent chain: the CM from qpos (with the slide along z among the joints) is MuJoCo's.
    _bend(model, data)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(
        mujoco_contact.cm_positions(model, data.qpos[None])[0], data.xipos[1:, :2].mean(axis=0)
    )


def test_mujoco_contact_frames_follow_the_links(contact):
    """Each link touches the plane at two points near its CM, and each contact frame's first
    tangent, where the first friction coefficient (mu_t) acts, is along the link's axis."""
    mujoco_contact, spec, model = contact
    import mujoco

    data = mujoco.MjData(model)
    _bend(model, data)
    mujoco.mj_forward(model, data)
    assert data.ncon == 2 * N
    touched = []
    for k in range(data.ncon):
        c = data.contact[k]
        body = model.geom_bodyid[c.geom2 if model.geom_bodyid[c.geom1] == 0 else c.geom1]
        touched.append(body)
        axis = data.xmat[body].reshape(3, 3)[:, 0]
        np.testing.assert_allclose(c.frame[:3], [0, 0, 1], atol=1e-12)  # the normal: up
        np.testing.assert_allclose(abs(c.frame[3:6] @ axis), 1.0, atol=1e-12)
        offset = np.linalg.norm(c.pos[:2] - data.xipos[body, :2])
        assert offset <= spec.contact_half_length + 1e-12
    assert sorted(touched) == sorted(list(range(1, N + 1)) * 2)


@pytest.mark.parametrize("direction", ["along", "across"])
def test_mujoco_contact_sliding_decelerates_at_mu_g(contact, direction):
    """A straight chain at a heading of 0.6 rad, resting on the plane, set sliding along or
    across its links, slows at mu_t g along and mu_n g across them, and keeps its direction.
    Swapped coefficients would be 10x off; friction fixed to the world's axes would bend
    the path.

    The deceleration is held to 20 %: a chain kicked sideways hops on its soft contacts
    (MuJoCo's convex model initiates slip through motion along the normal) and carries
    less than its weight while airborne. The friction impulse per unit normal impulse,
    which the hops do not change, is held to 5 % of the coefficient.
    """
    mujoco_contact, spec, _ = contact
    import mujoco

    fine = dataclasses.replace(spec, timestep=0.0005)
    model = mujoco_contact.build_model(fine)
    data = mujoco.MjData(model)
    heading = 0.6
    data.qpos[model.joint("rz").qposadr[0]] = heading
    for _ in range(round(0.3 / fine.timestep)):  # settle on the plane; servos hold it straight
        mujoco.mj_step(model, data)
    along = np.array([np.cos(heading), np.sin(heading)])
    u = along if direction == "along" else np.array([-along[1], along[0]])
    mu, v0 = (MU_T, 0.3) if direction == "along" else (MU_N, 0.5)
    xy = [model.joint("x").dofadr[0], model.joint("y").dofadr[0]]
    data.qvel[xy] = v0 * u
    steps, normal_impulse = 0, 0.0
    while data.qvel[xy] @ u > v0 / 2:
        mujoco.mj_step(model, data)
        normal_impulse += (
            mujoco_contact.link_contact_forces(model, data)[:, 0].sum() * fine.timestep
        )
        steps += 1
    deceleration = (v0 / 2) / (steps * fine.timestep)
    assert 0.8 < deceleration / (mu * G) < 1.2
    friction_impulse = N * MASS * v0 / 2  # the momentum lost along u
    assert abs(friction_impulse / normal_impulse / mu - 1) < 0.05
    # No pull towards the other axis: the velocity stays along u.
    assert abs(data.qvel[xy] @ np.array([-u[1], u[0]])) < 0.02 * v0


def test_mujoco_contact_chain_stays_on_the_plane(contact, contact_rollout):
    """Under the gait the chain neither sinks into the plane nor lifts off it by more than
    a few percent of the capsules' 1 cm radius (soft contacts chatter by tens of µm), and
    the plane carries its weight on average."""
    mujoco_contact, spec, _ = contact
    assert contact_rollout["finite"].all()
    assert contact_rollout["height_min"][0] > -3e-4  # penetration below 0.3 mm
    assert contact_rollout["height_max"][0] < 2e-4  # lift-off below 0.2 mm
    loads = mujoco_contact.load_statistics(spec, tuple(GAIT.values()), T_MUJOCO)
    assert abs(loads["total_over_weight_mean"] - 1.0) < 0.02
    assert loads["fraction_of_steps_total_below_half_weight"] < 0.5


@pytest.fixture(scope="module")
def coulomb_trajectory():
    """jaxsnake's rollout with the smoothed Coulomb law of the `coulomb` section."""
    return jaxsnake.simulate(
        _jaxsnake_robot(jaxsnake.CoulombFriction(MU_T, MU_N, g=G, smoothing=1e-3)),
        jaxsnake.LateralUndulation(**GAIT),
        jaxsnake.LinearisingPD(20.0, 5.0),
        T_MUJOCO,
        ts=jnp.asarray([T_MUJOCO / 2, T_MUJOCO]),
    )


def test_mujoco_contact_moves_like_jaxsnake(contact_rollout, coulomb_trajectory):
    """Over the second half: forward (+x) in both, the same direction, speeds within 2x."""
    p_mj = contact_rollout["positions"][0]
    p_jax = np.asarray(coulomb_trajectory.position)
    d_mj, d_jax = p_mj[1] - p_mj[0], p_jax[1] - p_jax[0]
    assert d_jax[0] > 0.05 and d_mj[0] > 0.05
    cos_angle = d_mj @ d_jax / (np.linalg.norm(d_mj) * np.linalg.norm(d_jax))
    assert cos_angle > 0.9
    assert 0.5 < np.linalg.norm(d_mj) / np.linalg.norm(d_jax) < 2.0


def test_mujoco_contact_spec_rejects_bad_input():
    from benchmarks.baselines import mujoco_contact

    with pytest.raises(ValueError, match="cone"):
        mujoco_contact.ContactSpec(cone="box")
    with pytest.raises(ValueError, match="mu_n"):
        mujoco_contact.ContactSpec(mu_n=-1.0)
    with pytest.raises(ValueError, match="contact_half_length"):
        mujoco_contact.ContactSpec(contact_half_length=1.0)
