r"""The step of `MoreauTimeStepping` under a linearising controller: the shape is
prescribed by (2.45a), and friction and contacts act through the three unactuated
velocities $(\dot\theta_N, \dot{\mathbf p})$ of (2.45b) (see
`jaxsnake._solvers.moreau_time_stepping`
for the scheme)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._schema import supports_batch_minor
from .._trig import sincos
from ..kinematics import (
    cumulative_sum,
    k_products,
    k_transpose_products,
    split_state,
    v_products,
)
from .step_terms import (
    contact_forces,
    contact_terms,
    ground_pieces,
    next_state,
    step_impulse,
)

__all__ = ["moreau_step"]

DEFAULT_STICK_VELOCITY = 1e-8  # m/s
DEFAULT_CONTACTS_PER_LINK = "auto"


def _joint_accelerations(robot, gait, controller, t, x):
    r"""$\bar{\mathbf u}$ of (2.45) for a batch-minor state `x` of shape `(2N+4, *batch)`."""

    def one(robot, gait, controller, x):
        return controller.joint_acceleration(robot, x, gait.reference(t, robot, x))

    if supports_batch_minor(gait) and supports_batch_minor(controller):
        return one(robot, gait, controller, x)
    mapped = eqx.if_array(0)
    per_rollout = eqx.filter_vmap(one, in_axes=(mapped, mapped, mapped, 1), out_axes=1)
    return per_rollout(robot, gait, controller, x)


def moreau_step(
    term,
    t,
    h,
    y,
    warm_start,
    *,
    stick_velocity=DEFAULT_STICK_VELOCITY,
    max_iterations=None,
    contacts_per_link=DEFAULT_CONTACTS_PER_LINK,
):
    r"""One step of the scheme on the batch-minor state `y` `(rows, B)` of `term`, a
    `jaxsnake.ClosedLoopTerm` that carries the torques: the state of (2.35), the two work
    quadratures, the contact impulse quadratures and the last step's joint torques (its
    `split`). Every array leaf of the models leads with B.

    `warm_start` is the previous step's `(impulse, modes, contact normal forces)`.

    **Returns:** `(y1, warm_start, converged)`: the new state, this step's warm start for
    the next (the velocity change $\Delta\nu$ `(3, B)`, each component's piece, each
    contact's normal force), and whether each rollout's walk ended.
    """
    robot, gait, controller = term.robot, term.gait, term.controller
    n = robot.n_links
    theta, p, theta_dot, p_dot = split_state(robot, term.split(y).x)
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
    ground = ground_pieces(robot, robot.normal_load_mass, s, stick_velocity)
    pieces = None
    warm_impulse, warm_modes, warm_normal = warm_start
    if obstacles:
        contact = contact_terms(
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
        pieces = contact.pieces
    total_mass = n * m * jnp.ones_like(inertia)
    metric = (inertia, total_mass, total_mass)
    iterations = 4 * free.shape[0] + 32 if max_iterations is None else max_iterations
    impulse, force, modes, converged = step_impulse(
        robot,
        ground,
        jac,
        free,
        pieces,
        metric,
        h,
        (warm_impulse, warm_modes),
        stick_velocity,
        iterations,
    )

    # 4. The new velocities (`next_state` takes the configuration on from the midpoint).
    theta_dot_new = theta_dot_free + impulse[0]
    p_dot_new = p_dot_free + impulse[1:]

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
    y_new = next_state(
        term, y, h, theta_dot, (theta_mid, p_mid), (theta_dot_new, p_dot_new), u, impulses
    )
    return y_new, (impulse, modes, warm_normal), converged
