"""`simulate`: one rollout of the closed loop, or a batch of them integrated as one system,
as a pure function that `jax.jit`, `jax.vmap` and `jax.grad` transform."""

from __future__ import annotations

from typing import Unpack

import equinox as eqx
import jax
import jax.numpy as jnp

from ._checks import as_count, as_float_array, check_finite
from ._engine import (
    as_initial_states,
    check_controller,
    check_robot,
    check_times,
    initial_state,
    integrate,
    integrate_single,
)
from ._memory import check_rollouts_fit
from ._parameters import ROOTS, batched_parameters, path_name
from ._solve_options import SolveOptions, SolveShortcuts, resolve_options
from ._solvers.base import engine_layout
from ._timescales import rate_order, reference_rates
from ._trajectory import PER_ROLLOUT_FIELDS, Trajectory
from .control import AbstractController
from .gaits import as_gait
from .robot import SnakeRobot

__all__ = ["simulate"]


def default_chunk_size(solver) -> int:
    """The rollouts integrated together per device when `chunk_size` is not given: the
    solver's own `EngineLayout.default_chunk_size` (32 under `MoreauTimeStepping`, whose
    chunk pays for its slowest rollout's active-set walk), else `DEFAULT_CHUNK_SIZE`."""
    return engine_layout(solver).default_chunk_size


def simulate(
    robot: SnakeRobot,
    gait,
    controller: AbstractController,
    t1,
    *,
    x0=None,
    ts=None,
    t0=0.0,
    options: SolveOptions | None = None,
    chunk_size: int | None = None,
    **shortcuts: Unpack[SolveShortcuts],
) -> Trajectory:
    r"""Simulate the robot under a gait and a joint controller from `t0` to `t1`: one
    rollout, or a batch of B rollouts in one call.

    **A batch.** Give any array leaf of the robot, its friction law, the gait or the
    controller one more leading axis than it naturally has, exactly as for
    `jaxsnake.sweep` (a `JointGait` with `amplitudes` of shape `(B, N-1)`, a robot with
    `mass` of shape `(B,)`), or `x0` the shape `(B, 2N+4)`. The rollouts are then
    integrated together as one system on the shared engine (one adaptive step that every
    rollout's error norm must accept), and a `Trajectory` whose arrays lead with B comes
    back. A batch larger than `chunk_size` is integrated chunk after chunk, the rollouts
    grouped by how fast their gaits move (as `sweep` groups them), since a chunk's
    shared step is the smallest any of its rollouts needs. Unlike `sweep` this is one call that works under `jax.jit`, `jax.vmap` and
    `jax.grad` (a batch's gradient, for multi-start or population-averaged objectives);
    `sweep` adds chunks, grouping by gait rate, checkpoints, devices, progress and
    per-rollout failure reports around the same engine, for batches too large for one
    system.

    **Arguments:**

    - `robot`: the `SnakeRobot`.
    - `gait`: an `AbstractGait` (`LateralUndulation`, `JointGait`, `HeadingControl`, ...)
      or any callable `fn(t) -> (phi_ref, phi_ref_dot, phi_ref_ddot)`.
    - `controller`: `LinearisingPD`, `TorquePD` or another `AbstractController`.
    - `t1`: the final time (s).
    - `x0`: initial state of (2.35), shape `(2N+4,)` or `(B, 2N+4)`; defaults to the robot
      at rest, straight, at the origin.
    - `ts`: save times in `[t0, t1]`; defaults to `(t1,)`.
    - `options`: how the rollout is integrated, a `SolveOptions` (the solver, the
      tolerances, the step budget, the adjoint, the initial step); every field left out
      takes its default.
    - `**shortcuts`: `solver`, `rtol`, `atol`, `max_steps`, `adjoint`, `dt0`, the fields of
      `options` as keywords (`SolveShortcuts`; not both). The solver defaults to
      `default_solver(robot, controller)` (Dopri8; `MoreauTimeStepping` under exact
      Coulomb friction or among obstacles, Tsit5 under smoothed; `ClosedLoopRosenbrock` or
      Tsit5 for `TorquePD`, by how stiff its gains make it); the tolerances of the
      adaptive step to 1e-6 and 1e-8; the step budget to 65536. `adjoint`: how gradients
      pass through the solve, by default `diffrax.RecursiveCheckpointAdjoint()` (reverse
      mode with checkpointing, bounded memory and exact gradients of the discretised
      solve, suited to many parameters); `diffrax.ForwardMode()` suits `jax.jacfwd` with
      few. `dt0`: the initial step
      (chosen automatically), or `MoreauTimeStepping`'s constant step (1 ms).
    - `chunk_size`: for a batch, the rollouts integrated together as one system (default
      128, or 32 under `MoreauTimeStepping`: `jaxsnake.sweep`'s defaults per device).

    **Returns:** a `Trajectory` (batched when the arguments are).

    **Raises:** `ValueError` naming the leaves when batched leaves disagree on B;
    `equinox.EquinoxRuntimeError` naming the reason when the rollout (any rollout of a
    batch) cannot be completed: the step budget `max_steps` is exhausted, the step size falls below
    `1e-12 * (t1 - t0)` (what a non-finite vector field leads to), or the state becomes
    non-finite. Never returns silent NaNs. Works under `jax.jit`, `jax.vmap` and `jax.grad`;
    `jaxsnake.sweep` reports failures per rollout instead.
    """
    check_robot(robot)
    gait = as_gait(gait)
    check_controller(controller)
    t0, t1, ts = check_times(t0, t1, ts)
    state_size = robot.state_size
    if x0 is not None:
        x0 = as_initial_states(robot, x0)
    x0_shape = jax.ShapeDtypeStruct((state_size,) if x0 is None else x0.shape, ts.dtype)
    batch, batched = batched_parameters((robot, gait, controller), x0_shape, state_size)
    options = resolve_options(robot, controller, options, horizon=(t0, t1), **shortcuts)
    chunk = (
        default_chunk_size(options.solver)
        if chunk_size is None
        else as_count("chunk_size", chunk_size)
    )
    check_rollouts_fit(robot, ts.shape[0], batch or 1, chunk, ts.dtype.itemsize)
    if batch is None:
        x0 = initial_state(robot, x0, ts.dtype)
        return _simulate_one(robot, gait, controller, x0, t0, t1, ts, options)
    x0 = _initial_states(robot, x0, batch, ts.dtype)
    group = any(path.startswith("gait.") for path in batched)
    robot, gait, controller = _broadcast_unbatched((robot, gait, controller), batched, batch)
    return _simulate_batch(robot, gait, controller, x0, t0, t1, ts, options, chunk, group)


