r"""One implicit step over all N + 2 velocities: torque-controlled joints, with or without
a torque limit, on exact or viscous ground and among obstacles.

Under a torque controller the shape is not prescribed: friction, contacts and the joint
torques all act on every link angle. In the coordinates $(\theta, \mathbf p)$ the
equations of motion (2.33) have the block-diagonal mass matrix
$\mathbf M = \mathrm{diag}(\mathbf M_\theta, Nm\mathbf I_2)$ of (2.34a), and the link
velocities are linear in $\mathbf v = (\dot\theta, \dot{\mathbf p})$ through the
Jacobian of (2.12),
$\dot{\mathbf X} = l\mathbf K^T\mathbf S_\theta\dot\theta + \mathbf e\dot p_x$,
$\dot{\mathbf Y} = -l\mathbf K^T\mathbf C_\theta\dot\theta + \mathbf e\dot p_y$.

**The step** (Moreau's midpoint time-stepping, as `jaxsnake._solvers.moreau_time_stepping`). From
$(t_n, \mathbf q_n, \mathbf v_n)$ with step $h$:

1. the midpoint configuration $\mathbf q_m = \mathbf q_n + \tfrac h2\mathbf v_n$;
2. the velocity change $\Delta\mathbf v = \mathbf v_{n+1} - \mathbf v_n$ minimises the
   strictly convex function
   $$\tfrac12\Delta\mathbf v^T\mathbf M(\mathbf q_m)\Delta\mathbf v
   - h\,\Delta\mathbf v^T\mathbf b
   + h\sum_i D_i(\mathbf J_i\mathbf v_{n+1})
   + h\sum_j \Psi_j(\dot\phi_{j,n+1}),$$
   with $\mathbf b = (-\mathbf W\dot\theta_n^2, Nm\,\mathbf g_\parallel)$ the Coriolis
   terms of (2.34b) and a slope's in-plane gravity; $D_i$ the dissipation of link $i$'s
   ground friction (exact Coulomb or directional with a set-valued sign, or viscous) in
   its frame at $\mathbf q_m$, and the contacts' terms of `jaxsnake.environment`; and
   $\Psi_j$ the potential of joint $j$'s torque,
   $\Psi_j' = -u_j$. The torque is implicit: `TorquePD`'s
   $u_j = k_p(\phi_{ref} - \phi_{j,n+1}) + k_d(\dot\phi_{ref} - \dot\phi_{j,n+1})$ at the
   step's end, $\phi_{n+1} = \phi_m + \tfrac h2\dot\phi_{n+1}$, is affine and decreasing
   in the joint's rate, so $\Psi_j$ is a convex quadratic (a spring–damper that is stable
   at any gain), and the torque clipped at `max_torque` is the derivative of a convex
   Huber-like potential; another torque controller gives its torque and its slope in the
   joint's own rate through `AbstractTorqueController.linearised_torque`;
3. $\mathbf v_{n+1} = \mathbf v_n + \Delta\mathbf v$ and
   $\mathbf q_{n+1} = \mathbf q_m + \tfrac h2\mathbf v_{n+1}$.

The optimality condition of step 2 is the discrete form of (2.33),
$\mathbf M(\mathbf v_{n+1} - \mathbf v_n) = h(\mathbf b + \mathbf D^T\mathbf u
+ \mathbf J^T\mathbf f_R)$, with each friction component in the subdifferential of its
dissipation: stick is exact. Every term is piecewise quadratic (a smoothed law's log-cosh
dissipation is not, and `jaxsnake._solvers.smooth_impulse` wraps the walk in a Newton loop for
it), so the active-set walk of `jaxsnake._solvers.piecewise` minimises it exactly, with
a dense $(N+2)\times(N+2)$ Cholesky
factorisation per iteration; its gradients pass through the optimality conditions on the
final piece. The torques the `Trajectory` reports are the scheme's own, the limit
included. First order in $h$.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp

from .._schema import supports_batch_minor
from .._trig import sincos
from ..kinematics import (
    _difference,
    _k_matrix,
    _v_matrix,
    constant,
    k_transpose_products,
    split_state,
    v_products,
)
from .piecewise import Pieces, _concatenate_pieces
from .step_terms import (
    contact_forces,
    contact_terms,
    ground_pieces,
    next_state,
    step_impulse,
)

__all__ = ["torque_step", "torque_pieces"]


def _per_rollout(function, robot, gait, controller, x):
    """`function(robot, gait, controller, x)` on a batch-minor `x` `(2N+4, *B)`: at once
    when the gait and the controller are written for trailing batch axes, else mapped
    over the rollouts."""
    if supports_batch_minor(gait) and supports_batch_minor(controller):
        return function(robot, gait, controller, x)
    mapped = eqx.if_array(0)
    return eqx.filter_vmap(function, in_axes=(mapped, mapped, mapped, 1), out_axes=1)(
        robot, gait, controller, x
    )


def torque_pieces(torque, slope, limit, rate) -> Pieces:
    r"""The pieces of a joint's torque $u(z) = \mathrm{clip}(u_0 + s(z - z_0), \pm\tau)$ as
    a function of its rate $z$ over the step: affine with slope $s \le 0$ between the
    rates at which it reaches $\pm\tau$, constant beyond (none without a limit)."""
    offset = torque - slope * rate
    if limit is None:  # one piece: its edges are numbers, so the walk knows it at once
        zero = jnp.zeros_like(offset)
        return Pieces(
            lo=-math.inf, hi=math.inf, offset=offset, slope=slope, outer_mean=zero, outer_half=zero
        )
    inf = jnp.full_like(offset, jnp.inf)
    limit = limit * jnp.ones_like(offset)
    damping = -slope
    # With no slope the torque is explicit: clipped once, one piece.
    safe = jnp.where(damping > 0, damping, 1.0)
    lo = jnp.where(damping > 0, (offset - limit) / safe, -inf)
    hi = jnp.where(damping > 0, (offset + limit) / safe, inf)
    offset = jnp.where(damping > 0, offset, jnp.clip(offset, -limit, limit))
    return Pieces(
        lo=lo,
        hi=hi,
        offset=offset,
        slope=slope,
        outer_mean=jnp.zeros_like(offset),
        outer_half=-limit,
    )


def torque_step(
    term,
    t,
    h,
    y,
    warm_start,
    *,
    stick_velocity,
    max_iterations,
    contacts_per_link,
):
    r"""One step of the scheme on the batch-minor state `y` of `term` (as
    `jaxsnake._solvers.prescribed_step.moreau_step`) under a torque controller.

    `warm_start` is the previous step's `(velocity change (N+2, B), modes, contact normal
    forces)`.

    **Returns:** `(y1, warm_start, converged)`.
    """
    robot, gait, controller = term.robot, term.gait, term.controller
    n = robot.n_links
    theta, p, theta_dot, p_dot = split_state(robot, term.split(y).x)
    l, m = robot.half_length, robot.mass
    ml2 = m * l**2
    environment = robot.environment
    obstacles = robot.has_obstacles
    dtype = y.dtype

    # 1. The midpoint configuration, and the state predicted at the step's end with the
    # start velocities, about which the controller's torque is taken.
    theta_mid = theta + 0.5 * h * theta_dot
    p_mid = p + 0.5 * h * p_dot
    x_end = jnp.concatenate(
        [theta_mid + 0.5 * h * theta_dot, p_mid + 0.5 * h * p_dot, theta_dot, p_dot]
    )

    def linearised(robot, gait, controller, x):
        reference = gait.reference(t + h, robot, x)
        torque, slope, limit = controller.linearised_torque(robot, x, reference, h)
        slope = slope * jnp.ones_like(torque)
        limit = None if limit is None else limit * jnp.ones_like(torque)
        return torque, slope, limit

    torque, slope, limit = _per_rollout(linearised, robot, gait, controller, x_end)

    # 2. The mass matrix M_theta (2.34a) at the midpoint, the Coriolis terms W theta_dot^2
    # (2.34b) and a slope's gravity, which has no moment about the CM.
    s, c = sincos(theta_mid)
    like = s[0]
    v_matrix = constant(_v_matrix(n), s)[(...,) + (None,) * (s.ndim - 1)]
    cos_difference = c[:, None] * c[None, :] + s[:, None] * s[None, :]
    eye = jnp.eye(n, dtype=dtype)[(...,) + (None,) * (s.ndim - 1)]
    mass_theta = robot.inertia * eye + ml2 * v_matrix * cos_difference  # (N, N, *B)
    total_mass = n * m * jnp.ones_like(like)
    metric = jnp.zeros((n + 2, n + 2) + like.shape, dtype)
    metric = metric.at[:n, :n].set(mass_theta)
    metric = metric.at[n, n].set(total_mass).at[n + 1, n + 1].set(total_mass)
    v_c2, v_s2 = v_products(c * theta_dot**2, s * theta_dot**2)
    coriolis = ml2 * (s * v_c2 - c * v_s2)
    momentum_p = jnp.zeros((2,) + like.shape, dtype)
    if environment is not None:
        a_x, a_y = environment.slope_acceleration()
        momentum_p = jnp.stack([total_mass * a_x, total_mass * a_y])
    momentum = h * jnp.concatenate([-coriolis, momentum_p])

    # 3. The components. Ground friction: each link's velocity (2.12) at v_n in its frame,
    # and the Jacobian of (2.12): d X_i / d theta_dot_j = l K_ji s_j, d Y_i / d theta_dot_j
    # = -l K_ji c_j.
    k_t_c, k_t_s, k_t_sw, k_t_cw = k_transpose_products(c, s, s * theta_dot, c * theta_dot)
    rel_x, rel_y = -l * k_t_c, -l * k_t_s
    v_x = l * k_t_sw + p_dot[0]
    v_y = -l * k_t_cw + p_dot[1]
    k_matrix = constant(_k_matrix(n), s)[(...,) + (None,) * (s.ndim - 1)]  # K[j, i]
    jac_x = l * k_matrix * s[:, None]  # (j, i, *B)
    jac_y = -l * k_matrix * c[:, None]
    ground_t = c[None] * jac_x + s[None] * jac_y
    ground_n = -s[None] * jac_x + c[None] * jac_y
    difference = _difference(n)  # D (2.1), (N-1, N)
    batch_axes = (1,) * (s.ndim - 1)
    zero_joint = jnp.zeros((n - 1,) + like.shape, dtype)
    jac = [
        jnp.concatenate(
            [
                ground_t[j],
                ground_n[j],
                zero_joint + constant(difference[:, j], s).reshape((n - 1,) + batch_axes),
            ]
        )
        for j in range(n)
    ]
    jac += [
        jnp.concatenate([c, -s, zero_joint]),
        jnp.concatenate([s, c, zero_joint]),
    ]
    rate = theta_dot[:-1] - theta_dot[1:]
    free = jnp.concatenate([c * v_x + s * v_y, -s * v_x + c * v_y, rate])
    ground = ground_pieces(robot, robot.normal_load_mass, s, stick_velocity)
    pieces = torque_pieces(torque, slope, limit, rate)
    warm_impulse, warm_modes, warm_normal = warm_start
    joints_end = 3 * n - 1
    if obstacles:
        links = jnp.arange(n).reshape((1, n) + (1,) * (s.ndim - 1))

        def point_jacobian(lever_x, lever_y, arm_x, arm_y):
            # A contact point moves with its link's CM and turns with the link.
            columns = [
                (
                    jac_x[j][None] - jnp.where(links == j, lever_y, 0.0),
                    jac_y[j][None] + jnp.where(links == j, lever_x, 0.0),
                )
                for j in range(n)
            ]
            return columns + [(1.0, 0.0), (0.0, 1.0)]

        contact = contact_terms(
            environment,
            robot,
            h,
            p_mid,
            rel_x,
            rel_y,
            c,
            s,
            theta_dot,
            v_x,
            v_y,
            theta_dot,
            v_x,
            v_y,
            warm_normal,
            stick_velocity,
            contacts_per_link,
            point_jacobian,
        )
        if contact.selected is not None:
            warm_modes = warm_modes.at[joints_end:].set(2)
        jac = [jnp.concatenate([a, b]) for a, b in zip(jac, contact.jac, strict=True)]
        free = jnp.concatenate([free, contact.free])
        pieces = _concatenate_pieces(pieces, contact.pieces)
    iterations = 4 * free.shape[0] + 32 if max_iterations is None else max_iterations
    change, force, modes, converged = step_impulse(
        robot,
        ground,
        tuple(jac),
        free,
        pieces,
        metric,
        h,
        (warm_impulse, warm_modes),
        stick_velocity,
        iterations,
        momentum=momentum,
    )

    # 4. The new velocities (`next_state` takes the configuration on from the midpoint);
    # the torques are the joint components' forces.
    theta_dot_new = theta_dot + change[:n]
    p_dot_new = p_dot + change[n:]
    u = force[2 * n : joints_end]
    impulses = []
    if obstacles:
        *_, impulses, warm_normal = contact_forces(environment, contact, force[joints_end:], h, n)
        converged = converged & ~contact.overflow
    y_new = next_state(
        term, y, h, theta_dot, (theta_mid, p_mid), (theta_dot_new, p_dot_new), u, impulses
    )
    return y_new, (change, modes, warm_normal), converged
