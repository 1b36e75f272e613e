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
slower step takes it afresh. Or, with `method="anderson"`, Anderson acceleration of the
plain map finds it with no Jacobian at all, in one compiled program
(`jaxsnake._orbit_methods`): the quicker way where a few multipliers near the unit circle
make a gait settle slowly. The eigenvalues of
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

import diffrax
import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._engine import check_controller, check_robot
from ._orbit_methods import METHOD_NAMES, anderson_orbit, chord_newton
from ._period_map import map_and_ends, map_jacobian_and_ends
from ._reductions import check_reducible, heading_frame_displacement, reduction_of
from ._simulate import simulate
from ._solve_options import SolveOptions, resolve_options, solve_options
from ._trajectory import STANDARD_GRAVITY
from .control import AbstractController
from .gaits import AbstractGait
from .robot import SnakeRobot

__all__ = [
    "PeriodicOrbit",
    "check_newton_settings",
    "periodic_orbit",
]

DEFAULT_SETTLE_PERIODS = 4
# Per method, the periods settled before the solve and its budget (Newton's steps, or
# Anderson's map evaluations). Anderson's iteration is itself a settling that learns, so it
# starts at once.
METHOD_DEFAULTS = {
    "newton": dict(settle_periods=DEFAULT_SETTLE_PERIODS, max_newton_steps=20),
    "anderson": dict(settle_periods=0, max_newton_steps=200),
}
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
      largest modulus first (complex, one per entry of `reduced`); NaN, as is `jacobian`,
      from `periodic_orbit(..., multipliers=False)`, which does not evaluate it.
    - `jacobian`: that Jacobian, square in the size of `reduced`.
    - `residual`: $\\max|\\mathbf P(\\mathbf r) - \\mathbf r|$ at the returned state.
    - `newton_steps`: Newton's steps (chord steps, which reuse the last Jacobian, count),
      or Anderson acceleration's map evaluations (a plain period each).
    - `jacobians`: the period map's Jacobians those steps evaluated (each a period with a
      forward-mode tangent per reduced coordinate, the costliest part of a solve); the
      multipliers' Jacobian at the orbit is one more.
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
    jacobians: Array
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


# One compiled program, shared by every Newton step, the multipliers, and later calls of
# the same shapes.
_map_jacobian_and_ends = eqx.filter_jit(map_jacobian_and_ends)


# The chord steps' evaluation, and the ends at an orbit whose multipliers are not asked for.
_map_and_success = eqx.filter_jit(map_and_ends)


