"""How a rollout is integrated: `SolveOptions`, the one options object of every rollout,
its defaults filled in by `resolve_options`.

The solver itself is chosen and checked by the one table of solver rules
(`jaxsnake._solver_rules`); this module turns what the user gave into the checked
options that `jaxsnake._engine.integrate` reads.
"""

from __future__ import annotations

from typing import TypedDict

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ._checks import as_count, as_float_array, as_positive_float, check_positive, check_scalar
from ._solver_rules import check_solver, default_solver, default_step
from ._solvers.base import engine_layout
from .control import AbstractController
from .robot import SnakeRobot

__all__ = [
    "DEFAULT_ATOL",
    "DEFAULT_MAX_STEPS",
    "DEFAULT_RTOL",
    "SOLVE_FIELDS",
    "SolveOptions",
    "SolveShortcuts",
    "resolve_options",
    "solve_options",
]

DEFAULT_MAX_STEPS = 65536
DEFAULT_RTOL = 1e-6
DEFAULT_ATOL = 1e-8


# ----------------------------------------------------------------------------------------
# Options
# ----------------------------------------------------------------------------------------


def _as_step_budget(value):
    return None if value is None else as_count("max_steps", value)


class SolveOptions(eqx.Module):
    """How a rollout is integrated: the one options object of `simulate`, `sweep`,
    `optimise_gait`, `fit_friction` and `periodic_orbit`, as Diffrax bundles its
    tolerances in a step-size controller.

    ```python
    options = jaxsnake.SolveOptions(rtol=1e-9, atol=1e-11, max_steps=2**18)
    jaxsnake.simulate(robot, gait, controller, 20.0, options=options)
    jaxsnake.sweep(robot, gait, controller, 20.0, options=options)
    ```

    **Fields** (every one optional; what is left out takes its default when the rollout
    starts, through `resolve_options`):

    - `solver`: a Diffrax solver; default `jaxsnake.default_solver(robot, controller)`.
    - `rtol`, `atol`: the tolerances of the adaptive step (default 1e-6 and 1e-8, or the
      calling function's own, such as `fit_friction`'s 1e-8 and 1e-10); a constant-step
      solver such as `MoreauTimeStepping` ignores them.
    - `max_steps`: the step budget (default 65536, raised to the steps a constant-step
      solver's horizon needs).
    - `adjoint`: how gradients pass through the solve (default
      `diffrax.RecursiveCheckpointAdjoint()`).
    - `dt0`: the initial step, or a constant-step solver's step (default: chosen
      automatically, 1 ms for `MoreauTimeStepping`).

    The functions also take each field as a keyword of their own (`rtol=1e-9`), a
    shortcut for this object; giving both is refused. Resolved, the tolerances and the
    step are array leaves, so that rollouts that differ only in them (a convergence study
    in the tolerances or in h) share one compilation; the step budget is static, as it
    sizes the solver's loop.
    """

    solver: diffrax.AbstractSolver | None = None
    rtol: float | Array | None = None
    atol: float | Array | None = None
    # Checked as it is set: a step budget is static, and must be a plain integer.
    max_steps: int | None = eqx.field(static=True, default=None, converter=_as_step_budget)
    adjoint: diffrax.AbstractAdjoint | None = None
    dt0: float | Array | None = None

    @property
    def is_implicit(self) -> bool:
        return isinstance(self.solver, diffrax.AbstractImplicitSolver)


SOLVE_FIELDS = ("solver", "rtol", "atol", "max_steps", "adjoint", "dt0")


class SolveShortcuts(TypedDict, total=False):
    """The keyword shortcuts of `SolveOptions`: each of its fields as a keyword of the
    calling function (`simulate(..., rtol=1e-9)`), typed for `**shortcuts:
    Unpack[SolveShortcuts]`; None, or left out, for not given."""

    solver: diffrax.AbstractSolver | None
    rtol: float | Array | None
    atol: float | Array | None
    max_steps: int | None
    adjoint: diffrax.AbstractAdjoint | None
    dt0: float | Array | None


