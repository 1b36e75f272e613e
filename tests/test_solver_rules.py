"""The one table of solver rules (jaxsnake/_solver_rules.py): every cell of the support
matrix against the expectation written here, every refusal naming the part to change, the
configuration reading the same table, and the documentation generated from it.
"""

from __future__ import annotations

import importlib.util
import pathlib
import types

import diffrax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsnake as js
from jaxsnake import _solver_docs as solver_docs
from jaxsnake import _solver_rules as rules
from jaxsnake import config as C
from jaxsnake._solve_options import resolve_options
from jaxsnake.control import joint_state

ROOT = pathlib.Path(__file__).resolve().parents[1]
CASES = solver_docs.representative_cases()
MOREAU, ROSENBROCK = js.MoreauTimeStepping, js.ClosedLoopRosenbrock


def expected_default(friction: str, controller: str, ground: str):
    """The support matrix as the issue states it, written independently of the table: the
    implicit step wherever the ground is exact or has obstacles; on smooth ground the
    Rosenbrock solver for TorquePD at these gains (damping rate 4 kd / J = 1224 /s and
    12 245 /s, above both thresholds), an explicit solver otherwise. None is refused."""
    if ground == "pegs":
        return MOREAU
    if friction.startswith("exact"):
        return MOREAU
    if controller.startswith("TorquePD"):
        return ROSENBROCK
    return diffrax.Tsit5 if friction == "smoothed Coulomb" else diffrax.Dopri8


def test_the_matrix_has_every_friction_controller_and_ground():
    frictions, controllers, grounds = (sorted({key[k] for key in CASES}) for k in range(3))
    assert len(frictions) == 4 and len(controllers) == 4 and len(grounds) == 3
    assert len(CASES) == 48


@pytest.mark.parametrize("cell", list(CASES), ids=lambda cell: "/".join(cell))
def test_each_cell_defaults_to_the_expected_solver(cell):
    robot, controller = CASES[cell]
    expected = expected_default(*cell)
    solver = js.default_solver(robot, controller)
    assert type(solver) is expected
    # The rollout's own check accepts its default: the same table decides both.
    assert resolve_options(robot, controller).solver == solver


def _refusal(robot, controller, solver):
    with pytest.raises(rules.SolverRefusal) as refused:
        rules.check_solver(robot, controller, solver)
    return refused.value


class _Unactuated(js.AbstractController):
    """Neither linearising nor a torque controller."""

    def closed_loop(self, robot, x, reference):
        u = jnp.zeros(robot.n_links - 1)
        return js.dynamics(robot, x, u), u


def test_each_refusal_names_the_part_to_change():
    viscous, smoothed, exact, pegs = (
        CASES["viscous", "LinearisingPD", "open"][0],
        CASES["smoothed Coulomb", "LinearisingPD", "open"][0],
        CASES["exact Coulomb", "LinearisingPD", "open"][0],
        CASES["viscous", "LinearisingPD", "pegs"][0],
    )
    pd = js.LinearisingPD(20.0, 5.0)
    # An ODE solver among obstacles: the solver.
    refusal = _refusal(pegs, pd, diffrax.Tsit5())
    assert (refusal.part, refusal.reason) == ("solver", "contacts")
    assert "cannot resolve obstacle contacts" in str(refusal)
    # An ODE solver, Diffrax's or the Rosenbrock solver, on exact friction: the solver;
    # a solver of one's own is not judged.
    for solver in (diffrax.Tsit5(), diffrax.Kvaerno5(), ROSENBROCK()):
        refusal = _refusal(exact, js.TorquePD(5.0, 0.5), solver)
        assert (refusal.part, refusal.reason) == ("solver", "exact friction")
        assert "set-valued at zero slip" in str(refusal) and "smoothing" in str(refusal)
    rules.check_solver(exact, pd, _ConstantStepHeun())
    # The implicit step takes a smoothed law, but not one whose force is not monotone
    # (tangential coefficients 0.1 and 0.5): the friction, with the reason.
    rules.check_solver(smoothed, pd, MOREAU())
    not_monotone = js.SnakeRobot(
        6, 0.07, 1.0, js.DirectionalCoulombFriction(0.1, 0.5, 1.0, smoothing=1e-3)
    )
    refusal = _refusal(not_monotone, pd, MOREAU())
    assert refusal.part == "friction" and "MoreauTimeStepping needs" in str(refusal)
    assert "not monotone" in str(refusal)
    # Just monotone (0.1 and 0.3) is taken.
    monotone = js.SnakeRobot(
        6, 0.07, 1.0, js.DirectionalCoulombFriction(0.1, 0.3, 1.0, smoothing=1e-3)
    )
    rules.check_solver(monotone, pd, MOREAU())
    # The implicit step under a controller it has no step for: the controller; exact
    # friction on open ground can be smoothed instead.
    assert _refusal(viscous, _Unactuated(), MOREAU()).part == "controller"
    refusal = _refusal(exact, _Unactuated(), MOREAU())
    assert refusal.part == "friction" and "smoothing" in str(refusal)
    # Too many links for a dense solve: the number of links.
    big = js.SnakeRobot(rules.DENSE_SOLVE_MAX_LINKS + 1, 0.07, 1.0,
                        js.ViscousFriction(1.0, 10.0))  # fmt: skip
    assert _refusal(big, pd, diffrax.Kvaerno5()).part == "n_links"
    assert _refusal(big, js.TorquePD(5.0, 0.5), diffrax.Tsit5()).part == "n_links"
    rules.check_solver(big, pd, diffrax.Tsit5())  # explicit under LinearisingPD: O(N)
    # A refusal is a ValueError, as every bad input is.
    assert issubclass(rules.SolverRefusal, ValueError)


