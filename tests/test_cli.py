"""The command line: help, demo, simulate and sweep end to end, and bad input reported as
one message naming the key, exit code 2, with nothing half-written left behind, however
the command line is started."""

import json
import os
import shutil
import subprocess
import sys
import tomllib

import equinox as eqx
import numpy as np
import pytest
import xarray as xr
from PIL import Image

import jaxsnake
from jaxsnake import cli
from jaxsnake import config as C
from jaxsnake.commands import _common
from jaxsnake.commands import sweep as sweep_command

COMMANDS = ("demo", "simulate", "sweep", "optimise", "fit", "orbit")


def tiny_config(**simulation):
    config = C.default_config()
    config["robot"]["n_links"] = 3
    config["simulation"].update({"t1": 1.0, "n_save": 11, **simulation})
    return config


def write_toml(path, config):
    path.write_text(C.dump_config(config))
    return str(path)


@pytest.mark.parametrize("command", (None, *COMMANDS))
def test_help_exits_zero(command, capsys):
    argv = ["--help"] if command is None else [command, "--help"]
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "usage: jaxsnake" in out
    if command is None:
        assert all(name in out for name in COMMANDS)


def test_console_script_is_installed():
    script = shutil.which("jaxsnake") or os.path.join(os.path.dirname(sys.executable), "jaxsnake")
    assert os.path.exists(script), "the jaxsnake console script is not installed"
    result = subprocess.run([script, "--help"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "demo" in result.stdout and "sweep" in result.stdout


@pytest.mark.parametrize("module", ["jaxsnake", "jaxsnake.cli"])
def test_python_dash_m_reports_a_usage_error_in_one_line(module, tmp_path):
    # `python -m jaxsnake.cli` runs cli.py as __main__ beside the imported jaxsnake.cli: the
    # error a command raises must still be the one main catches.
    argv = [sys.executable, "-m", module, "sweep", "--out", "x"]
    result = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines() == [
        "jaxsnake sweep: error: --config FILE and --out DIR are required (start from --print-config)"
    ]
    assert os.listdir(tmp_path) == []


def test_python_dash_m_jaxsnake_runs_the_command_line():
    argv = [sys.executable, "-m", "jaxsnake", "--version"]
    result = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"jaxsnake {jaxsnake.__version__}"


def test_command_line_error_is_one_class():
    assert cli.CommandLineError is _common.CommandLineError


def test_demo_writes_its_outputs(tmp_path, capsys):
    out = tmp_path / "nested" / "demo"
    argv = ["demo", "--out", str(out), "--t1", "1", "--n-links", "4", "--n-save", "21"]
    assert cli.main([*argv, "--max-frames", "5", "--fps", "5", "--dpi", "50"]) == 0
    printed = capsys.readouterr().out
    for phrase in ("4 links", "viscous", "lateral undulation", "linearising PD", "t = 0–1 s"):
        assert phrase in printed
    for phrase in (
        "average forward velocity",
        "actuator energy",
        "mean power",
        "cost of transport",
    ):
        assert phrase in printed
    assert sorted(os.listdir(out)) == sorted(
        ["path.png", "tracking.png", "torques.png", "demo.gif", "trajectory.npz", "config.toml"]
    )
    with Image.open(out / "demo.gif") as gif:
        assert gif.n_frames == 5
    saved = C.load_config(out / "config.toml")
    expected = C.default_config()
    expected["robot"]["n_links"] = 4
    expected["simulation"].update(t1=1.0, n_save=21)
    assert saved == C.validate(expected)
    with np.load(out / "trajectory.npz") as data:
        assert sorted(data.files) == ["absolute_work", "ts", "u", "work", "x"]
        np.testing.assert_allclose(data["ts"], np.linspace(0, 1, 21))
        assert data["x"].shape == (21, 2 * 4 + 4) and data["u"].shape == (21, 3)
        assert np.all(np.isfinite(data["x"]))
        assert np.all(np.diff(data["absolute_work"]) >= -1e-12)  # energy drawn only grows
    assert sorted(os.listdir(tmp_path / "nested")) == ["demo"]  # no temporary folder left


def test_print_config_prints_the_default(capsys):
    assert cli.main(["simulate", "--print-config"]) == 0
    assert tomllib.loads(capsys.readouterr().out) == C.default_config()
    assert cli.main(["sweep", "--print-config"]) == 0
    example = tomllib.loads(capsys.readouterr().out)
    assert C.validate(example) == C.validate(C.example_sweep_config())
    assert "sweep" in example


def test_simulate_from_a_config(tmp_path, capsys):
    path = write_toml(tmp_path / "run.toml", tiny_config())
    out = tmp_path / "results"
    argv = ["simulate", "--config", path, "--out", str(out), "--no-animation", "--dpi", "50"]
    assert cli.main(argv) == 0
    assert sorted(os.listdir(out)) == sorted(
        ["path.png", "tracking.png", "torques.png", "trajectory.npz", "config.toml"]
    )
    assert C.load_config(out / "config.toml") == C.load_config(path)
    with np.load(out / "trajectory.npz") as data:
        np.testing.assert_allclose(data["ts"], np.linspace(0, 1, 11))
        assert data["x"].shape == (11, 10)
    assert "wrote" in capsys.readouterr().out


BAD_FILES = [
    ("[robot]\nn_link = 4\n", "robot.n_link", "did you mean 'n_links'"),
    ('[simulation]\nt1 = "long"\n', "simulation.t1", "must be a number"),
    ("[robot]\nmass = -1.0\n", "robot.mass", "positive"),
    ('[friction]\nmodel = "ice"\n', "friction.model", "must be one of"),
    ("[robot\n", "not valid TOML", "not valid TOML"),
]


@pytest.mark.parametrize("text, named, phrase", BAD_FILES, ids=[b[1] for b in BAD_FILES])
@pytest.mark.parametrize("command", ["simulate", "sweep"])
def test_a_bad_config_exits_2_naming_the_key_and_writes_nothing(
    command, text, named, phrase, tmp_path, capsys
):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "deeper" / "results"
    assert cli.main([command, "--config", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"jaxsnake {command}: error: {path}: ")
    assert named in err and phrase in err
    assert len(err.splitlines()) == 1
    assert sorted(os.listdir(tmp_path)) == ["bad.toml"]  # no folder, no temporary


def test_missing_arguments_exit_2(tmp_path, capsys):
    assert cli.main(["simulate", "--out", str(tmp_path / "x")]) == 2
    assert "--config FILE and --out DIR are required" in capsys.readouterr().err
    assert cli.main(["sweep", "--config", str(tmp_path / "none.toml"), "--out", "x"]) == 2
    assert "no such configuration file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        cli.main(["demo", "--t1", "-1"])
    assert info.value.code == 2
    assert os.listdir(tmp_path) == []


def test_a_failed_simulation_exits_1_and_writes_nothing(tmp_path, capsys, monkeypatch):
    # What simulate raises when the step budget runs out or the state turns non-finite
    # (an equinox runtime error); raised here without paying for a solve.
    def fail(*args, **kwargs):
        raise eqx.EquinoxRuntimeError("the maximum number of solver steps was reached")

    monkeypatch.setattr(jaxsnake, "simulate", fail)  # the command calls jaxsnake.simulate
    path = write_toml(tmp_path / "run.toml", tiny_config(max_steps=2, t1=0.5))
    out = tmp_path / "results"
    assert cli.main(["simulate", "--config", path, "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "the simulation failed: the maximum number of solver steps was reached" in err
    assert sorted(os.listdir(tmp_path)) == ["run.toml"]


def test_output_directory_appears_whole_or_not_at_all(tmp_path):
    out = tmp_path / "a" / "b" / "results"
    with pytest.raises(RuntimeError):
        with _common.output_directory(str(out)) as folder:
            open(os.path.join(folder, "half.png"), "w").close()
            assert not out.exists()  # written elsewhere until complete
            raise RuntimeError("interrupted")
    assert os.listdir(tmp_path) == []  # the parents it made are gone too
    with _common.output_directory(str(out)) as folder:
        open(os.path.join(folder, "whole.png"), "w").close()
    assert os.listdir(out) == ["whole.png"]
    assert os.listdir(out.parent) == ["results"]
    with _common.output_directory(str(out)) as folder:  # an existing folder
        assert folder == str(out)


def sweep_config():
    config = tiny_config()
    config["sweep"] = {
        "amplitude": [0.3, 0.6],
        "phase_shift": {"start": 0.4, "stop": 0.8, "num": 2},
    }
    return config


def test_sweep_end_to_end(tmp_path, capsys):
    path = write_toml(tmp_path / "sweep.toml", sweep_config())
    out = tmp_path / "sweep"
    assert cli.main(["sweep", "--config", path, "--out", str(out), "--quiet", "--dpi", "50"]) == 0
    printed = capsys.readouterr().out
    assert "4 rollouts" in printed and "4 of 4 rollouts succeeded" in printed
    assert sorted(os.listdir(out)) == sorted(
        ["sweep.nc", "average_forward_velocity.png", "cost_of_transport.png", "config.toml"]
    )  # and the checkpoints are gone
    with xr.open_dataset(out / "sweep.nc") as dataset:
        assert dataset["average_forward_velocity"].dims == ("amplitude", "phase_shift")
        np.testing.assert_allclose(dataset["amplitude"], [0.3, 0.6])
        np.testing.assert_allclose(dataset["phase_shift"], [0.4, 0.8])
        assert bool(dataset["success"].all())
        velocity = dataset["average_forward_velocity"].values
        assert np.all(np.isfinite(velocity))
        assert dataset.attrs["window"] == 0.5  # the default: the last half
    assert C.load_config(out / "config.toml") == C.load_config(path)
    # Another sweep into the same folder is refused before anything runs.
    other = sweep_config()
    other["sweep"]["amplitude"] = [0.1, 0.2]
    other_path = write_toml(tmp_path / "other.toml", other)
    assert cli.main(["sweep", "--config", other_path, "--out", str(out), "--quiet"]) == 2
    assert "another sweep" in capsys.readouterr().err


def test_a_config_without_a_sweep_table_is_refused(tmp_path, capsys):
    path = write_toml(tmp_path / "run.toml", tiny_config())
    assert cli.main(["sweep", "--config", path, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "[sweep] is missing" in err
    assert sorted(os.listdir(tmp_path)) == ["run.toml"]


def test_an_error_inside_a_sweep_is_not_reported_as_a_bad_config(tmp_path, monkeypatch, capsys):
    # The configuration is checked before the sweep runs; a ValueError from inside the
    # rollouts is a bug, not a usage error (exit code 2): exit code 1, and --debug lets the
    # error through.
    def fail(*args, **kwargs):
        raise ValueError("raised inside the rollouts")

    monkeypatch.setattr(jaxsnake, "grid_sweep", fail)
    path = write_toml(tmp_path / "sweep.toml", sweep_config())
    argv = ["sweep", "--config", path, "--out", str(tmp_path / "sweep"), "--quiet"]
    assert cli.main(argv) == 1
    assert capsys.readouterr().err.splitlines() == [
        "jaxsnake sweep: error: unexpected ValueError: raised inside the rollouts "
        "(a bug; rerun with --debug to see the traceback)"
    ]
    with pytest.raises(ValueError, match="raised inside the rollouts"):
        cli.main(["--debug", *argv])


@pytest.mark.parametrize("dims", [{"amplitude": 3}, {"amplitude": 3, "phase_shift": 2, "kp": 2}])
def test_sweep_pictures_for_one_or_more_dimensions(dims, tmp_path, capsys):
    coords = {name: np.linspace(0.2, 0.6, size) for name, size in dims.items()}
    shape = tuple(dims.values())
    values = np.arange(np.prod(shape), dtype=float).reshape(shape) / 10
    names = tuple(dims)
    dataset = xr.Dataset(
        {
            "average_forward_velocity": (names, values, {"units": "m/s"}),
            "cost_of_transport": (names, values + 1.0, {"units": "1"}),
            "success": (names, np.ones(shape, bool)),
        },
        coords={k: (k, v) for k, v in coords.items()},
    )
    written = sweep_command._plot(dataset, str(tmp_path), dpi=60)
    assert sorted(written) == ["average_forward_velocity.png", "cost_of_transport.png"]
    for name in written:
        with Image.open(tmp_path / name) as image:
            assert image.format == "PNG" and image.size[0] > 250
    if len(dims) > 2:
        assert "at the first values of the others (kp = 0.2)" in capsys.readouterr().out


def test_orbit_reports_the_periodic_orbit_of_a_configured_gait(tmp_path, capsys):
    config = tiny_config()
    path = write_toml(tmp_path / "run.toml", config)
    out = tmp_path / "orbit"
    assert cli.main(["orbit", "--config", path, "--out", str(out), "--dpi", "50"]) == 0
    assert sorted(os.listdir(out)) == ["config.toml", "multipliers.png", "orbit.json"]
    summary = json.loads((out / "orbit.json").read_text())
    robot, gait, controller, _ = C.build(config)
    orbit = jaxsnake.periodic_orbit(robot, gait, controller)
    assert summary["forward_velocity_m_per_s"] == pytest.approx(
        float(orbit.forward_velocity), rel=1e-9
    )
    assert summary["forward_velocity_m_per_s"] > 0
    assert summary["stable"] and summary["spectral_radius"] == pytest.approx(
        float(orbit.spectral_radius)
    )
    moduli = summary["multiplier_moduli"]
    assert len(moduli) == 2 * 3 + 1 and moduli == sorted(moduli, reverse=True)
    # a rollout from near the orbit shrinks its distance by the spectral radius a period
    assert summary["spectral_radius"] ** summary["settling_periods_to_1e-6"] <= 1e-6
    assert Image.open(out / "multipliers.png").size[0] > 100
    assert "largest multiplier" in capsys.readouterr().out


def test_orbit_on_ground_without_the_plane_symmetry_is_a_usage_error(tmp_path, capsys):
    config = tiny_config()
    config["environment"] = {"slope": 0.1}
    path = write_toml(tmp_path / "slope.toml", config)
    out = tmp_path / "orbit"
    assert cli.main(["orbit", "--config", path, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        "jaxsnake orbit: error: periodic_orbit needs level ground"
    )
    assert not out.exists()
