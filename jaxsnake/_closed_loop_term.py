r"""The closed loop of a robot, its gait and its controller as a Diffrax term, with the
state that the engine integrates.

`ClosedLoopTerm` is what `jaxsnake._engine.integrate` passes to `diffrax.diffeqsolve`, and
what every solver of the engine steps: a Diffrax solver through `vf`, as any
`diffrax.ODETerm`; jaxsnake's own solvers (`MoreauTimeStepping`, `ClosedLoopRosenbrock`)
through its `robot`, `gait` and `controller` and its layout of the state, which they
name as their `term_structure`.

**The state.** Batch-minor, `(rows, B)`: every component's rollouts lie contiguous in
memory, so that the vector field and the solver's stage arithmetic run as dense vector
operations. Its rows, in order:

- the state of (2.35), $(\theta, \mathbf p, \dot\theta, \dot{\mathbf p})$, $2N + 4$;
- the two work quadratures $\int\mathbf u^T\dot\phi\,dt$ and
  $\int\sum_i|u_i\dot\phi_i|\,dt$;
- among obstacles, the contact impulse quadratures, $2KN$ for $K$ obstacles
  (`contact_impulse_size`);
- where the solver carries them (`EngineLayout.carries_torques`), the joint torques of
  its last step, $N - 1$.

The vector field gives the closed loop's rates for the first two parts and zero for the
rest: what a solver carries besides is set by its own step, never by the field.
"""

from __future__ import annotations

from typing import NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array

from ._schema import supports_batch_minor
from .control import AbstractController, joint_state
from .gaits import AbstractGait
from .kinematics import DENSE_PRODUCT_MAX_LINKS
from .robot import SnakeRobot

__all__ = [
    "ClosedLoopTerm",
    "EngineState",
    "closed_loop_of",
    "contact_impulse_size",
    "torques_at",
]


def contact_impulse_size(robot: SnakeRobot) -> int:
    """The entries of the engine's state that accumulate the contact impulses: (x, y) per
    obstacle and link, 2 K N (0 without obstacles)."""
    if not robot.has_obstacles:
        return 0
    return 2 * robot.environment.n_obstacles * robot.n_links


# ----------------------------------------------------------------------------------------
# The closed loop
# ----------------------------------------------------------------------------------------


@eqx.filter_jit
def _closed_loop(robot, gait, controller, t, x):
    """(x_dot, u, power, |power|) at time t: of one rollout, or of a batch in the
    batch-minor layout (batch axes trailing) when the gait and controller allow it.

    Compiled as a function of its own: a rollout evaluates the closed loop at several
    places (the initial step's choice, the solver's stages, the torques at the save times),
    and JAX then traces it once per shape rather than at each of them; XLA inlines it, so the
    program it runs is the same.
    """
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


def _torques_of_one(robot, gait, controller, ts, xs):
    # Vectorised over the save times for a small robot; for a large one one save time
    # after another, so that the working memory is that of one evaluation, O(N).
    torque = lambda t, x: _closed_loop(robot, gait, controller, t, x)[1]
    if robot.n_links <= DENSE_PRODUCT_MAX_LINKS:
        return jax.vmap(torque)(ts, xs)
    return jax.lax.map(lambda time_and_state: torque(*time_and_state), (ts, xs))


def torques_at(robot, gait, controller, ts, xs) -> Array:
    """The closed loop's joint torques of B rollouts at the times `ts` `(T,)`, from their
    states `xs` `(B, T, 2N+4)`; shape `(B, T, N-1)`. Every array leaf of the models leads
    with B.

    Vectorised over the times for a small robot; for a large one (more than
    `DENSE_PRODUCT_MAX_LINKS` links) one time after another, so that the working memory
    is that of one evaluation of the closed loop, O(N), not of T at once.
    """
    per_rollout = eqx.filter_vmap(_torques_of_one, in_axes=(_MAPPED, _MAPPED, _MAPPED, None, 0))
    return per_rollout(robot, gait, controller, ts, xs)


# ----------------------------------------------------------------------------------------
# The term
# ----------------------------------------------------------------------------------------


class EngineState(NamedTuple):
    """The parts of the engine's state, each with the state's trailing axes: `x` `(2N+4,
    ...)`, `work` and `absolute_work` `(...)`, `contact_impulse` `(I, ...)` (I = 0 without
    obstacles) and `u` `(N-1, ...)`, or None where the term does not carry the torques."""

    x: Array
    work: Array
    absolute_work: Array
    contact_impulse: Array
    u: Array | None


