r"""Rollouts of the closed loop, stepped with Diffrax.

One engine serves `simulate` (one rollout) and `jaxsnake.sweep` (many): the rollouts of a
batch are integrated together as one system whose adaptive step is accepted only when every
rollout's own error norm is within tolerance. Each rollout is then integrated at least as
accurately as it would be alone, and the batch runs as dense array arithmetic instead of
the masked while loop that `jax.vmap` of an adaptive solver becomes.

Alongside the state of (2.35) the engine integrates two actuator-energy quadratures,
$\int \mathbf u^T\dot\phi\,dt$ and $\int \sum_i |u_i\dot\phi_i|\,dt$, so energies and mean
powers over any window come from the solver's own steps. The net work is held to the
solver's tolerance. The absolute work is not: its integrand has a kink wherever a joint's
power changes sign, so it is left out of the step-size control, and on the benchmark
workload it is accurate to 5e-4 of its value over a whole rollout and 8e-4 over its second
half (the tests hold it to 2e-3).
"""

from __future__ import annotations

import functools

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ._checks import as_float_array, check_shape
from .control import AbstractController, LinearisingPD, joint_state
from .dynamics import constraint_forces as _constraint_forces
from .friction import CoulombFriction, DirectionalCoulombFriction, ViscousFriction
from .gaits import AbstractGait, EelLike, LateralUndulation, as_gait
from .kinematics import forward_velocity as _forward_velocity
from .kinematics import heading as _heading
from .kinematics import link_positions as _link_positions
from .robot import SnakeRobot

__all__ = ["Trajectory", "simulate", "default_solver", "integrate", "STANDARD_GRAVITY"]

STANDARD_GRAVITY = 9.81
DEFAULT_MAX_STEPS = 65536
MIN_STEP_FRACTION = 1e-12


