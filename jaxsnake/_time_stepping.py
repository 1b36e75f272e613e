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

**The convex step.** The function is quadratic on each piece where every component is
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

from ._schema import supports_batch_minor
from ._trig import sincos
from .control import AbstractController, AbstractLinearisingController
from .kinematics import cumulative_sum, k_products, k_transpose_products, v_products
from .robot import SnakeRobot

__all__ = ["MoreauTimeStepping", "DEFAULT_STEP", "supports_time_stepping"]

# The default constant step (s). The scheme's error in the average forward velocity of
# the benchmark workloads falls linearly with the step; at this step it is within the
# accuracy targets for both Coulomb workloads (`benchmarks/results/throughput.md`; at
# 2 ms the directional one misses its target).
DEFAULT_STEP = 1e-3
DEFAULT_STICK_VELOCITY = 1e-8  # m/s


def supports_time_stepping(robot: SnakeRobot, controller: AbstractController) -> bool:
    """Whether `MoreauTimeStepping` applies: an exact, rate-independent friction law (one
    that gives `sliding_force_bounds`) under a linearising controller (2.44)."""
    return isinstance(controller, AbstractLinearisingController) and (
        robot.friction.sliding_force_bounds(robot.mass) is not None
    )


class MoreauTimeStepping(diffrax.AbstractSolver):
    r"""Implicit time-stepping for exact Coulomb friction under the linearising controller.

    Moreau's midpoint scheme with the ground-friction impulse solved as a three-variable
    convex problem in $(\dot\theta_N, \dot{\mathbf p})$ every step, so that links stick and
    slip exactly as the set-valued sign of (2.17)–(2.19) says (see `jaxsnake._time_stepping`
    for the step). First order, with a constant step `dt0` (default 1 ms); the tolerances
    `rtol` and `atol` do not apply to it. The default solver of `jaxsnake.simulate` and
    `jaxsnake.sweep` for `CoulombFriction` and `DirectionalCoulombFriction` without
    smoothing under `LinearisingPD`.

    The work quadratures of the `Trajectory` come from the scheme's own friction forces.
    Its torques `u` at the save times do not: they are recomputed from the closed loop at
    each saved state with the law's sign function, which does not know the force that
    holds a stuck component, so for links that stick they are not the scheme's torques.

    **Arguments:**

    - `stick_velocity`: the band $|v| < \delta$ (m/s) in which a stuck link is held by a
      stiff linear force (the largest speed at which a stuck link creeps), default 1e-8.
    - `max_iterations`: the most active-set iterations per step; the step fails (reported,
      never silent) if the walk has not ended by then. Default: $8N + 32$.
    """

    stick_velocity: float = eqx.field(static=True, default=DEFAULT_STICK_VELOCITY)
    max_iterations: int | None = eqx.field(static=True, default=None)

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    def __check_init__(self):
        if not (isinstance(self.stick_velocity, (int, float)) and self.stick_velocity > 0):
            raise ValueError(
                f"stick_velocity must be a positive number (m/s), got {self.stick_velocity!r}"
            )
        if self.max_iterations is not None and not (
            isinstance(self.max_iterations, int) and self.max_iterations > 0
        ):
            raise ValueError(
                f"max_iterations must be a positive integer or None, got {self.max_iterations!r}"
            )

    def order(self, terms):
        return 1

    def init(self, terms, t0, t1, y0, args):
        # The previous step's impulse and its stuck components: the warm start of the walk.
        robot = args[0]
        batch = y0.shape[1:]
        return jnp.zeros((3,) + batch, y0.dtype), jnp.zeros((2 * robot.n_links,) + batch, bool)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del terms, made_jump
        robot, gait, controller = args
        y1, warm_start, converged = moreau_step(
            robot,
            gait,
            controller,
            t0,
            t1 - t0,
            y0,
            solver_state,
            stick_velocity=self.stick_velocity,
            max_iterations=self.max_iterations,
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
):
    r"""One step of the scheme on the engine's batch-minor state `y`, `(2N+6, B)`: the state
    of (2.35) and the two work quadratures. Every array leaf of the models leads with B.

    `warm_start` is the previous step's `(impulse, stuck)`.

    **Returns:** `(y1, (impulse, stuck), converged)`: the new state, the velocity change
    $\Delta\nu$ of the friction impulse `(3, B)`, which components stick `(2N, B)`, and
    whether each rollout's walk ended.
    """
    n = robot.n_links
    size = 2 * n + 4
    theta, p = y[:n], y[n : n + 2]
    theta_dot, p_dot = y[n + 2 : 2 * n + 2], y[2 * n + 2 : size]
    l, m = robot.half_length, robot.mass
    ml2 = m * l**2

    # 1. The midpoint configuration.
    theta_mid = theta + 0.5 * h * theta_dot
    p_mid = p + 0.5 * h * p_dot
    x_mid = jnp.concatenate([theta_mid, p_mid, theta_dot, p_dot])
    u_bar = _joint_accelerations(robot, gait, controller, t + 0.5 * h, x_mid)

    # 2. The friction-free accelerations of (2.45) at the midpoint (as in
    # `linearised_dynamics_batch_minor`, with f_R = 0).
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

    # 3. The friction impulse. Link CMs relative to the CM (2.11) and velocities (2.12).
    k_t_c, k_t_s, k_t_sw, k_t_cw = k_transpose_products(
        c, s, s * theta_dot_free, c * theta_dot_free
    )
    rel_x, rel_y = -l * k_t_c, -l * k_t_s
    v_x = l * k_t_sw + p_dot[0]
    v_y = -l * k_t_cw + p_dot[1]
    # d v_i / d theta_dot_N = z x (r_i - p); d v_i / d p_dot = identity.
    perp_x, perp_y = -rel_y, rel_x
    ones = jnp.ones_like(s)
    jac = (
        jnp.concatenate([c * perp_x + s * perp_y, -s * perp_x + c * perp_y]),
        jnp.concatenate([c, -s]),
        jnp.concatenate([s, c]),
    )
    free = jnp.concatenate([c * v_x + s * v_y, -s * v_x + c * v_y])
    forward, backward, normal = robot.friction.sliding_force_bounds(m)
    upper = jnp.concatenate([forward * ones, normal * ones])
    lower = jnp.concatenate([backward * ones, normal * ones])
    total_mass = n * m * jnp.ones_like(inertia)
    metric = (inertia, total_mass, total_mass)
    iterations = 8 * n + 32 if max_iterations is None else max_iterations
    impulse, force, stuck, converged = friction_impulse(
        jac, free, upper, lower, metric, h, warm_start, stick_velocity, iterations
    )

    # 4. The new velocities and configuration.
    theta_dot_new = theta_dot_free + impulse[0]
    p_dot_new = p_dot + impulse[1:]
    theta_new = theta_mid + 0.5 * h * theta_dot_new
    p_new = p_mid + 0.5 * h * p_dot_new

    # The joint torques of (2.33a) over the step, for the work quadratures.
    f_t, f_n = force[:n], force[n:]
    f_x, f_y = c * f_t - s * f_n, s * f_t + c * f_n
    k_f_x, k_f_y = k_products(f_x, f_y)
    theta_n_ddot = theta_n_ddot_free + impulse[0] / h
    bias = coriolis - l * (s * k_f_x - c * k_f_y)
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
            y[size + 1 :] + h * jnp.sum(jnp.abs(power), axis=0),
        ]
    )
    return y_new, (impulse, stuck), converged


