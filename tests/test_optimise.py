"""Gait optimisation and friction identification through the rollout, and their commands.

`optimise_gait` runs on a tiny problem (four links, a 4 s rollout, a few steps): it must
improve the objective, keep the bounds exactly, report its history, return the best of
its starts, and bring a violated power limit to feasibility. `fit_friction` must recover
the coefficients that generated noisy observations. Every optimisation here has the same
shape (three starts, the same objective and constraint), so one compilation serves them
all, the command line's included.
"""

from __future__ import annotations

import csv
import json
import os
import tomllib

import jax
import numpy as np
import pytest
from conftest import assert_close
from PIL import Image

import jaxsnake as js
from jaxsnake import cli
from jaxsnake import config as C
from jaxsnake._fit import fit_friction
from jaxsnake._optimise import (
    AverageSpeed,
    DistancePerEnergy,
    JointAngleLimit,
    MeanPowerLimit,
    TorqueLimit,
    benchmark_problem,
    gait_leaf_names,
    optimise_gait,
    rollout_metrics,
)

N = 4
WINDOW = (2.0, 4.0)
GAIT = dict(amplitude=0.4, angular_frequency=2.0, phase_shift=0.6)
BOUNDS = {
    "amplitude": (0.1, 0.8),
    "angular_frequency": (1.0, 3.0),
    "phase_shift": (0.2, 1.2),
    "offset": None,
}
STARTS = 3
STEPS = 12


def tiny_problem():
    robot = js.SnakeRobot(N, 0.07, 1.0, js.ViscousFriction(1.0, 10.0))
    return robot, js.LateralUndulation(**GAIT), js.LinearisingPD(20.0, 5.0)


def run_tiny(max_power, steps=STEPS, **kwargs):
    robot, gait, controller = tiny_problem()
    return optimise_gait(
        robot,
        gait,
        controller,
        AverageSpeed(*WINDOW),
        constraints=[MeanPowerLimit(float(max_power), *WINDOW)],
        bounds=BOUNDS,
        steps=steps,
        starts=STARTS,
        key=jax.random.PRNGKey(0),
        **kwargs,
    )


def leaves(gait):
    return dict(zip(gait_leaf_names(gait), jax.tree_util.tree_leaves(gait), strict=True))


@pytest.fixture(scope="module")
def free():
    """A power limit far above anything the bounds allow: the objective alone."""
    return run_tiny(100.0)


@pytest.fixture(scope="module")
def limited(free):
    """A power limit half the smallest initial power of the (same) starts."""
    initial_power = free.history.constraints[0, :, 0] + 100.0
    limit = 0.5 * float(np.min(initial_power))
    return limit, run_tiny(limit, steps=40, learning_rate=0.2)


# ----------------------------------------------------------------------------------------
# optimise_gait
# ----------------------------------------------------------------------------------------


def test_history_has_one_row_per_step_and_start(free):
    h = free.history
    assert h.objective.shape == (STEPS, STARTS)
    assert h.constraints.shape == (STEPS, STARTS, 1)
    assert h.grad_norm.shape == (STEPS, STARTS)
    assert h.feasible.shape == h.success.shape == (STEPS, STARTS)
    assert all(leaf.shape[:2] == (STEPS, STARTS) for leaf in jax.tree_util.tree_leaves(h.gaits))
    assert np.all(h.success) and np.all(np.isfinite(h.objective))
    assert np.all(h.grad_norm > 0)
    assert np.all(np.diff(h.wall_time) >= 0)


def test_optimisation_improves_every_start(free):
    h = free.history
    assert isinstance(free.gait, js.LateralUndulation)
    for k in range(STARTS):
        assert free.best_objectives[k] > h.objective[0, k] * 1.05, f"start {k} did not improve"
        # with no active constraint, the best iterate is one of the later ones
        assert free.best_objectives[k] == np.max(h.objective[:, k])


