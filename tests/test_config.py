"""TOML configurations: round trips, building the models, and errors that name the key."""

import copy
import math
import os
import stat
import tomllib

import diffrax
import numpy as np
import pytest

import jaxsnake
from jaxsnake import config as C


def variants():
    """Configurations that use every table's every model and optional key."""
    base = C.default_config()
    coulomb = copy.deepcopy(base)
    coulomb["friction"] = dict(model="coulomb", mu_t=0.15, mu_n=0.6, g=9.5, smoothing=0.02)
    coulomb["controller"] = dict(type="torque_pd", kp=3.0, kd=0.3, max_torque=1.5)
    coulomb["simulation"]["solver"] = "Kvaerno5"
    joint = copy.deepcopy(base)
    joint["robot"] = dict(n_links=4, half_length=0.1, mass=0.5, inertia=0.002)
    joint["friction"] = dict(
        model="directional_coulomb", mu_forward=0.1, mu_backward=0.3, mu_normal=0.7, g=9.81
    )
    joint["gait"] = dict(
        type="joint_gait",
        amplitudes=[0.3, 0.4, 0.5],
        phases=[0.0, 0.7, 1.4],
        angular_frequency=2.5,
        offsets=[0.0, 0.05, -0.05],
        heading_gain=0.4,
        heading=0.2,
    )
    eel = copy.deepcopy(base)
    eel["gait"] = dict(
        type="eel_like", amplitude=0.6, angular_frequency=1.5, phase_shift=0.4, offset=0.1
    )
    return {
        "default": base,
        "coulomb": coulomb,
        "joint": joint,
        "eel": eel,
        "sweep": C.example_sweep_config(),
    }


@pytest.mark.parametrize("name", list(variants()))
def test_dump_then_load_gives_the_same_configuration(name, tmp_path):
    config = C.validate(variants()[name])
    text = C.dump_config(config)
    assert tomllib.loads(text) == config
    path = tmp_path / "run.toml"
    C.save_config(config, path)
    assert C.load_config(path) == config


def test_default_config_is_the_documented_demo():
    config = C.default_config()
    assert config["robot"] == {"n_links": 10, "half_length": 0.07, "mass": 1.0}
    assert config["friction"] == {"model": "viscous", "ct": 1.0, "cn": 10.0}
    assert config["gait"]["type"] == "lateral_undulation"
    assert math.isclose(math.degrees(config["gait"]["amplitude"]), 30.0)
    assert math.isclose(math.degrees(config["gait"]["phase_shift"]), 30.0)
    assert config["controller"] == {"type": "linearising_pd", "kp": 20.0, "kd": 5.0}
    assert config["simulation"]["t1"] == 20.0
    # The defaults are fresh dicts: changing one does not change the next.
    config["robot"]["n_links"] = 3
    assert C.default_config()["robot"]["n_links"] == 10


def test_build_gives_objects_with_the_configured_values():
    config = variants()["coulomb"]
    robot, gait, controller, sim = C.build(config)
    assert robot.n_links == 10
    assert float(robot.half_length) == 0.07 and float(robot.mass) == 1.0
    np.testing.assert_allclose(float(robot.inertia), 1.0 * 0.07**2 / 3, rtol=1e-12)
    assert isinstance(robot.friction, jaxsnake.CoulombFriction)
    assert [float(robot.friction.mu_t), float(robot.friction.mu_n)] == [0.15, 0.6]
    assert float(robot.friction.g) == 9.5 and float(robot.friction.smoothing) == 0.02
    assert isinstance(gait, jaxsnake.LateralUndulation)
    assert float(gait.amplitude) == config["gait"]["amplitude"]
    assert float(gait.angular_frequency) == config["gait"]["angular_frequency"]
    assert isinstance(controller, jaxsnake.TorquePD)
    assert [float(controller.kp), float(controller.kd), float(controller.max_torque)] == [
        3,
        0.3,
        1.5,
    ]
    assert isinstance(sim["solver"], diffrax.Kvaerno5)
    assert sim["t1"] == 20.0 and sim["t0"] == 0.0
    assert sim["rtol"] == 1e-6 and sim["atol"] == 1e-8 and sim["max_steps"] == 65536
    np.testing.assert_array_equal(sim["ts"], np.linspace(0.0, 20.0, config["simulation"]["n_save"]))


def test_build_joint_gait_with_heading_control():
    robot, gait, controller, sim = C.build(variants()["joint"])
    assert robot.n_links == 4 and float(robot.inertia) == 0.002
    assert isinstance(robot.friction, jaxsnake.DirectionalCoulombFriction)
    assert float(robot.friction.mu_backward) == 0.3
    assert isinstance(gait, jaxsnake.HeadingControl)
    assert float(gait.gain) == 0.4 and float(gait.heading) == 0.2
    assert isinstance(gait.gait, jaxsnake.JointGait)
    np.testing.assert_array_equal(np.asarray(gait.gait.phases), [0.0, 0.7, 1.4])
    np.testing.assert_array_equal(np.asarray(gait.gait.offsets), [0.0, 0.05, -0.05])
    assert isinstance(controller, jaxsnake.LinearisingPD)
    assert sim["solver"] is None  # "auto": simulate picks its default


