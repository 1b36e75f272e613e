r"""Steady gaits as periodic orbits: the fixed point of the one-period map, found by
Newton's method with the exact Jacobian, and its Floquet multipliers.

**The reduced state.** On open, level ground the model of chapter 2 is invariant under
translations and rotations of the plane: turning every link angle by $\alpha$ and the CM's
position and velocity by the rotation $\mathbf R(\alpha)$ maps solutions to solutions, and
a gait whose references depend on time alone (lateral undulation, a `JointGait`) does not
see the turn. A steady gait is therefore periodic in the reduced state

$$\mathbf r = (\phi, \dot\phi, \mathbf R(-\bar\theta)\dot{\mathbf p}, \dot{\bar\theta})
\in \mathbb R^{2N+1},$$

the joint angles and rates (2.1), the CM velocity in the heading frame and the heading
rate, with $\bar\theta$ the heading (2.2). The state with heading 0 and CM at the origin
that has a given $\mathbf r$ is $\theta = \mathbf T^{-1}(\phi, 0)$,
$\dot\theta = \mathbf T^{-1}(\dot\phi, \dot{\bar\theta})$ with $\mathbf T$ of (2.6),
$\mathbf p = 0$, $\dot{\mathbf p}$ the body-frame velocity.

**The period map.** $\mathbf P(\mathbf r)$ integrates that state over one gait period
$T = 2\pi/\omega$ from $t = 0$ and reduces the end state. A steady gait is a fixed point
$\mathbf P(\mathbf r^*) = \mathbf r^*$; its net motion per period is the displacement
$(\Delta x, \Delta y)$ of the CM in the heading frame at the start and the turn
$\Delta\bar\theta$, an element of SE(2) (Hatton and Choset's reading of a gait), which
gives the exact steady forward and lateral velocities and turning rate. The fixed point is
found by Newton's method on $\mathbf P(\mathbf r) - \mathbf r$, with the Jacobian by
forward-mode differentiation through the rollout ($2N+1$ directions): one compiled
program gives the map and its Jacobian together, and its last call, at the orbit, gives
the multipliers. Between, the steps are chord steps: the Jacobian is kept, and a step
costs one plain period, while the residual shrinks by `CHORD_CONTRACTION` a step; a
slower step takes it afresh. The eigenvalues of
$\partial\mathbf P/\partial\mathbf r$ at the fixed point are the orbit's Floquet
multipliers: the orbit is exponentially stable when every one lies inside the unit circle
(Liljebäck, Pettersen, Stavdahl and Gravdahl, IEEE TAC 56(6), 2011, estimated them by
finite differences of simulations).

**Steering gaits.** `HeadingControl` sees the heading, so only shifts of the plane are
symmetries: the reduced state keeps the link angles, $(\theta, \dot\theta,
\dot{\mathbf p})$. `PathFollowing` on a straight path sees the cross-track offset $e$ of
the CM as well: $(\theta, e, \dot\theta, \dot{\mathbf p})$, with the CM's projection on
the path at its first waypoint. On the orbit the heading error and the cross-track
offset are periodic, and the multipliers say whether the guidance is exponentially
stable, as Liljebäck et al. (2011) showed for their controller.

**On exact friction** (`MoreauTimeStepping`) the period map is that of the discrete scheme
and is piecewise smooth: where a link sticks or slips changes from one piece to the next.
Its derivative is the scheme's own (through the optimality conditions of each step's
convex problem, on the piece each step lands on), so Newton converges as on a smooth map
when the orbit's stick–slip pattern does not change near the fixed point, and the
multipliers are those of the piece the orbit lies on.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._engine import add_batch_axis, check_controller, check_robot, drop_batch_axis, integrate
from ._reductions import check_reducible, heading_frame_displacement, reduction_of
from ._simulate import simulate
from ._solve_options import SolveOptions, resolve_options, solve_options
from ._trajectory import STANDARD_GRAVITY, Trajectory
from .control import AbstractController
from .gaits import AbstractGait
from .robot import SnakeRobot

__all__ = [
    "PeriodicOrbit",
    "check_newton_settings",
    "map_jacobian_and_ends",
    "one_period",
    "period_map",
    "periodic_orbit",
]

DEFAULT_SETTLE_PERIODS = 4
# The period map's tolerances when the options leave them out.
DEFAULT_SOLVE_RTOL, DEFAULT_SOLVE_ATOL = 1e-10, 1e-12


class PeriodicOrbit(eqx.Module):
    """A steady gait as a periodic orbit of the reduced state (see `periodic_orbit`).

    **Fields:**

    - `state`: the orbit's state (2.35) at $t = 0$ (mod the period), with heading 0 and the
      CM at the origin, shape `(2N+4,)`.
    - `reduced`: its reduced state: $(\\phi, \\dot\\phi, \\mathbf R(-\\bar\\theta)\\dot{\\mathbf
      p}, \\dot{\\bar\\theta})$, `(2N+1,)`, for a gait of time alone; $(\\theta,
      \\dot\\theta, \\dot{\\mathbf p})$, `(2N+2,)`, under `HeadingControl`; $(\\theta, e,
      \\dot\\theta, \\dot{\\mathbf p})$ with $e$ the cross-track offset, `(2N+3,)`, under
      `PathFollowing` on a straight path.
    - `period`: $T$ (s).
    - `displacement`: the net motion over one period, $(\\Delta x, \\Delta y,
      \\Delta\\bar\\theta)$: the CM's displacement in the heading frame at the start (m)
      and the turn (rad), an element of SE(2).
    - `work`, `absolute_work`: the actuators' net and absolute work over one period (J).
    - `multipliers`: the Floquet multipliers, the eigenvalues of the period map's Jacobian,
      largest modulus first (complex, one per entry of `reduced`).
    - `jacobian`: that Jacobian, square in the size of `reduced`.
    - `residual`: $\\max|\\mathbf P(\\mathbf r) - \\mathbf r|$ at the returned state.
    - `newton_steps`: Newton's steps (chord steps, which reuse the last Jacobian, count).
    - `converged`: whether Newton's method found the orbit (always, from `periodic_orbit`,
      which raises otherwise; per gait from `periodic_orbits`, whose other fields are NaN
      where it did not).
    - `robot`: the robot (for the per-weight measures).

    From `periodic_orbits` every field but `robot` leads with the batch of gaits, and so
    does every measure below.
    """

    state: Float[Array, " 2*n+4"]
    reduced: Float[Array, " 2*n+1"]
    period: Float[Array, ""]
    displacement: Float[Array, " 3"]
    work: Float[Array, ""]
    absolute_work: Float[Array, ""]
    multipliers: Array
    jacobian: Float[Array, "2*n+1 2*n+1"]
    residual: Float[Array, ""]
    newton_steps: Array
    converged: Array
    robot: SnakeRobot

    @property
    def forward_velocity(self) -> Array:
        """The steady average velocity along the heading at the period's start (m/s)."""
        return self.displacement[..., 0] / self.period

    @property
    def lateral_velocity(self) -> Array:
        """The steady average drift across it (m/s)."""
        return self.displacement[..., 1] / self.period

    @property
    def turning_rate(self) -> Array:
        """The steady turning rate of the heading (rad/s)."""
        return self.displacement[..., 2] / self.period

    @property
    def mean_power(self) -> Array:
        """The steady mean absolute actuator power (W)."""
        return self.absolute_work / self.period

    @property
    def mean_net_power(self) -> Array:
        """The steady mean net actuator power (W): over a period, what friction dissipates."""
        return self.work / self.period

    def cost_of_transport(self, gravity: float = STANDARD_GRAVITY) -> Array:
        r"""$E / (Nmg\,d)$ over one period: absolute work per weight and distance."""
        distance = jnp.linalg.norm(self.displacement[..., :2], axis=-1)
        return self.absolute_work / (self.robot.total_mass * gravity * distance)

    @property
    def spectral_radius(self) -> Array:
        """The largest multiplier's modulus: below 1, the orbit is exponentially stable."""
        return jnp.max(jnp.abs(self.multipliers), axis=-1)

    @property
    def is_stable(self) -> Array:
        return self.spectral_radius < 1.0

    def settling_periods(self, tolerance: float = 1e-6) -> float:
        r"""The periods a plain rollout started near the orbit takes to come within
        `tolerance` of it (relative to its first distance): $\lceil\log(\text{tolerance})
        / \log\rho\rceil$ with $\rho$ the spectral radius, by which the distance shrinks
        each period; `inf` for an orbit that is not stable. A gait that settles in a few
        periods is measured as well by a rollout of a few periods as by the orbit; one
        that settles in hundreds is where finding the orbit directly pays.
        """
        if not (0.0 < tolerance < 1.0):
            raise ValueError(f"tolerance must lie in (0, 1), got {tolerance!r}")
        if np.ndim(self.spectral_radius):
            raise ValueError("settling_periods is for one orbit; index a batch of orbits first")
        radius = float(self.spectral_radius)
        if radius >= 1.0:
            return float("inf")
        if radius <= 0.0:
            return 1.0
        return float(max(1.0, np.ceil(np.log(tolerance) / np.log(radius))))


