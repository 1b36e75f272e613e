r"""The ground-friction and contact terms of a `MoreauTimeStepping` step's convex problem.

Each is a scalar component velocity $v_k = a_k + \mathbf j_k\cdot\Delta$ with a convex,
piecewise-quadratic dissipation (`jaxsnake._solvers.piecewise.Pieces`): a link's tangential and
normal ground friction in its frame (2.17)–(2.25), and a contact's normal force and its
friction (`jaxsnake.environment`). Both steps build them, the three-unknown step under a
linearising controller (`jaxsnake._solvers.prescribed_step`) and the one over all N + 2
velocities under a torque controller (`jaxsnake._solvers.torque_step`); they differ only in the
Jacobian, which `contact_terms` takes as a function. A smoothed law's ground friction is
smooth instead (`smooth_ground_force`), and `step_impulse` then minimises the problem by
the outer Newton loop of `jaxsnake._solvers.smooth_impulse`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array

from ..environment import contact_geometry
from ..robot import SnakeRobot
from .piecewise import (
    Pieces,
    _concatenate_pieces,
    _contact_pieces,
    _coulomb_pieces,
    _viscous_pieces,
    piecewise_impulse,
)
from .smooth_impulse import smooth_impulse

__all__ = [
    "Contacts",
    "next_state",
    "contact_forces",
    "contact_terms",
    "contacts_per_link_of",
    "contacts_resolved",
    "ground_pieces",
    "smooth_ground_force",
    "step_impulse",
]

# Under contacts_per_link = "auto": a link resolves its three nearest pegs and both ends
# of its two nearest walls (a link in a corner).
AUTO_PEG_CONTACTS = 3
AUTO_WALLS = 2


def ground_pieces(robot, normal_load_mass, like, stick_velocity):
    """Each link's tangential then normal ground friction: a sliding law's pieces (exact,
    stuck within `stick_velocity`) or a viscous law's, `(2N, *B)`; None for a smooth law
    (`smooth_ground_force`)."""
    if robot.friction.smooth_dissipative():
        return None
    bounds = robot.friction.sliding_force_bounds(normal_load_mass)
    if bounds is not None:
        forward, backward, normal = bounds
        ones = jnp.ones_like(like)
        upper = jnp.concatenate([forward * ones, normal * ones])
        lower = jnp.concatenate([backward * ones, normal * ones])
        return _coulomb_pieces(upper, lower, stick_velocity)
    ct, cn = robot.friction.viscous_coefficients()
    return _concatenate_pieces(_viscous_pieces(ct, like), _viscous_pieces(cn, like))


def smooth_ground_force(robot, normal_load_mass):
    """For a smooth dissipative law (`AbstractFriction.smooth_dissipative`), the function
    from each link's tangential then normal velocity `(2N, *B)` to its force and the
    force's derivative in that velocity, by forward mode (the law is separable, so one
    tangent gives every component's); None for other laws."""
    friction = robot.friction
    if not friction.smooth_dissipative():
        return None
    n = robot.n_links

    def force(v):
        def law(v_t, v_n):
            return friction.link_frame_force(normal_load_mass, v_t, v_n)

        ones = jnp.ones_like(v[:n])
        (f_t, f_n), (df_t, df_n) = jax.jvp(law, (v[:n], v[n:]), (ones, ones))
        return jnp.concatenate([f_t, f_n]), jnp.concatenate([df_t, df_n])

    return force


def step_impulse(
    robot,
    ground,
    jac,
    free,
    pieces,
    metric,
    h,
    warm_start,
    stick_velocity,
    iterations,
    momentum=None,
):
    """The minimiser of the step's problem whose first 2N components are the ground's:
    `ground`, their pieces (`ground_pieces`) or, for a smooth law, None; `pieces`, the
    other components' (None when there are none). The walk alone minimises a piecewise
    quadratic problem (`jaxsnake._solvers.piecewise.piecewise_impulse`); a smooth law's needs the
    outer Newton loop of `jaxsnake._solvers.smooth_impulse`. Returns what both return."""
    if ground is not None:
        every = ground if pieces is None else _concatenate_pieces(ground, pieces)
        return piecewise_impulse(
            jac, free, every, metric, h, warm_start, stick_velocity, iterations, momentum=momentum
        )
    return smooth_impulse(
        jac,
        free,
        smooth_ground_force(robot, robot.normal_load_mass),
        2 * robot.n_links,
        pieces,
        metric,
        h,
        warm_start,
        stick_velocity,
        iterations,
        momentum=momentum,
    )


def smallest(values, k: int):
    """The `k` smallest of `values` along its last axis, ascending, and their indices (the
    lower index first among equal values), as `jax.lax.top_k` of `-values` gives them.

    By `k` passes of `argmin`, each masking the one it found: for the few contacts a link
    resolves, this is far quicker than `top_k`, which XLA:CPU lowers to a sort with a
    called comparator (what obstacles cost: `benchmarks/results/torque-stepping.md`)."""
    positions = jnp.arange(values.shape[-1])
    found, indices = [], []
    for _ in range(k):
        index = jnp.argmin(values, axis=-1)
        found.append(jnp.take_along_axis(values, index[..., None], axis=-1)[..., 0])
        indices.append(index)
        values = jnp.where(positions == index[..., None], jnp.inf, values)
    return jnp.stack(found, axis=-1), jnp.stack(indices, axis=-1)


