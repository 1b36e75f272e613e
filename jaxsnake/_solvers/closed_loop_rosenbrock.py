r"""A Rosenbrock solver for the stiff closed loop of `TorquePD`, that steps a whole batch
as one system.

**Why.** Under `TorquePD` the link angles obey (2.33a),

$$\mathbf M_\theta\ddot\theta = \mathbf D^T\mathbf u + \mathbf r(\theta, \dot\theta,
\dot{\mathbf p}), \qquad \mathbf u = k_p(\phi_{ref} - \mathbf D\theta)
+ k_d(\dot\phi_{ref} - \mathbf D\dot\theta),$$

with $\mathbf r$ the Coriolis and friction terms (2.34b). The gains act on the small link
inertia $J = ml^2/3$ of $\mathbf M_\theta$ (2.34a), so the closed loop (2.35) has fast,
damped joint modes (rates of order $k_d/J$), and an explicit method's step is bounded by
them, not by the motion. An implicit Runge–Kutta method (`diffrax.Kvaerno5`) solves a
nonlinear system per stage with Newton's method, which the engine cannot batch, so
`jaxsnake.sweep` runs such a solver rollout by rollout.

**The scheme.** A Rosenbrock method is linearly implicit: each stage solves one linear
system with the matrix $\mathbf I - \gamma h\mathbf A$, where $\mathbf A$ is the Jacobian
of the vector field at the start of the step, and no Newton iteration is needed. Here:

- $\mathbf A$ is the exact Jacobian of the engine's closed loop — the state of (2.35) and
  the two work quadratures — by forward-mode differentiation, one Jacobian-vector product
  per column (the $2N+4$ states and time), with $\partial f/\partial t$ for the moving
  reference. The saturation of `max_torque` enters as the clipped law's own slope: zero
  for a saturated joint.
- The linear systems are solved in the velocities only. The rows of (2.35) for the
  positions are $\dot\theta$ and $\dot{\mathbf p}$ themselves, so eliminating the positions
  leaves, per rollout, the $(N+2)\times(N+2)$ system
  $(\mathbf I - \tau\mathbf A_v - \tau^2\mathbf A_x)\,\delta\mathbf v = \dots$ with
  $\tau = \gamma h$ and $\mathbf A_x, \mathbf A_v$ the Jacobian of the accelerations with
  respect to the positions and the velocities; it is factorised (LU) and inverted once
  per step, so that each stage's solve is one small matrix-vector product.
- The method is Rodas5P (Steinebach 2023): eight stages, order 5 with an embedded order
  4 for the step-size control, stiffly accurate and L-stable, with conditions that keep
  its order for stiff components that follow a moving slow solution (the fast joint modes
  here, driven by the gait), and a dense output of order 4 for save times inside a step.

The solver is not a `diffrax.AbstractImplicitSolver`: `jaxsnake.sweep` and a batched
`jaxsnake.simulate` integrate a batch as one system with one shared step, exactly as with
an explicit solver. What was measured against the alternatives (a W-matrix of the PD
torque alone, lower-order methods, Kvaerno5, Tsit5) is in
`benchmarks/results/torque-scheme.md`.

**A W-matrix of the PD torque only** (`jacobian="pd_torque"`). The stiff part of the closed
loop is known in closed form: the map
$(\delta\theta, \delta\dot\theta) \mapsto (\delta\dot\theta, -\mathbf M_\theta^{-1}\mathbf D^T
\mathbf S(k_p\mathbf D\delta\theta + k_d\mathbf D\delta\dot\theta))$, with $\mathbf S$ the
diagonal of 1 for a joint within `max_torque` and 0 for a saturated one, whose systems
reduce to one symmetric positive-definite N × N solve per rollout,
$(\mathbf M_\theta + \tau k_d\mathbf D^T\mathbf S\mathbf D + \tau^2 k_p\mathbf D^T\mathbf S
\mathbf D)\,\delta\dot\theta = \dots$ (Cholesky). Used in a Rosenbrock-W method (one whose
order holds for any matrix in place of the Jacobian; `method="ros34pw2"`, Rang and
Angermann 2005), it is stable at any step, but the parts it leaves out (the dependence of
$\mathbf M_\theta$ on the angles, friction, Coriolis, the work quadratures) make the
method lose accuracy at the fast modes, and it needs far more steps than the exact
Jacobian at the same tolerance. It is kept to make that comparison reproducible.
"""