def one_period(robot, gait, controller, x, options: SolveOptions, periods=1) -> Trajectory:
    """`periods` gait periods from the state `x` at t = 0, saved at both ends (one rollout,
    unbatched); the period may be traced. `options` are resolved (`resolve_options`), with
    a step budget that covers the horizon. Its states, work and success are read; its
    torques `u` are not evaluated (NaN), unless the solver carries them."""
    t1 = periods * gait.period
    ts = jnp.stack([0.0 * t1, t1])
    trajectory = integrate(
        add_batch_axis(robot), add_batch_axis(gait), add_batch_axis(controller), x[None],
        jnp.zeros((), x.dtype), t1, ts, options, throw=False, torques=False,
    )  # fmt: skip
    return drop_batch_axis(trajectory)


def period_map(robot, gait, controller, options: SolveOptions) -> Callable:
    """The one-period map of the reduced state, `r -> P(r)` (traceable)."""
    reduction = reduction_of(robot, gait)

    def mapped(r):
        return reduction.reduce(
            one_period(robot, gait, controller, reduction.lift(r), options).x[-1]
        )

    return mapped


def map_jacobian_and_ends(r, robot, gait, controller, options):
    """The period map at `r`, its Jacobian (forward mode, one tangent a component of `r`)
    and the rollout's end state, net and absolute work and success (traceable)."""
    reduction = reduction_of(robot, gait)

    def map_and_ends(r):
        trajectory = one_period(robot, gait, controller, reduction.lift(r), options)
        reduced = reduction.reduce(trajectory.x[-1])
        ends = (trajectory.x[-1], trajectory.work[-1], trajectory.absolute_work[-1])
        return reduced, (reduced, ends, trajectory.success)

    return jax.jacfwd(map_and_ends, has_aux=True)(r)


