"""The `[environment]` table (slopes, pegs, walls) and the path keys of `[gait]` in a
configuration: what they build, the errors that name their keys, the refusal of
obstacles under what `MoreauTimeStepping` cannot take, sweeps over their parameters, what
the command line says about them, and `jaxsnake simulate` and `sweep` end to end."""

from __future__ import annotations

import math
import os
import tomllib

import numpy as np
import pytest
import xarray as xr

import jaxsnake
from jaxsnake import cli
from jaxsnake import config as C
from jaxsnake.commands import optimise as optimise_command
from jaxsnake.commands.simulate import describe

EXAMPLE = os.path.join(os.path.dirname(__file__), "..", "docs", "examples", "peg-field.toml")
PEGS = [[0.3, 0.11, 0.03], [0.425, -0.11, 0.03]]
WALLS = [[0.0, -0.5, math.pi / 2]]
PATH = [[0.0, 0.5], [10.0, 0.5]]


def tiny(**tables) -> dict:
    """A 3-link robot for 0.2 s, with `tables` merged over it."""
    config = C.default_config()
    config["robot"]["n_links"] = 3
    config["simulation"].update(t1=0.2, n_save=5)
    return C.merge(config, tables)


def refused(config, key: str, match: str | None = None) -> C.ConfigError:
    with pytest.raises(C.ConfigError, match=match) as info:
        C.validate(config)
    assert info.value.key == key, str(info.value)
    assert key in str(info.value).split(":")[0], str(info.value)
    return info.value


# ----------------------------------------------------------------------------------------
# [environment]
# ----------------------------------------------------------------------------------------


def test_the_table_builds_the_environment_of_the_robot():
    table = dict(
        slope=0.1,
        downhill=0.3,
        pegs=PEGS,
        walls=WALLS,
        link_half_width=0.02,
        contact_stiffness=5e4,
        contact_damping_ratio=0.5,
        contact_friction=0.2,
    )
    robot, _, _, _ = C.build(tiny(environment=table))
    environment = robot.environment
    assert isinstance(environment, jaxsnake.Environment)
    for key in ("slope", "downhill", "link_half_width", "contact_stiffness"):
        assert float(getattr(environment, key)) == table[key]
    assert float(environment.contact_damping_ratio) == 0.5
    assert float(environment.contact_friction) == 0.2
    np.testing.assert_array_equal(environment.pegs, PEGS)
    np.testing.assert_array_equal(environment.walls, WALLS)
    assert (environment.n_pegs, environment.n_walls) == (2, 1)
    assert robot.has_obstacles
    # The slope lightens the normal load of the links (the Coulomb laws' m cos(beta)).
    assert float(robot.normal_load_mass) == pytest.approx(math.cos(0.1))