def _expected_step(friction: str, controller: str) -> float:
    """MoreauTimeStepping's default step as measured, written independently of the table:
    0.5 ms for a torque controller on exact ground and for a smoothed law (1 ms misses
    0.3 % of the speed there), 1 ms otherwise."""
    torque = controller != "LinearisingPD"
    if friction == "smoothed Coulomb" or (friction.startswith("exact") and torque):
        return 5e-4
    return 1e-3


@pytest.mark.parametrize("cell", list(CASES), ids=lambda cell: "/".join(cell))
def test_each_cell_steps_moreau_time_stepping_at_its_measured_step(cell):
    robot, controller = CASES[cell]
    options = resolve_options(robot, controller, solver=MOREAU(), horizon=(0.0, 2.0))
    assert options.dt0 == pytest.approx(_expected_step(cell[0], cell[1]))
    # The budget covers the horizon at that step; a step given is kept.
    assert options.max_steps >= 2.0 / options.dt0
    given = resolve_options(robot, controller, solver=MOREAU(), dt0=2e-3)
    assert given.dt0 == 2e-3
    # An ODE solver has no default step (and is refused among obstacles and on exact
    # friction).
    if not robot.has_obstacles and not cell[0].startswith("exact"):
        assert resolve_options(robot, controller, solver=diffrax.Tsit5()).dt0 is None


def test_a_default_step_is_the_step_a_rollout_takes():
    robot, controller = CASES["exact Coulomb", "TorquePD, max_torque", "open"]
    gait = js.LateralUndulation(0.4, 2.0, 0.6)
    trajectory = js.simulate(robot, gait, controller, 0.05)
    assert int(trajectory.num_steps) == 100  # 0.05 s at 0.5 ms


def test_the_first_matching_rule_decides_and_the_last_matches_everything():
    assert rules.DEFAULT_RULES[-1].condition(None, None)
    robot, controller = CASES["exact Coulomb", "TorquePD", "pegs"]
    assert rules.default_rule(robot, controller) is rules.DEFAULT_RULES[0]  # obstacles first
    stiff = js.TorquePD(5.0, 0.5)
    robot = CASES["viscous", "TorquePD", "open"][0]
    assert rules.torque_damping_rate(robot, stiff) == pytest.approx(4 * 0.5 / (0.07**2 / 3))
    soft = js.TorquePD(0.5, 0.02)  # 4 kd / J = 49 /s
    assert isinstance(js.default_solver(robot, soft), diffrax.Tsit5)
    # Under max_torque the threshold is ten times higher: 1224 /s is soft there.
    assert isinstance(js.default_solver(robot, js.TorquePD(5.0, 0.5, max_torque=1.0)),
                      diffrax.Tsit5)  # fmt: skip