# One compiled program, shared by every Newton step, the multipliers, and later calls of
# the same shapes.
_map_jacobian_and_ends = eqx.filter_jit(map_jacobian_and_ends)


@eqx.filter_jit
def _map_and_success(r, robot, gait, controller, options):
    """The period map at `r` and the rollout's success, without the Jacobian: one period's
    plain rollout, the chord steps' evaluation."""
    reduction = reduction_of(robot, gait)
    trajectory = one_period(robot, gait, controller, reduction.lift(r), options)
    return reduction.reduce(trajectory.x[-1]), trajectory.success


# A chord step keeps the last Jacobian while the residual shrinks at least this much per
# step; a slower contraction takes a fresh Jacobian at the next step.
CHORD_CONTRACTION = 0.25


def _newton_step(jacobian, residual, newton_steps: int):
    """Newton's step on P(r) - r = 0: the solution of (J - I) s = -(P(r) - r).

    **Raises:** `RuntimeError`, saying why, where the Jacobian is not finite or J - I is
    singular (a multiplier of exactly 1: a direction in which the period map is neutral).
    """
    if not (np.all(np.isfinite(jacobian)) and np.all(np.isfinite(residual))):
        raise RuntimeError(
            f"periodic_orbit: the period map or its Jacobian is not finite at Newton step "
            f"{newton_steps}; the gait may not settle to a periodic orbit from this start"
        )
    try:
        return np.linalg.solve(jacobian - np.eye(residual.size), -residual)
    except np.linalg.LinAlgError:
        raise RuntimeError(
            f"periodic_orbit: at Newton step {newton_steps} the period map's Jacobian has a "
            "multiplier of exactly 1 (J - I is singular), so Newton's step is undefined: "
            "the period map has a neutral direction there, as when a steering gait does not "
            "feed its error back (gain 0, or its offset held at max_offset); give the gait "
            "a gain, or start nearer its orbit (settle_periods, x0)"
        ) from None