from __future__ import annotations

from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._closed_loop_term import ClosedLoopTerm, closed_loop_of
from ..control import TorquePD, joint_state
from ..dynamics import DENSE_SOLVE_MAX_LINKS, mass_matrix
from ..robot import SnakeRobot
from .rosenbrock_tableaus import TABLEAUS

__all__ = ["ClosedLoopRosenbrock"]


_JACOBIANS = ("closed_loop", "pd_torque")


# ----------------------------------------------------------------------------------------
# Dense output
# ----------------------------------------------------------------------------------------


class _StepInterpolation(diffrax.AbstractLocalInterpolation):
    r"""$y(t_0 + \vartheta h) = (1-\vartheta)y_0 + \vartheta y_1
    + \vartheta(1-\vartheta)\sum_k\vartheta^k K_k$ over one step."""

    t0: Float[Array, ""]
    t1: Float[Array, ""]
    y0: Array
    y1: Array
    dense: Array  # (K, *y.shape)

    def evaluate(self, t0, t1=None, left=True):
        del left
        if t1 is not None:
            return self.evaluate(t1) - self.evaluate(t0)
        s = (t0 - self.t0) / (self.t1 - self.t0)
        bubble = jnp.polyval(self.dense[::-1], s)
        return (1 - s) * self.y0 + s * self.y1 + s * (1 - s) * bubble


# ----------------------------------------------------------------------------------------
# The linear systems
# ----------------------------------------------------------------------------------------

_MAPPED = eqx.if_array(0)


class _ClosedLoopJacobian(eqx.Module):
    r"""$\mathbf I - \tau\mathbf A$ for the exact Jacobian $\mathbf A$ of the closed loop,
    factorised in the velocities; batch-minor like the engine's state, `(2N+6, B)`."""

    n_links: int = eqx.field(static=True)
    tau: Array
    positions: Array  # (B, N+2, N+2): d(accelerations)/d(theta, p)
    work: Array  # (B, 2, 2N+4): d(work quadratures)/d(state)
    time_rate: Array  # (2N+6, B): df/dt
    inverse: Array  # (B, N+2, N+2): of I - tau A_v - tau^2 A_x

    @classmethod
    def linearise(cls, terms, t, y, tau):
        """Linearise the vector field of `terms` (a `jaxsnake.ClosedLoopTerm`, or Diffrax's
        wrapping of it) at `(t, y)`; returns `(f(t, y), the factorised matrix)`."""
        n = closed_loop_of(terms).robot.n_links
        size = 2 * n + 4
        f0, linear = jax.linearize(lambda state, time: terms.vf(time, state, None), y, t)
        # One tangent per state column and one for time; the rollouts are independent, so
        # a tangent that is one in row k for every rollout gives column k of each of their
        # Jacobians at once.
        columns = jnp.arange(size + 1)
        rows = jnp.arange(y.shape[0])
        one_hot = (rows[None, :] == columns[:, None]) & (columns[:, None] < size)
        state_tangents = jnp.broadcast_to(one_hot.astype(y.dtype)[..., None], (size + 1,) + y.shape)
        time_tangents = (columns == size).astype(y.dtype)
        derivatives = jax.vmap(linear)(state_tangents, time_tangents)  # (size+1, 2N+6, B)
        jacobian = jnp.transpose(derivatives[:size], (2, 1, 0))  # (B, rows, columns)
        half = n + 2
        acceleration = jacobian[:, half:size]
        positions, velocities = acceleration[:, :, :half], acceleration[:, :, half:]
        eye = jnp.eye(half, dtype=y.dtype)
        matrix = eye - tau * velocities - tau**2 * positions
        return f0, cls(
            n_links=n,
            tau=tau,
            positions=positions,
            work=jacobian[:, size:],
            time_rate=derivatives[size],
            inverse=_inverse(matrix),
        )

    def solve(self, rhs, time_scale):
        r"""$(\mathbf I - \tau\mathbf A)^{-1}$(rhs + time_scale $\partial f/\partial t$)."""
        rhs = rhs + time_scale * self.time_rate
        half = self.n_links + 2
        r_position, r_velocity, r_work = rhs[:half], rhs[half : 2 * half], rhs[2 * half :]
        tau = self.tau
        # The position rows read z_x - tau z_v = r_x: eliminate z_x.
        target = r_velocity + tau * jnp.einsum("bij,jb->ib", self.positions, r_position)
        velocity = jnp.einsum("bij,jb->ib", self.inverse, target)
        position = r_position + tau * velocity
        state = jnp.concatenate([position, velocity], axis=0)
        work = r_work + tau * jnp.einsum("bij,jb->ib", self.work, state)
        return jnp.concatenate([state, work], axis=0)