def solve_options(
    options: SolveOptions | None = None, *, names: dict[str, str] | None = None, **shortcuts
) -> SolveOptions:
    """`options`, or the `SolveOptions` that the keyword shortcuts (`solver`, `rtol`,
    `atol`, `max_steps`, `adjoint`, `dt0`; None for not given) describe. `names` maps a
    field to the caller's own name for its shortcut (`{"rtol": "solve_rtol"}`), for the
    messages.

    **Raises:** `TypeError` for `options` that is not a `SolveOptions`, for an unknown
    shortcut, and for shortcuts given beside `options` (naming them).
    """
    unknown = set(shortcuts) - set(SOLVE_FIELDS)
    if unknown:
        raise TypeError(
            f"unknown solve options: {', '.join(sorted(unknown))} (the keyword shortcuts are "
            f"{', '.join(SOLVE_FIELDS)}, the fields of SolveOptions)"
        )
    given = {name: value for name, value in shortcuts.items() if value is not None}
    if options is None:
        return SolveOptions(**given)
    if not isinstance(options, SolveOptions):
        raise TypeError(f"options must be a jaxsnake.SolveOptions, got {type(options).__name__}")
    if given:
        named = [(names or {}).get(name, name) for name in SOLVE_FIELDS if name in given]
        raise TypeError(
            "give the solve options either as options= or as keywords, not both: got "
            f"options and {', '.join(named)}"
        )
    return options


def resolve_options(
    robot: SnakeRobot,
    controller: AbstractController,
    options: SolveOptions | None = None,
    *,
    horizon=None,
    default_rtol: float = DEFAULT_RTOL,
    default_atol: float = DEFAULT_ATOL,
    **shortcuts,
) -> SolveOptions:
    """The checked `SolveOptions` of a rollout, with every default filled in.

    `options` (or the keyword shortcuts of `solve_options`) as the user gave them;
    `default_rtol` and `default_atol`, the calling function's own tolerances, fill in
    tolerances left out.

    **Raises:** `TypeError` for a solver or adjoint that is not Diffrax's, or for a
    tolerance, step budget or initial step that is not a number; `ValueError` for a
    tolerance that is not positive and finite, a `max_steps` that is not a positive integer
    (within JAX's default integer type) or a `dt0` that is not positive and finite;
    `jaxsnake.SolverRefusal` (a `ValueError`) for a solver that cannot integrate the case
    (`jaxsnake._solver_rules`), before anything is allocated. With `horizon = (t0, t1)` the
    step budget of a constant-step solver (one whose `EngineLayout` has a
    `constant_step`, as `MoreauTimeStepping`'s does) is raised to the steps the horizon
    needs. A `MoreauTimeStepping` given no `dt0` steps at the case's default step
    (`jaxsnake._solver_rules.default_step`).
    """
    options = solve_options(options, **shortcuts)
    solver, adjoint, max_steps, dt0 = (
        options.solver, options.adjoint, options.max_steps, options.dt0
    )  # fmt: skip
    rtol = default_rtol if options.rtol is None else options.rtol
    atol = default_atol if options.atol is None else options.atol
    solver = default_solver(robot, controller) if solver is None else solver
    if not isinstance(solver, diffrax.AbstractSolver):
        raise TypeError(f"solver must be a Diffrax solver, got {type(solver).__name__}")
    check_solver(robot, controller, solver)
    if dt0 is None:
        dt0 = default_step(robot, controller, solver)
    adjoint = diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint
    if not isinstance(adjoint, diffrax.AbstractAdjoint):
        raise TypeError(f"adjoint must be a Diffrax adjoint, got {type(adjoint).__name__}")
    max_steps = DEFAULT_MAX_STEPS if max_steps is None else as_count("max_steps", max_steps)
    if engine_layout(solver).constant_step is not None and horizon is not None:
        # A constant step: the step count is known, and the budget covers it.
        max_steps = max(
            max_steps, _constant_steps(horizon, dt0, engine_layout(solver).constant_step)
        )
    if dt0 is not None:
        checked = as_float_array("dt0", dt0)
        check_scalar("dt0", checked)
        check_positive("dt0", checked)
        if isinstance(dt0, (int, float)):
            # An array leaf, weakly typed like the tolerances: rollouts that differ only
            # in their step (a convergence study in h) share one compilation.
            dt0 = jnp.asarray(float(dt0))
    return SolveOptions(
        solver=solver,
        adjoint=adjoint,
        # Weakly typed, so that they do not promote a float32 rollout to float64.
        rtol=jnp.asarray(as_positive_float("rtol", rtol)),
        atol=jnp.asarray(as_positive_float("atol", atol)),
        max_steps=max_steps,
        dt0=dt0,
    )


def _constant_steps(horizon, dt0, default_step: float) -> int:
    """The steps of a constant-step solve over `horizon = (t0, t1)` (0 when traced)."""
    t0, t1 = horizon
    step = default_step if dt0 is None else dt0
    if any(isinstance(a, jax.core.Tracer) for a in (t0, t1, step)):
        return 0
    return int(np.ceil(float(np.max(np.asarray(t1) - np.asarray(t0))) / float(step))) + 1