def check_newton_settings(settle_periods, max_newton_steps) -> None:
    """ValueErrors naming `settle_periods` (a non-negative integer) or `max_newton_steps`
    (a positive one)."""
    if not (isinstance(settle_periods, int) and settle_periods >= 0):
        raise ValueError(f"settle_periods must be a non-negative integer, got {settle_periods!r}")
    if not (isinstance(max_newton_steps, int) and max_newton_steps > 0):
        raise ValueError(f"max_newton_steps must be a positive integer, got {max_newton_steps!r}")


def periodic_orbit(
    robot: SnakeRobot,
    gait: AbstractGait,
    controller: AbstractController,
    *,
    x0=None,
    settle_periods: int = DEFAULT_SETTLE_PERIODS,
    rtol: float = 1e-9,
    atol: float = 1e-9,
    max_newton_steps: int = 20,
    options: SolveOptions | None = None,
    solver: diffrax.AbstractSolver | None = None,
    solve_rtol: float | None = None,
    solve_atol: float | None = None,
    dt0=None,
    max_steps: int | None = None,
) -> PeriodicOrbit:
    r"""The periodic orbit of a steady gait on open, level ground, found directly.

    The start is the reduced state after `settle_periods` periods from `x0` (default: at
    rest, straight); Newton's method (the exact Jacobian by forward-mode differentiation
    through one period's rollout, kept over chord steps while they contract) then solves
    $\mathbf P(\mathbf r) = \mathbf r$ for the reduced state (see `jaxsnake._periodic`).

    **Arguments:** the robot, a periodic gait (one of time alone, or one steered by
    `HeadingControl` or by `PathFollowing` on a straight path), and a controller; `x0`,
    the state to settle from; `settle_periods`, the periods simulated before Newton starts
    (0 starts from `x0` itself); `rtol`, `atol`, Newton's tolerances on the reduced state;
    `max_newton_steps`; `options`, a `SolveOptions` for how each period is integrated, or
    its shortcuts `solver`, `solve_rtol`, `solve_atol`, `dt0`, `max_steps` (not both; as
    for `jaxsnake.simulate`, with tighter tolerances by default, 1e-10 and 1e-12, since
    Newton converges only as far as the map is accurate; `MoreauTimeStepping` takes `dt0`
    instead; the adjoint is forward mode, for the Jacobian).

    **Returns:** a `PeriodicOrbit`.

    **Raises:** `ValueError` for ground or a gait without a symmetry (slopes, obstacles, a
    path of more than one segment) or a gait without a period; `RuntimeError`, saying
    which, when the rollout fails, when Newton's step is undefined (the period map or its
    Jacobian not finite, or a multiplier of exactly 1, as for a steering gait of gain 0),
    or when Newton does not converge within `max_newton_steps` (the gait may not settle,
    or the start is too far from the orbit: simulate longer with `settle_periods`).
    """
    robot = check_robot(robot)
    controller = check_controller(controller)
    check_reducible(robot, gait)
    reduction = reduction_of(robot, gait)
    check_newton_settings(settle_periods, max_newton_steps)
    period = jnp.asarray(gait.period, float)
    if period.ndim != 0:
        raise ValueError("periodic_orbit takes one gait, not a batch: its period must be a scalar")
    if not (np.isfinite(float(period)) and float(period) > 0):
        raise ValueError(
            f"gait must be periodic with a finite period, got a period of {float(period)} s "
            "(a zero angular frequency?)"
        )
    options = solve_options(
        options, names={"rtol": "solve_rtol", "atol": "solve_atol"},
        solver=solver, rtol=solve_rtol, atol=solve_atol, dt0=dt0, max_steps=max_steps,
    )  # fmt: skip
    # Tight by default: Newton converges only as far as the period map is accurate.
    options = dataclasses.replace(
        options,
        rtol=DEFAULT_SOLVE_RTOL if options.rtol is None else options.rtol,
        atol=DEFAULT_SOLVE_ATOL if options.atol is None else options.atol,
    )

    # The start: settle from x0 (a multiple of the period, so the phase is the orbit's).
    n = robot.n_links
    x = jnp.zeros(2 * n + 4) if x0 is None else jnp.asarray(x0, float)
    if x.shape != (2 * n + 4,):
        raise ValueError(f"x0 must have shape ({2 * n + 4},), got {x.shape}")
    if settle_periods:
        settled = simulate(
            robot, gait, controller, settle_periods * period, x0=x,
            ts=jnp.asarray([settle_periods * period]), options=options,
        )  # fmt: skip
        x = settled.x[-1]
    r0 = reduction.reduce(x)

    # The period map, its Jacobian (forward mode, 2N+1 directions) and the rollout's ends.
    map_options = resolve_options(
        robot, controller, dataclasses.replace(options, adjoint=diffrax.ForwardMode()),
        horizon=(0.0, float(period)),
    )  # fmt: skip

    def map_at(r):
        """P(r), its Jacobian, and the rollout's ends."""
        jacobian, (reduced, ends, success) = _map_jacobian_and_ends(
            jnp.asarray(r), robot, gait, controller, map_options
        )
        if not bool(success):
            raise RuntimeError("periodic_orbit: the rollout over one period failed")
        return np.asarray(reduced), np.asarray(jacobian), ends

    def map_only(r):
        """P(r) alone: a plain rollout, a fraction of the Jacobian's cost."""
        reduced, success = _map_and_success(jnp.asarray(r), robot, gait, controller, map_options)
        if not bool(success):
            raise RuntimeError("periodic_orbit: the rollout over one period failed")
        return np.asarray(reduced)

    # Newton on P(r) - r = 0, with optimistix.Newton's test: the step and the residual both
    # within atol + rtol |r| in every component. Written here rather than through
    # optimistix.root_find, which compiles its own loop around the Jacobian: the multipliers
    # at the end would then need a second compilation of the forward-mode rollout, the
    # costliest program of the solve (one compilation fewer: the exact-ground orbits' test
    # took 23 s instead of 29 s). The steps are chord steps: the Jacobian, which costs a
    # tangent per reduced coordinate, is kept from step to step while the residual shrinks
    # by at least `CHORD_CONTRACTION` a step, and each step then costs one plain period.
    r = np.asarray(r0)
    converged, newton_steps, jacobian, last = False, 0, None, np.inf
    while newton_steps < max_newton_steps:
        newton_steps += 1
        if jacobian is None:
            mapped, jacobian, _ = map_at(r)
        else:
            mapped = map_only(r)
        residual = mapped - r
        scale = atol + rtol * np.abs(r)
        size = float(np.max(np.abs(residual))) if np.all(np.isfinite(residual)) else np.inf
        within = np.all(np.abs(residual) < scale)
        if newton_steps > 1 and size > CHORD_CONTRACTION * last and not within:
            # Too slow a contraction for the kept Jacobian: take it afresh here.
            mapped, jacobian, _ = map_at(r)
            residual = mapped - r
        last = size
        step = _newton_step(jacobian, residual, newton_steps)
        r = r + step
        if not np.all(np.isfinite(r)):
            break
        if np.max(np.abs(step) / scale) < 1 and np.max(np.abs(residual) / scale) < 1:
            converged = True
            break
    if not converged:
        raise RuntimeError(
            f"periodic_orbit: Newton's method did not converge within max_newton_steps = "
            f"{max_newton_steps}; the gait may not settle to a periodic orbit, or the start "
            f"after settle_periods = {settle_periods} periods is too far from it: raise "
            "settle_periods"
        )
    r = jnp.asarray(r)
    state = reduction.lift(r)
    mapped, jacobian, (end, work, absolute_work) = map_at(r)
    multipliers = np.linalg.eigvals(np.asarray(jacobian))
    multipliers = multipliers[np.argsort(-np.abs(multipliers))]
    end_residual = jnp.max(jnp.abs(jnp.asarray(mapped) - r))
    if not bool(jnp.isfinite(end_residual)):
        raise RuntimeError("periodic_orbit: the period map is not finite at the orbit")
    return PeriodicOrbit(
        state=state,
        reduced=r,
        period=period,
        displacement=heading_frame_displacement(n, state, end),
        work=work,
        absolute_work=absolute_work,
        multipliers=jnp.asarray(multipliers),
        jacobian=jacobian,
        residual=end_residual,
        newton_steps=jnp.asarray(newton_steps),
        converged=jnp.asarray(True),
        robot=robot,
    )
