r"""Exact Coulomb friction by implicit time-stepping: stick and slip resolved in every step.
A smoothed law's log-cosh dissipation enters the same step (`jaxsnake._solvers.smooth_impulse`).

Under the linearising controller (2.44) the joint angles obey $\ddot\phi = \bar{\mathbf u}$
(2.45a), which does not involve friction. Ground friction then acts only through the three
unactuated velocities $\nu = (\dot\theta_N, \dot p_x, \dot p_y)$ of (2.45b), whose mass
matrix $\bar{\mathbf M}_{22} = \mathrm{diag}(\mathbf e^T\mathbf M_\theta\mathbf e, Nm, Nm)$
is diagonal, and the link velocities are affine in $\nu$:
$\mathbf v_i = \mathbf v_i^{\phi} + \dot\theta_N\,\hat{\mathbf z}\times(\mathbf r_i - \mathbf p)
+ \dot{\mathbf p}$.

**The step** (Moreau's midpoint time-stepping). From $(t_n, \mathbf x_n)$ with step $h$:

1. the midpoint configuration $\mathbf q_m = \mathbf q_n + \tfrac h2\dot{\mathbf q}_n$;
2. the friction-free velocity update $\dot\theta^{free} = \dot\theta_n + h\,\ddot\theta^{0}$,
   with $\ddot\theta^{0}$ the accelerations of (2.45) at $(\mathbf q_m, \dot{\mathbf q}_n)$
   without friction;
3. the friction impulse: $\Delta\nu$ minimises the strictly convex function
   $$\tfrac12\Delta\nu^T\bar{\mathbf M}_{22}\Delta\nu + h\sum_i D_i(\mathbf v_i(\Delta\nu)),
   \qquad D_i(\mathbf v) = F_{t,i}^+\max(v_t, 0) + F_{t,i}^-\max(-v_t, 0) + F_{n,i}|v_n|,$$
   the dissipation of (2.17) (or of the directional law) at the end-of-step link velocities
   in the link frames of $\mathbf q_m$. Its optimality condition is
   $\bar{\mathbf M}_{22}\Delta\nu = h\,\mathbf J^T\mathbf f_R$ with every link-frame force
   component in the subdifferential of $D_i$: $-F\,\mathrm{sgn}(v)$ where a link slides, any
   value within the bounds where it sticks. The solution is unique, stick included;
4. $\dot{\mathbf q}_{n+1} = \dot{\mathbf q}^{free} + \Delta\dot{\mathbf q}$ and
   $\mathbf q_{n+1} = \mathbf q_m + \tfrac h2\dot{\mathbf q}_{n+1}$.

The scheme is first order in $h$ (a stick–slip transition inside a step is resolved at the
step's end) and takes a constant step; it has no stability bound, however large the
friction. A sliding law's force does not depend on the speed, so between transitions the
impulse is exact up to the midpoint geometry.

**The convex step** (`jaxsnake._solvers.piecewise`). The function is quadratic on each
piece where every component is
either sliding (a fixed sign) or stuck; a stuck component is held by a stiff quadratic
within $|v| < \delta$ (`stick_velocity`, $10^{-8}$ m/s by default), the only
regularisation, so a stuck link creeps at most at $\delta$. The minimiser is found by an
active-set walk: a Newton step on the current piece, cut at the first point where a
component enters or leaves its band, until the Newton point lies on its own piece, which
is then the exact minimiser. Each iteration costs $O(N)$, and the walk starts from the
previous step's impulse.

**Gradients.** The walk runs without gradients; one Newton step on the final piece is then
taken with gradients, whose derivative is that of the implicit function defined by the
optimality conditions on that piece. Where the set of stuck components does not change
within a step this is the exact derivative of the discrete scheme; at a stick–slip
transition it is the one-sided derivative of the piece the step lands on.
"""

from __future__ import annotations

from typing import ClassVar

import diffrax
import equinox as eqx
import jax.numpy as jnp

from .._closed_loop_term import ClosedLoopTerm, closed_loop_of
from ..control import AbstractController, AbstractLinearisingController, AbstractTorqueController
from ..robot import SnakeRobot
from .base import EngineLayout
from .prescribed_step import DEFAULT_CONTACTS_PER_LINK, DEFAULT_STICK_VELOCITY, moreau_step
from .step_terms import contacts_resolved
from .torque_step import torque_step