def test_a_table_starts_from_the_defaults_of_environment_and_writes_back(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text("[robot]\nn_links = 3\n[environment]\npegs = [[0.3, 0.11, 0.03]]\n")
    config = C.load_config(path)
    default = jaxsnake.Environment()
    assert config["environment"]["slope"] == 0.0
    assert config["environment"]["contact_stiffness"] == float(default.contact_stiffness)
    assert config["environment"]["link_half_width"] == float(default.link_half_width)
    assert "walls" not in config["environment"]
    # Contacts are frictionless unless the table gives them a coefficient.
    assert "contact_friction" not in config["environment"]
    text = C.dump_config(config)
    assert "# N/m" in text and "rows [x, y, radius]" in text
    assert C.validate(C.merge(C.default_config(), tomllib.loads(text))) == config
    robot, _, _, _ = C.build(config)
    assert robot.environment.n_pegs == 1 and robot.environment.n_walls == 0
    assert robot.environment.contact_friction is None
    assert not robot.environment.has_contact_friction


def test_without_the_table_the_plane_is_level_and_open_and_empty_rows_are_no_obstacles():
    assert "environment" not in C.default_config()
    robot, _, _, _ = C.build(tiny())
    assert robot.environment is None
    robot, _, _, _ = C.build(tiny(environment={"pegs": [], "walls": [], "slope": 0.2}))
    assert robot.environment.n_obstacles == 0 and float(robot.environment.slope) == 0.2


@pytest.mark.parametrize(
    "table, key, match",
    [
        ({"slop": 0.1}, "environment.slop", "did you mean 'slope'"),
        ({"slope": 2.0}, "environment.slope", "below pi/2"),
        ({"slope": -0.1}, "environment.slope", "non-negative"),
        ({"slope": "steep"}, "environment.slope", "must be a number"),
        ({"downhill": float("nan")}, "environment.downhill", "finite"),
        ({"pegs": 3}, "environment.pegs", r"list of \[x, y, radius\] rows"),
        ({"pegs": [[0.0, 0.1]]}, "environment.pegs[0]", "3 numbers"),
        ({"pegs": [[0.0, 0.1, -0.03]]}, "environment.pegs", "radius"),
        ({"walls": [[0.0, "a", 1.0]]}, "environment.walls[0][1]", "must be a number"),
        ({"link_half_width": 0.0}, "environment.link_half_width", "positive"),
        ({"contact_stiffness": -1.0}, "environment.contact_stiffness", "positive"),
        ({"contact_damping_ratio": -0.5}, "environment.contact_damping_ratio", "non-negative"),
        ({"contact_friction": -0.1}, "environment.contact_friction", "non-negative"),
        ({"g": 9.81}, "environment.g", "unknown key"),
    ],
)
def test_bad_values_are_refused_naming_the_key(table, key, match):
    refused(tiny(environment=table), key, match)


def test_a_table_that_is_not_a_table_is_refused():
    config = tiny()
    config["environment"] = [1, 2]
    refused(config, "environment", "must be a table")


LINEARISING_PD = jaxsnake.LinearisingPD(20.0, 5.0)


@pytest.mark.parametrize(
    "tables, key, match, friction, controller",
    [
        # A smoothed directional law whose tangential force is not monotone (0.1 and
        # 0.5): the step's problem would not be convex.
        (
            {
                "friction": {
                    "model": "directional_coulomb",
                    "mu_forward": 0.1,
                    "mu_backward": 0.5,
                    "smoothing": 0.01,
                }
            },
            "friction.smoothing",
            "not monotone",
            jaxsnake.DirectionalCoulombFriction(0.1, 0.5, 0.5, smoothing=0.01),
            LINEARISING_PD,
        ),
        # An ODE solver cannot resolve the contacts.
        (
            {"simulation": {"solver": "Tsit5"}},
            "simulation.solver",
            "MoreauTimeStepping",
            None,
            None,
        ),
    ],
)
def test_obstacles_are_refused_where_the_time_stepping_scheme_cannot_take_them(
    tables, key, match, friction, controller
):
    refused(tiny(environment={"pegs": PEGS}, **tables), key, match)
    if friction is not None:  # the library refuses the same models when the rollout starts
        environment = jaxsnake.Environment(pegs=PEGS)
        robot = jaxsnake.SnakeRobot(3, 0.07, 1.0, friction, environment=environment)
        with pytest.raises(ValueError, match="MoreauTimeStepping"):
            jaxsnake.default_solver(robot, controller)


def test_obstacles_under_what_the_scheme_takes_and_a_slope_alone_are_accepted():
    for tables in (
        {},
        {"friction": {"model": "coulomb"}},
        {"friction": {"model": "directional_coulomb"}},
        {"simulation": {"solver": "MoreauTimeStepping"}},
        # A torque controller, which the pegs can bend: all N + 2 velocities in the step.
        {"controller": {"type": "torque_pd"}},
        {"friction": {"model": "coulomb"}, "controller": {"type": "torque_pd", "max_torque": 3.0}},
        # A smoothed law: its log-cosh dissipation enters the same step.
        {"friction": {"model": "coulomb", "smoothing": 0.01}},
    ):
        robot, _, controller, sim = C.build(tiny(environment={"walls": WALLS}, **tables))
        assert isinstance(jaxsnake.default_solver(robot, controller), jaxsnake.MoreauTimeStepping)
    # A slope without obstacles needs no contacts: a torque controller may drive it.
    config = tiny(environment={"slope": 0.1}, controller={"type": "torque_pd"})
    robot, _, _, _ = C.build(config)
    assert not robot.has_obstacles and float(robot.environment.slope) == 0.1


def test_the_description_shows_the_slope_in_degrees_and_radians_and_the_obstacles():
    config = tiny(environment={"slope": 0.1, "downhill": math.pi / 2, "pegs": PEGS, "walls": WALLS})
    lines = describe(*C.build(config))
    (line,) = [line for line in lines if line.startswith("environment")]
    assert "slope 5.73° (0.1 rad)" in line and "downhill 90°" in line
    assert "2 pegs, 1 wall" in line and "1e+05 N/m" in line
    assert "solver MoreauTimeStepping (auto)" in lines[-1]
    assert not any(line.startswith("environment") for line in describe(*C.build(tiny())))


# ----------------------------------------------------------------------------------------
# Sweeps over the environment's parameters
# ----------------------------------------------------------------------------------------


def test_a_sweep_names_environment_parameters_plainly_or_by_their_table():
    text = """
[robot]
n_links = 3
[environment]
pegs = [[0.3, 0.11, 0.03]]
[sweep]
environment.slope = [0.0, 0.1]
contact_stiffness = { start = 1e4, stop = 1e5, num = 2 }
amplitude = [0.3]
"""
    config = C.validate(C.merge(C.default_config(), tomllib.loads(text)))
    grid = C.sweep_grid(config)
    assert list(grid) == ["slope", "contact_stiffness", "amplitude"]
    np.testing.assert_array_equal(grid["slope"], [0.0, 0.1])
    # The configuration written back reads as the same sweep.
    again = C.validate(C.merge(C.default_config(), tomllib.loads(C.dump_config(config))))
    assert again == config and C.sweep_grid(again).keys() == grid.keys()


def test_a_name_two_models_share_is_given_to_the_sweep_by_its_path():
    # A Coulomb law and an Environment both hold a `g`: the grid names the friction's.
    config = tiny(friction={"model": "coulomb"}, environment={}, sweep={"g": [9.0, 9.81]})
    assert list(C.sweep_grid(config)) == ["robot.friction.g"]
    assert list(C.sweep_grid(tiny(friction={"model": "coulomb"}, sweep={"g": [9.0]}))) == ["g"]


def test_sweep_errors_name_the_key():
    refused(
        tiny(environment={}, sweep={"slope": [0.1], "environment": {"slope": [0.2]}}),
        "sweep.environment.slope",
        "swept twice",
    )
    refused(tiny(environment={}, sweep={"environment": {"slop": [0.1]}}), "sweep.environment.slop")
    refused(tiny(sweep={"slope": [0.1]}), "sweep.slope", r"\[environment\] table")
    refused(tiny(environment={}, sweep={"slope": [0.1, 2.0]}), "sweep.slope", "impossible")


# ----------------------------------------------------------------------------------------
# A path for the gait
# ----------------------------------------------------------------------------------------


def test_path_keys_wrap_the_gait_in_path_following():
    gait_table = {"path": PATH, "look_ahead": 0.5, "path_gain": 0.4, "amplitude": 0.6}
    _, gait, _, _ = C.build(tiny(gait=gait_table))
    assert isinstance(gait, jaxsnake.PathFollowing)
    np.testing.assert_array_equal(gait.waypoints, PATH)
    assert float(gait.look_ahead) == 0.5 and float(gait.gain) == 0.4
    assert gait.max_offset is None
    assert isinstance(gait.gait, jaxsnake.LateralUndulation)
    assert float(gait.gait.amplitude) == 0.6
    # Written back, it reads as the same path, and optimise's table of the gait agrees.
    config = C.validate(tiny(gait=gait_table))
    again = C.validate(C.merge(C.default_config(), tomllib.loads(C.dump_config(config))))
    assert again == config
    table = optimise_command.gait_table(gait)
    assert table["path"] == PATH and table["path_gain"] == 0.4 and table["look_ahead"] == 0.5
    # The description names the path.
    text = describe(*C.build(config))[2]
    assert "path following along 2 waypoints (0, 0.5) → (10, 0.5) m" in text
    assert "look-ahead 0.5 m, gain 0.4" in text


@pytest.mark.parametrize(
    "gait, key, match",
    [
        (
            {"path": PATH, "look_ahead": 0.5, "path_gain": 0.4, "heading_gain": 0.5},
            "gait.heading_gain",
            "exclusive",
        ),
        (
            {"path": PATH, "look_ahead": 0.5, "path_gain": 0.4, "heading": 0.5},
            "gait.heading",
            "exclusive",
        ),
        ({"path": PATH, "look_ahead": 0.5}, "gait.path_gain", "required by gait.path"),
        ({"path": PATH, "path_gain": 0.4}, "gait.look_ahead", "required by gait.path"),
        ({"look_ahead": 0.5, "path_gain": 0.4}, "gait.look_ahead", "needs gait.path"),
        ({"path": [[0.0, 0.5]], "look_ahead": 0.5, "path_gain": 0.4}, "gait.path", "P >= 2"),
        ({"path": [[0, 0], [0, 0]], "look_ahead": 0.5, "path_gain": 0.4}, "gait.path", "repeat"),
        ({"path": [[0, 0, 1]], "look_ahead": 0.5, "path_gain": 0.4}, "gait.path[0]", "2 numbers"),
        ({"path": PATH, "look_ahead": -0.5, "path_gain": 0.4}, "gait.look_ahead", "positive"),
        ({"path": PATH, "look_ahead": 0.5, "path_gain": -0.4}, "gait.path_gain", "negative"),
    ],
)
def test_path_errors_name_the_key(gait, key, match):
    refused(tiny(gait=gait), key, match)


def test_a_sweep_takes_the_path_gain_as_the_gain_of_path_following():
    gait = {"path": PATH, "look_ahead": 0.5, "path_gain": 0.4}
    config = tiny(gait=gait, sweep={"path_gain": [0.2, 0.4], "look_ahead": [0.3]})
    assert list(C.sweep_grid(config)) == ["gain", "look_ahead"]


def test_optimise_keys_the_problems_bounds_by_the_steered_gait_and_fixes_the_path(tmp_path):
    path = tmp_path / "opt.toml"
    path.write_text(
        "[gait]\npath = [[0.0, 0.5], [10.0, 0.5]]\nlook_ahead = 0.5\npath_gain = 0.4\n"
        "[optimise]\nsteps = 1\n"
    )
    config = optimise_command.load_optimise_config(str(path))
    bounds = config["optimise"]["bounds"]
    assert bounds["waypoints"] == bounds["look_ahead"] == bounds["gain"] == "fixed"
    assert bounds["gait.amplitude"] == [0.0, 1.2] and "amplitude" not in bounds


# ----------------------------------------------------------------------------------------
# The example and the command line end to end
# ----------------------------------------------------------------------------------------


def test_the_peg_field_example_is_the_staggered_rows_turned_by_half_a_turn():
    config = C.load_config(EXAMPLE)
    robot, gait, controller, sim = C.build(config)
    assert robot.n_links == 10 and float(robot.half_length) == 0.07 and float(robot.mass) == 1
    assert float(robot.friction.ct) == float(robot.friction.cn) == 3.0
    assert (float(gait.amplitude), float(gait.angular_frequency)) == (0.5, 2.0)
    assert float(gait.phase_shift) == 0.6
    assert (float(controller.kp), float(controller.kd)) == (20.0, 5.0)
    assert isinstance(jaxsnake.default_solver(robot, controller), jaxsnake.MoreauTimeStepping)
    # Turned back by half a turn, the pegs are the rows x = -1.0, ..., 1.75 at y = +0.11
    # and x + 0.125 at y = -0.11, radius 0.03.
    xs = np.arange(-1.0, 2.0, 0.25)
    rows = np.concatenate(
        [
            np.column_stack([xs, np.full(12, 0.11), np.full(12, 0.03)]),
            np.column_stack([xs + 0.125, np.full(12, -0.11), np.full(12, 0.03)]),
        ]
    )
    turned = np.asarray(robot.environment.pegs) * [-1.0, -1.0, 1.0]
    np.testing.assert_allclose(
        turned[np.lexsort(turned.T[::-1])], rows[np.lexsort(rows.T[::-1])], atol=1e-12
    )


def test_simulate_writes_the_contact_impulses(tmp_path, capsys):
    # A wall just above the straight body's lower edge (it penetrates by 0.01 m, pushed
    # towards +y) and a peg ahead of the head.
    config = tiny(environment={"walls": [[0.0, -0.02, math.pi / 2]], "pegs": [[0.5, 0.0, 0.03]]})
    path = tmp_path / "run.toml"
    path.write_text(C.dump_config(config))
    out = tmp_path / "results"
    argv = ["simulate", "--config", str(path), "--out", str(out), "--no-animation", "--dpi", "30"]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert "environment slope 0° (0 rad); 1 peg, 1 wall" in printed
    assert "MoreauTimeStepping (auto)" in printed
    with np.load(out / "trajectory.npz") as data:
        assert "contact_impulse" in data.files
        impulse = data["contact_impulse"]
    assert impulse.shape == (5, 3, 2, 2)  # (T, N, K = 1 peg + 1 wall, (x, y))
    np.testing.assert_array_equal(impulse[0], 0.0)
    wall = impulse[-1, :, 1].sum(axis=0)
    assert wall[1] > 0.1 and abs(wall[0]) < 1e-6 * wall[1]  # along the wall's normal, +y
    assert C.load_config(out / "config.toml") == C.load_config(path)


def test_sweep_over_the_slope_end_to_end(tmp_path, capsys):
    config = tiny(
        friction={"model": "coulomb"},
        environment={"downhill": math.pi},
        gait={"amplitude": 0.0},
        sweep={"environment": {"slope": [0.0, 0.3]}},
    )
    path = tmp_path / "sweep.toml"
    path.write_text(C.dump_config(config))
    out = tmp_path / "results"
    assert cli.main(["sweep", "--config", str(path), "--out", str(out), "--quiet"]) == 0
    assert "slope       2 values" in capsys.readouterr().out
    with xr.open_dataset(out / "sweep.nc") as dataset:
        assert dict(dataset.sizes) == {"slope": 2}
        assert dataset.attrs["grid_paths"] == '{"slope": "robot.environment.slope"}'
        final_x = dataset["final_x"].values
    # A straight robot stays put on the level; on a slope of 0.3 rad (above the tangential
    # friction angle, atan 0.1) it slides downhill, towards -x.
    assert abs(final_x[0]) < 1e-9 and final_x[1] < -0.01


def test_the_description_shows_the_step_the_case_takes():
    # A torque controller on exact ground steps at 0.5 ms by default, viscous ground at 1 ms.
    for tables, step in (
        ({"friction": {"model": "coulomb"}, "controller": {"type": "torque_pd"}}, "0.5 ms"),
        ({"environment": {"pegs": PEGS}}, "1 ms"),
    ):
        lines = describe(*C.build(tiny(**tables)))
        (line,) = [line for line in lines if line.startswith("horizon")]
        assert f"MoreauTimeStepping (auto), constant step {step}" in line