def contacts_per_link_of(environment, contacts_per_link):
    """The number of contacts per link a step resolves: `"auto"` made a number for this
    environment's pegs and walls; None (all) and numbers as given."""
    if contacts_per_link == "auto":
        pegs = min(environment.n_pegs, AUTO_PEG_CONTACTS)
        return pegs + 2 * min(environment.n_walls, AUTO_WALLS)
    return contacts_per_link


def contacts_resolved(robot: SnakeRobot, contacts_per_link) -> tuple[int, int, int]:
    """(C, M, R): the contacts of a link with every obstacle, how many of them (the
    nearest) each step resolves, and the step's components per resolved contact (its
    normal, and a tangential one where contacts have friction); (0, 0, 0) without
    obstacles."""
    if not robot.has_obstacles:
        return 0, 0, 0
    environment = robot.environment
    every = environment.n_pegs + 2 * environment.n_walls
    contacts_per_link = contacts_per_link_of(environment, contacts_per_link)
    resolved = every if contacts_per_link is None else min(every, contacts_per_link)
    return every, resolved, 2 if environment.has_contact_friction else 1


class Contacts(eqx.Module):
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


def contact_forces(environment, contact: Contacts, force, h, n):
    """The contact components' forces `force` (normal, then tangential where contacts
    have friction) as link forces:
    `(f_x, f_y, moment, impulses, normal)`, the force on each link and its moment about
    the link's CM `(N, *B)`, the step's impulses per obstacle (for the state's
    quadratures, a list of the x and y parts) and every contact's normal force (the next
    step's warm start)."""
    pairs = contact.normal_x.shape[0]
    shape = contact.normal_x.shape
    nx, ny = (
        contact.normal_x.reshape((-1, n) + shape[1:]),
        contact.normal_y.reshape((-1, n) + shape[1:]),
    )
    lam = force[:pairs].reshape(nx.shape)
    cf_x, cf_y = lam * nx, lam * ny  # (C, N, *B)
    if environment.has_contact_friction:
        f_tangent = force[pairs:].reshape(nx.shape)
        cf_x, cf_y = cf_x - f_tangent * ny, cf_y + f_tangent * nx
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


def contact_terms(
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
) -> Contacts:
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
        nearest, order = smallest(jax.lax.stop_gradient(moved[0]), contacts_per_link + 1)
        overflow = jnp.any(nearest[..., -1] <= 0, axis=0)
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
    normal_free = flat(nx * point_vx + ny * point_vy)
    stiffness = environment.contact_stiffness
    damping = 2 * environment.contact_damping_ratio * jnp.sqrt(stiffness * robot.mass)
    # The averaged gap (g_n + g_{n+1}) / 2 = g_mid + (h / 4) (v_{n+1} - v_n).
    gap_average = flat(gap - 0.25 * h * old_normal_velocity)
    pieces = _contact_pieces(gap_average, stiffness, damping, h)
    jac, free = normal_jac, normal_free
    if environment.has_contact_friction:  # the tangential components, after the normal ones
        tangent_jac = tuple(flat(-ny * dx + nx * dy) for dx, dy in columns)
        tangent_free = flat(-ny * point_vx + nx * point_vy)
        bound = flat(environment.contact_friction * warm_normal)
        pieces = _concatenate_pieces(pieces, _coulomb_pieces(bound, bound, stick_velocity))
        jac = tuple(jnp.concatenate([a, b]) for a, b in zip(jac, tangent_jac, strict=True))
        free = jnp.concatenate([free, tangent_free])
    return Contacts(
        jac=jac,
        free=free,
        pieces=pieces,
        normal_x=flat(nx),
        normal_y=flat(ny),
        lever_x=flat(lever_x),
        lever_y=flat(lever_y),
        count=count,
        selected=selected,
        overflow=overflow,
    )


def next_state(term, y, h, theta_dot, midpoint, velocities, u, impulses):
    r"""The state of `term` (a `jaxsnake.ClosedLoopTerm`) after a step of Moreau's
    midpoint scheme from `y`: the configuration $\mathbf q_{n+1} = \mathbf q_m +
    \tfrac h2\mathbf v_{n+1}$ from the `midpoint` configuration, the pair $(\theta,
    \mathbf p)$, and the new `velocities`, the pair $(\dot\theta, \dot{\mathbf p})$;
    the work quadratures advanced by the power of the step's torques `u` at the mean joint
    rates over the step (from the start's `theta_dot`); the contact impulses advanced by
    `impulses` (a list of the x and y parts, empty without obstacles); and the step's
    torques, which the `Trajectory` reports (they hold stuck links, press on obstacles and
    meet the torque limit)."""
    start = term.split(y)
    midpoint, velocities = jnp.concatenate(midpoint), jnp.concatenate(velocities)
    rate = 0.5 * (theta_dot + velocities[: term.robot.n_links])
    power = u * (rate[:-1] - rate[1:])
    contact_impulse = start.contact_impulse
    if impulses:
        contact_impulse = contact_impulse + jnp.concatenate(impulses)
    return term.join(
        x=jnp.concatenate([midpoint + 0.5 * h * velocities, velocities]),
        work=start.work + h * jnp.sum(power, axis=0),
        absolute_work=start.absolute_work + h * jnp.sum(jnp.abs(power), axis=0),
        contact_impulse=contact_impulse,
        u=u,
    )
