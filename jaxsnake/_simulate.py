"""`simulate`: one rollout of the closed loop, as a pure function that `jax.jit`,
`jax.vmap` and `jax.grad` transform."""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from ._engine import (
    DEFAULT_ATOL,
    DEFAULT_RTOL,
    check_controller,
    check_robot,
    check_times,
    initial_state,
    integrate_single,
    resolve_options,
)
from ._parameters import ROOTS, _natural_ndim, path_name
from ._trajectory import Trajectory
from .control import AbstractController
from .gaits import as_gait
from .robot import SnakeRobot

__all__ = ["simulate"]


def simulate(
    robot: SnakeRobot,
    gait,
    controller: AbstractController,
    t1,
    *,
    x0=None,
    ts=None,
    t0=0.0,
    solver: diffrax.AbstractSolver | None = None,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
    max_steps: int | None = None,
    adjoint: diffrax.AbstractAdjoint | None = None,
    dt0=None,
) -> Trajectory:
    r"""Simulate the robot under a gait and a joint controller from `t0` to `t1`.

    **Arguments:**

    - `robot`: the `SnakeRobot`.
    - `gait`: an `AbstractGait` (`LateralUndulation`, `JointGait`, `HeadingControl`, ...)
      or any callable `fn(t) -> (phi_ref, phi_ref_dot, phi_ref_ddot)`.
    - `controller`: `LinearisingPD`, `TorquePD` or another `AbstractController`.
    - `t1`: the final time (s).
    - `x0`: initial state of (2.35); defaults to the robot at rest, straight, at the origin.
    - `ts`: save times in `[t0, t1]`; defaults to `(t1,)`.
    - `solver`: a Diffrax solver; defaults to `default_solver(robot, controller)`
      (Dopri8; Tsit5 under Coulomb friction; Kvaerno5 for torque controllers such as
      `TorquePD`).
    - `rtol`, `atol`: tolerances of the adaptive step-size controller.
    - `max_steps`: the solver's step budget (default 65536).
    - `adjoint`: how gradients pass through the solve. The default
      `diffrax.RecursiveCheckpointAdjoint()` is reverse mode with checkpointing, bounded
      memory and exact gradients of the discretised solve, suited to many parameters;
      pass `diffrax.ForwardMode()` for `jax.jacfwd` with few parameters.
    - `dt0`: initial step; chosen automatically when None.

    **Returns:** a `Trajectory`.

    **Raises:** `equinox.EquinoxRuntimeError` naming the reason when the rollout cannot be
    completed: the step budget `max_steps` is exhausted, the step size falls below
    `1e-12 * (t1 - t0)` (what a non-finite vector field leads to), or the state becomes
    non-finite. Never returns silent NaNs. Works under `jax.jit`, `jax.vmap` and `jax.grad`;
    `jaxsnake.sweep` reports failures per rollout instead.
    """
    check_robot(robot)
    gait = as_gait(gait)
    check_controller(controller)
    _check_one_rollout(robot, gait, controller)
    t0, t1, ts = check_times(t0, t1, ts)
    x0 = initial_state(robot, x0, ts.dtype)
    options = resolve_options(
        robot,
        controller,
        solver=solver,
        rtol=rtol,
        atol=atol,
        max_steps=max_steps,
        adjoint=adjoint,
        dt0=dt0,
    )
    return _simulate_one(robot, gait, controller, x0, t0, t1, ts, options)


def _check_one_rollout(robot, gait, controller) -> None:
    """ValueError naming the first parameter with a batch axis: `simulate` runs one rollout.

    Only fields that jaxsnake's own classes declare are checked, since their natural
    number of dimensions (`eqx.field(metadata={"ndim": ...})`) is known.
    """
    for root, tree in zip(ROOTS, (robot, gait, controller), strict=True):
        for keys, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
            if not eqx.is_array(leaf) or not _declared_by_jaxsnake(tree, keys):
                continue
            if jnp.ndim(leaf) > _natural_ndim(tree, keys):
                raise ValueError(
                    f"{path_name(keys, root)} has shape {jnp.shape(leaf)}, with a batch axis: "
                    "simulate runs one rollout; use jaxsnake.sweep (or jax.vmap) for a batch"
                )


def _declared_by_jaxsnake(tree, keys) -> bool:
    """Whether the leaf at `keys` is a field, declared by a class of jaxsnake, of a Module."""
    owner = tree
    for key in keys[:-1]:
        if isinstance(key, jax.tree_util.GetAttrKey):
            owner = getattr(owner, key.name)
        elif isinstance(key, (jax.tree_util.SequenceKey, jax.tree_util.DictKey)):
            owner = owner[key.idx if isinstance(key, jax.tree_util.SequenceKey) else key.key]
        else:
            return False
    if not (isinstance(owner, eqx.Module) and isinstance(keys[-1], jax.tree_util.GetAttrKey)):
        return False
    for cls in type(owner).__mro__:
        if keys[-1].name in cls.__dict__.get("__annotations__", {}):
            return cls.__module__.split(".")[0] == "jaxsnake"
    return False


@eqx.filter_jit
def _simulate_one(robot, gait, controller, x0, t0, t1, ts, options) -> Trajectory:
    trajectory = integrate_single(robot, gait, controller, x0, t0, t1, ts, options, throw=True)
    x = eqx.error_if(
        trajectory.x,
        ~trajectory.success,
        "simulate: the state became non-finite (NaN or inf) during the rollout; "
        "check the robot's parameters, the gains and the initial state, or tighten rtol/atol",
    )
    return eqx.tree_at(lambda tr: tr.x, trajectory, x)