__all__ = ["MoreauTimeStepping", "DEFAULT_STEP", "supports_time_stepping"]

# The default constant step (s). The scheme's error in the average forward velocity of
# the benchmark workloads falls linearly with the step; the default is the largest step
# of the measured ones at which both Coulomb workloads meet their accuracy targets
# (`benchmarks/results/throughput.md`, the exact-friction section).
DEFAULT_STEP = 1e-3


def supports_time_stepping(robot: SnakeRobot, controller: AbstractController) -> bool:
    """Whether `MoreauTimeStepping` applies: a linearising controller (2.44) or a torque
    controller, and a friction law whose dissipation is convex and that the step can
    take: an exact rate-independent law (one that gives `sliding_force_bounds`), a linear
    viscous one (`viscous_coefficients`), both piecewise quadratic, or a smooth
    dissipative one (`smooth_dissipative`, the smoothed Coulomb laws)."""
    friction = robot.friction
    return isinstance(controller, (AbstractLinearisingController, AbstractTorqueController)) and (
        friction.sliding_force_bounds(robot.mass) is not None
        or friction.viscous_coefficients() is not None
        or friction.smooth_dissipative()
    )


def shape_is_prescribed(controller: AbstractController) -> bool:
    """Whether the controller prescribes the joint motion (a linearising controller), so
    that a step has the three unknowns of (2.45b), not all N + 2 velocities."""
    return isinstance(controller, AbstractLinearisingController)


class MoreauTimeStepping(diffrax.AbstractSolver):
    r"""Implicit time-stepping for exact Coulomb friction and obstacles, under a
    linearising or a torque controller.

    Moreau's midpoint scheme with the ground-friction, contact and (under a torque
    controller) joint-torque impulses solved as one convex problem every step, so that
    links stick and slip exactly as the set-valued sign of (2.17)–(2.19) says. Under a
    linearising controller (2.44) the shape is prescribed and the problem has the three
    unknowns $(\dot\theta_N, \dot{\mathbf p})$ (see
    `jaxsnake._solvers.moreau_time_stepping`); under a
    torque controller such as `TorquePD` it has all N + 2 velocities, with the torques
    implicit and a `max_torque` exact (see `jaxsnake._solvers.torque_step`). A smoothed Coulomb
    law enters the same problem through its log-cosh dissipation, minimised by an outer
    Newton loop (see `jaxsnake._solvers.smooth_impulse`). First order, with a constant step `dt0`
    (default 1 ms, or the case's own, `jaxsnake._solver_rules.DEFAULT_STEPS`: 0.5 ms
    for a torque controller on exact ground and for a smoothed law); the tolerances
    `rtol` and `atol` do not apply to it. The default
    solver of `jaxsnake.simulate` and `jaxsnake.sweep` for `CoulombFriction` and
    `DirectionalCoulombFriction` without smoothing, and for any robot among obstacles
    (an `Environment` with pegs or walls), viscous and smoothed ground included.

    The work quadratures and the torques `u` of the `Trajectory` are the scheme's own: `u`
    at a save time is the torque of the step that ends there (linearly interpolated
    between steps), with the friction that holds stuck links, the contact forces and the
    torque limit.

    **Arguments:**

    - `stick_velocity`: the band $|v| < \delta$ (m/s) in which a stuck link is held by a
      stiff linear force (the largest speed at which a stuck link creeps), default 1e-8.
    - `max_iterations`: the most active-set iterations per walk; the step fails (reported,
      never silent) if the walk has not ended by then, or if a smoothed law's Newton loop
      has not converged within its 40 iterations. Default: four per component of the
      step's problem, plus 32.
    - `contacts_per_link`: among obstacles (`jaxsnake.Environment`), each step resolves
      only the contacts of each link that are nearest (smallest gap at the step's
      midpoint), this many of them, so that the step's problem does not grow with the
      obstacles (each one's gap is still found every step); a step in which
      a link penetrates more obstacles than this fails (reported, never silent). Default
      `"auto"`: three pegs, and both ends of two walls (a link in a corner), so 3 among
      pegs alone and 7 among pegs and walls. None resolves every contact.
    """

    stick_velocity: float = eqx.field(static=True, default=DEFAULT_STICK_VELOCITY)
    max_iterations: int | None = eqx.field(static=True, default=None)
    contacts_per_link: int | str | None = eqx.field(static=True, default=DEFAULT_CONTACTS_PER_LINK)

    term_structure: ClassVar = ClosedLoopTerm
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    def __check_init__(self):
        if not (isinstance(self.stick_velocity, (int, float)) and self.stick_velocity > 0):
            raise ValueError(
                f"stick_velocity must be a positive number (m/s), got {self.stick_velocity!r}"
            )
        for name in ("max_iterations", "contacts_per_link"):
            value = getattr(self, name)
            if name == "contacts_per_link" and value == "auto":
                continue
            if value is not None and not (
                isinstance(value, int) and not isinstance(value, bool) and value > 0
            ):
                allowed = ', "auto"' if name == "contacts_per_link" else ""
                raise ValueError(
                    f"{name} must be a positive integer{allowed} or None, got {value!r}"
                )

    def engine_layout(self) -> EngineLayout:
        """What this solver declares to the engine: the state carries its last step's
        joint torques (the closed loop's at the start), which its step sets and
        `Trajectory.u` reads; it steps at a constant `dt0`, `DEFAULT_STEP` unless the
        case has its own (`jaxsnake._solver_rules.DEFAULT_STEPS`), with the budget the
        horizon needs; and chunks of 32 rollouts, since a chunk's walk pays for the
        rollouts it walks in groups (`piecewise.active_set_walk`) and some chunk widths
        run slower per rollout than 32 does (measured in
        `benchmarks/results/walk-compaction.md`)."""
        return EngineLayout(carries_torques=True, constant_step=DEFAULT_STEP, default_chunk_size=32)

    def order(self, terms):
        return 1

    def init(self, terms, t0, t1, y0, args):
        # The previous step's impulse, pieces and contact forces: the warm start of the walk.
        term = closed_loop_of(terms)
        return initial_solver_state(
            term.robot,
            y0.shape[1:],
            y0.dtype,
            self.contacts_per_link,
            shape_is_prescribed(term.controller),
        )

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del args, made_jump
        y1, warm_start, converged = _one_step(self, closed_loop_of(terms), t0, t1, y0, solver_state)
        result = diffrax.RESULTS.where(
            jnp.all(converged), diffrax.RESULTS.successful, diffrax.RESULTS.nonlinear_divergence
        )
        return y1, None, dict(y0=y0, y1=y1), warm_start, result

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)


