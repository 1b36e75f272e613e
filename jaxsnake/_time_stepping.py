r"""Exact Coulomb friction by implicit time-stepping: stick and slip resolved in every step.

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

**The convex step** (`jaxsnake._piecewise`). The function is quadratic on each piece where every component is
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
import jax
import jax.numpy as jnp
from jaxtyping import Array

from ._piecewise import (
    Pieces,
    _concatenate_pieces,
    _contact_pieces,
    _coulomb_pieces,
    _viscous_pieces,
    piecewise_impulse,
)
from ._schema import supports_batch_minor
from ._trig import sincos
from .control import AbstractController, AbstractLinearisingController, AbstractTorqueController
from .environment import contact_geometry
from .kinematics import cumulative_sum, k_products, k_transpose_products, v_products
from .robot import SnakeRobot

__all__ = ["MoreauTimeStepping", "DEFAULT_STEP", "supports_time_stepping"]

# The default constant step (s). The scheme's error in the average forward velocity of
# the benchmark workloads falls linearly with the step; the default is the largest step
# of the measured ones at which both Coulomb workloads meet their accuracy targets
# (`benchmarks/results/throughput.md`, the exact-friction section).
DEFAULT_STEP = 1e-3
DEFAULT_STICK_VELOCITY = 1e-8  # m/s
DEFAULT_CONTACTS_PER_LINK = "auto"
# Under "auto": a link resolves its three nearest pegs and both ends of its two nearest
# walls (a link in a corner).
AUTO_PEG_CONTACTS = 3
AUTO_WALLS = 2


def supports_time_stepping(robot: SnakeRobot, controller: AbstractController) -> bool:
    """Whether `MoreauTimeStepping` applies: a linearising controller (2.44) or a torque
    controller, and a friction law whose dissipation is piecewise quadratic, an exact
    rate-independent law (one that gives `sliding_force_bounds`) or a linear viscous one
    (`viscous_coefficients`)."""
    friction = robot.friction
    return isinstance(controller, (AbstractLinearisingController, AbstractTorqueController)) and (
        friction.sliding_force_bounds(robot.mass) is not None
        or friction.viscous_coefficients() is not None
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
    unknowns $(\dot\theta_N, \dot{\mathbf p})$ (see `jaxsnake._time_stepping`); under a
    torque controller such as `TorquePD` it has all N + 2 velocities, with the torques
    implicit and a `max_torque` exact (see `jaxsnake._torque_stepping`). First order, with
    a constant step `dt0` (default 1 ms); the tolerances `rtol` and `atol` do not apply to
    it. The default solver of `jaxsnake.simulate` and `jaxsnake.sweep` for
    `CoulombFriction` and `DirectionalCoulombFriction` without smoothing, and for any
    robot among obstacles (an `Environment` with pegs or walls), viscous ground included.

    The work quadratures and the torques `u` of the `Trajectory` are the scheme's own: `u`
    at a save time is the torque of the step that ends there (linearly interpolated
    between steps), with the friction that holds stuck links, the contact forces and the
    torque limit.

    **Arguments:**

    - `stick_velocity`: the band $|v| < \delta$ (m/s) in which a stuck link is held by a
      stiff linear force (the largest speed at which a stuck link creeps), default 1e-8.
    - `max_iterations`: the most active-set iterations per step; the step fails (reported,
      never silent) if the walk has not ended by then. Default: four per component of the
      step's problem, plus 32.
    - `contacts_per_link`: among obstacles (`jaxsnake.Environment`), each step resolves
      only the contacts of each link that are nearest (smallest gap at the step's
      midpoint), this many of them, so that far obstacles cost nothing; a step in which
      a link penetrates more obstacles than this fails (reported, never silent). Default
      `"auto"`: three pegs, and both ends of two walls (a link in a corner), so 3 among
      pegs alone and 7 among pegs and walls. None resolves every contact.
    """

    stick_velocity: float = eqx.field(static=True, default=DEFAULT_STICK_VELOCITY)
    max_iterations: int | None = eqx.field(static=True, default=None)
    contacts_per_link: int | str | None = eqx.field(static=True, default=DEFAULT_CONTACTS_PER_LINK)

    term_structure: ClassVar = diffrax.AbstractTerm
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

    def order(self, terms):
        return 1

    def init(self, terms, t0, t1, y0, args):
        # The previous step's impulse, pieces and contact forces: the warm start of the walk.
        robot, _, controller = args
        return initial_solver_state(
            robot, y0.shape[1:], y0.dtype, self.contacts_per_link, shape_is_prescribed(controller)
        )

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del terms, made_jump
        robot, gait, controller = args
        if shape_is_prescribed(controller):
            step = moreau_step
        else:
            from ._torque_stepping import torque_step as step
        y1, warm_start, converged = step(
            robot,
            gait,
            controller,
            t0,
            t1 - t0,
            y0,
            solver_state,
            stick_velocity=self.stick_velocity,
            max_iterations=self.max_iterations,
            contacts_per_link=self.contacts_per_link,
        )
        result = diffrax.RESULTS.where(
            jnp.all(converged), diffrax.RESULTS.successful, diffrax.RESULTS.nonlinear_divergence
        )
        return y1, None, dict(y0=y0, y1=y1), warm_start, result

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)