def _inverse(matrix):
    """The inverses of a batch of small matrices `(B, n, n)`, from their LU factors.

    A stage's solve is then one matrix-vector product per rollout, which is cheaper than
    the triangular solves it replaces for the few-link robots of a sweep; the matrices
    are well conditioned (the identity plus a step times the Jacobian).
    """
    eye = jnp.broadcast_to(jnp.eye(matrix.shape[-1], dtype=matrix.dtype), matrix.shape)
    return jax.scipy.linalg.lu_solve(jax.scipy.linalg.lu_factor(matrix), eye)


def _pd_linearisation(robot: SnakeRobot, gait, controller: TorquePD, t, x):
    r"""The PD law of one rollout, linearised: $(k_p\mathbf s, k_d\mathbf s, \mathbf q)$.

    $k_p s_i$ and $k_d s_i$, shape `(N-1,)`, are the slopes $-\partial u_i/\partial\phi_i$
    and $-\partial u_i/\partial\dot\phi_i$, with $s_i = 0$ for a joint whose unclipped
    torque exceeds `max_torque`; $\mathbf q = \mathbf D^T\mathbf S(k_p\dot\phi_{ref}
    + k_d\ddot\phi_{ref})$, shape `(N,)`, is $\mathbf D^T\partial\mathbf u/\partial t$.
    """
    n_joints = robot.n_links - 1
    kp = jnp.broadcast_to(controller.kp, (n_joints,)).astype(x.dtype)
    kd = jnp.broadcast_to(controller.kd, (n_joints,)).astype(x.dtype)
    phi_ref, phi_ref_dot, phi_ref_ddot = gait.reference(t, robot, x)
    if controller.max_torque is not None:
        phi, phi_dot = joint_state(robot, x)
        u = kp * (phi_ref - phi) + kd * (phi_ref_dot - phi_dot)
        within = (jnp.abs(u) < controller.max_torque).astype(x.dtype)
        kp, kd = kp * within, kd * within
    return kp, kd, _joint_sum(kp * phi_ref_dot + kd * phi_ref_ddot)


def _joint_sum(u):
    r"""$\mathbf D^T\mathbf u$ along axis 0: $u_1$, $u_i - u_{i-1}$, ..., $-u_{N-1}$."""
    zero = jnp.zeros_like(u[:1])
    return jnp.concatenate([u, zero]) - jnp.concatenate([zero, u])


def _joint_stiffness(weights):
    r"""$\mathbf D^T\mathrm{diag}(w)\mathbf D$ (tridiagonal), shape `(B, N, N)`, for joint
    weights `w` of shape `(B, N-1)`."""
    zero = jnp.zeros(weights.shape[:-1] + (1,), weights.dtype)
    right = jnp.concatenate([weights, zero], axis=-1)  # w_i on row i
    left = jnp.concatenate([zero, weights], axis=-1)  # w_{i-1} on row i
    n = right.shape[-1]
    main = (left + right)[..., :, None] * jnp.eye(n, dtype=weights.dtype)
    upper = -right[..., :, None] * jnp.eye(n, k=1, dtype=weights.dtype)
    return main + upper + jnp.swapaxes(upper, -1, -2)