@eqx.filter_jit
def _one_step(solver: MoreauTimeStepping, term: ClosedLoopTerm, t0, t1, y0, solver_state):
    """The step of `MoreauTimeStepping.step`, compiled as a function of its own: Diffrax
    traces a solver's step at several places (its loop's body, the checkpointed loop's
    structure), and JAX then traces this once per shape."""
    step = moreau_step if shape_is_prescribed(term.controller) else torque_step
    return step(
        term,
        t0,
        t1 - t0,
        y0,
        solver_state,
        stick_velocity=solver.stick_velocity,
        max_iterations=solver.max_iterations,
        contacts_per_link=solver.contacts_per_link,
    )


def initial_solver_state(
    robot: SnakeRobot, batch: tuple[int, ...], dtype, contacts_per_link, prescribed_shape=True
):
    """The warm start before the first step: no impulse, every component classified by
    its velocity (mode 2), no contact force. The step's problem has 2N ground components,
    N - 1 joint torques when the shape is not prescribed, and a normal one (and a
    tangential one, where contacts have friction) for each of the M N contacts it
    resolves; the contact forces are kept for all C N contacts. Its unknowns are the three
    velocities of (2.45b) or all N + 2."""
    every, resolved, rows = contacts_resolved(robot, contacts_per_link)
    n = robot.n_links
    unknowns, joints = (3, 0) if prescribed_shape else (n + 2, n - 1)
    return (
        jnp.zeros((unknowns,) + batch, dtype),
        jnp.full((2 * n + joints + rows * resolved * n,) + batch, 2, jnp.int32),
        jnp.zeros((every * n,) + batch, dtype),
    )
