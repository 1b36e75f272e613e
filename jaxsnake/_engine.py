r"""The rollout engine: solver options, batch axes and the integration of the closed loop.

Every rollout in jaxsnake — `simulate`, `sweep`, `optimise_gait`, `fit_friction` — is set
up and integrated here, and nowhere else:

- `resolve_options` turns the user's `solver`, `rtol`, `atol`, `max_steps`, `adjoint` and
  `dt0` into checked `SolveOptions`, with `default_solver` filling in the solver;
- `check_times` and `initial_state` check the horizon, the save times and the state;
- `add_batch_axis`, `drop_batch_axis` and `broadcast_batch_axis` move a pytree of
  parameters between one rollout and a batch;
- `integrate` steps a batch of B rollouts with Diffrax as one system, and
  `integrate_single` one rollout.

**One system for a batch.** The rollouts of a batch are integrated together: the adaptive
step is accepted only when every rollout's own error norm is within tolerance, so each
rollout is integrated at least as accurately as it would be alone, and the batch runs as
dense array arithmetic instead of the masked while loop that `jax.vmap` of an adaptive
solver becomes.

**The batch-minor layout.** The state is held as `(2N+6, B)`: every component's rollouts
lie contiguous in memory. A gait, controller or friction law whose code is written for
trailing batch axes (elementwise, with sums and products along the link axis only)
declares it in its own class body with `supports_batch_minor = True`, and a batch of them
is evaluated directly in that layout. The declaration is not inherited, since a subclass
may override the methods it vouches for. Anything else is mapped over the rollouts with
`jax.vmap`, which gives the same numbers more slowly.

**Energy quadratures.** Alongside the state of (2.35) the engine integrates
$\int \mathbf u^T\dot\phi\,dt$ and $\int \sum_i |u_i\dot\phi_i|\,dt$, so energies and mean
powers over any window come from the solver's own steps. The net work is held to the
solver's tolerance. The absolute work is not: its integrand has a kink wherever a joint's
power changes sign, where an embedded error estimate is meaningless, so it is left out of
the step-size control; its accuracy is measured in the tests.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._checks import (
    as_count,
    as_float_array,
    as_positive_float,
    check_finite,
    check_positive,
    check_scalar,
    check_shape,
)
from ._schema import supports_batch_minor
from ._solver_rules import check_solver, default_solver
from ._step_terms import contact_impulse_size
from ._trajectory import Trajectory
from .control import AbstractController, joint_state
from .gaits import AbstractGait
from .kinematics import DENSE_PRODUCT_MAX_LINKS
from .robot import SnakeRobot

__all__ = [
    "DEFAULT_CHUNK_SIZE",
    "DEFAULT_MAX_STEPS",
    "EngineLayout",
    "SolveOptions",
    "add_batch_axis",
    "as_initial_states",
    "broadcast_batch_axis",
    "check_controller",
    "check_robot",
    "check_times",
    "default_solver",
    "drop_batch_axis",
    "engine_layout",
    "initial_state",
    "integrate",
    "integrate_single",
    "resolve_options",
    "supports_batch_minor",
]

DEFAULT_MAX_STEPS = 65536
# Rollouts integrated together on a CPU device: small enough that a chunk's arrays stay in
# cache (`benchmarks/results/throughput.md` has the measurements behind this choice).
DEFAULT_CHUNK_SIZE = 128
DEFAULT_RTOL = 1e-6
DEFAULT_ATOL = 1e-8
# A step rejected down to this fraction of the horizon means the vector field is not
# finite or the problem is singular: fail then instead of spinning through the budget.
MIN_STEP_FRACTION = 1e-12


# ----------------------------------------------------------------------------------------
# Options
# ----------------------------------------------------------------------------------------


class EngineLayout(eqx.Module):
    """What a solver declares to the engine, read by `engine_layout`.

    - `carries_torques`: the engine's state carries the joint torques, which the
      solver's own step sets (from the closed loop's at the start) and `Trajectory.u`
      reads, instead of the torques being evaluated from the saved states.
    - `constant_step`: None for an adaptive step under the tolerances; else the solver
      steps at a constant `dt0`, this by default, with the step budget the horizon needs.
    - `default_chunk_size`: the rollouts integrated together per device by default.
    """

    carries_torques: bool = False
    constant_step: float | None = None
    default_chunk_size: int = DEFAULT_CHUNK_SIZE


def engine_layout(solver: diffrax.AbstractSolver) -> EngineLayout:
    """The `EngineLayout` a solver declares through class attributes of the same names
    (as `MoreauTimeStepping` does); any other Diffrax solver has the default one."""
    default = EngineLayout()
    return EngineLayout(
        **{
            name: getattr(solver, name, getattr(default, name))
            for name in ("carries_torques", "constant_step", "default_chunk_size")
        }
    )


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
    shortcut for this object; giving both is refused. Resolved, the tolerances are array
    leaves, so that rollouts that differ only in them (a convergence study) share one
    compilation; the step budget is static, as it sizes the solver's loop.
    """

    solver: diffrax.AbstractSolver | None = None
    rtol: float | Array | None = None
    atol: float | Array | None = None
    max_steps: int | None = eqx.field(static=True, default=None)
    adjoint: diffrax.AbstractAdjoint | None = None
    dt0: float | Array | None = None

    @property
    def is_implicit(self) -> bool:
        return isinstance(self.solver, diffrax.AbstractImplicitSolver)