def _batchable(method):
    """Let a per-rollout `Trajectory` method run on a batch by mapping over its leading axis."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        if self.x.ndim == 3:
            return jax.vmap(lambda trajectory: method(trajectory, *args, **kwargs))(self)
        return method(self, *args, **kwargs)

    return wrapper


class Trajectory(eqx.Module):
    r"""A rollout: the state of (2.35) and the joint torques at the save times.

    From `jaxsnake.sweep`, every array leads with the batch axis B (and `robot`'s leaves do
    too); every method then returns one value per rollout.

    **Fields:**

    - `ts`: save times, shape `(T,)`.
    - `x`: states $[\theta, \mathbf p, \dot\theta, \dot{\mathbf p}]$, shape `(T, 2N+4)`.
    - `u`: joint torques, shape `(T, N-1)`.
    - `work`: actuator work $\int_{t_0}^{t}\mathbf u^T\dot\phi\,ds$ (J), shape `(T,)`.
    - `absolute_work`: $\int_{t_0}^{t}\sum_i|u_i\dot\phi_i|\,ds$ (J), shape `(T,)`, the energy
      drawn by actuators that cannot regenerate; a quadrature outside the step-size
      control, accurate to about 1e-3 of its value (see the module documentation).
    - `period`: the gait period $2\pi/\omega$ (s), NaN for a gait without one.
    - `success`: whether the solver reached `t1` with a finite state.
    - `robot`: the robot simulated.
    """

    ts: Float[Array, "*batch T"]
    x: Float[Array, "*batch T 2*n+4"]
    u: Float[Array, "*batch T n-1"]
    work: Float[Array, "*batch T"]
    absolute_work: Float[Array, "*batch T"]
    period: Float[Array, "*batch"]
    success: Bool[Array, "*batch"]
    robot: SnakeRobot
    num_steps: Array

    @property
    def n_links(self) -> int:
        return self.robot.n_links

    @property
    def theta(self) -> Array:
        """Link angles, shape `(T, N)`."""
        return self.x[..., : self.n_links]

    @property
    def position(self) -> Array:
        """CM position $\\mathbf p$, shape `(T, 2)`."""
        return self.x[..., self.n_links : self.n_links + 2]

    @property
    def velocity(self) -> Array:
        """CM velocity $\\dot{\\mathbf p}$, shape `(T, 2)`."""
        return self.x[..., -2:]

    @_batchable
    def joint_angles(self) -> tuple[Array, Array]:
        r"""Joint angles and rates $(\phi, \dot\phi)$ (2.1), each of shape `(T, N-1)`."""
        return jax.vmap(lambda x: joint_state(self.robot, x))(self.x)

    @_batchable
    def link_positions(self) -> tuple[Array, Array]:
        """Link CM positions (2.11), `(X, Y)`, each of shape `(T, N)`."""
        return jax.vmap(lambda x: _link_positions(self.robot, x))(self.x)

    @_batchable
    def heading(self) -> Array:
        """Heading $\\bar\\theta$ (2.2), shape `(T,)`."""
        return jax.vmap(lambda x: _heading(self.robot, x))(self.x)

    @_batchable
    def forward_velocity(self) -> Array:
        """Forward velocity $\\bar v_t$ (2.5), shape `(T,)`."""
        return jax.vmap(lambda x: _forward_velocity(self.robot, x))(self.x)

    @_batchable
    def constraint_forces(self) -> tuple[Array, Array]:
        """Joint constraint forces (2.32), `(h_x, h_y)`, each of shape `(T, N-1)`."""
        return jax.vmap(lambda x, u: _constraint_forces(self.robot, x, u))(self.x, self.u)

    def _at(self, values: Array, t) -> Array:
        # Linear interpolation between save times; exact when t is a save time.
        return jnp.interp(t, self.ts, values)

    def _window(self, t_start, t_end, periods):
        t_end = self.ts[-1] if t_end is None else t_end
        if t_start is None:
            t_start = self.ts[0] if periods is None else t_end - periods * self.period
        return t_start, t_end

    @_batchable
    def displacement(self, t_start=None, t_end=None, *, periods=None) -> Array:
        r"""CM displacement $\mathbf p(t_{end}) - \mathbf p(t_{start})$, shape `(2,)`.

        The window defaults to the whole rollout, or to the last `periods` gait periods.
        Window ends that are not save times are interpolated linearly between save times.
        """
        t_start, t_end = self._window(t_start, t_end, periods)
        p = self.position
        return jnp.stack([self._at(p[:, k], t_end) - self._at(p[:, k], t_start) for k in (0, 1)])

    @_batchable
    def average_speed(self, t_start=None, t_end=None, *, periods=None) -> Array:
        r"""Mean CM speed over a window, $|\mathbf p(t_{end}) - \mathbf p(t_{start})| / (t_{end} - t_{start})$."""
        t_start, t_end = self._window(t_start, t_end, periods)
        return jnp.linalg.norm(self.displacement(t_start, t_end)) / (t_end - t_start)

    @_batchable
    def average_forward_velocity(self, periods=1, t_end=None, *, t_start=None) -> Array:
        r"""Average forward velocity over the last `periods` gait periods before `t_end`
        (default the last save time), or over `[t_start, t_end]` when `t_start` is given.

        The CM displacement over the window projected on its mean heading, divided by the
        window's length: the time average of $\bar v_t$ (2.5) when the heading is steady.
        Save times should include the window's start (or be dense).
        """
        t_start, t_end = self._window(t_start, t_end, periods)
        theta_bar = self.heading()
        mean_heading = 0.5 * (self._at(theta_bar, t_start) + self._at(theta_bar, t_end))
        d = self.displacement(t_start, t_end)
        return (d[0] * jnp.cos(mean_heading) + d[1] * jnp.sin(mean_heading)) / (t_end - t_start)

    @_batchable
    def actuator_energy(self, t_start=None, t_end=None, *, absolute=True) -> Array:
        r"""Actuator energy over a window (J): $\int\sum_i|u_i\dot\phi_i|\,dt$, or the net work
        $\int\mathbf u^T\dot\phi\,dt$ with `absolute=False`."""
        t_start, t_end = self._window(t_start, t_end, None)
        work = self.absolute_work if absolute else self.work
        return self._at(work, t_end) - self._at(work, t_start)

    @_batchable
    def mean_power(self, t_start=None, t_end=None, *, absolute=True) -> Array:
        """Mean actuator power over a window (W), absolute by default (see `actuator_energy`)."""
        t_start, t_end = self._window(t_start, t_end, None)
        return self.actuator_energy(t_start, t_end, absolute=absolute) / (t_end - t_start)

    @_batchable
    def cost_of_transport(self, t_start=None, t_end=None, *, gravity=STANDARD_GRAVITY) -> Array:
        r"""Dimensionless cost of transport $E / (Nmg\,d)$ over a window: absolute actuator
        energy per weight and CM distance travelled."""
        t_start, t_end = self._window(t_start, t_end, None)
        distance = jnp.linalg.norm(self.displacement(t_start, t_end))
        return self.actuator_energy(t_start, t_end) / (self.robot.total_mass * gravity * distance)


def default_solver(robot: SnakeRobot, controller: AbstractController) -> diffrax.AbstractSolver:
    r"""The solver `simulate` and `jaxsnake.sweep` use when none is given.

    The rule, measured on the benchmark workload (`benchmarks/throughput.py`):

    - `diffrax.Kvaerno5` (implicit, L-stable, 5th order) when the controller sets the
      torques directly (`TorquePD`, `controller.is_stiff`): its gains act on the small
      link inertia $J = ml^2/3$, which makes the closed loop stiff.
    - `diffrax.Tsit5` (explicit, 5th order) for Coulomb friction. Smoothed Coulomb friction
      is stiff near zero slip (slope $mg\mu/\varepsilon$), so an explicit solver's step is
      bounded by stability, and Tsit5 takes such steps with fewer evaluations than an
      8th-order method (on the workload with $\varepsilon$ = 1e-3 m/s it cost two thirds
      of Dopri8). Its stiff region is also where the force bends sharply, so an implicit
      solver must take small steps there as well: Kvaerno5 took 2.6 times fewer steps than
      Tsit5 and, rollout by rollout with its Newton iterations, cost 88 times more. For
      much smaller $\varepsilon$ pass `solver=diffrax.Kvaerno5()`.
    - `diffrax.Dopri8` (explicit, 8th order) otherwise: the closed loop under viscous
      friction is smooth, and at the default tolerances Dopri8 takes 2.7 times fewer steps
      than Tsit5, costs 0.8 times as much and is several times more accurate.
    """
    if controller.is_stiff:
        return diffrax.Kvaerno5()
    if isinstance(robot.friction, (CoulombFriction, DirectionalCoulombFriction)):
        return diffrax.Tsit5()
    return diffrax.Dopri8()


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

# The gaits, controllers and friction laws whose closed loop is written for trailing batch
# axes (elementwise, with sums and products along the link axis only). For them the engine
# evaluates a batch directly in its batch-minor layout; anything else (a subclass, a gait
# given as a function, HeadingControl, TorquePD, a user's friction law) is mapped over the
# rollouts with `jax.vmap`, which gives the same numbers more slowly.
_BATCH_MINOR_GAITS = (LateralUndulation, EelLike)
_BATCH_MINOR_CONTROLLERS = (LinearisingPD,)
_BATCH_MINOR_FRICTION = (ViscousFriction, CoulombFriction, DirectionalCoulombFriction)


def _is_batch_minor(robot, gait, controller, batch: int) -> bool:
    # A single rollout (`simulate`, or each rollout of the per-rollout engine, which is
    # then mapped with `jax.vmap`) is evaluated as a vector: under an outer vmap that is
    # the faster layout.
    return (
        batch > 1
        and type(gait) in _BATCH_MINOR_GAITS
        and type(controller) in _BATCH_MINOR_CONTROLLERS
        and type(robot.friction) in _BATCH_MINOR_FRICTION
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
    return jnp.concatenate([x_dot, power[None], absolute_power[None]], axis=0)


def _batch_rms_max(error: Array) -> Array:
    # The largest of the rollouts' own RMS norms: a step is accepted when every rollout
    # meets the tolerance. The last component, the absolute-work quadrature, is left out:
    # its integrand |u_i phi_dot_i| has a kink wherever a joint's power changes sign, where
    # an embedded error estimate is meaningless, and it feeds nothing back into the state.
    # Counted in, it made the solver reject steps at every kink (on the benchmark workload,
    # 256 rollouts as one system: 402 steps against 244 with Tsit5, 1002 against 84 with
    # Dopri8), while Tsit5's quadrature came out no more accurate (1.4e-4 either way);
    # its accuracy is measured in the tests instead.
    return jnp.max(jnp.sqrt(jnp.mean(error[:-1] ** 2, axis=0)))


def integrate(
    robot: SnakeRobot,
    gait: AbstractGait,
    controller: AbstractController,
    x0: Float[Array, "B 2*n+4"],
    t0,
    t1,
    ts: Float[Array, " T"],
    *,
    solver: diffrax.AbstractSolver,
    rtol: float,
    atol: float,
    max_steps: int,
    adjoint: diffrax.AbstractAdjoint,
    throw: bool,
    dt0=None,
) -> Trajectory:
    """Integrate B rollouts as one system; every leaf of robot, gait, controller leads with B.

    The shared engine of `simulate` and `jaxsnake.sweep`. Returns a batched `Trajectory`.
    """
    size = 2 * robot.n_links + 4
    dtype = x0.dtype
    # Batch-minor, (2N+6, B): every component's rollouts lie contiguous in memory, so that
    # the vector field and the solver's stage arithmetic run as dense vector operations.
    y0 = jnp.concatenate([x0, jnp.zeros((x0.shape[0], 2), dtype)], axis=1).T
    # dtmin: a step rejected down to a negligible fraction of the horizon means the vector
    # field is not finite or the problem is singular; fail then instead of spinning
    # through the whole step budget.
    controller_pid = diffrax.PIDController(
        rtol=rtol,
        atol=atol,
        norm=_batch_rms_max,
        dtmin=MIN_STEP_FRACTION * (t1 - t0),
        force_dtmin=False,
    )
    solution = diffrax.diffeqsolve(
        diffrax.ODETerm(_vector_field),
        solver,
        t0=t0,
        t1=t1,
        dt0=dt0,
        y0=y0,
        args=(robot, gait, controller),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=controller_pid,
        max_steps=max_steps,
        adjoint=adjoint,
        throw=throw,
    )
    ys = jnp.transpose(solution.ys, (2, 0, 1))  # (T, size + 2, B) -> (B, T, size + 2)
    xs = ys[..., :size]
    finite = jnp.all(jnp.isfinite(ys), axis=(1, 2))
    success = finite & (solution.result == diffrax.RESULTS.successful)
    us = eqx.filter_vmap(
        lambda r, g, c, x: jax.vmap(lambda t, xt: _closed_loop(r, g, c, t, xt)[1])(ts, x),
        in_axes=(_MAPPED, _MAPPED, _MAPPED, 0),
    )(robot, gait, controller, xs)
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
    )


def check_times(t0, t1, ts):
    """Validate the horizon and the save times; returns `(t0, t1, ts)` as arrays."""
    t1 = as_float_array("t1", t1)
    t0 = as_float_array("t0", t0)
    if not isinstance(t1, jax.core.Tracer) and not isinstance(t0, jax.core.Tracer):
        if not np.all(np.asarray(t1) > np.asarray(t0)):
            raise ValueError(f"t1 must be greater than t0 = {float(t0)}, got {float(t1)}")
    ts = jnp.reshape(t1, (1,)) if ts is None else as_float_array("ts", ts)
    if ts.ndim != 1 or ts.shape[0] == 0:
        raise ValueError(f"ts must be a non-empty 1-d array of save times, got shape {ts.shape}")
    if not any(isinstance(a, jax.core.Tracer) for a in (ts, t0, t1)):
        ts_np = np.asarray(ts)
        if np.any(np.diff(ts_np) < 0):
            raise ValueError("ts must be non-decreasing")
        if ts_np[0] < float(t0) or ts_np[-1] > float(t1):
            raise ValueError(f"ts must lie in [t0, t1] = [{float(t0)}, {float(t1)}]")
    return t0, t1, ts


def initial_state(robot: SnakeRobot, x0, dtype) -> Array:
    """`x0` checked, or the robot at rest, straight along the x axis, with its CM at the origin."""
    n = robot.n_links
    if x0 is None:
        return jnp.zeros(2 * n + 4, dtype)
    return check_shape("x0", x0, (2 * n + 4,), f"the state [theta, p, theta_dot, p_dot] of N={n}")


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
    rtol: float = 1e-6,
    atol: float = 1e-8,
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
    gait = as_gait(gait)
    if not isinstance(controller, AbstractController):
        raise TypeError(
            f"controller must be a jaxsnake controller such as LinearisingPD, got {type(controller).__name__}"
        )
    t0, t1, ts = check_times(t0, t1, ts)
    x0 = initial_state(robot, x0, ts.dtype)
    solver = default_solver(robot, controller) if solver is None else solver
    adjoint = diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint
    max_steps = DEFAULT_MAX_STEPS if max_steps is None else int(max_steps)
    if max_steps < 1:
        raise ValueError(f"max_steps must be a positive integer, got {max_steps}")

    return _simulate_one(
        robot,
        gait,
        controller,
        x0,
        t0,
        t1,
        ts,
        solver=solver,
        rtol=rtol,
        atol=atol,
        max_steps=max_steps,
        adjoint=adjoint,
        dt0=dt0,
    )


@eqx.filter_jit
def _simulate_one(robot, gait, controller, x0, t0, t1, ts, **options) -> Trajectory:
    def add_batch(tree):
        return jax.tree_util.tree_map(lambda a: a[None] if eqx.is_array(a) else a, tree)

    batched = integrate(
        add_batch(robot),
        add_batch(gait),
        add_batch(controller),
        x0[None],
        t0,
        t1,
        ts,
        throw=True,
        **options,
    )
    trajectory = jax.tree_util.tree_map(lambda a: a[0] if eqx.is_array(a) else a, batched)
    x = eqx.error_if(
        trajectory.x,
        ~trajectory.success,
        "simulate: the state became non-finite (NaN or inf) during the rollout; "
        "check the robot's parameters, the gains and the initial state, or tighten rtol/atol",
    )
    return eqx.tree_at(lambda tr: tr.x, trajectory, x)