def test_bounds_hold_exactly_for_every_iterate(free):
    for gaits in (free.history.gaits, free.start_gaits, free.best_gaits, free.gait):
        values = leaves(gaits)
        for name, bound in BOUNDS.items():
            v = np.asarray(values[name])
            if bound is None:
                assert np.all(v == GAIT.get(name, 0.0)), f"{name} should be frozen"
            else:
                assert np.all(v >= bound[0]) and np.all(v <= bound[1]), f"{name} left its bounds"


def test_starts_are_drawn_inside_the_bounds_and_differ(free):
    values = leaves(free.start_gaits)
    for name in ("amplitude", "angular_frequency", "phase_shift"):
        v = np.asarray(values[name])
        assert v.shape == (STARTS,)
        assert len(np.unique(v)) == STARTS
    # the history starts from these draws
    assert_close(np.asarray(leaves(free.history.gaits)["amplitude"][0]), values["amplitude"])


def test_multistart_returns_the_best_of_its_starts(free):
    k = int(np.argmax(free.best_objectives))
    assert free.best_start == k
    assert free.objective == pytest.approx(float(free.best_objectives[k]), rel=0, abs=0)
    assert free.objective == pytest.approx(np.max(free.history.objective[free.history.feasible]))
    for name, value in leaves(free.gait).items():
        assert_close(value, np.asarray(leaves(free.best_gaits)[name])[k], rtol=0, atol=0)
    # re-simulated alone, the returned gait has the reported objective
    robot, _, controller = tiny_problem()
    value, g, _ = rollout_metrics(
        robot, free.gait, controller, AverageSpeed(*WINDOW), [MeanPowerLimit(100.0, *WINDOW)]
    )
    assert value == pytest.approx(free.objective, rel=1e-4)
    assert g[0] == pytest.approx(free.constraints[0], rel=1e-4)


def test_a_violated_power_limit_is_driven_to_feasibility(limited):
    limit, result = limited
    h = result.history
    assert np.all(h.constraints[0, :, 0] > 0.4 * limit), "every start must begin infeasible"
    assert not np.any(h.feasible[0])
    assert result.feasible and np.all(result.best_feasible)
    assert np.all(result.best_constraints <= 0)
    # each start's best lies near the boundary, where the constrained optimum is, rather
    # than deep inside the feasible set
    assert np.all(result.best_constraints >= -0.15 * limit)
    robot, _, controller = tiny_problem()
    _, g, trajectory = rollout_metrics(
        robot, result.gait, controller, AverageSpeed(*WINDOW), [MeanPowerLimit(limit, *WINDOW)]
    )
    assert g[0] <= 1e-6 * limit
    assert float(trajectory.mean_power(*WINDOW)) <= limit * (1 + 1e-6)


def test_callback_sees_every_step_and_can_stop_early(free):
    seen = []

    def callback(step, info):
        assert info["objective"].shape == (STARTS,)
        assert info["constraints"].shape == (STARTS, 1)
        seen.append(step)
        return step == 2

    result = run_tiny(100.0, steps=10, callback=callback)
    assert seen == [0, 1, 2]
    assert result.history.objective.shape == (3, STARTS)
    # the same starts and the same first step as the longer run
    assert_close(result.history.objective[0], free.history.objective[0], rtol=1e-12)


def test_vector_leaves_take_scalar_bounds_exactly():
    from jaxsnake._optimise.bounds import _from_unconstrained, _make_spec, _to_unconstrained

    gait = js.JointGait(np.linspace(0.1, 0.7, 5), np.linspace(0.0, 2.0, 5), 2.0, np.zeros(5))
    bounds = {"amplitudes": (0.0, 1.2), "angular_frequency": (0.5, 4.0), "offsets": None}
    spec, values = _make_spec(gait, bounds)
    assert spec.modes == ("bounded", "free", "bounded", "frozen")
    frozen = [values[3]]
    z = _to_unconstrained(spec, values)
    back = _from_unconstrained(spec, z, frozen)
    for a, b in zip(back, values, strict=True):
        assert_close(a, b, rtol=1e-12, atol=1e-12)
    # any unconstrained value, however extreme, maps inside the bounds
    for scale in (-1e3, -30.0, 0.0, 30.0, 1e3):
        leaves = _from_unconstrained(spec, [scale * np.ones_like(a) for a in z], frozen)
        amplitudes, _, omega, _ = (np.asarray(a) for a in leaves)
        assert amplitudes.shape == (5,)
        assert np.all((amplitudes >= 0.0) & (amplitudes <= 1.2))
        assert 0.5 <= omega <= 4.0
    assert (
        np.asarray(_from_unconstrained(spec, [1e3 * np.ones_like(a) for a in z], frozen)[0])[0]
        == 1.2
    )
    with pytest.raises(ValueError, match="amplitudes"):
        _make_spec(gait, {"amplitudes": (0.2, 1.2)})