SOLVE_FIELDS = ("solver", "rtol", "atol", "max_steps", "adjoint", "dt0")


def solve_options(options: SolveOptions | None = None, **shortcuts) -> SolveOptions:
    """`options`, or the `SolveOptions` that the keyword shortcuts (`solver`, `rtol`,
    `atol`, `max_steps`, `adjoint`, `dt0`; None for not given) describe.

    **Raises:** `TypeError` for `options` that is not a `SolveOptions`, for an unknown
    shortcut, and for shortcuts given beside `options` (naming them).
    """
    unknown = set(shortcuts) - set(SOLVE_FIELDS)
    if unknown:
        raise TypeError(f"unknown solve options: {', '.join(sorted(unknown))}")
    given = {name: value for name, value in shortcuts.items() if value is not None}
    if options is None:
        return SolveOptions(**given)
    if not isinstance(options, SolveOptions):
        raise TypeError(f"options must be a jaxsnake.SolveOptions, got {type(options).__name__}")
    if given:
        raise TypeError(
            "give the solve options either as options= or as keywords, not both: got "
            f"options and {', '.join(given)}"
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
    needs.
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
    adjoint = diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint
    if not isinstance(adjoint, diffrax.AbstractAdjoint):
        raise TypeError(f"adjoint must be a Diffrax adjoint, got {type(adjoint).__name__}")
    max_steps = DEFAULT_MAX_STEPS if max_steps is None else as_count("max_steps", max_steps)
    if engine_layout(solver).constant_step is not None and horizon is not None:
        # A constant step: the step count is known, and the budget covers it.
        max_steps = max(max_steps, _constant_steps(horizon, dt0, engine_layout(solver).constant_step))
    if dt0 is not None:
        # Checked, not converted: a number given stays a number (static under `jit`).
        checked = as_float_array("dt0", dt0)
        check_scalar("dt0", checked)
        check_positive("dt0", checked)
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


def check_robot(robot) -> SnakeRobot:
    """`robot`, or TypeError if it is not a `SnakeRobot`."""
    if not isinstance(robot, SnakeRobot):
        raise TypeError(f"robot must be a jaxsnake SnakeRobot, got {type(robot).__name__}")
    return robot


def check_controller(controller) -> AbstractController:
    """`controller`, or TypeError if it is not a jaxsnake controller."""
    if not isinstance(controller, AbstractController):
        raise TypeError(
            "controller must be a jaxsnake controller such as LinearisingPD, "
            f"got {type(controller).__name__}"
        )
    return controller


def check_times(t0, t1, ts):
    """Validate the horizon and the save times; returns `(t0, t1, ts)` as arrays.

    `ts` defaults to `(t1,)`.
    """
    t1 = as_float_array("t1", t1)
    t0 = as_float_array("t0", t0)
    for name, value in (("t0", t0), ("t1", t1)):
        check_scalar(name, value)
        check_finite(name, value)
    if not isinstance(t1, jax.core.Tracer) and not isinstance(t0, jax.core.Tracer):
        if not np.all(np.asarray(t1) > np.asarray(t0)):
            raise ValueError(f"t1 must be greater than t0 = {float(t0)}, got {float(t1)}")
    ts = jnp.reshape(t1, (1,)) if ts is None else as_float_array("ts", ts)
    if ts.ndim != 1 or ts.shape[0] == 0:
        raise ValueError(f"ts must be a non-empty 1-d array of save times, got shape {ts.shape}")
    check_finite("ts", ts)
    if not any(isinstance(a, jax.core.Tracer) for a in (ts, t0, t1)):
        ts_np = np.asarray(ts)
        if np.any(np.diff(ts_np) < 0):
            raise ValueError("ts must be non-decreasing")
        if ts_np[0] < float(t0) or ts_np[-1] > float(t1):
            raise ValueError(f"ts must lie in [t0, t1] = [{float(t0)}, {float(t1)}]")
    return t0, t1, ts


def as_initial_states(robot: SnakeRobot, x0) -> Array:
    """`x0` as a float array of one state `(2N+4,)` or a batch `(B, 2N+4)`; `TypeError` or
    `ValueError` naming `x0` otherwise. The length of a state is checked with the batch
    (`jaxsnake._parameters.batched_parameters`), its values by `initial_state`."""
    x0 = as_float_array("x0", x0)
    if x0.ndim not in (1, 2):
        size = robot.state_size
        raise ValueError(
            f"x0 must have shape ({size},) or (B, {size}) (the state "
            f"[theta, p, theta_dot, p_dot]), got shape {x0.shape}"
        )
    return x0


def initial_state(robot: SnakeRobot, x0, dtype) -> Array:
    """`x0` checked, or the robot at rest, straight along the x axis, with its CM at the origin."""
    n = robot.n_links
    if x0 is None:
        return jnp.zeros(2 * n + 4, dtype)
    x0 = check_shape(
        "x0",
        as_float_array("x0", x0),
        (2 * n + 4,),
        f"the state [theta, p, theta_dot, p_dot] of N={n}",
    )
    check_finite("x0", x0)
    return x0


# ----------------------------------------------------------------------------------------
# Batch axes
# ----------------------------------------------------------------------------------------


def add_batch_axis(tree):
    """Every array leaf of `tree` with a leading batch axis of size 1."""
    return jax.tree_util.tree_map(lambda a: a[None] if eqx.is_array(a) else a, tree)


def drop_batch_axis(tree):
    """Every array leaf of `tree` without its leading batch axis (the first rollout)."""
    return jax.tree_util.tree_map(lambda a: a[0] if eqx.is_array(a) else a, tree)


def broadcast_batch_axis(tree, batch: int):
    """Every array leaf of `tree` repeated along a new leading batch axis of size `batch`."""
    return jax.tree_util.tree_map(
        lambda a: jnp.broadcast_to(a, (batch,) + jnp.shape(a)) if eqx.is_array(a) else a, tree
    )


# ----------------------------------------------------------------------------------------
# The closed loop
# ----------------------------------------------------------------------------------------


def _closed_loop(robot, gait, controller, t, x):
    """(x_dot, u, power, |power|) at time t: of one rollout, or of a batch in the
    batch-minor layout (batch axes trailing) when the gait and controller allow it."""
    reference = gait.reference(t, robot, x)
    x_dot, u = controller.closed_loop(robot, x, reference)
    _, phi_dot = joint_state(robot, x)
    power = u * phi_dot
    return x_dot, u, jnp.sum(power, axis=0), jnp.sum(jnp.abs(power), axis=0)


_MAPPED = eqx.if_array(0)
_per_rollout = eqx.filter_vmap(_closed_loop, in_axes=(_MAPPED, _MAPPED, _MAPPED, None, 0))


def _is_batch_minor(robot, gait, controller, batch: int) -> bool:
    # A single rollout (`simulate`, or each rollout of the per-rollout engine, which is
    # then mapped with `jax.vmap`) is evaluated as a vector: under an outer vmap that is
    # the faster layout.
    return (
        batch > 1
        and supports_batch_minor(gait)
        and supports_batch_minor(controller)
        and supports_batch_minor(robot.friction)
    )


def _vector_field(t, y, args):
    # Module level, so that diffeqsolve's compilation cache recognises it across calls.
    # y is batch-minor, (2N+6, B): the state of (2.35) and the two work quadratures.
    robot, gait, controller = args
    size = 2 * robot.n_links + 4
    if _is_batch_minor(robot, gait, controller, y.shape[1]):
        x_dot, _, power, absolute_power = _closed_loop(robot, gait, controller, t, y[:size])
    else:
        x_dot, _, power, absolute_power = _per_rollout(robot, gait, controller, t, y[:size].T)
        x_dot = x_dot.T
    # What a solver carries besides (the contact impulses, the torques it declares in its
    # `EngineLayout`) is set by its own step, never by this field.
    rest = jnp.zeros((y.shape[0] - size - 2,) + power.shape, y.dtype)
    return jnp.concatenate([x_dot, power[None], absolute_power[None], rest], axis=0)


def _batch_rms_max(error: Array) -> Array:
    # The largest of the rollouts' own RMS norms: a step is accepted when every rollout
    # meets the tolerance. The last component, the absolute-work quadrature, is left out:
    # its integrand |u_i phi_dot_i| has a kink wherever a joint's power changes sign, where
    # an embedded error estimate is meaningless, and it feeds nothing back into the state.
    # Counted in, it made the solver reject steps at every kink, many times over, with no
    # gain in the quadrature's accuracy (measured in the tests instead).
    return jnp.max(jnp.sqrt(jnp.mean(error[:-1] ** 2, axis=0)))


# ----------------------------------------------------------------------------------------
# Integration
# ----------------------------------------------------------------------------------------


def _torques_at_save_times(robot, gait, controller, ts, xs):
    """The joint torques of one rollout at its save times, shape `(T, N-1)`.

    Vectorised over the save times for a small robot; for a large one (more than
    `DENSE_PRODUCT_MAX_LINKS` links) one save time after another, so that the working
    memory is that of one evaluation of the closed loop, O(N), not of T at once.
    """
    torque = lambda t, x: _closed_loop(robot, gait, controller, t, x)[1]
    if robot.n_links <= DENSE_PRODUCT_MAX_LINKS:
        return jax.vmap(torque)(ts, xs)
    return jax.lax.map(lambda time_and_state: torque(*time_and_state), (ts, xs))


def integrate(
    robot: SnakeRobot,
    gait: AbstractGait,
    controller: AbstractController,
    x0: Float[Array, "B 2*n+4"],
    t0,
    t1,
    ts: Float[Array, " T"],
    options: SolveOptions,
    *,
    throw: bool,
) -> Trajectory:
    """Integrate B rollouts as one system; every array leaf of robot, gait and controller
    leads with B. Returns a batched `Trajectory`.

    With `throw`, a failed solve raises (`simulate`); otherwise it is reported in
    `Trajectory.success` (`sweep`, the optimisers).
    """
    size = 2 * robot.n_links + 4
    dtype = x0.dtype
    # Batch-minor, (2N+6, B): every component's rollouts lie contiguous in memory, so that
    # the vector field and the solver's stage arithmetic run as dense vector operations.
    # Then the two work quadratures, and under obstacles the contact impulses.
    impulses = contact_impulse_size(robot)
    layout = engine_layout(options.solver)
    # A solver that carries the torques starts from the closed loop's at x0 (under
    # MoreauTimeStepping they know the forces that hold stuck links and press on obstacles).
    torques0 = (
        [
            eqx.filter_vmap(_torques_at_save_times, in_axes=(_MAPPED, _MAPPED, _MAPPED, None, 0))(
                robot, gait, controller, jnp.reshape(t0, (1,)), x0[:, None]
            )[:, 0]
        ]
        if layout.carries_torques
        else []
    )
    y0 = jnp.concatenate([x0, jnp.zeros((x0.shape[0], 2 + impulses), dtype)] + torques0, axis=1).T
    dt0, max_steps = options.dt0, options.max_steps
    if layout.constant_step is not None:
        step_control = diffrax.ConstantStepSize()
        dt0 = layout.constant_step if dt0 is None else dt0
        max_steps = max(max_steps, _constant_steps((t0, t1), dt0, layout.constant_step))
    else:
        step_control = diffrax.PIDController(
            rtol=options.rtol,
            atol=options.atol,
            norm=_batch_rms_max,
            dtmin=MIN_STEP_FRACTION * (t1 - t0),
            force_dtmin=False,
        )
    solution = diffrax.diffeqsolve(
        diffrax.ODETerm(_vector_field),
        options.solver,
        t0=t0,
        t1=t1,
        dt0=dt0,
        y0=y0,
        args=(robot, gait, controller),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=step_control,
        max_steps=max_steps,
        adjoint=options.adjoint,
        throw=throw,
    )
    ys = jnp.transpose(solution.ys, (2, 0, 1))  # (T, size + 2, B) -> (B, T, size + 2)
    xs = ys[..., :size]
    finite = jnp.all(jnp.isfinite(ys), axis=(1, 2))
    success = finite & (solution.result == diffrax.RESULTS.successful)
    if layout.carries_torques:
        us = ys[..., ys.shape[-1] - (robot.n_links - 1) :]
    else:
        us = eqx.filter_vmap(_torques_at_save_times, in_axes=(_MAPPED, _MAPPED, _MAPPED, None, 0))(
            robot, gait, controller, ts, xs
        )
    period = gait.period
    batch = x0.shape[0]
    period = (
        jnp.full((batch,), jnp.nan, dtype) if period is None else jnp.broadcast_to(period, (batch,))
    )
    return Trajectory(
        ts=jnp.broadcast_to(ts, (batch, ts.shape[0])),
        x=xs,
        u=us,
        work=ys[..., size],
        absolute_work=ys[..., size + 1],
        period=period,
        success=success,
        robot=robot,
        num_steps=jnp.broadcast_to(solution.stats["num_steps"], (batch,)),
        contact_impulse=_contact_impulses(robot, ys[..., size + 2 : size + 2 + impulses]),
    )


def _contact_impulses(robot, impulses):
    """`(B, T, 2 K N)` accumulated in the state -> `(B, T, N, K, 2)`."""
    k = 0 if robot.environment is None else robot.environment.n_obstacles
    n = robot.n_links
    impulses = impulses.reshape(impulses.shape[:2] + (2, k, n))
    return jnp.moveaxis(impulses, (2, 3, 4), (4, 3, 2))


def integrate_single(
    robot: SnakeRobot,
    gait: AbstractGait,
    controller: AbstractController,
    x0: Float[Array, " 2*n+4"],
    t0,
    t1,
    ts: Float[Array, " T"],
    options: SolveOptions,
    *,
    throw: bool,
) -> Trajectory:
    """Integrate one rollout (unbatched leaves) with `integrate`; an unbatched `Trajectory`."""
    batched = integrate(
        add_batch_axis(robot),
        add_batch_axis(gait),
        add_batch_axis(controller),
        x0[None],
        t0,
        t1,
        ts,
        options,
        throw=throw,
    )
    return drop_batch_axis(batched)
