"""The benchmark gait-optimisation problems, and their configurations for the command line."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import jaxsnake as js
from jaxsnake import config as C
from jaxsnake._optimise import benchmark_problem, gait_leaf_names, rollout_metrics
from jaxsnake.commands.optimise import load_optimise_config, make_problem, problem_config

# name: (free parameters, friction law, power limit (W), absolute power?)
PROBLEMS = {
    "G3": (3, js.ViscousFriction, 1.0, True),
    "G19": (19, js.ViscousFriction, 1.0, True),
    "G3C": (3, js.CoulombFriction, 5.0, False),
    "G19C": (19, js.CoulombFriction, 5.0, False),
    "G3R": (3, js.CoulombFriction, 5.0, False),
}


def leaves(gait):
    return dict(zip(gait_leaf_names(gait), jax.tree_util.tree_leaves(gait), strict=True))


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_benchmark_problems(name):
    n_free, friction, max_power, absolute = PROBLEMS[name]
    robot, gait, controller, objective, constraints, bounds = benchmark_problem(name)
    assert robot.n_links == 10 and type(robot.friction) is friction
    if name == "G3R":  # servo-like joints with a torque limit
        assert type(controller) is js.TorquePD
        assert (float(controller.kp), float(controller.kd)) == (50.0, 5.0)
        assert float(controller.max_torque) == 3.0
    else:
        assert type(controller) is js.LinearisingPD
    if friction is js.CoulombFriction:  # the book's ground, exact: stick and slip resolved
        assert (float(robot.friction.mu_t), float(robot.friction.mu_n)) == (0.1, 1.0)
        assert robot.friction.smoothing is None
        assert isinstance(js.default_solver(robot, controller), js.MoreauTimeStepping)
    else:
        assert (float(robot.friction.ct), float(robot.friction.cn)) == (1.0, 10.0)
    assert objective.times == (10.0, 20.0)
    assert float(constraints[0].max_power) == max_power
    assert constraints[0].absolute is absolute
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
    for a, b in zip(
        jax.tree_util.tree_leaves(built_robot), jax.tree_util.tree_leaves(robot), strict=True
    ):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(
        jax.tree_util.tree_leaves(built_gait), jax.tree_util.tree_leaves(gait), strict=True
    ):
        np.testing.assert_array_equal(a, b)
    assert type(built_controller) is type(controller)
    for a, b in zip(
        jax.tree_util.tree_leaves(built_controller),
        jax.tree_util.tree_leaves(controller),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)
    assert config["optimise"]["max_power"] == float(constraints[0].max_power)
    assert config["optimise"]["power"] == ("absolute" if constraints[0].absolute else "net")
    _, _, _, _, built_constraints, _, _ = make_problem(config)
    assert built_constraints[0].absolute is constraints[0].absolute
    assert problem_config(name)["optimise"]["problem"] == name


def test_the_command_line_refuses_an_unknown_problem_naming_the_choices():
    with pytest.raises(C.ConfigError, match="G19C"):
        load_optimise_config(None, problem="G5")


@pytest.mark.parametrize(
    ("table", "key", "match"),
    [
        ('power = "nett"', "optimise.power", r"optimise\.power.*'net'"),
        ('method = "newton"', "optimise.method", r"optimise\.method.*'slsqp'"),
        ('method = "slsqp"\nstarts = 2', "optimise.starts", r"optimise\.starts must be 1"),
    ],
)
def test_the_power_kind_and_the_method_are_checked_naming_the_key(tmp_path, table, key, match):
    path = tmp_path / "opt.toml"
    path.write_text(f"[optimise]\n{table}\n")
    with pytest.raises(C.ConfigError, match=match) as error:
        load_optimise_config(str(path))
    assert error.value.key == key


def test_a_configured_method_reaches_the_optimiser(tmp_path, monkeypatch):
    from jaxsnake.commands import optimise as command

    seen = {}

    def fake(*args, **kwargs):
        seen.update(kwargs)
        raise RuntimeError("stop here")

    monkeypatch.setattr(js, "optimise_gait", fake)
    path = tmp_path / "opt.toml"
    path.write_text('[optimise]\nproblem = "G3C"\nmethod = "slsqp"\nsteps = 3\n')
    config = load_optimise_config(str(path))
    with pytest.raises(command.RunError, match="stop here"):
        command.optimise_and_write(config, str(tmp_path / "out"), progress=False)
    assert seen["method"] == "slsqp" and seen["steps"] == 3
    assert seen["constraints"][0].absolute is False


# ----------------------------------------------------------------------------------------
# G3C's power: the net actuator power, which the scheme resolves
# ----------------------------------------------------------------------------------------

G = 9.81


def test_the_net_power_on_coulomb_ground_is_the_power_friction_dissipates():
    """Energy balance, independent of the scheme's torques: the joints' net work over a
    window equals the friction dissipation sum_i (mu_t m g |v_t,i| + mu_n m g |v_n,i|)
    integrated from the link velocities (2.12), plus the change of kinetic energy. First
    order in the step: 0.2 % at the default 1 ms, 0.07 % at 0.5 ms (measured)."""
    robot, gait, controller, *_ = benchmark_problem("G3C")
    n, m, t0, t1 = robot.n_links, float(robot.mass), 4.0, 6.0
    ts = np.linspace(t0, t1, 2001)
    trajectory = js.simulate(robot, gait, controller, t1, ts=ts)
    x = np.asarray(trajectory.x)
    vx, vy = (np.asarray(v) for v in jax.vmap(lambda s: js.link_velocities(robot, s))(x))
    theta, theta_dot = x[:, :n], x[:, n + 2 : 2 * n + 2]
    v_t = np.cos(theta) * vx + np.sin(theta) * vy
    v_n = -np.sin(theta) * vx + np.cos(theta) * vy
    mu_t, mu_n = float(robot.friction.mu_t), float(robot.friction.mu_n)
    dissipation = m * G * (mu_t * np.abs(v_t) + mu_n * np.abs(v_n)).sum(axis=1)
    kinetic = 0.5 * m * (vx**2 + vy**2).sum(axis=1) + 0.5 * float(robot.inertia) * (
        theta_dot**2
    ).sum(axis=1)
    work = float(trajectory.work[-1] - trajectory.work[0])
    assert work > 1.0  # the gait does work against the ground
    expected = np.trapezoid(dissipation, ts) + kinetic[-1] - kinetic[0]
    assert work == pytest.approx(expected, rel=5e-3)
    # The constraint reads the same quantity: the net work over the window's length.
    power = js.MeanPowerLimit(5.0, t0, t1, absolute=False).value(trajectory)
    assert float(power) == pytest.approx(work / (t1 - t0), rel=1e-12)


def test_the_gradient_of_the_net_power_matches_finite_differences_of_the_scheme():
    """Reverse mode through `MoreauTimeStepping` against central differences of the same
    scheme, in the angular frequency. The adjoint is that of the piece each step lands on,
    one-sided at a stick-slip transition: over 20 s it is within 1.4 % of the differences
    (which agree among steps of 1e-2 to 1e-4), so the test allows 3 %."""
    from jaxsnake._optimise.rollout import make_rollout

    robot, gait, controller, *_ = benchmark_problem("G3C")
    t0, t1 = 2.0, 4.0
    constraint = js.MeanPowerLimit(5.0, t0, t1, absolute=False)
    rollout = make_rollout(
        robot, controller, None, 1, 0.0, t1, np.array([t0, t1]), js.SolveOptions(),
        default_tolerances=(1e-6, 1e-8),
    )  # fmt: skip

    @jax.jit
    def power(omega):
        batched = js.LateralUndulation(
            gait.amplitude[None], omega[None], gait.phase_shift[None], gait.offset[None]
        )
        trajectory = rollout(batched)
        return constraint.value(jax.tree_util.tree_map(lambda a: a[0], trajectory))

    omega = jax.numpy.asarray(1.5)
    grad = float(jax.grad(power)(omega))
    step = 1e-3
    fd = float((power(omega + step) - power(omega - step)) / (2 * step))
    assert abs(fd) > 0.1
    assert grad == pytest.approx(fd, rel=3e-2)


def test_cli_optimises_on_coulomb_ground_by_slsqp(tmp_path, capsys):
    """`jaxsnake optimise` on the book's exact Coulomb ground, `[friction] model =
    "coulomb"`, by SLSQP on the net power: shortened to a 4 s rollout and three steps."""
    import json

    from jaxsnake import cli

    path = tmp_path / "opt.toml"
    path.write_text(
        '[friction]\nmodel = "coulomb"\nmu_t = 0.1\nmu_n = 1.0\n'
        "[simulation]\nt1 = 4.0\n"
        '[optimise]\nproblem = "G3C"\nmethod = "slsqp"\nsteps = 3\nt_start = 2.0\nt_end = 4.0\n'
    )
    out = tmp_path / "out"
    assert cli.main(["optimise", "--config", str(path), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "by slsqp" in printed and "mean_net_power" in printed
    data = json.loads((out / "history.json").read_text())
    assert data["best"]["feasible"]
    saved = C.read_toml(out / "config.toml")
    assert saved["friction"]["model"] == "coulomb" and saved["optimise"]["power"] == "net"
    robot, gait, controller, _ = C.build(C.load_config(out / "best_gait.toml"))
    value, g, _ = rollout_metrics(
        robot,
        gait,
        controller,
        js.AverageSpeed(2.0, 4.0),
        [js.MeanPowerLimit(5.0, 2.0, 4.0, absolute=False)],
    )
    assert value == pytest.approx(data["best"]["objective"], rel=1e-9)
    assert g[0] <= 0


def test_g19s_families_hold_g3s_and_the_nearest_lateral_undulation_is_found():
    """The coarse-to-fine run of `benchmarks/optimisation.py` and its best known values rest
    on a lateral undulation lifted to G19's `JointGait` being the same gait, and on the
    projection back onto the lateral family: a lifted gait projects back onto itself, and
    a joint gait off the family onto its mean amplitude and phase step, within the bounds."""
    import os
    import sys

    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from benchmarks.optimisation import LATERAL_FAMILY, lateral_projection, lift

    for large, small in LATERAL_FAMILY.items():
        robot, _, controller, objective, constraints, bounds = benchmark_problem(large)
        robot3, _, controller3, objective3, constraints3, _ = benchmark_problem(small)
        assert robot3 == robot and controller3 == controller
        assert (objective3, constraints3) == (objective, constraints)
        lateral = js.LateralUndulation(0.3, 2.5, 0.45, 0.0)
        joint = lift(large, lateral)
        assert type(joint) is js.JointGait and joint.amplitudes.shape == (robot.n_links - 1,)
        for t in (0.0, 0.7, 3.1):
            pair = zip(joint(t, robot.n_links - 1), lateral(t, robot.n_links - 1), strict=True)
            for a, b in pair:
                np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-15)
        back = leaves(lateral_projection(small, joint))
        for name, value in leaves(lateral).items():
            np.testing.assert_allclose(back[name], value, rtol=1e-14)
    amplitudes = np.linspace(0.2, 0.6, 9)
    off = js.JointGait(amplitudes, 0.5 + 0.8 * np.arange(9), 3.0, np.zeros(9))
    projected = lateral_projection("G3C", off)
    np.testing.assert_allclose(float(projected.amplitude), 0.4, rtol=1e-14)
    np.testing.assert_allclose(float(projected.phase_shift), 0.8, rtol=1e-13)
    assert float(projected.angular_frequency) == 3.0 and float(projected.offset) == 0.0
    # beyond the lateral family's bounds: clipped to them
    wild = js.JointGait(np.full(9, 1.19), 1.6 * np.arange(9), 4.0, np.zeros(9))
    assert float(lateral_projection("G3C", wild).phase_shift) == 1.5
