"""`optimise_gait` and the `jaxsnake optimise` command.

`optimise_gait` runs on a tiny problem (four links, a 4 s rollout, a few steps): it must
improve the objective, keep the bounds exactly, report its history, return the best of
its starts, and bring a violated power limit to feasibility. Every optimisation here has
the same shape (three starts, the same objective and constraint), so one compilation
serves them all, the command line's included.
"""

from __future__ import annotations

import csv
import json
import os
import tomllib

import jax
import numpy as np
import pytest
from helpers import assert_close
from PIL import Image

import jaxsnake as js
from jaxsnake import cli
from jaxsnake import config as C
from jaxsnake._optimise import (
    AverageSpeed,
    MeanPowerLimit,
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


def test_multiplier_and_penalty_updates_follow_the_augmented_lagrangian(limited):
    limit, result = limited
    h = result.history
    penalty = js.AugmentedLagrangian(weight=10.0)  # what optimise_gait's penalty=10.0 means
    multipliers, weight = h.multipliers[0], h.penalty_weight[0]
    assert np.all(multipliers == 0) and np.all(weight == penalty.weight)
    last_violation = np.full((STARTS,), np.inf)
    for step in range(h.steps - 1):
        if (step + 1) % penalty.update_every == 0:
            g_hat = np.where(h.success[step][:, None], h.constraints[step] / limit, 0.0)
            g_hat = g_hat + penalty.margin
            multipliers = np.maximum(0.0, multipliers + weight[:, None] * np.minimum(g_hat, 1.0))
            violation = np.max(np.maximum(g_hat, 0.0), 1)
            grow = (violation > penalty.margin) & (violation > 0.5 * last_violation)
            weight = np.where(grow, np.minimum(weight * penalty.growth, penalty.max_weight), weight)
            last_violation = violation
        assert_close(h.multipliers[step + 1], multipliers, rtol=1e-12, atol=0)
        assert_close(h.penalty_weight[step + 1], weight, rtol=0, atol=0)
    assert np.any(multipliers > 0), "the power limit was active and built a multiplier"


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


def test_a_gait_of_python_floats_compiles_the_step_once(caplog):
    # A gait built from Python floats has weakly typed leaves; every update returns them
    # strongly typed, which must not cost a second compilation of the step.
    robot = js.SnakeRobot(3, 0.07, 1.0, js.ViscousFriction(1.0, 10.0))
    gait = js.LateralUndulation(0.5, 2.0, 0.6)
    with jax.log_compiles(True), caplog.at_level("WARNING", logger="jax"):
        js.optimise_gait(
            robot,
            gait,
            js.LinearisingPD(20.0, 5.0),
            js.AverageForwardVelocity(0.0, 0.3),
            steps=3,
            bounds={"amplitude": (0.1, 0.8)},
        )
    compiled = [
        r
        for r in caplog.records
        if "_gait_value_and_grad" in r.getMessage() and "Finished XLA compilation" in r.getMessage()
    ]
    assert len(compiled) == 1