class _PDTorqueJacobian(eqx.Module):
    r"""$\mathbf I - \tau\mathbf A$ for the PD torque's part $\mathbf A$ of the Jacobian
    (see the module documentation), factorised as one N × N SPD matrix per rollout."""

    n_links: int = eqx.field(static=True)
    tau: Array
    mass: Array  # (B, N, N): M_theta at the start of the step
    kp_s: Array  # (N-1, B)
    torque_rate: Array  # (N, B): D^T du/dt
    cholesky: Array  # (B, N, N): of M + tau kd D^T S D + tau^2 kp D^T S D

    @classmethod
    def linearise(cls, terms, t, y, tau):
        term = closed_loop_of(terms)
        robot, gait, controller = term.robot, term.gait, term.controller
        n = robot.n_links
        x = y[: 2 * n + 4].T
        mass = eqx.filter_vmap(mass_matrix, in_axes=(_MAPPED, 0))(robot, x[:, :n])
        kp_s, kd_s, rate = eqx.filter_vmap(
            _pd_linearisation, in_axes=(_MAPPED, _MAPPED, _MAPPED, None, 0)
        )(robot, gait, controller, t, x)
        matrix = mass + _joint_stiffness(tau * kd_s + tau**2 * kp_s)
        return terms.vf(t, y, None), cls(
            n_links=n,
            tau=tau,
            mass=mass,
            kp_s=kp_s.T,
            torque_rate=rate.T,
            cholesky=jnp.linalg.cholesky(matrix),
        )

    def solve(self, rhs, time_scale):
        n = self.n_links
        r_theta, r_p = rhs[:n], rhs[n : n + 2]
        r_theta_dot, r_p_dot = rhs[n + 2 : 2 * n + 2], rhs[2 * n + 2 : 2 * n + 4]
        tau = self.tau
        # Eliminating the angles: (M + tau Gd + tau^2 Gp) z = M r_theta_dot - tau Gp r_theta,
        # and the time rate M^{-1} D^T du/dt enters M r_theta_dot as D^T du/dt.
        gp_r_theta = _joint_sum(self.kp_s * (r_theta[:-1] - r_theta[1:]))
        target = jnp.einsum("bij,jb->ib", self.mass, r_theta_dot) - tau * gp_r_theta
        target = target + time_scale * self.torque_rate
        theta_dot = jax.scipy.linalg.cho_solve((self.cholesky, True), target.T[..., None])
        theta_dot = theta_dot[..., 0].T
        return jnp.concatenate(
            [r_theta + tau * theta_dot, r_p + tau * r_p_dot, theta_dot, rhs[2 * n + 2 :]], axis=0
        )


# ----------------------------------------------------------------------------------------
# The solver
# ----------------------------------------------------------------------------------------


def _check_term(term: ClosedLoopTerm, jacobian: str):
    controller = term.controller
    if jacobian == "pd_torque" and not isinstance(controller, TorquePD):
        raise TypeError(
            "controller must be a TorquePD for ClosedLoopRosenbrock(jacobian='pd_torque'), "
            f"whose matrix is the PD torque's; got {type(controller).__name__}"
        )


