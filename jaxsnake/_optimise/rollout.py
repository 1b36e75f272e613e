"""The rollout that the optimisers differentiate, and what gait optimisation and friction
identification share around it.

`Rollout` holds everything but the parameters being optimised and calls the shared
engine (`jaxsnake._engine.integrate`), batched over the starts. The save times are the
union of those the objective and constraints read (`save_times`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._engine import broadcast_batch_axis, check_times, initial_state, integrate
from .._solve_options import SolveOptions, resolve_options
from .._trajectory import Trajectory
from ..control import AbstractController
from ..gaits import AbstractGait
from ..robot import SnakeRobot
from .constraints import AbstractConstraint
from .objectives import AbstractObjective, _time

# Shared by the gait optimiser, the benchmark problems and the friction fit; not exported
# from the package.
__all__ = [
    "Rollout",
    "check_terms",
    "evaluate_terms",
    "make_rollout",
    "save_times",
    "strongly_typed",
]


def strongly_typed(tree):
    """`tree` with every leaf a strongly typed array.

    Optimiser states start with weakly typed scalars that their updates return strongly
    typed; fixing the types up front saves the step function a second compilation."""
    return jax.tree_util.tree_map(lambda a: jnp.array(a, dtype=jnp.asarray(a).dtype), tree)


def check_terms(objective, constraints):
    if not isinstance(objective, AbstractObjective):
        if callable(objective):
            raise TypeError(
                "objective must be an AbstractObjective; wrap a plain function as "
                "jaxsnake.Objective(fn, times)"
            )
        raise TypeError(f"objective must be an AbstractObjective, got {type(objective).__name__}")
    if isinstance(constraints, AbstractConstraint):
        constraints = (constraints,)
    constraints = tuple(constraints)
    for c in constraints:
        if not isinstance(c, AbstractConstraint):
            raise TypeError(
                f"constraints must be AbstractConstraints (MeanPowerLimit, ...), got {type(c).__name__}"
            )
    return objective, constraints


def save_times(terms, t1, ts) -> tuple[np.ndarray, float]:
    times = [t for term in terms for t in getattr(term, "times", ())]
    if ts is not None:
        times.extend(float(t) for t in np.atleast_1d(np.asarray(ts, float)))
    if t1 is not None:
        times.append(_time("t1", t1))
    if not times:
        raise ValueError(
            "the objective and constraints declare no save times; give t1 or ts explicitly"
        )
    grid = np.unique(np.asarray(times, float))
    if grid[-1] <= 0:
        raise ValueError("the rollout must end after t = 0; give a positive t1")
    return grid, float(grid[-1])


class Rollout(eqx.Module):
    """A batched rollout of fixed robot, controller, initial states and save times.

    Everything but the gait (or the friction) that the engine's `integrate` needs; its
    leaves are arguments of the jitted functions below, its settings their static
    structure, so repeated optimisations of the same shape of problem reuse one
    compilation.
    """

    robot: SnakeRobot
    controller: AbstractController
    x0: Array
    t0: Array
    t1: Array
    ts: Array
    options: SolveOptions

    @property
    def batch(self) -> int:
        return self.x0.shape[0]

    def __call__(self, gait: AbstractGait, robot: SnakeRobot | None = None) -> Trajectory:
        """The batched trajectory of `gait` (leaves leading with the batch), on `robot`
        (default the fixed one; unbatched)."""
        robot = self.robot if robot is None else robot
        return integrate(
            broadcast_batch_axis(robot, self.batch),
            gait,
            broadcast_batch_axis(self.controller, self.batch),
            self.x0,
            self.t0,
            self.t1,
            self.ts,
            self.options,
            throw=False,
        )


def make_rollout(
    robot, controller, x0, batch, t0, t1, ts, options: SolveOptions, *, default_tolerances
) -> Rollout:
    """The `Rollout` of B = `batch` copies of the initial state, integrated as `options`
    (a `SolveOptions`, fields left out filled in, the tolerances by `default_tolerances`,
    the calling optimiser's `(rtol, atol)`)."""
    t0, t1, ts = check_times(t0, t1, ts)
    x0 = initial_state(robot, x0, ts.dtype)
    x0 = jnp.broadcast_to(x0, (batch,) + x0.shape)
    default_rtol, default_atol = default_tolerances
    options = resolve_options(
        robot, controller, options, horizon=(t0, t1),
        default_rtol=default_rtol, default_atol=default_atol,
    )  # fmt: skip
    t0 = jnp.asarray(t0, ts.dtype)
    t1 = jnp.asarray(t1, ts.dtype)
    return Rollout(robot, controller, x0, t0, t1, ts, options)


def evaluate_terms(objective, constraints, trajectory):
    """Objective (B,) and constraints (B, C) of a batched trajectory."""
    f = eqx.filter_vmap(lambda tr: objective(tr))(trajectory)
    batch = f.shape[0]
    if constraints:
        g = jnp.stack([eqx.filter_vmap(lambda tr, c=c: c(tr))(trajectory) for c in constraints], -1)
    else:
        g = jnp.zeros((batch, 0), f.dtype)
    return f, g
