r"""Which solver integrates which robot, and at what step: jaxsnake's solver rules.

A robot's *case* is its friction law, its joint controller and its ground. Three tables
decide everything about solvers, and nothing else in jaxsnake does:

- `DEFAULT_RULES`, in order: the first rule whose condition holds names the default
  solver (`default_solver`).
- `DEFAULT_STEPS`, in order: the first row whose case holds names
  `MoreauTimeStepping`'s step when no `dt0` is given (`default_step`).
- `REQUIREMENTS`: what a solver needs of the case. A solver that is passed, or that a rule
  chooses, is refused when one of its requirements fails (`check_solver`), with a
  `SolverRefusal` that says why and which part of the case to change.

`default_solver`, `jaxsnake.resolve_options` and the configuration's validation read
them (the configuration names a key from the refusal's `part`); the documentation's
tables of the rules and of the support matrix are generated from them
(`jaxsnake._solver_docs`), and the tests check every cell of that matrix. The thresholds were
measured: `benchmarks/results/solver-table.md` (every ground, friction law and
controller against every solver these rules allow; `benchmarks/solver_table.py` checks
`default_solver` against it)
and `benchmarks/results/torque-scheme.md`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import diffrax
import jax
import numpy as np

from ._solvers.closed_loop_rosenbrock import ClosedLoopRosenbrock
from ._solvers.moreau_time_stepping import MoreauTimeStepping, supports_time_stepping
from .control import (
    AbstractController,
    AbstractLinearisingController,
    AbstractTorqueController,
    TorquePD,
)
from .dynamics import DENSE_SOLVE_MAX_LINKS
from .robot import SnakeRobot

__all__ = [
    "DEFAULT_RULES",
    "DEFAULT_STEPS",
    "REQUIREMENTS",
    "SolverRefusal",
    "check_solver",
    "default_solver",
    "default_step",
]

# Above these damping rates 4 max(k_d) / J (1/s) the closed loop of `TorquePD` is stiff
# enough that the Rosenbrock solver is cheaper than Tsit5: each sits between the gains
# at which `benchmarks/results/torque-scheme.md` and `solver-table.md` measure Tsit5 the
# cheaper and those at which they measure the Rosenbrock solver the cheaper.
TORQUE_STIFF_RATE = 500.0
TORQUE_STIFF_RATE_SATURATED = 5000.0


class SolverRefusal(ValueError):
    """A solver that cannot integrate the case, or a case that no solver integrates.

    `part` names what to change: `"friction"`, `"controller"`, `"environment"` (the
    obstacles), `"solver"` or `"n_links"`; `reason` is the requirement's short name.
    """

    def __init__(self, message: str, part: str, reason: str, summary: str = ""):
        super().__init__(message)
        self.part = part
        self.reason = reason
        self.summary = summary or message


# ----------------------------------------------------------------------------------------
# The case
# ----------------------------------------------------------------------------------------


def exact_friction(robot: SnakeRobot) -> bool:
    """Whether the friction law is exact and rate-independent (Coulomb-type, unsmoothed)."""
    return robot.friction.sliding_force_bounds(robot.mass) is not None


def torque_damping_rate(robot: SnakeRobot, controller) -> float | None:
    """The fastest decay rate of a joint's PD term on a link's inertia, 4 max(k_d) / J
    (1/s), or None when the gains or the inertia are traced."""
    leaves = (controller.kd, robot.inertia)
    if any(isinstance(a, jax.core.Tracer) for a in leaves):
        return None
    return float(4 * np.max(np.asarray(controller.kd)) / np.min(np.asarray(robot.inertia)))


def _stiff_torque_pd(robot: SnakeRobot, controller: AbstractController) -> bool:
    if not isinstance(controller, TorquePD):
        return False
    rate = torque_damping_rate(robot, controller)
    # Each saturation kink shrinks a step the batch shares, so under `max_torque` the
    # Rosenbrock solver pays off only at stiffer gains; a smoothed friction law is stiff
    # by itself, and the Rosenbrock solver takes it at any gain.
    threshold = (
        TORQUE_STIFF_RATE_SATURATED
        if controller.max_torque is not None
        else (0.0 if robot.friction.nonsmooth else TORQUE_STIFF_RATE)
    )
    return rate is None or rate > threshold


def described(robot: SnakeRobot, controller: AbstractController) -> str:
    """The case in words, for messages: the friction law and the controller."""
    smoothed = getattr(robot.friction, "smoothing", None) is not None
    return (
        f"{type(robot.friction).__name__}{' with smoothing' if smoothed else ''} and "
        f"{type(controller).__name__}"
    )


# ----------------------------------------------------------------------------------------
# The default
# ----------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DefaultRule:
    """A row of `DEFAULT_RULES`: in `case`, `solver()` is the default, for `why`."""

    case: str
    condition: Callable[[SnakeRobot, AbstractController], bool]
    solver: Callable[[], diffrax.AbstractSolver]
    why: str


DEFAULT_RULES: tuple[DefaultRule, ...] = (
    DefaultRule(
        "obstacles (pegs, walls)",
        lambda robot, controller: robot.has_obstacles,
        MoreauTimeStepping,
        "the contacts are resolved in the same implicit step as the friction, as one convex "
        "problem with no stability bound; under a torque controller they bend the body",
    ),
    DefaultRule(
        "exact Coulomb-type friction (`CoulombFriction`, `DirectionalCoulombFriction` "
        "without smoothing)",
        lambda robot, controller: exact_friction(robot),
        MoreauTimeStepping,
        "the set-valued sign at zero slip is resolved exactly in every step; under a "
        "linearising controller the step has the three unknowns of (2.45b), under a torque "
        "controller all N + 2 velocities, with the torques implicit and `max_torque` exact",
    ),
    DefaultRule(
        "`TorquePD` with stiff gains (damping rate $4\\max k_d / J$ above "
        f"{TORQUE_STIFF_RATE:g}/s, {TORQUE_STIFF_RATE_SATURATED:g}/s under `max_torque`, any "
        "under smoothed friction; traced gains)",
        _stiff_torque_pd,
        ClosedLoopRosenbrock,
        "the gains act on the small link inertia $J = ml^2/3$: a linearly implicit method "
        "with the exact Jacobian of the closed loop, a batch sharing one step",
    ),
    DefaultRule(
        "`TorquePD` with soft gains",
        lambda robot, controller: isinstance(controller, TorquePD),
        diffrax.Tsit5,
        "not stiff enough for an implicit step to pay for itself",
    ),
    DefaultRule(
        "another torque controller that declares `is_stiff`",
        lambda robot, controller: (
            isinstance(controller, AbstractTorqueController) and controller.is_stiff
        ),
        ClosedLoopRosenbrock,
        "the scheme built for stiff torque control: the exact Jacobian of the closed loop "
        "by forward-mode differentiation, whatever the torque law",
    ),
    DefaultRule(
        "another controller that declares `is_stiff`",
        lambda robot, controller: controller.is_stiff,
        diffrax.Kvaerno5,
        "implicit and L-stable, for gains that act on the small link inertia",
    ),
    DefaultRule(
        "smoothed Coulomb-type friction (a law that declares itself `nonsmooth`)",
        lambda robot, controller: robot.friction.nonsmooth,
        diffrax.Tsit5,
        "stiff near zero slip (slope $mg\\mu/\\varepsilon$), where an explicit step is bounded "
        "by stability and a low-order method takes such steps with fewer evaluations; for "
        "much smaller $\\varepsilon$ pass `solver=diffrax.Kvaerno5()`",
    ),
    DefaultRule(
        "anything else (viscous friction)",
        lambda robot, controller: True,
        diffrax.Dopri8,
        "the closed loop is smooth: at the default tolerances an 8th-order method takes fewer "
        "steps than a 5th-order one, and is more accurate",
    ),
)


# ----------------------------------------------------------------------------------------
# The default step of a constant-step solver
# ----------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DefaultStep:
    """A row of `DEFAULT_STEPS`: in `case`, `MoreauTimeStepping` steps at `step` (s) unless
    given a `dt0`, for `why`."""

    case: str
    condition: Callable[[SnakeRobot, AbstractController], bool]
    step: float
    why: str


def smoothed_friction(robot: SnakeRobot) -> bool:
    """Whether the friction law is a smoothed one that the implicit step takes."""
    return robot.friction.smooth_dissipative()


# The first row whose case holds gives `MoreauTimeStepping`'s default step; in every other
# case it is the solver's own, `jaxsnake._solvers.moreau_time_stepping.DEFAULT_STEP`.
# Each step is the
# largest of those measured at which the case's average forward velocity is within 0.3 %
# of its reference (`benchmarks/results/torque-stepping.md`,
# `benchmarks/results/smoothed-stepping.md`).
DEFAULT_STEPS: tuple[DefaultStep, ...] = (
    DefaultStep(
        "a torque controller on exact Coulomb-type friction",
        lambda robot, controller: (
            isinstance(controller, AbstractTorqueController) and exact_friction(robot)
        ),
        5e-4,
        "the joints' torques change with the slips: a step of 1 ms misses 0.3 % of the "
        "speed, 0.5 ms meets it ([measured](benchmarks/torque-stepping.md))",
    ),
    DefaultStep(
        "a smoothed Coulomb-type law",
        lambda robot, controller: smoothed_friction(robot),
        5e-4,
        "the smoothed force changes with the speed within a step: at every smoothing "
        "measured a step of 1 ms misses 0.3 % of the speed, 0.5 ms meets it "
        "([measured](benchmarks/smoothed-stepping.md))",
    ),
)


def default_step(robot: SnakeRobot, controller: AbstractController, solver) -> float | None:
    """`MoreauTimeStepping`'s step in this case when no `dt0` is given: that of the first
    row of `DEFAULT_STEPS` whose case holds, else its own `EngineLayout.constant_step`;
    None for any other solver (a constant-step solver of one's own steps at its own)."""
    if not isinstance(solver, MoreauTimeStepping):
        return None
    rows = (row.step for row in DEFAULT_STEPS if row.condition(robot, controller))
    return next(rows, solver.engine_layout().constant_step)


# ----------------------------------------------------------------------------------------
# What each solver needs
# ----------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Requirement:
    """A row of `REQUIREMENTS`: a solver for which `concerns(solver)` holds needs
    `holds(robot, controller)`; when it fails, `refusal(robot, controller, solver)` is the
    message and `part` what to change."""

    name: str
    concerns: Callable[[diffrax.AbstractSolver], bool]
    holds: Callable[[SnakeRobot, AbstractController], bool]
    part: Callable[[SnakeRobot, AbstractController], str]
    refusal: Callable[[SnakeRobot, AbstractController, diffrax.AbstractSolver], str]
    summary: str


# The friction laws the step takes, in words.
TIME_STEPPING_FRICTION = (
    "a friction law whose dissipation is convex (CoulombFriction, exact or smoothed; "
    "DirectionalCoulombFriction, exact, or smoothed with its larger tangential coefficient "
    "at most three times the smaller; ViscousFriction)"
)
OBSTACLES_NEED_TIME_STEPPING = (
    "obstacles (pegs, walls) are resolved by MoreauTimeStepping, which needs a linearising "
    f"or a torque controller and {TIME_STEPPING_FRICTION}; got {{case}}"
)


def _time_stepping_part(robot, controller) -> str:
    # Exact friction on open ground can be smoothed instead; otherwise, when the controller
    # is the one the scheme cannot take, change the controller.
    controller_fits = isinstance(
        controller, (AbstractLinearisingController, AbstractTorqueController)
    )
    if controller_fits or (exact_friction(robot) and not robot.has_obstacles):
        return "friction"
    return "controller"


def _not_monotone(robot) -> str:
    """Why a smoothed law is not one the step takes, or nothing."""
    friction = robot.friction
    if getattr(friction, "smoothing", None) is None or friction.smooth_dissipative():
        return ""
    return (
        " (its smoothed tangential force is not monotone in the slip: the larger tangential "
        "coefficient is more than three times the smaller, so the step's problem would not "
        "be convex)"
    )


def _time_stepping_refusal(robot, controller, solver) -> str:
    case = described(robot, controller) + _not_monotone(robot)
    if robot.has_obstacles:
        return OBSTACLES_NEED_TIME_STEPPING.format(case=case)
    if exact_friction(robot):
        return (
            f"{type(robot.friction).__name__} without smoothing under "
            f"{type(controller).__name__}: exact Coulomb friction is resolved by "
            "MoreauTimeStepping, which needs a linearising controller (such as LinearisingPD) "
            "or a torque controller (such as TorquePD); give the friction law a smoothing "
            "(m/s)"
        )
    return (
        f"solver MoreauTimeStepping needs {TIME_STEPPING_FRICTION}, and a linearising "
        "controller (such as LinearisingPD) or a torque controller (such as TorquePD), got "
        f"{case}"
    )


def _dense_size_refusal(robot, controller, solver) -> str:
    n = robot.n_links
    if isinstance(solver, diffrax.AbstractImplicitSolver):
        size = 2 * n + 6
        return (
            f"n_links = {n} is more than {DENSE_SOLVE_MAX_LINKS}, the most links for an "
            f"implicit solver ({type(solver).__name__}, the default for torque controllers "
            f"such as TorquePD): its Newton iterations factorise the dense {size} x {size} "
            f"Jacobian of the closed loop ({8 * size**2 / 2**30:.3g} GiB in float64); for a "
            "robot this large use an explicit solver with LinearisingPD, whose closed loop "
            "(2.45) costs O(N) memory and time"
        )
    gib = 8 * n**2 / 2**30
    return (
        f"n_links = {n} is more than {DENSE_SOLVE_MAX_LINKS}, the most links for which "
        f"{type(controller).__name__}, a torque controller, solves (2.33a) with the dense "
        f"N x N mass matrix M_theta ({gib:.3g} GiB in float64, and O(N³) time per "
        "evaluation); for a robot this large control the joints with LinearisingPD, whose "
        "closed loop (2.45) costs O(N) memory and time"
    )


def _is_time_stepping(solver) -> bool:
    return isinstance(solver, MoreauTimeStepping)


def _is_ode_solver(solver) -> bool:
    """Diffrax's own solvers and `ClosedLoopRosenbrock`: the methods for a smooth closed
    loop (a solver of one's own is not judged here)."""
    return isinstance(solver, ClosedLoopRosenbrock) or type(solver).__module__.startswith("diffrax")


def _exact_friction_refusal(robot, controller, solver) -> str:
    return (
        f"solver {type(solver).__name__} cannot integrate {type(robot.friction).__name__} "
        "without smoothing: exact Coulomb-type friction is set-valued at zero slip, where "
        "an ODE solver's steps shrink without end (measured: no ODE solver reaches the "
        "horizon in any exact-friction case of benchmarks/results/solver-table.md); leave "
        "the solver to its default, MoreauTimeStepping, which resolves stick and slip "
        "exactly, or give the friction law a smoothing (m/s)"
    )


REQUIREMENTS: tuple[Requirement, ...] = (
    Requirement(
        "exact friction",
        _is_ode_solver,
        lambda robot, controller: not exact_friction(robot),
        lambda robot, controller: "solver",
        _exact_friction_refusal,
        "an ODE solver (Diffrax's, or `ClosedLoopRosenbrock`) cannot integrate exact "
        "Coulomb-type friction, set-valued at zero slip: none reaches the horizon in the "
        "[measured](benchmarks/solver-table.md) exact-friction cases",
    ),
    Requirement(
        "time-stepping case",
        _is_time_stepping,
        supports_time_stepping,
        _time_stepping_part,
        _time_stepping_refusal,
        "`MoreauTimeStepping` needs a linearising or a torque controller, and a friction "
        "law its step can take: exact Coulomb-type or viscous (piecewise quadratic), or "
        "smooth and dissipative (`smooth_dissipative`: the smoothed Coulomb laws)",
    ),
    Requirement(
        "contacts",
        lambda solver: not _is_time_stepping(solver),
        lambda robot, controller: not robot.has_obstacles,
        lambda robot, controller: "solver",
        lambda robot, controller, solver: (
            f"solver {type(solver).__name__} cannot resolve obstacle contacts: "
            + OBSTACLES_NEED_TIME_STEPPING.format(case=described(robot, controller))
        ),
        "only `MoreauTimeStepping` resolves obstacle contacts",
    ),
    Requirement(
        "dense Jacobian",
        lambda solver: isinstance(solver, diffrax.AbstractImplicitSolver),
        lambda robot, controller: robot.n_links <= DENSE_SOLVE_MAX_LINKS,
        lambda robot, controller: "n_links",
        _dense_size_refusal,
        "an implicit Diffrax solver factorises the dense Jacobian of the closed loop: at "
        f"most {DENSE_SOLVE_MAX_LINKS} links",
    ),
    Requirement(
        "dense mass matrix",
        lambda solver: True,
        lambda robot, controller: (
            not isinstance(controller, AbstractTorqueController)
            or robot.n_links <= DENSE_SOLVE_MAX_LINKS
        ),
        lambda robot, controller: "n_links",
        _dense_size_refusal,
        "a torque controller solves (2.33a) with the dense N × N mass matrix: at most "
        f"{DENSE_SOLVE_MAX_LINKS} links, under any solver",
    ),
)


def check_solver(
    robot: SnakeRobot, controller: AbstractController, solver: diffrax.AbstractSolver
) -> None:
    """Raise `SolverRefusal` for the first requirement of `REQUIREMENTS` that `solver`
    fails for this robot and controller."""
    for requirement in REQUIREMENTS:
        if requirement.concerns(solver) and not requirement.holds(robot, controller):
            raise SolverRefusal(
                requirement.refusal(robot, controller, solver),
                requirement.part(robot, controller),
                requirement.name,
                requirement.summary,
            )


def default_rule(robot: SnakeRobot, controller: AbstractController) -> DefaultRule:
    """The first rule of `DEFAULT_RULES` whose condition holds."""
    return next(rule for rule in DEFAULT_RULES if rule.condition(robot, controller))


def default_solver(robot: SnakeRobot, controller: AbstractController) -> diffrax.AbstractSolver:
    r"""The solver `simulate` and `jaxsnake.sweep` use when none is given: that of the first
    rule of `jaxsnake._solver_rules.DEFAULT_RULES` whose case holds.

    - `jaxsnake.MoreauTimeStepping` (implicit time-stepping, first order, constant step)
      for any robot among obstacles (pegs, walls), and for a friction law that is exact
      and rate-independent (`CoulombFriction` and `DirectionalCoulombFriction` without
      smoothing): stick, slip and contact are resolved in every step as one convex
      problem, with no stability bound. Under a linearising controller such as
      `LinearisingPD` its unknowns are the three velocities of (2.45b); under a torque
      controller (`TorquePD`, with or without `max_torque`, or one of your own) all N + 2
      velocities, with the torques implicit.
    - For `TorquePD`: `jaxsnake.ClosedLoopRosenbrock` (linearly implicit, L-stable, 5th
      order, the exact Jacobian of the closed loop, a batch sharing one step) when its
      damping on the link inertia, $4\max k_d / J$, is above a measured threshold (higher
      under `max_torque`, whose saturation kinks shrink a shared step; any rate under a
      smoothed friction law, itself stiff), or when the gains are traced; `diffrax.Tsit5`
      otherwise.
    - `diffrax.Kvaerno5` (implicit, L-stable, 5th order) when another controller declares
      itself stiff (`controller.is_stiff`).
    - `diffrax.Tsit5` (explicit, 5th order) for a friction law that declares itself
      `nonsmooth` at zero slip, as the smoothed Coulomb laws do: stiff near zero slip, where
      an explicit step is bounded by stability and a low-order method takes such steps
      with fewer evaluations. For much smaller $\varepsilon$ pass `solver=diffrax.Kvaerno5()`.
    - `diffrax.Dopri8` (explicit, 8th order) otherwise: the closed loop under viscous
      friction is smooth.

    **Raises:** `SolverRefusal` (a `ValueError`) for a case that no solver of jaxsnake
    integrates: exact friction or obstacles under a controller that is neither
    linearising nor sets the torques, or obstacles on a friction law whose dissipation the
    implicit step cannot take (a smoothed directional law whose tangential force is not
    monotone, a law of one's own that declares none of the step's forms); the message
    says what to change. The measurements behind the rules are in `benchmarks/results/solver-table.md`.
    """
    solver = default_rule(robot, controller).solver()
    check_solver(robot, controller, solver)
    return solver
