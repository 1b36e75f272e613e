"""`fit_friction` and the `jaxsnake fit` command: the friction coefficients that generated
noisy observations are recovered, with standard errors that cover the error.
"""

from __future__ import annotations

import os
import tomllib

import numpy as np
import optax
import pytest
from PIL import Image

import jaxsnake as js
from jaxsnake import cli
from jaxsnake import config as C
from jaxsnake._fit import fit_friction

FIT_N = 5
FIT_TS = np.linspace(0.0, 4.0, 41)
FIT_GAIT = dict(amplitude=0.6, angular_frequency=3.0, phase_shift=0.7)
NOISE = 1e-3


def fit_problem(ct, cn):
    robot = js.SnakeRobot(FIT_N, 0.07, 1.0, js.ViscousFriction(ct, cn))
    return robot, js.LateralUndulation(**FIT_GAIT), js.LinearisingPD(20.0, 5.0)


@pytest.fixture(scope="module")
def observations():
    """Link positions of the true robot (ct = 1, cn = 10), with 1 mm Gaussian noise."""
    robot, gait, controller = fit_problem(1.0, 10.0)
    tr = js.simulate(robot, gait, controller, FIT_TS[-1], ts=FIT_TS, rtol=1e-10, atol=1e-12)
    x, y = (np.asarray(a) for a in tr.link_positions())
    clean = np.stack([x, y], -1)
    rng = np.random.default_rng(2013)
    return clean + NOISE * rng.normal(size=clean.shape)


@pytest.fixture(scope="module")
def fitted(observations):
    robot, gait, controller = fit_problem(2.0, 5.0)
    return fit_friction(robot, gait, controller, FIT_TS, observations, observe="links", steps=40)


def test_fit_recovers_viscous_coefficients(fitted):
    assert fitted.coefficients["ct"] == pytest.approx(1.0, rel=0.02)
    assert fitted.coefficients["cn"] == pytest.approx(10.0, rel=0.02)
    assert isinstance(fitted.friction, js.ViscousFriction)
    assert float(fitted.robot.friction.cn) == fitted.coefficients["cn"]
    # the residual left is the noise put in
    assert 0.85 * NOISE < fitted.rms < 1.15 * NOISE
    assert fitted.history.rms[0] > 10 * fitted.rms
    assert fitted.history.coefficients[0] == pytest.approx([2.0, 5.0])


def test_levenberg_marquardt_and_an_optax_optimiser_reach_one_optimum(observations, fitted):
    # The default (Levenberg–Marquardt, forward-mode Jacobians) against optax's L-BFGS on
    # the reverse-mode gradient of the same loss: two routes, one least-squares optimum.
    assert fitted.history.rms.size < 40  # stopped by xtol, not by the step budget
    assert np.all(np.diff(fitted.history.rms) <= 0)  # each row is the point accepted so far
    robot, gait, controller = fit_problem(2.0, 5.0)
    lbfgs = fit_friction(
        robot, gait, controller, FIT_TS, observations, observe="links", steps=40,
        optimizer=optax.lbfgs(),
    )  # fmt: skip
    for name in ("ct", "cn"):
        assert lbfgs.coefficients[name] == pytest.approx(fitted.coefficients[name], rel=1e-6)
        assert lbfgs.standard_errors[name] == pytest.approx(fitted.standard_errors[name], rel=1e-4)
    assert lbfgs.rms == pytest.approx(fitted.rms, rel=1e-9)
    with pytest.raises(TypeError, match="optimizer"):
        fit_friction(
            robot, gait, controller, FIT_TS, observations, observe="links", optimizer="lbfgs"
        )


def test_fit_standard_errors_cover_the_error(fitted):
    errors = fitted.standard_errors
    for name, truth in (("ct", 1.0), ("cn", 10.0)):
        assert 0 < errors[name] < 0.02 * truth
        assert abs(fitted.coefficients[name] - truth) < 4 * errors[name]