def test_a_file_that_sets_few_keys_is_merged_over_the_defaults(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('[robot]\nn_links = 5\n\n[friction]\nmodel = "coulomb"\nmu_n = 0.9\n')
    config = C.load_config(path)
    assert config["robot"] == {"n_links": 5, "half_length": 0.07, "mass": 1.0}
    # Another model starts from its own defaults; the viscous ct, cn do not leak into it.
    assert config["friction"] == {"model": "coulomb", "mu_t": 0.1, "mu_n": 0.9, "g": 9.81}
    assert config["gait"] == C.default_config()["gait"]
    # Integers given for numbers become floats.
    path.write_text("[simulation]\nt1 = 3\n")
    assert C.load_config(path)["simulation"]["t1"] == 3.0
    assert isinstance(C.load_config(path)["simulation"]["t1"], float)


def _set(config, section, key, value):
    config = copy.deepcopy(config)
    if key is None:
        config[section] = value
    else:
        config[section][key] = value
    return config


BAD = [
    # (section, key, value, the key named, a phrase of the message)
    ("robot", "n_link", 10, "robot.n_link", "did you mean 'n_links'"),
    ("simulation", "t_1", 3.0, "simulation.t_1", "did you mean 't1'"),
    ("friction", "mu_t", 0.3, "friction.mu_t", "belongs to 'coulomb'"),
    ("simulation", "t1", "twenty", "simulation.t1", "must be a number"),
    ("robot", "n_links", 10.5, "robot.n_links", "must be an integer"),
    ("robot", "mass", True, "robot.mass", "must be a number"),
    ("gait", "amplitude", [0.1], "gait.amplitude", "must be a number"),
    ("simulation", "solver", 5, "simulation.solver", "must be a string"),
    ("robot", "half_length", -0.07, "robot.half_length", "positive"),
    ("robot", "n_links", 1, "robot.n_links", "at least 2"),
    ("robot", "inertia", 0.0, "robot.inertia", "positive"),
    ("friction", "cn", -1.0, "friction.cn", "non-negative"),
    ("gait", "angular_frequency", 0.0, "gait.angular_frequency", "positive"),
    ("gait", "phase_shift", float("nan"), "gait.phase_shift", "finite"),
    ("controller", "kp", 0.0, "controller.kp", "positive"),
    ("simulation", "t1", -1.0, "simulation.t1", "greater than simulation.t0"),
    ("simulation", "n_save", 1, "simulation.n_save", "at least 2"),
    ("simulation", "rtol", 0.0, "simulation.rtol", "positive"),
    ("simulation", "max_steps", 0, "simulation.max_steps", "positive"),
    ("simulation", "solver", "tsit5", "simulation.solver", "did you mean 'Tsit5'"),
    ("friction", "model", "coulom", "friction.model", "did you mean 'coulomb'"),
    ("gait", "heading", 0.3, "gait.heading", "heading_gain"),
    ("robot", None, 3, "robot", "must be a table"),
    ("simulaton", None, {}, "simulaton", "did you mean 'simulation'"),
]


@pytest.mark.parametrize("section, key, value, named, phrase", BAD, ids=[b[3] for b in BAD])
def test_a_bad_configuration_names_the_key(section, key, value, named, phrase):
    config = _set(C.default_config(), section, key, value)
    with pytest.raises(C.ConfigError) as info:
        C.validate(config)
    assert info.value.key == named
    assert named in str(info.value)
    assert phrase in str(info.value)


def test_joint_gait_errors_name_the_key():
    config = variants()["joint"]
    short = _set(config, "gait", "amplitudes", [0.3, 0.4])
    with pytest.raises(C.ConfigError, match=r"gait\.amplitudes must have n_links - 1 = 3 entries"):
        C.validate(short)
    del config["gait"]["phases"]
    with pytest.raises(C.ConfigError, match=r"gait\.phases is required") as info:
        C.validate(config)
    assert info.value.key == "gait.phases"
    negative = _set(variants()["joint"], "gait", "amplitudes", [0.3, -0.4, 0.5])
    with pytest.raises(C.ConfigError, match=r"gait\.amplitudes must be non-negative"):
        C.validate(negative)


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(C.ConfigError, match="no such configuration file"):
        C.load_config(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[robot\nn_links = 3\n")
    with pytest.raises(C.ConfigError, match="broken.toml: not valid TOML"):
        C.load_config(broken)
    bad = tmp_path / "bad.toml"
    bad.write_text('[simulation]\nt1 = "soon"\n')
    with pytest.raises(C.ConfigError) as info:
        C.load_config(bad)
    assert str(info.value).startswith(f"{bad}: simulation.t1 must be a number")
    assert info.value.key == "simulation.t1"


def test_sweep_grid_and_options():
    config = C.example_sweep_config()
    grid = C.sweep_grid(config)
    assert list(grid) == ["amplitude", "phase_shift"]
    np.testing.assert_allclose(grid["amplitude"], np.linspace(0.2, 0.8, 4))
    np.testing.assert_array_equal(grid["phase_shift"], [0.3, 0.6, 0.9])
    assert C.sweep_options(config) == {"window": 4.0}
    # heading_gain in a configuration is HeadingControl's gain in the grid.
    config["gait"]["heading_gain"] = 0.5
    config["sweep"] = {"heading_gain": [0.1, 0.2], "kp": {"start": 10, "stop": 30, "num": 3}}
    grid = C.sweep_grid(config)
    assert list(grid) == ["gain", "kp"]
    np.testing.assert_array_equal(grid["kp"], [10.0, 20.0, 30.0])


BAD_SWEEPS = [
    ({"amplitud": [0.1]}, "sweep.amplitud", "did you mean 'amplitude'"),
    ({"amplitude": [0.2, -0.1]}, "sweep.amplitude", "gait.amplitude must be non-negative"),
    ({"amplitude": []}, "sweep.amplitude", "at least one value"),
    ({"amplitude": "0.3"}, "sweep.amplitude", "a list of values or a table"),
    ({"amplitude": {"start": 0.1, "stop": 0.5}}, "sweep.amplitude.num", "is missing"),
    ({"amplitude": {"start": 0.1, "stop": 0.5, "num": 0}}, "sweep.amplitude.num", "at least 1"),
    ({"amplitude": ["a"]}, "sweep.amplitude[0]", "must be a number"),
    ({"smoothing": [0.1]}, "sweep.smoothing", "not a parameter that can be swept"),
    ({"amplitude": [0.3], "window": 100.0}, "sweep.window", "at most"),
    ({"amplitude": [0.3], "chunk_size": 0}, "sweep.chunk_size", "positive"),
    ({"window": 1.0}, "sweep", "names no parameter"),
]


@pytest.mark.parametrize("table, named, phrase", BAD_SWEEPS, ids=[b[1] for b in BAD_SWEEPS])
def test_a_bad_sweep_names_the_key(table, named, phrase):
    config = C.example_sweep_config()
    config["sweep"] = table
    with pytest.raises(C.ConfigError) as info:
        C.validate(config)
    assert info.value.key == named
    assert phrase in str(info.value)


def test_toml_writer_escapes_and_round_trips_awkward_values():
    table = {
        "text": 'quote " backslash \\ newline \n tab \t delete \x7f bell \x07 é ∞',
        "key with space": 1,
        "numbers": [1, -2.5, 1e-300, 6.02e23, float("inf"), -float("inf")],
        "flag": False,
        "range": {"start": 0.1, "stop": 2.0, "num": 3},
        "unset": None,
    }
    loaded = tomllib.loads(C.dump_config({"section": table}))
    expected = {k: v for k, v in table.items() if v is not None}
    assert loaded == {"section": expected}
    nan = tomllib.loads(C.dump_config({"s": {"x": float("nan")}}))["s"]["x"]
    assert math.isnan(nan)


def test_save_config_is_atomic_and_readable(tmp_path):
    path = tmp_path / "config.toml"
    C.save_config(C.default_config(), path)
    assert sorted(os.listdir(tmp_path)) == ["config.toml"]  # no temporary file left
    # Permissions as a plain open() would give, not mkstemp's owner-only 0600.
    mode = stat.S_IMODE(os.stat(path).st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask
    with pytest.raises(TypeError):
        C.save_config({"robot": {"n_links": object()}}, path)
    assert sorted(os.listdir(tmp_path)) == ["config.toml"]
    assert C.load_config(path) == C.validate(C.default_config())


@pytest.mark.parametrize(
    "controller, solver",
    [({"type": "torque_pd", "kp": 2.0, "kd": 0.2}, "Dopri5"), (None, "Kvaerno5")],
)
def test_a_robot_too_large_for_a_dense_solve_is_refused_when_loaded(controller, solver):
    config = C.default_config()
    config["robot"]["n_links"] = 5000
    config["simulation"]["solver"] = solver
    if controller is not None:
        config["controller"] = controller
    with pytest.raises(C.ConfigError, match=r"n_links = 5000 is more than 4000") as info:
        C.validate(config)
    assert info.value.key == "robot.n_links"
    config["controller"] = C.default_config()["controller"]  # LinearisingPD, explicit: O(N)
    config["simulation"]["solver"] = "Dopri8"
    assert C.validate(config)["robot"]["n_links"] == 5000