# A chord step keeps the last Jacobian while the residual shrinks at least this much per
# step; a slower contraction takes a fresh Jacobian at the next step.
CHORD_CONTRACTION = 0.25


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
    method: str = "newton",
    multipliers: bool = True,
    settle_periods: int | None = None,
    rtol: float = 1e-9,
    atol: float = 1e-9,
    max_newton_steps: int | None = None,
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
    $\mathbf P(\mathbf r) = \mathbf r$ for the reduced state (see `jaxsnake._periodic`),
    or Anderson acceleration, with no Jacobian (`jaxsnake._orbit_methods`).

    **Arguments:** the robot, a periodic gait (one of time alone, or one steered by
    `HeadingControl` or by `PathFollowing` on a straight path), and a controller; `x0`,
    the state to settle from; `method`, `"newton"` (the default: quadratic convergence
    near the orbit, stable or not) or `"anderson"` (one plain period an iteration, in one
    compiled program: the quicker way to a slowly settling gait's orbit, such as a steering
    gait's whose offset rings); `multipliers`, whether to evaluate the period map's
    Jacobian at the orbit for its Floquet multipliers (True by default; False spares that
    forward-mode period, and leaves `multipliers` and `jacobian` NaN); `settle_periods`,
    the periods simulated before the solve starts (0 starts from `x0` itself; default 4
    for Newton, 0 for Anderson); `rtol`, `atol`, the tolerances on the reduced state;
    `max_newton_steps`, Newton's steps or Anderson's map evaluations (default 20 and
    200); `options`, a `SolveOptions` for how each period is integrated, or
    its shortcuts `solver`, `solve_rtol`, `solve_atol`, `dt0`, `max_steps` (not both; as
    for `jaxsnake.simulate`, with tighter tolerances by default, 1e-10 and 1e-12, since
    Newton converges only as far as the map is accurate; `MoreauTimeStepping` takes `dt0`
    instead; the adjoint is forward mode, for the Jacobian).

    **Returns:** a `PeriodicOrbit`.

    **Raises:** `ValueError` for ground or a gait without a symmetry (slopes, obstacles, a
    path of more than one segment) or a gait without a period; `RuntimeError`, saying
    which, when the rollout fails, when Newton's step is undefined (the period map or its
    Jacobian not finite, or a multiplier of exactly 1, as for a steering gait of gain 0),
    or when Newton (or Anderson acceleration) does not converge within
    `max_newton_steps` (the gait may not settle, or the start is too far from the orbit:
    simulate longer with `settle_periods`).
    """
    robot = check_robot(robot)
    controller = check_controller(controller)
    check_reducible(robot, gait)
    reduction = reduction_of(robot, gait)
    if method not in METHOD_DEFAULTS:
        raise ValueError(
            f"method must be one of {', '.join(map(repr, METHOD_DEFAULTS))}, got {method!r}"
        )
    if not isinstance(multipliers, (bool, np.bool_)):
        raise TypeError(f"multipliers must be True or False, got {multipliers!r}")
    defaults = METHOD_DEFAULTS[method]
    settle_periods = defaults["settle_periods"] if settle_periods is None else settle_periods
    if max_newton_steps is None:
        max_newton_steps = defaults["max_newton_steps"]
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
        """P(r) alone and the rollout's ends: a plain period, a fraction of the Jacobian's
        cost."""
        reduced, ends, success = _map_and_success(
            jnp.asarray(r), robot, gait, controller, map_options
        )
        if not bool(success):
            raise RuntimeError("periodic_orbit: the rollout over one period failed")
        return np.asarray(reduced), ends

    tolerances = dict(rtol=rtol, atol=atol, max_steps=max_newton_steps)
    if method == "newton":
        r, newton_steps, jacobians = chord_newton(
            map_at, map_only, r0, contraction=CHORD_CONTRACTION, **tolerances
        )
        evaluated = None
    else:
        r, evaluated, newton_steps = anderson_orbit(
            r0, robot, gait, controller, map_options, **tolerances
        )
        jacobians = 0
    if r is None:
        advice = (
            "raise settle_periods"
            if method == "newton"
            else "raise max_newton_steps, or take method='newton'"
        )
        raise RuntimeError(
            f"periodic_orbit: {METHOD_NAMES[method]} did not converge within "
            f"max_newton_steps = {max_newton_steps}; the gait may not settle to a periodic "
            f"orbit, or the start after settle_periods = {settle_periods} periods is too far "
            f"from it: {advice}"
        )
    r = jnp.asarray(r)
    state = reduction.lift(r)
    size = r.shape[0]
    if multipliers:
        mapped, jacobian, (end, work, absolute_work) = map_at(r)
        eigenvalues = np.linalg.eigvals(np.asarray(jacobian))
        eigenvalues = eigenvalues[np.argsort(-np.abs(eigenvalues))]
    else:  # the stability not asked for: no Jacobian at the orbit
        mapped, (end, work, absolute_work) = map_only(r) if evaluated is None else evaluated
        jacobian = jnp.full((size, size), jnp.nan)
        eigenvalues = np.full(size, np.nan + 0j)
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
        multipliers=jnp.asarray(eigenvalues),
        jacobian=jacobian,
        residual=end_residual,
        newton_steps=jnp.asarray(newton_steps),
        jacobians=jnp.asarray(jacobians),
        converged=jnp.asarray(True),
        robot=robot,
    )