def test_bad_arguments_name_the_parameter():
    robot, gait, controller = tiny_problem()
    objective = AverageSpeed(*WINDOW)
    with pytest.raises(ValueError, match="amplitud"):
        optimise_gait(robot, gait, controller, objective, steps=2, bounds={"amplitud": (0, 1)})
    with pytest.raises(ValueError, match="amplitude"):
        optimise_gait(robot, gait, controller, objective, steps=2, bounds={"amplitude": (0.5, 1)})
    with pytest.raises(ValueError, match="steps"):
        optimise_gait(robot, gait, controller, objective, steps=0)
    with pytest.raises(TypeError, match="objective"):
        optimise_gait(robot, gait, controller, lambda tr: 0.0, steps=2)
    with pytest.raises(ValueError, match="t_end"):
        AverageSpeed(3.0, 2.0)
    with pytest.raises(ValueError, match="max_power"):
        MeanPowerLimit(-1.0, 0.0, 1.0)


def test_objectives_and_constraints_against_the_trajectory():
    robot, gait, controller = tiny_problem()
    torque, angle = TorqueLimit(1.0, *WINDOW, num=21), JointAngleLimit(1.0, *WINDOW, num=21)
    objective = AverageSpeed(*WINDOW) - 0.5 * DistancePerEnergy(*WINDOW)
    value, g, tr = rollout_metrics(robot, gait, controller, objective, [torque, angle])
    assert set(np.linspace(*WINDOW, 21)) <= set(np.asarray(tr.ts).tolist())
    d = np.asarray(tr.displacement(*WINDOW))
    speed = np.linalg.norm(d) / (WINDOW[1] - WINDOW[0])
    energy = float(tr.actuator_energy(*WINDOW))
    assert value == pytest.approx(speed - 0.5 * np.linalg.norm(d) / energy, rel=1e-12)
    inside = (np.asarray(tr.ts) >= WINDOW[0]) & (np.asarray(tr.ts) <= WINDOW[1])
    phi, _ = tr.joint_angles()
    assert g[0] == pytest.approx(np.max(np.abs(np.asarray(tr.u)[inside])) - 1.0, rel=1e-12)
    assert g[1] == pytest.approx(np.max(np.abs(np.asarray(phi)[inside])) - 1.0, rel=1e-12)
    # the joint angles track the gait's amplitude closely in steady state
    assert 0.3 < g[1] + 1.0 < 0.5


def test_benchmark_problems():
    for name, n_free in (("G3", 3), ("G19", 19)):
        robot, gait, controller, objective, constraints, bounds = benchmark_problem(name)
        assert robot.n_links == 10 and float(robot.friction.cn) == 10.0
        assert objective.times == (10.0, 20.0)
        assert float(constraints[0].max_power) == 1.0
        sizes = {n: np.size(leaf) for n, leaf in leaves(gait).items()}
        assert sum(s for n, s in sizes.items() if bounds.get(n, ()) is not None) == n_free
    with pytest.raises(ValueError, match="G4"):
        benchmark_problem("G4")


# ----------------------------------------------------------------------------------------
# fit_friction
# ----------------------------------------------------------------------------------------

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
# The commands
# ----------------------------------------------------------------------------------------