class _StiffPD(js.AbstractTorqueController):
    """A PD law of one's own that declares itself stiff."""

    kp: float = 5.0
    kd: float = 0.5

    def torque(self, robot, x, reference):
        phi, phi_dot = joint_state(robot, x)
        phi_ref, phi_ref_dot, _ = reference
        return self.kp * (phi_ref - phi) + self.kd * (phi_ref_dot - phi_dot)

    @property
    def is_stiff(self):
        return True


def test_a_stiff_torque_controller_of_ones_own_reaches_the_rosenbrock_solver():
    robot = CASES["viscous", "TorquePD", "open"][0]
    assert isinstance(js.default_solver(robot, _StiffPD()), ROSENBROCK)
    # The same law as TorquePD, integrated by the same solver with its generic
    # closed-loop Jacobian: the same rollout.
    gait = js.LateralUndulation(0.4, 2.0, 0.6)
    own = js.simulate(robot, gait, _StiffPD(), 1.0, rtol=1e-9, atol=1e-11)
    pd = js.simulate(robot, gait, js.TorquePD(5.0, 0.5), 1.0, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(own.x[-1], pd.x[-1], rtol=0, atol=1e-7)
    assert float(np.max(np.abs(own.u))) > 1e-3


def _config(friction=None, environment=None, controller=None, solver=None):
    config = C.default_config()
    config["robot"]["n_links"] = 3
    if friction:
        config["friction"] = friction
    if environment:
        config["environment"] = environment
    if controller:
        config["controller"] = controller
    if solver:
        config["simulation"]["solver"] = solver
    return config


PEGS = [[0.0, 0.2, 0.03]]
# A smoothed law whose tangential force is not monotone (coefficients 0.1 and 0.5).
NOT_MONOTONE = {
    "model": "directional_coulomb",
    "mu_forward": 0.1,
    "mu_backward": 0.5,
    "mu_normal": 1.0,
    "smoothing": 0.01,
}


def _library_case(pegs: bool, smoothed: bool, solver):
    friction = (
        js.DirectionalCoulombFriction(0.1, 0.5, 1.0, smoothing=0.01)
        if smoothed
        else js.ViscousFriction(1.0, 10.0)
    )
    environment = js.Environment(pegs=PEGS) if pegs else None
    robot = js.SnakeRobot(3, 0.07, 1.0, friction, environment=environment)
    return robot, js.LinearisingPD(20.0, 5.0), solver


@pytest.mark.parametrize(
    "tables, key, case",
    [
        (
            dict(environment={"pegs": PEGS}, solver="Tsit5"),
            "simulation.solver",
            (True, False, diffrax.Tsit5()),
        ),
        (
            dict(environment={"pegs": PEGS}, friction=NOT_MONOTONE),
            "friction.smoothing",
            (True, True, None),
        ),
        (
            dict(friction=NOT_MONOTONE, solver="MoreauTimeStepping"),
            "simulation.solver",
            (False, True, MOREAU()),
        ),
    ],
)
def test_the_configuration_reads_the_same_table(tables, key, case):
    with pytest.raises(C.ConfigError) as refused:
        C.validate(_config(**tables))
    assert refused.value.key == key
    # The library refuses the same case.
    with pytest.raises(rules.SolverRefusal):
        resolve_options(*_library_case(*case)[:2], solver=case[2])


def test_the_configuration_takes_smoothed_friction_among_obstacles():
    smoothed = {"model": "coulomb", "mu_t": 0.1, "mu_n": 1.0, "smoothing": 0.01}
    C.validate(_config(environment={"pegs": PEGS}, friction=smoothed))
    C.validate(_config(friction=smoothed, solver="MoreauTimeStepping"))


def _load_hooks():
    spec = importlib.util.spec_from_file_location("docs_hooks", ROOT / "docs" / "hooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_solver_page_is_generated_from_the_table():
    source = (ROOT / "docs" / "solvers.md").read_text()
    assert "<!-- solver-rules -->" in source and "<!-- support-matrix -->" in source
    hooks = _load_hooks()
    page = types.SimpleNamespace(file=types.SimpleNamespace(src_uri="solvers.md"))
    config = types.SimpleNamespace(
        config_file_path=str(ROOT / "mkdocs.yml"), docs_dir=str(ROOT / "docs")
    )
    built = hooks.on_page_markdown(source, page, config, None)
    assert solver_docs.rules_table() in built and solver_docs.support_matrix() in built
    assert "<!-- support-matrix -->" not in built
    # Every row of the rules appears, and the matrix has a row per friction and ground.
    assert all(f"| {k} | " in built for k in range(1, len(rules.DEFAULT_RULES) + 1))
    assert solver_docs.support_matrix().count("\n| ") == 1 + 12


def test_the_measured_solver_table_is_that_of_the_rules():
    """Each row of `benchmarks/results/solver-table.json` measured exactly the solvers that
    the rules allow for its case, and names the default that `default_solver` picks now;
    every ground, friction law and controller has its rows. A change of the rules fails
    here until the table is measured again (or relabelled, where only the default moved)."""
    import json

    from benchmarks import solver_table

    out = json.loads((ROOT / "benchmarks" / "results" / "solver-table.json").read_text())
    gains = sorted({row["kp"] for row in out["rows"]})
    made = {(kind, kp): controller for kind, kp, controller in solver_table.controllers(gains)}
    seen = set()
    for row in out["rows"]:
        ground, friction, kind, kp = key = solver_table.row_key(row)
        robot = solver_table.make_robot(ground, friction)
        controller = made[(kind, kp)]
        allowed = solver_table.candidates(robot, controller)
        assert list(row["results"]) == list(allowed), key
        # What an earlier run measured for solvers the rules now refuse is kept as the
        # refusal's evidence, and is refused indeed.
        assert not set(row.get("refused", {})) & set(allowed), key
        assert row["default"] == solver_table.default_name(robot, controller), key
        seen.add(key)
    every = {
        (ground, friction, kind, kp)
        for ground in solver_table.GROUNDS
        for friction in solver_table.FRICTIONS
        for kind, kp in made
    }
    assert seen == every
    # On exact ground no ODE solver reached the horizon before the rules refused them.
    refused = [r for row in out["rows"] for r in row.get("refused", {}).values()]
    assert refused and not any(r["all_succeeded"] for r in refused)
    # Among pegs only the implicit step applies, so its rows have one candidate.
    assert all(
        list(row["results"]) == ["MoreauTimeStepping"]
        for row in out["rows"]
        if row["ground"] == "pegs"
    )


# ----------------------------------------------------------------------------------------
# What a solver declares to the engine
# ----------------------------------------------------------------------------------------


class _ConstantStepHeun(diffrax.Heun):
    """A Diffrax solver that declares a constant step of its own to the engine."""

    def engine_layout(self):
        return js.EngineLayout(constant_step=2e-3, default_chunk_size=8)


class _Undeclared(diffrax.Heun):
    def engine_layout(self):
        return {"constant_step": 2e-3}


def test_a_solver_declares_its_layout_to_the_engine_instead_of_being_recognised():
    from jaxsnake._solvers.base import EngineLayout, engine_layout

    assert engine_layout(diffrax.Tsit5()) == EngineLayout()
    with pytest.raises(TypeError, match=r"_Undeclared.engine_layout\(\) must return"):
        engine_layout(_Undeclared())
    moreau = engine_layout(MOREAU())
    assert moreau.carries_torques and moreau.constant_step == 1e-3
    assert moreau.default_chunk_size == 32
    # A solver of one's own steps at its declared constant step with the budget the horizon
    # needs: the same rollout as Heun under a constant step passed by hand.
    robot = CASES["viscous", "LinearisingPD", "open"][0]
    gait, controller = js.LateralUndulation(0.4, 2.0, 0.6), js.LinearisingPD(20.0, 5.0)
    declared = js.simulate(robot, gait, controller, 0.5, solver=_ConstantStepHeun(), max_steps=4)
    assert int(declared.num_steps) == 250
    by_hand = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, x, args: controller.closed_loop(robot, x, gait(t, 5))[0]),
        diffrax.Heun(),
        0.0,
        0.5,
        2e-3,
        jnp.zeros(robot.state_size),
        max_steps=300,
    )
    np.testing.assert_allclose(declared.x[-1], by_hand.ys[-1], rtol=0, atol=1e-10)
    from jaxsnake._simulate import default_chunk_size

    assert default_chunk_size(_ConstantStepHeun()) == 8