class ClosedLoopRosenbrock(diffrax.AbstractAdaptiveSolver):
    r"""Rosenbrock solver (linearly implicit) for the stiff closed loop (2.35) of `TorquePD`,
    with the exact Jacobian of the closed loop, one linear solve in the $N+2$ velocities per
    stage and rollout, and no Newton iterations, so that a batch shares one adaptive step.

    `jaxsnake.default_solver` chooses it for `TorquePD` when its gains make the closed loop
    stiff; it can also be passed explicitly:
    `jaxsnake.simulate(robot, gait, jaxsnake.TorquePD(kp, kd), t1, solver=ClosedLoopRosenbrock())`
    or `jaxsnake.sweep(..., solver=ClosedLoopRosenbrock())`. It works with any controller
    and friction law of the engine; it pays off where the closed loop is stiff. See the
    module documentation for the scheme.

    Each step costs one Jacobian of the closed loop by forward-mode differentiation
    ($2N+5$ Jacobian-vector products), one LU factorisation of an $(N+2)\times(N+2)$ matrix
    per rollout, and per stage one evaluation of the vector field and one pair of
    triangular solves.

    **Arguments:**

    - `method`: `"rodas5p"` (the default; eight stages, order 5, dense output of order 4)
      or `"ros34pw2"` (four stages, order 3 with any matrix in place of the Jacobian,
      cubic Hermite dense output at one more evaluation per step).
    - `jacobian`: `"closed_loop"` (the default; exact) or `"pd_torque"` (only the PD torque
      of a `TorquePD` through $\mathbf M_\theta$; for comparison, see the module
      documentation).

    It steps a `jaxsnake.ClosedLoopTerm` (its `term_structure`; Diffrax refuses it any
    other term), from which it reads the robot and the controller.

    **Raises:** `ValueError` for an unknown `method` or `jacobian`; when the solve is set
    up, `TypeError` for `jacobian="pd_torque"` with a controller that is not a `TorquePD`,
    and `ValueError` for a robot of more than `DENSE_SOLVE_MAX_LINKS` links (the Jacobian
    is dense).
    """

    term_structure: ClassVar = ClosedLoopTerm
    interpolation_cls: ClassVar = _StepInterpolation

    method: str = eqx.field(static=True, default="rodas5p")
    jacobian: str = eqx.field(static=True, default="closed_loop")

    def __check_init__(self):
        if not isinstance(self.method, str) or self.method not in TABLEAUS:
            raise ValueError(f"method must be one of {sorted(TABLEAUS)}, got {self.method!r}")
        if not isinstance(self.jacobian, str) or self.jacobian not in _JACOBIANS:
            raise ValueError(f"jacobian must be one of {list(_JACOBIANS)}, got {self.jacobian!r}")

    def order(self, terms):
        del terms
        return TABLEAUS[self.method].order

    def error_order(self, terms):
        del terms
        return TABLEAUS[self.method].order

    def init(self, terms, t0, t1, y0, args):
        del t0, t1, y0, args
        term = closed_loop_of(terms)
        _check_term(term, self.jacobian)
        n = term.robot.n_links
        if n > DENSE_SOLVE_MAX_LINKS:
            raise ValueError(
                f"n_links = {n} is more than {DENSE_SOLVE_MAX_LINKS}, the most links for "
                "ClosedLoopRosenbrock: its Jacobian of the closed loop is dense, "
                f"{2 * n + 6} x {2 * n + 5} per rollout"
            )
        return None

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del solver_state, made_jump  # nothing carried between steps
        return _rosenbrock_step(self, terms, t0, t1, y0, args)

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)


@eqx.filter_jit
def _rosenbrock_step(solver: ClosedLoopRosenbrock, terms, t0, t1, y0, args):
    """`ClosedLoopRosenbrock.step`, compiled as a function of its own: Diffrax traces a
    solver's step at several places (its loop's body, the checkpointed loop's structure),
    and JAX then traces this once per shape."""
    tableau = TABLEAUS[solver.method]
    matrix_cls = _ClosedLoopJacobian if solver.jacobian == "closed_loop" else _PDTorqueJacobian
    h = terms.contr(t0, t1)
    tau = tableau.gamma * h
    f0, matrix = matrix_cls.linearise(terms, t0, y0, tau)
    # Stage 1 uses f(t0, y0) from the linearisation; the others run in one `lax.scan`
    # over the stages, so that the vector field is traced (and compiled, and
    # differentiated) once rather than once per stage.
    stages = tableau.stages
    first = matrix.solve(tau * f0, tau * h * float(tableau.d[0]))
    increments = jnp.zeros((stages,) + y0.shape, y0.dtype).at[0].set(first)
    coefficients = tuple(
        jnp.asarray(c[1:], y0.dtype) for c in (tableau.a, tableau.C, tableau.c, tableau.d)
    )

    def stage(increments, stage_coefficients):
        index, a, C, c, d = stage_coefficients
        y = y0 + jnp.tensordot(a, increments, axes=1)
        f = terms.vf(t0 + c * h, y, args)
        rhs = f + jnp.tensordot(C, increments, axes=1) / h
        increment = matrix.solve(tau * rhs, tau * h * d)
        return increments.at[index].set(increment), None

    indices = jnp.arange(1, stages)
    increments, _ = jax.lax.scan(stage, increments, (indices,) + coefficients)
    combine = lambda weights: jnp.tensordot(jnp.asarray(weights, y0.dtype), increments, axes=1)
    y1 = y0 + combine(tableau.m)
    y_error = combine(tableau.m_error)
    if tableau.dense is not None:
        dense = jnp.stack([combine(row) for row in tableau.dense])
    else:  # cubic Hermite from the slopes at both ends
        k0, k1 = h * f0, h * terms.vf(t1, y1, args)
        change = y1 - y0
        dense = jnp.stack([k0 - change, 2 * change - k0 - k1])
    dense_info = dict(y0=y0, y1=y1, dense=dense)
    return y1, y_error, dense_info, None, diffrax.RESULTS.successful