# ----------------------------------------------------------------------------------------
# The step
# ----------------------------------------------------------------------------------------


def _joint_accelerations(robot, gait, controller, t, x):
    r"""$\bar{\mathbf u}$ of (2.45) for a batch-minor state `x` of shape `(2N+4, *batch)`."""

    def one(robot, gait, controller, x):
        return controller.joint_acceleration(robot, x, gait.reference(t, robot, x))

    if supports_batch_minor(gait) and supports_batch_minor(controller):
        return one(robot, gait, controller, x)
    mapped = eqx.if_array(0)
    per_rollout = eqx.filter_vmap(one, in_axes=(mapped, mapped, mapped, 1), out_axes=1)
    return per_rollout(robot, gait, controller, x)


def _ground_pieces(robot, normal_load_mass, like, stick_velocity):
    bounds = robot.friction.sliding_force_bounds(normal_load_mass)
    if bounds is not None:
        forward, backward, normal = bounds
        ones = jnp.ones_like(like)
        upper = jnp.concatenate([forward * ones, normal * ones])
        lower = jnp.concatenate([backward * ones, normal * ones])
        return _coulomb_pieces(upper, lower, stick_velocity)
    ct, cn = robot.friction.viscous_coefficients()
    return _concatenate_pieces(_viscous_pieces(ct, like), _viscous_pieces(cn, like))


def contacts_per_link_of(environment, contacts_per_link):
    """The number of contacts per link a step resolves: `"auto"` made a number for this
    environment's pegs and walls; None (all) and numbers as given."""
    if contacts_per_link == "auto":
        pegs = min(environment.n_pegs, AUTO_PEG_CONTACTS)
        return pegs + 2 * min(environment.n_walls, AUTO_WALLS)
    return contacts_per_link


def contacts_resolved(robot: SnakeRobot, contacts_per_link) -> tuple[int, int]:
    """(C, M): the contacts of a link with every obstacle, and how many of them (the
    nearest) each step resolves; (0, 0) without obstacles."""
    if not robot.has_obstacles:
        return 0, 0
    environment = robot.environment
    every = environment.n_pegs + 2 * environment.n_walls
    contacts_per_link = contacts_per_link_of(environment, contacts_per_link)
    return every, every if contacts_per_link is None else min(every, contacts_per_link)


def contact_impulse_size(robot: SnakeRobot) -> int:
    """The entries of the engine's state that accumulate the contact impulses: (x, y) per
    obstacle and link, 2 K N (0 without obstacles)."""
    if not robot.has_obstacles:
        return 0
    return 2 * robot.environment.n_obstacles * robot.n_links