def test_fit_rejects_bad_observations(observations):
    robot, gait, controller = fit_problem(2.0, 5.0)
    with pytest.raises(ValueError, match="link positions"):
        fit_friction(robot, gait, controller, FIT_TS, observations[:, :3], observe="links")
    with pytest.raises(ValueError, match="observe"):
        fit_friction(robot, gait, controller, FIT_TS, observations, observe="head")
    with pytest.raises(ValueError, match="ct"):
        fit_friction(
            robot, gait, controller, FIT_TS, observations, observe="links", initial={"ct": -1.0}
        )


# ----------------------------------------------------------------------------------------
# The command
# ----------------------------------------------------------------------------------------


def write_toml(path, config):
    path.write_text(C.dump_config(config))
    return str(path)


def write_observations(path, ts, links=None, cm=None, columns=None):
    header, values = ["t"], [ts[:, None]]
    if cm is not None:
        header += ["px", "py"]
        values.append(cm)
    if links is not None:
        n = links.shape[1]
        header += [f"x{i}" for i in range(1, n + 1)] + [f"y{i}" for i in range(1, n + 1)]
        values += [links[..., 0], links[..., 1]]
    table = np.concatenate(values, axis=1)
    header = columns or header
    path.write_text(
        ",".join(header) + "\n" + "\n".join(",".join(repr(float(v)) for v in row) for row in table)
    )
    return str(path)


def fit_config(tmp_path):
    config = C.default_config()
    config["robot"]["n_links"] = FIT_N
    config["friction"].update(ct=2.0, cn=5.0)
    config["gait"].update(FIT_GAIT, offset=0.0)
    config["simulation"].update(t1=float(FIT_TS[-1]), n_save=41)
    config["fit"] = {"steps": 40}
    return write_toml(tmp_path / "fit.toml", config)


def test_cli_fit_end_to_end(tmp_path, capsys, observations, fitted):
    data = write_observations(tmp_path / "observed.csv", FIT_TS, links=observations)
    out = tmp_path / "fit"
    argv = ["fit", "--config", fit_config(tmp_path), "--data", data, "--out", str(out)]
    assert cli.main([*argv, "--quiet"]) == 0
    assert "RMS position residual" in capsys.readouterr().out
    assert sorted(os.listdir(out)) == ["fit.png", "fit.toml", "fitted_config.toml"]
    report = tomllib.loads((out / "fit.toml").read_text())
    assert report["friction"]["ct"] == pytest.approx(1.0, rel=0.02)
    assert report["friction"]["cn"] == pytest.approx(10.0, rel=0.02)
    # the same fit as through the API
    assert report["friction"]["cn"] == pytest.approx(fitted.coefficients["cn"], rel=1e-9)
    assert report["fit"]["rms_residual_m"] == pytest.approx(fitted.rms, rel=1e-9)
    assert report["fit"]["standard_errors"]["ct"] > 0
    robot, _, _, _ = C.build(C.load_config(out / "fitted_config.toml"))
    assert float(robot.friction.ct) == pytest.approx(report["friction"]["ct"], rel=1e-12)
    with Image.open(out / "fit.png") as image:
        assert image.size[0] > 300


@pytest.mark.parametrize(
    "columns, rows, message",
    [
        (["time", "px", "py"], None, "no 't' column"),
        (["t", "px", "pz"], None, "unknown column 'pz'"),
        (["t", "px", "py", "x9"], None, "unknown column 'x9'"),
        (["t", "px"], None, "px and py"),
        (["t", "px", "py"], [[0.0, 0, 0], [1.0, 0, 0], [0.5, 0, 0]], "strictly increasing"),
        (["t", "px", "py"], [[0.0, 0, 0], [1.0, "a", 0]], "not a number"),
    ],
)
def test_cli_fit_bad_csv_exits_2(tmp_path, capsys, columns, rows, message):
    rows = rows or [[0.0] + [0.0] * (len(columns) - 1), [1.0] + [0.0] * (len(columns) - 1)]
    path = tmp_path / "bad.csv"
    path.write_text(",".join(columns) + "\n" + "\n".join(",".join(map(str, r)) for r in rows))
    out = tmp_path / "out"
    argv = ["fit", "--config", fit_config(tmp_path), "--data", str(path), "--out", str(out)]
    assert cli.main(argv) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