def _initial_states(robot: SnakeRobot, x0, batch: int, dtype):
    """`x0` as a batch of B initial states, shape `(B, 2N+4)`."""
    if x0 is None:
        return jnp.zeros((batch, robot.state_size), dtype)
    if jnp.ndim(x0) == 1:
        x0 = initial_state(robot, x0, dtype)
        return jnp.broadcast_to(x0, (batch,) + x0.shape)
    x0 = as_float_array("x0", x0)  # its shape (B, 2N+4) is checked with the batch
    check_finite("x0", x0)
    return x0


def _broadcast_unbatched(trees, batched: set[str], batch: int):
    """`trees` with every array leaf that is not in `batched` repeated along a new leading
    axis of size `batch`, so that every array leaf leads with the batch."""
    flat, treedef = jax.tree_util.tree_flatten_with_path(trees)
    leaves = []
    for keys, value in flat:
        if eqx.is_array(value) and path_name(keys[1:], ROOTS[keys[0].idx]) not in batched:
            value = jnp.broadcast_to(value, (batch,) + jnp.shape(value))
        leaves.append(value)
    return jax.tree_util.tree_unflatten(treedef, leaves)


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


@eqx.filter_jit
def _simulate_batch(
    robot, gait, controller, x0, t0, t1, ts, options, chunk: int, group: bool
) -> Trajectory:
    """The batch (every array leaf leading with B) in chunks of `chunk` rollouts, one
    after another; with `group`, cut in the order of the gaits' rates."""
    batch = x0.shape[0]
    if batch <= chunk:
        trajectory = integrate(robot, gait, controller, x0, t0, t1, ts, options, throw=True)
    else:
        n_chunks = -(-batch // chunk)
        if group:
            order = rate_order(reference_rates(gait, robot.n_links - 1, t0, t1))
        else:
            order = jnp.arange(batch)
        # The last chunk is padded by repeating the last rollout in that order.
        rows = order[jnp.minimum(jnp.arange(n_chunks * chunk), batch - 1)]
        arrays, static = eqx.partition((robot, gait, controller, x0), eqx.is_array)
        arrays = jax.tree_util.tree_map(
            lambda a: a[rows].reshape((n_chunks, chunk) + a.shape[1:]), arrays
        )

        def one_chunk(chunk_arrays):
            r, g, c, x = eqx.combine(chunk_arrays, static)
            part = integrate(r, g, c, x, t0, t1, ts, options, throw=True)
            return {name: getattr(part, name) for name in PER_ROLLOUT_FIELDS}

        parts = jax.lax.map(one_chunk, arrays)
        position = jnp.argsort(order)  # where each rollout of the batch was integrated
        # (chunks, chunk, ...) -> (rollouts, ...); explicit sizes, since an output may be
        # empty (the contact impulses without obstacles).
        out = {
            name: a.reshape((a.shape[0] * a.shape[1],) + a.shape[2:])[position]
            for name, a in parts.items()
        }
        trajectory = Trajectory(ts=jnp.broadcast_to(ts, (batch, ts.shape[0])), robot=robot, **out)
    x = eqx.error_if(
        trajectory.x,
        ~jnp.all(trajectory.success),
        "simulate: the state of a rollout of the batch became non-finite (NaN or inf); "
        "check the parameters, the gains and the initial states, or tighten rtol/atol "
        "(jaxsnake.sweep reports which rollouts fail)",
    )
    return eqx.tree_at(lambda tr: tr.x, trajectory, x)