def initial_solver_state(
    robot: SnakeRobot, batch: tuple[int, ...], dtype, contacts_per_link, prescribed_shape=True
):
    """The warm start before the first step: no impulse, every component classified by
    its velocity (mode 2), no contact force. The step's problem has 2N ground components,
    N - 1 joint torques when the shape is not prescribed, and a normal and a tangential
    one for each of the M N contacts it resolves; the contact forces are kept for all C N
    contacts. Its unknowns are the three velocities of (2.45b) or all N + 2."""
    every, resolved = contacts_resolved(robot, contacts_per_link)
    n = robot.n_links
    unknowns, joints = (3, 0) if prescribed_shape else (n + 2, n - 1)
    return (
        jnp.zeros((unknowns,) + batch, dtype),
        jnp.full((2 * n + joints + 2 * resolved * n,) + batch, 2, jnp.int32),
        jnp.zeros((every * n,) + batch, dtype),
    )


def moreau_step(
    robot,
    gait,
    controller,
    t,
    h,
    y,
    warm_start,
    *,
    stick_velocity=DEFAULT_STICK_VELOCITY,
    max_iterations=None,
    contacts_per_link=DEFAULT_CONTACTS_PER_LINK,
):
    r"""One step of the scheme on the engine's batch-minor state `y`, `(2N+6+I+N-1, B)`:
    the state of (2.35), the two work quadratures, the I = `contact_impulse_size` contact
    impulse quadratures and the last step's joint torques. Every array leaf of the models
    leads with B.

    `warm_start` is the previous step's `(impulse, modes, contact normal forces)`.

    **Returns:** `(y1, warm_start, converged)`: the new state, this step's warm start for
    the next (the velocity change $\Delta\nu$ `(3, B)`, each component's piece, each
    contact's normal force), and whether each rollout's walk ended.
    """
    n = robot.n_links
    size = 2 * n + 4
    theta, p = y[:n], y[n : n + 2]
    theta_dot, p_dot = y[n + 2 : 2 * n + 2], y[2 * n + 2 : size]
    l, m = robot.half_length, robot.mass
    ml2 = m * l**2
    environment = robot.environment
    obstacles = robot.has_obstacles

    # 1. The midpoint configuration.
    theta_mid = theta + 0.5 * h * theta_dot
    p_mid = p + 0.5 * h * p_dot
    x_mid = jnp.concatenate([theta_mid, p_mid, theta_dot, p_dot])
    u_bar = _joint_accelerations(robot, gait, controller, t + 0.5 * h, x_mid)

    # 2. The friction-free accelerations of (2.45) at the midpoint (as in
    # `linearised_dynamics_batch_minor`, with f_R = 0), and the slope's in-plane gravity,
    # which has no moment about the CM.
    s, c = sincos(theta_mid)
    zero = jnp.zeros((1,) + u_bar.shape[1:], y.dtype)
    actuated = jnp.concatenate([cumulative_sum(u_bar, reverse=True), zero])
    v_c2, v_s2, v_sa, v_ca, v_s, v_c = v_products(
        c * theta_dot**2, s * theta_dot**2, s * actuated, c * actuated, s, c
    )
    coriolis = ml2 * (s * v_c2 - c * v_s2)
    mass_actuated = robot.inertia * actuated + ml2 * (s * v_sa + c * v_ca)
    mass_ones = robot.inertia + ml2 * (s * v_s + c * v_c)
    inertia = jnp.sum(mass_ones, axis=0)  # e^T M_theta e, the first entry of M_22
    theta_n_ddot_free = -(jnp.sum(mass_actuated, axis=0) + jnp.sum(coriolis, axis=0)) / inertia
    theta_dot_free = theta_dot + h * (actuated + theta_n_ddot_free)
    p_dot_free = p_dot
    if environment is not None:
        a_x, a_y = environment.slope_acceleration()
        p_dot_free = p_dot + h * jnp.stack(
            [a_x * jnp.ones_like(inertia), a_y * jnp.ones_like(inertia)]
        )

    # 3. The impulse. Link CMs relative to the CM (2.11) and velocities (2.12).
    k_t_c, k_t_s, k_t_sw, k_t_cw, *k_t_old = k_transpose_products(
        c,
        s,
        s * theta_dot_free,
        c * theta_dot_free,
        *((s * theta_dot, c * theta_dot) if obstacles else ()),
    )
    rel_x, rel_y = -l * k_t_c, -l * k_t_s
    v_x = l * k_t_sw + p_dot_free[0]
    v_y = -l * k_t_cw + p_dot_free[1]
    # d v_i / d theta_dot_N = z x (r_i - p); d v_i / d p_dot = identity.
    perp_x, perp_y = -rel_y, rel_x
    jac = (
        jnp.concatenate([c * perp_x + s * perp_y, -s * perp_x + c * perp_y]),
        jnp.concatenate([c, -s]),
        jnp.concatenate([s, c]),
    )
    free = jnp.concatenate([c * v_x + s * v_y, -s * v_x + c * v_y])
    pieces = _ground_pieces(robot, robot.normal_load_mass, s, stick_velocity)
    warm_impulse, warm_modes, warm_normal = warm_start
    if obstacles:
        contact = _contacts(
            environment,
            robot,
            h,
            p_mid,
            rel_x,
            rel_y,
            c,
            s,
            theta_dot_free,
            v_x,
            v_y,
            theta_dot,
            l * k_t_old[0] + p_dot[0],
            -l * k_t_old[1] + p_dot[1],
            warm_normal,
            stick_velocity,
            contacts_per_link,
        )
        if contact.selected is not None:
            # The contacts resolved change from step to step: theirs start unclassified.
            warm_modes = warm_modes.at[2 * n :].set(2)
        jac = tuple(jnp.concatenate([a, b]) for a, b in zip(jac, contact.jac, strict=True))
        free = jnp.concatenate([free, contact.free])
        pieces = _concatenate_pieces(pieces, contact.pieces)
    total_mass = n * m * jnp.ones_like(inertia)
    metric = (inertia, total_mass, total_mass)
    iterations = 4 * free.shape[0] + 32 if max_iterations is None else max_iterations
    impulse, force, modes, converged = piecewise_impulse(
        jac, free, pieces, metric, h, (warm_impulse, warm_modes), stick_velocity, iterations
    )

    # 4. The new velocities and configuration.
    theta_dot_new = theta_dot_free + impulse[0]
    p_dot_new = p_dot_free + impulse[1:]
    theta_new = theta_mid + 0.5 * h * theta_dot_new
    p_new = p_mid + 0.5 * h * p_dot_new

    # The joint torques of (2.33a) over the step, for the work quadratures: the ground's
    # forces (and the slope's gravity) at the link CMs, and the contact forces with their
    # moments about the link CMs.
    f_t, f_n = force[:n], force[n : 2 * n]
    f_x, f_y = c * f_t - s * f_n, s * f_t + c * f_n
    if environment is not None:
        f_x, f_y = f_x + m * a_x, f_y + m * a_y
    link_moment = 0.0
    impulses = []
    if obstacles:
        cf_x, cf_y, link_moment, impulses, warm_normal = contact_forces(
            environment, contact, force[2 * n :], h, n
        )
        f_x, f_y = f_x + cf_x, f_y + cf_y
        converged = converged & ~contact.overflow
    k_f_x, k_f_y = k_products(f_x, f_y)
    theta_n_ddot = theta_n_ddot_free + impulse[0] / h
    bias = coriolis - l * (s * k_f_x - c * k_f_y) - link_moment
    u = cumulative_sum(mass_actuated + theta_n_ddot * mass_ones + bias)[:-1]
    rate = 0.5 * (theta_dot + theta_dot_new)
    power = u * (rate[:-1] - rate[1:])
    y_new = jnp.concatenate(
        [
            theta_new,
            p_new,
            theta_dot_new,
            p_dot_new,
            y[size : size + 1] + h * jnp.sum(power, axis=0),
            y[size + 1 : size + 2] + h * jnp.sum(jnp.abs(power), axis=0),
        ]
        + ([y[size + 2 : -(n - 1)] + jnp.concatenate(impulses)] if obstacles else [])
        # This step's joint torques, which hold stuck links and press on obstacles: the
        # torques the `Trajectory` reports.
        + [u]
    )
    return y_new, (impulse, modes, warm_normal), converged