def write_toml(path, config):
    path.write_text(C.dump_config(config))
    return str(path)


def optimise_config(max_power, steps=4):
    config = C.default_config()
    config["robot"]["n_links"] = N
    config["gait"].update(GAIT, offset=0.0)
    config["simulation"].update(t1=WINDOW[1], n_save=21)
    config["optimise"] = {
        "t_start": WINDOW[0],
        "t_end": WINDOW[1],
        "max_power": float(max_power),
        "steps": steps,
        "starts": STARTS,
        "bounds": {k: "fixed" if v is None else list(v) for k, v in BOUNDS.items()},
    }
    return config


def test_cli_optimise_end_to_end(tmp_path, capsys, limited):
    limit, _ = limited
    out = tmp_path / "opt"
    config = optimise_config(limit, steps=40)
    config["optimise"]["learning_rate"] = 0.2
    path = write_toml(tmp_path / "opt.toml", config)
    assert cli.main(["optimise", "--config", path, "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "best feasible: average_speed" in printed and "mean_power" in printed
    assert sorted(os.listdir(out)) == [
        "best_gait.toml",
        "config.toml",
        "history.csv",
        "history.json",
        "history.png",
    ]
    with Image.open(out / "history.png") as image:
        assert image.size[0] > 300
    with open(out / "history.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 40 * STARTS
    assert {"objective", "mean_power_g", "grad_norm", "amplitude"} <= set(rows[0])
    data = json.loads((out / "history.json").read_text())
    assert data["best"]["feasible"] and data["best"]["constraints"][0] <= 0
    best = max(float(r["objective"]) for r in rows if r["feasible"] == "1")
    assert data["best"]["objective"] == pytest.approx(best, rel=1e-12)
    # best_gait.toml is a configuration `simulate` accepts, and it has the reported speed
    best_config = C.load_config(out / "best_gait.toml")
    robot, gait, controller, _ = C.build(best_config)
    assert float(gait.amplitude) == pytest.approx(data["best"]["gait"]["amplitude"], rel=1e-12)
    value, g, _ = rollout_metrics(
        robot, gait, controller, AverageSpeed(*WINDOW), [MeanPowerLimit(limit, *WINDOW)]
    )
    assert value == pytest.approx(data["best"]["objective"], rel=1e-4)
    sim_out = tmp_path / "sim"
    argv = ["simulate", "--config", str(out / "best_gait.toml"), "--out", str(sim_out)]
    assert cli.main([*argv, "--no-animation"]) == 0
    assert (sim_out / "path.png").exists()


@pytest.mark.parametrize(
    "change, key",
    [
        (lambda c: c["optimise"]["bounds"].update(amplitud=[0, 1]), "optimise.bounds.amplitud"),
        (lambda c: c["optimise"].update(stepz=3), "optimise.stepz"),
        (lambda c: c["optimise"].update(t_end=9.0), "optimise.t_end"),
        (lambda c: c["optimise"].update(objective="fastest"), "optimise.objective"),
        (
            lambda c: c["optimise"]["bounds"].update(amplitude=[0.5, 0.9]),
            "optimise.bounds.amplitude",
        ),
        (lambda c: c["robot"].update(mass=-1.0), "robot.mass"),
    ],
)
def test_cli_optimise_bad_config_exits_2_naming_the_key(tmp_path, capsys, change, key):
    config = optimise_config(1.0)
    change(config)
    path = write_toml(tmp_path / "bad.toml", config)
    out = tmp_path / "out"
    assert cli.main(["optimise", "--config", path, "--out", str(out)]) == 2
    assert key in capsys.readouterr().err
    assert not out.exists()


def test_cli_optimise_prints_the_default_problem(capsys):
    assert cli.main(["optimise", "--print-config"]) == 0
    config = tomllib.loads(capsys.readouterr().out)
    assert config["optimise"]["problem"] == "G3"
    assert config["optimise"]["bounds"]["amplitude"] == [0.0, 1.2]
    assert config["gait"]["type"] == "lateral_undulation"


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