class _ClosedLoopField(eqx.Module):
    """The vector field of `ClosedLoopTerm`: the closed loop's rates (2.35) and powers,
    zero for what a solver carries besides."""

    robot: SnakeRobot
    gait: AbstractGait
    controller: AbstractController
    carries_torques: bool = eqx.field(static=True)

    @property
    def rows(self) -> int:
        n = self.robot.n_links
        torques = n - 1 if self.carries_torques else 0
        return 2 * n + 6 + contact_impulse_size(self.robot) + torques

    def __call__(self, t, y, args):
        del args
        robot, gait, controller = self.robot, self.gait, self.controller
        size = robot.state_size
        x = y[:size]
        if _is_batch_minor(robot, gait, controller, y.shape[1]):
            x_dot, _, power, absolute_power = _closed_loop(robot, gait, controller, t, x)
        else:
            x_dot, _, power, absolute_power = _per_rollout(robot, gait, controller, t, x.T)
            x_dot = x_dot.T
        rest = jnp.zeros((self.rows - size - 2,) + power.shape, y.dtype)
        return jnp.concatenate([x_dot, power[None], absolute_power[None], rest], axis=0)


class ClosedLoopTerm(diffrax.ODETerm):
    r"""The closed loop (2.35) of B rollouts of a robot, its gait and its controller, as a
    Diffrax term over the engine's batch-minor state (see `jaxsnake._closed_loop_term`
    for its rows).

    It is a `diffrax.ODETerm`, so that any Diffrax solver steps it; jaxsnake's solvers read
    the models and the state's parts from it (`split`, `join`) and name it as their
    `term_structure`, so that Diffrax refuses them any other term.

    **Arguments:**

    - `robot`, `gait`, `controller`: the models, every array leaf leading with the batch B.
    - `carries_torques`: whether the state carries the joint torques of the last step (set
      by the solver's own step; see `EngineLayout`).
    """

    def __init__(
        self,
        robot: SnakeRobot,
        gait: AbstractGait,
        controller: AbstractController,
        *,
        carries_torques: bool = False,
    ):
        self.vector_field = _ClosedLoopField(robot, gait, controller, bool(carries_torques))

    @property
    def robot(self) -> SnakeRobot:
        return self.vector_field.robot

    @property
    def gait(self) -> AbstractGait:
        return self.vector_field.gait

    @property
    def controller(self) -> AbstractController:
        return self.vector_field.controller

    @property
    def rows(self) -> int:
        """The rows of the state."""
        return self.vector_field.rows

    @property
    def carries_torques(self) -> bool:
        return self.vector_field.carries_torques

    def initial_state(self, t0, x0: Array) -> Array:
        """The state `(rows, B)` at `t0` of the rollouts' states `x0` `(B, 2N+4)`: no work
        and no impulse yet, and where the term carries them the closed loop's torques at
        `x0` (under `MoreauTimeStepping` they know the forces that hold stuck links and
        press on obstacles)."""
        batch = x0.shape[0]
        zeros = jnp.zeros((batch, 2 + contact_impulse_size(self.robot)), x0.dtype)
        parts = [x0, zeros]
        if self.carries_torques:
            times = jnp.reshape(t0, (1,))
            parts.append(
                torques_at(self.robot, self.gait, self.controller, times, x0[:, None])[:, 0]
            )
        return jnp.concatenate(parts, axis=1).T

    def split(self, y: Array) -> EngineState:
        """The parts of a state `y` `(rows, ...)`, along its first axis."""
        size = self.robot.state_size
        impulses = contact_impulse_size(self.robot)
        end = size + 2 + impulses
        return EngineState(
            x=y[:size],
            work=y[size],
            absolute_work=y[size + 1],
            contact_impulse=y[size + 2 : end],
            u=y[end:] if self.carries_torques else None,
        )

    def join(self, x, work, absolute_work, contact_impulse, u) -> Array:
        """The state of the given parts (as `split` returns them); `u` is dropped where the
        term does not carry the torques."""
        parts = [x, work[None], absolute_work[None], contact_impulse]
        return jnp.concatenate(parts + ([u] if self.carries_torques else []), axis=0)


def closed_loop_of(terms) -> ClosedLoopTerm:
    """The `ClosedLoopTerm` inside the terms that Diffrax hands a solver's methods: Diffrax
    wraps the term it was given (in the direction of integration, and under some adjoints
    in the adjoint's own term), each wrapper holding the term it wraps as `term`.

    **Raises:** `TypeError` if there is none.
    """
    term = terms
    while not isinstance(term, ClosedLoopTerm):
        inner = getattr(term, "term", None)
        if inner is None:
            raise TypeError(
                "the solver steps jaxsnake's closed loop, a jaxsnake.ClosedLoopTerm; got "
                f"{type(terms).__name__}"
            )
        term = inner
    return term