class _Contacts(eqx.Module):
    jac: tuple[Array, Array, Array]
    free: Array
    pieces: Pieces
    normal_x: Array
    normal_y: Array
    lever_x: Array
    lever_y: Array
    count: int = eqx.field(static=True)  # C, the contacts of a link
    selected: Array | None  # (N, *B, M): which of the C each resolved one is, or None (all)
    overflow: Array | bool  # (*B): a link penetrates an obstacle beyond the M nearest


def contact_forces(environment, contact: _Contacts, force, h, n):
    """The contact components' forces `force` (normal, then tangential) as link forces:
    `(f_x, f_y, moment, impulses, normal)`, the force on each link and its moment about
    the link's CM `(N, *B)`, the step's impulses per obstacle (for the state's
    quadratures, a list of the x and y parts) and every contact's normal force (the next
    step's warm start)."""
    pairs = contact.normal_x.shape[0]
    lam, f_tangent = force[:pairs], force[pairs:]
    shape = contact.normal_x.shape
    nx, ny = (
        contact.normal_x.reshape((-1, n) + shape[1:]),
        contact.normal_y.reshape((-1, n) + shape[1:]),
    )
    lam = lam.reshape(nx.shape)
    f_tangent = f_tangent.reshape(nx.shape)
    cf_x, cf_y = lam * nx - f_tangent * ny, lam * ny + f_tangent * nx  # (C, N, *B)
    lever_x = contact.lever_x.reshape(nx.shape)
    lever_y = contact.lever_y.reshape(nx.shape)
    moment = jnp.sum(lever_x * cf_y - lever_y * cf_x, axis=0)
    if contact.selected is None:
        scatter = lambda a: a
    else:
        scatter = lambda a: _scatter(a, contact.selected, contact.count)
    # Per obstacle: a wall's two contacts (tail, head) summed.
    impulses = [
        h * _per_obstacle(environment, scatter(cf_x)).reshape((-1,) + shape[1:]),
        h * _per_obstacle(environment, scatter(cf_y)).reshape((-1,) + shape[1:]),
    ]
    normal = scatter(lam).reshape((-1,) + shape[1:])
    return jnp.sum(cf_x, axis=0), jnp.sum(cf_y, axis=0), moment, impulses, normal