# ----------------------------------------------------------------------------------------
# The convex friction step
# ----------------------------------------------------------------------------------------


def _solve_symmetric_3x3(h00, h01, h02, h11, h12, h22, b0, b1, b2):
    """Solve a symmetric positive-definite 3 x 3 system by Cholesky, elementwise over a batch."""
    l00 = jnp.sqrt(h00)
    l10 = h01 / l00
    l20 = h02 / l00
    l11 = jnp.sqrt(h11 - l10**2)
    l21 = (h12 - l20 * l10) / l11
    l22 = jnp.sqrt(h22 - l20**2 - l21**2)
    z0 = b0 / l00
    z1 = (b1 - l10 * z0) / l11
    z2 = (b2 - l20 * z0 - l21 * z1) / l22
    x2 = z2 / l22
    x1 = (z1 - l21 * x2) / l11
    x0 = (z0 - l10 * x1 - l20 * x2) / l00
    return jnp.stack([x0, x1, x2])


def friction_impulse(jac, free, upper, lower, metric, h, warm_start, stick_velocity, iterations):
    r"""The minimiser $\Delta\nu$ of
    $\tfrac12\Delta\nu^T\mathbf M\Delta\nu + h\sum_k D_k(a_k + \mathbf j_k\cdot\Delta\nu)$.

    **Arguments:** `jac`, three arrays `(K, *B)`: the rows of $\mathbf j_k$; `free`, the
    friction-free component velocities $a_k$; `upper`, `lower`: $F_k^+$ and $F_k^-$;
    `metric`: the diagonal of $\mathbf M$ (three arrays `*B`); `h`; `warm_start`, the
    previous step's impulse `(3, *B)` and stuck components `(K, *B)`, where the walk
    starts; `stick_velocity` $\delta$; `iterations`, the most iterations.

    $D_k(v) = w_k\,\mathrm{huber}_\delta(v) + b_k v$ with $w = (F^+ + F^-)/2$,
    $b = (F^+ - F^-)/2$: the dissipation of the sliding law, exact outside $|v| < \delta$.

    **Returns:** `(impulse (3, *B), force (K, *B), stuck (K, *B), converged (*B))`: the
    link-frame force components are $-\partial D_k$.
    """
    delta = stick_velocity
    weight = 0.5 * (upper + lower)
    bias = 0.5 * (upper - lower)
    component = jnp.arange(free.shape[0]).reshape((-1,) + (1,) * (free.ndim - 1))

    def pieces(jac, free, weight, bias, metric):
        j0, j1, j2 = jac
        m0, m1, m2 = metric
        stiffness = h * weight / delta

        def velocity(x):
            return free + j0 * x[0] + j1 * x[1] + j2 * x[2]

        def force(v, mode):
            # -dD/dv: the stiff linear force inside the band, the sliding force outside.
            slide = jnp.where(mode == 0, v / delta, mode.astype(v.dtype))
            return -(weight * slide + bias)

        def newton_step(x, v, mode):
            f = force(v, mode)
            g0 = m0 * x[0] - h * jnp.sum(j0 * f, axis=0)
            g1 = m1 * x[1] - h * jnp.sum(j1 * f, axis=0)
            g2 = m2 * x[2] - h * jnp.sum(j2 * f, axis=0)
            k = jnp.where(mode == 0, stiffness, 0.0)
            kj0, kj1, kj2 = k * j0, k * j1, k * j2
            return _solve_symmetric_3x3(
                m0 + jnp.sum(kj0 * j0, axis=0),
                jnp.sum(kj0 * j1, axis=0),
                jnp.sum(kj0 * j2, axis=0),
                m1 + jnp.sum(kj1 * j1, axis=0),
                jnp.sum(kj1 * j2, axis=0),
                m2 + jnp.sum(kj2 * j2, axis=0),
                -g0,
                -g1,
                -g2,
            )

        return velocity, force, newton_step

    frozen = jax.lax.stop_gradient((jac, free, weight, bias, metric))
    velocity, _, newton_step = pieces(*frozen)
    j0, j1, j2 = frozen[0]

    def classify(v):
        return jnp.where(v >= delta, 1, jnp.where(v <= -delta, -1, 0)).astype(jnp.int32)

    def on_own_piece(v, mode):
        return jnp.where(
            mode == 0, jnp.abs(v) <= delta * (1 + 1e-6), mode * v >= delta * (1 - 1e-6)
        )

    def walk(carry):
        i, x, v, mode, _ = carry
        d = newton_step(x, v, mode)
        q = j0 * d[0] + j1 * d[1] + j2 * d[2]
        inverse_q = 1.0 / jnp.where(q == 0, 1.0, q)
        to_upper = (delta - v) * inverse_q
        to_lower = (-delta - v) * inverse_q
        # A sliding component moving towards zero enters its band at the near edge; a
        # stuck one leaves at the edge it moves towards.
        entering = ((mode == 1) & (q < 0)) | ((mode == -1) & (q > 0))
        leaving = (mode == 0) & (q != 0)
        t_edge = jnp.where(
            entering,
            jnp.where(mode == 1, to_upper, to_lower),
            jnp.where(leaving, jnp.where(q > 0, to_upper, to_lower), jnp.inf),
        )
        t_edge = jnp.maximum(t_edge, 0.0)
        first = jnp.min(t_edge, axis=0)
        reached = first >= 1.0  # the Newton point of this piece, with no edge before it
        t = jnp.minimum(first, 1.0)
        x = x + t * d
        v = v + t * q
        switch = (component == jnp.argmin(t_edge, axis=0)) & ~reached
        new_mode = jnp.where(mode == 0, jnp.sign(q).astype(mode.dtype), 0)
        mode = jnp.where(switch, new_mode, mode)
        # The Newton point is the minimiser when it lies on its own piece. It may not when
        # the walk started off its piece (a component held stuck that now slides); then
        # every component is classified by its velocity there and the walk goes on, from
        # its own piece, decreasing the function.
        ended = reached & jnp.all(on_own_piece(v, mode), axis=0)
        mode = jnp.where(reached & ~ended, classify(v), mode)
        return i + 1, x, v, mode, jnp.all(ended)

    def running(carry):
        i, _, _, _, ended = carry
        return (i < iterations) & ~ended

    # The walk starts from the previous step's impulse, with the components that stuck
    # in the previous step held stuck and the others sliding the way they move.
    x0, stuck0 = jax.lax.stop_gradient(warm_start)
    v0 = velocity(x0)
    mode0 = jnp.where(stuck0, 0, classify(v0))
    carry = (0, x0, v0, mode0, jnp.asarray(False))
    _, x, _, mode, _ = jax.lax.while_loop(running, walk, carry)
    v_next = velocity(x + newton_step(x, velocity(x), mode))
    converged = jnp.all(on_own_piece(v_next, mode), axis=0)

    # One Newton step on the final piece with gradients: its value is the minimiser (the
    # step is zero there) and its derivative that of the optimality conditions.
    velocity, force, newton_step = pieces(jac, free, weight, bias, metric)
    x = jax.lax.stop_gradient(x)
    impulse = x + newton_step(x, velocity(x), mode)
    return impulse, force(velocity(impulse), mode), mode == 0, converged