def _scatter(values, selected, count):
    """`(M, N, *B)` values of the resolved contacts -> `(C, N, *B)`, zero elsewhere."""
    hits = selected[..., None] == jnp.arange(count)  # (N, *B, M, C)
    full = jnp.sum(jnp.where(hits, jnp.moveaxis(values, 0, -1)[..., None], 0.0), axis=-2)
    return jnp.moveaxis(full, -1, 0)


def _per_obstacle(environment, values):
    """`(C, N, *B)` per contact -> `(K, N, *B)` per obstacle (a wall's two contacts summed)."""
    pegs = values[: environment.n_pegs]
    walls = values[environment.n_pegs :]
    walls = walls.reshape((environment.n_walls, 2) + walls.shape[1:]).sum(axis=1)
    return jnp.concatenate([pegs, walls])


def _unactuated_point_jacobian(lever_x, lever_y, arm_x, arm_y):
    """d (contact point velocity) / d (theta_dot_N, p_dot): z x arm, and the identity."""
    return [(-arm_y, arm_x), (1.0, 0.0), (0.0, 1.0)]


def _contacts(
    environment,
    robot,
    h,
    p_mid,
    rel_x,
    rel_y,
    c,
    s,
    theta_dot_free,
    v_x,
    v_y,
    theta_dot_old,
    v_x_old,
    v_y_old,
    warm_normal,
    stick_velocity,
    contacts_per_link,
    point_jacobian=None,
) -> _Contacts:
    r"""The normal and tangential components of every link's contact with every obstacle,
    at the midpoint configuration: their Jacobians, free velocities and pieces
    (`jaxsnake.environment` for the model).

    `point_jacobian(lever_x, lever_y, arm_x, arm_y)` gives the columns `(d v_x, d v_y)` of
    a contact point's velocity with respect to the step's unknowns (arrays `(C, N, *B)`,
    or numbers); by default those of $(\dot\theta_N, \dot{\mathbf p})$: $\hat{\mathbf z}
    \times$ the arm from the robot's CM, and the identity."""
    if point_jacobian is None:
        point_jacobian = _unactuated_point_jacobian
    gap, nx, ny, lever_x, lever_y = contact_geometry(
        environment, p_mid[0] + rel_x, p_mid[1] + rel_y, c, s, robot.half_length
    )  # (C, N, *B)
    count = gap.shape[0]
    warm_normal = warm_normal.reshape(gap.shape)
    selected, overflow = None, False
    contacts_per_link = contacts_per_link_of(environment, contacts_per_link)
    if contacts_per_link is not None and contacts_per_link < count:
        # The nearest M contacts of each link; a link that penetrates the next one too
        # would need more, so that step fails.
        moved = [jnp.moveaxis(a, 0, -1) for a in (gap, nx, ny, lever_x, lever_y, warm_normal)]
        nearest, order = jax.lax.top_k(-jax.lax.stop_gradient(moved[0]), contacts_per_link + 1)
        overflow = jnp.any(nearest[..., -1] >= 0, axis=0)
        selected = order[..., :-1]
        gap, nx, ny, lever_x, lever_y, warm_normal = (
            jnp.moveaxis(jnp.take_along_axis(a, selected, axis=-1), -1, 0) for a in moved
        )
    # The contact point relative to the robot's CM, and its velocity: the link's plus
    # theta_dot_i z x lever, at the friction-free end of the step and at its start.
    arm_x, arm_y = rel_x + lever_x, rel_y + lever_y
    point_vx = v_x - theta_dot_free * lever_y
    point_vy = v_y + theta_dot_free * lever_x
    old_normal_velocity = nx * (v_x_old - theta_dot_old * lever_y) + ny * (
        v_y_old + theta_dot_old * lever_x
    )
    # The columns of the contact point's velocity Jacobian, projected on the normal and
    # the tangent.
    columns = point_jacobian(lever_x, lever_y, arm_x, arm_y)
    flat = lambda a: a.reshape((-1,) + a.shape[2:])
    normal_jac = tuple(flat(nx * dx + ny * dy) for dx, dy in columns)
    tangent_jac = tuple(flat(-ny * dx + nx * dy) for dx, dy in columns)
    normal_free = flat(nx * point_vx + ny * point_vy)
    tangent_free = flat(-ny * point_vx + nx * point_vy)
    stiffness = environment.contact_stiffness
    damping = 2 * environment.contact_damping_ratio * jnp.sqrt(stiffness * robot.mass)
    # The averaged gap (g_n + g_{n+1}) / 2 = g_mid + (h / 4) (v_{n+1} - v_n).
    gap_average = flat(gap - 0.25 * h * old_normal_velocity)
    bound = flat(environment.contact_friction * warm_normal)
    pieces = _concatenate_pieces(
        _contact_pieces(gap_average, stiffness, damping, h),
        _coulomb_pieces(bound, bound, stick_velocity),
    )
    return _Contacts(
        jac=tuple(jnp.concatenate([a, b]) for a, b in zip(normal_jac, tangent_jac, strict=True)),
        free=jnp.concatenate([normal_free, tangent_free]),
        pieces=pieces,
        normal_x=flat(nx),
        normal_y=flat(ny),
        lever_x=flat(lever_x),
        lever_y=flat(lever_y),
        count=count,
        selected=selected,
        overflow=overflow,
    )
