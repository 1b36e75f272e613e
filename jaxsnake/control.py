r"""Joint controllers: the closed loop $\dot{\mathbf x} = \mathbf F(\mathbf x, \mathbf u)$ for a
reference gait.

A controller maps the state and the gait's references to the joint torques and the state
derivative. `LinearisingPD` sets the new input $\bar{\mathbf u}$ of the partially linearised
model (2.45), so that $\ddot\phi = \bar{\mathbf u}$ exactly; `TorquePD` sets the torques
directly and goes through the link-angle model (2.35).
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._checks import as_float_array, check_nonnegative, check_positive
from ._schema import Parameter
from .dynamics import dynamics
from .gaits import Reference
from .joint_space import linearised_dynamics_batch_minor
from .kinematics import _difference, split_state
from .robot import SnakeRobot

__all__ = [
    "AbstractController",
    "AbstractLinearisingController",
    "AbstractTorqueController",
    "LinearisingPD",
    "TorquePD",
    "joint_state",
]


def joint_state(robot: SnakeRobot, x: Float[Array, " 2*n+4"]) -> tuple[Array, Array]:
    r"""The joint angles and rates $(\phi, \dot\phi) = (\mathbf D\theta, \mathbf D\dot\theta)$ (2.1)."""
    theta, _, theta_dot, _ = split_state(robot, x)
    # D theta as differences of neighbours: no matrix product in the vector field.
    return theta[:-1] - theta[1:], theta_dot[:-1] - theta_dot[1:]


class AbstractController(eqx.Module):
    """A joint controller closing the loop around the model of chapter 2."""

    # Whether this class's code is written for trailing batch axes on its array leaves
    # (elementwise, with sums and products along the link axis only), so that the engine
    # may evaluate a batch of it in the batch-minor layout. A class opts in in its own
    # body; the declaration is not inherited (see `jaxsnake._engine`).
    supports_batch_minor: ClassVar[bool] = False

    @abc.abstractmethod
    def closed_loop(
        self, robot: SnakeRobot, x: Float[Array, " 2*n+4"], reference: Reference
    ) -> tuple[Float[Array, " 2*n+4"], Float[Array, " n-1"]]:
        """The state derivative and the joint torques at state `x` for the references.

        **Returns:** `(x_dot, u)`, shapes `(2N+4,)` and `(N-1,)`.
        """

    @property
    def is_stiff(self) -> bool:
        """Whether the closed loop is typically stiff, so an implicit solver is the default."""
        return False


class AbstractTorqueController(AbstractController):
    """A controller that sets the joint torques $\\mathbf u$ of (2.35) directly."""

    @abc.abstractmethod
    def torque(
        self, robot: SnakeRobot, x: Float[Array, " 2*n+4"], reference: Reference
    ) -> Float[Array, " n-1"]:
        """The joint torques, shape `(N-1,)`."""

    def closed_loop(self, robot, x, reference):
        u = self.torque(robot, x, reference)
        return dynamics(robot, x, u), u

    def linearised_torque(
        self, robot: SnakeRobot, x: Float[Array, " 2*n+4"], reference: Reference, step
    ) -> tuple[Array, Array, Array | None]:
        r"""The torques over one step of `jaxsnake.MoreauTimeStepping`, implicit in each
        joint's own rate.

        `x` is the state predicted at the step's end from the start velocities. The
        scheme takes joint $j$'s torque at the step's end, where its rate is $z_j$ and its
        angle has moved by $\tfrac h2$ (`step` / 2) times that rate, as
        $\mathrm{clip}(u_j + s_j(z_j - \dot\phi_j(\mathbf x)), \pm\tau_j)$.

        **Returns:** `(u, slope, limit)`: the torques at `x` `(N-1,)`, their slopes
        $s_j \le 0$ (N m s/rad; a damping, so negative or zero) and the limits $\tau_j$
        (or None for none).

        By default $s_j$ is the derivative of `torque` along joint $j$'s rate, with the
        angles moving $\tfrac h2$ times as fast (forward-mode, one direction per joint),
        capped at zero, and there is no limit: the step is implicit in each joint's own
        damping and stiffness and explicit in how one joint's torque depends on the
        others. Override it when the torque is known in closed form (as `TorquePD`
        does, with its saturation).
        """
        u = self.torque(robot, x, reference)
        n = robot.n_links
        directions = jnp.asarray(np.linalg.pinv(_difference(n)), x.dtype)  # D^+ (N, N-1)

        def along_rates(z):
            theta_dot = directions @ z
            dx = jnp.concatenate([0.5 * step * theta_dot, jnp.zeros(2), theta_dot, jnp.zeros(2)])
            return self.torque(robot, x + dx, reference)

        derivative = jax.jacfwd(along_rates)(jnp.zeros(n - 1, x.dtype))
        return u, jnp.minimum(jnp.diagonal(derivative), 0.0), None


class AbstractLinearisingController(AbstractController):
    r"""A controller that sets the new input $\bar{\mathbf u}$ of the partially linearised
    model (2.45) through the linearising torques (2.44), so that $\ddot\phi = \bar{\mathbf u}$
    whatever the friction.

    Subclasses give `joint_acceleration`; the closed loop is (2.45), evaluated without a
    linear solve (`jaxsnake.linearised_dynamics`). Because the shape then follows a
    friction-free ODE, ground friction acts only through the three unactuated velocities
    $(\dot\theta_N, \dot{\mathbf p})$, which is what `jaxsnake.MoreauTimeStepping` exploits.
    """

    @abc.abstractmethod
    def joint_acceleration(
        self, robot: SnakeRobot, x: Float[Array, " 2*n+4"], reference: Reference
    ) -> Float[Array, " n-1"]:
        r"""The new input $\bar{\mathbf u}$ of (2.45), shape `(N-1,)` (or `(N-1, *batch)`
        for a batch-minor `x`)."""

    def closed_loop(self, robot, x, reference):
        # Shape-agnostic: x may carry trailing batch axes (the layout of the batch engine).
        u_bar = self.joint_acceleration(robot, x, reference)
        return linearised_dynamics_batch_minor(robot, x, u_bar)


class LinearisingPD(AbstractLinearisingController):
    r"""PD tracking through the linearising controller (2.44).

    $\bar{\mathbf u} = \ddot\phi_{ref} + k_d(\dot\phi_{ref} - \dot\phi) + k_p(\phi_{ref} - \phi)$,
    and the torques of (2.44) make $\ddot\phi = \bar{\mathbf u}$ (2.45a), so the tracking
    error obeys $\ddot e + k_d\dot e + k_p e = 0$ and decays for any $k_p, k_d > 0$.
    Evaluated without a linear solve (`jaxsnake.linearised_dynamics`).

    **Arguments:** `kp` (1/s²), positive, and `kd` (1/s), non-negative: with $k_d = 0$ the
    tracking error oscillates undamped instead of decaying.
    """

    supports_batch_minor: ClassVar[bool] = True

    config_name: ClassVar[str] = "linearising_pd"
    config_parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("kp", "1/s²", "proportional gain", default=20.0),
        Parameter("kd", "1/s", "derivative gain", default=5.0),
    )

    kp: Float[Array, "*batch"]
    kd: Float[Array, "*batch"]

    def __init__(self, kp, kd):
        self.kp = as_float_array("kp", kp)
        self.kd = as_float_array("kd", kd)

    def __check_init__(self):
        check_positive("kp", self.kp)
        check_nonnegative("kd", self.kd)

    def joint_acceleration(self, robot, x, reference) -> Float[Array, " n-1"]:
        r"""The new input $\bar{\mathbf u}$ of (2.45)."""
        phi, phi_dot = joint_state(robot, x)
        phi_ref, phi_ref_dot, phi_ref_ddot = reference
        return phi_ref_ddot + self.kd * (phi_ref_dot - phi_dot) + self.kp * (phi_ref - phi)


class TorquePD(AbstractTorqueController):
    r"""PD control of the joint torques: $\mathbf u = k_p(\phi_{ref} - \phi) + k_d(\dot\phi_{ref} - \dot\phi)$,
    saturated at $\pm$ `max_torque` when given.

    Realistic gains against the small link inertia $J = ml^2/3$ make the closed loop
    stiff; `jaxsnake.simulate` then picks the linearly implicit `ClosedLoopRosenbrock`
    (see `jaxsnake.default_solver`).

    **Arguments:** `kp` (N m/rad), positive; `kd` (N m s/rad), non-negative; `max_torque`
    (N m), positive, or None.
    """

    config_name: ClassVar[str] = "torque_pd"
    config_parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("kp", "N m/rad", "proportional gain", default=2.0),
        Parameter("kd", "N m s/rad", "derivative gain", default=0.2),
        Parameter("max_torque", "N m", "torque limit; omit for none"),
    )

    kp: Float[Array, "*batch"]
    kd: Float[Array, "*batch"]
    max_torque: Float[Array, "*batch"] | None

    def __init__(self, kp, kd, max_torque=None):
        self.kp = as_float_array("kp", kp)
        self.kd = as_float_array("kd", kd)
        self.max_torque = None if max_torque is None else as_float_array("max_torque", max_torque)

    def __check_init__(self):
        check_positive("kp", self.kp)
        check_nonnegative("kd", self.kd)
        if self.max_torque is not None:
            check_positive("max_torque", self.max_torque)

    def torque(self, robot, x, reference):
        phi, phi_dot = joint_state(robot, x)
        phi_ref, phi_ref_dot, _ = reference
        u = self.kp * (phi_ref - phi) + self.kd * (phi_ref_dot - phi_dot)
        if self.max_torque is not None:
            u = jnp.clip(u, -self.max_torque, self.max_torque)
        return u

    def linearised_torque(self, robot, x, reference, step):
        # Exact: the PD law is affine in the joint's rate, -(kp h / 2 + kd) its slope.
        phi, phi_dot = joint_state(robot, x)
        phi_ref, phi_ref_dot, _ = reference
        u = self.kp * (phi_ref - phi) + self.kd * (phi_ref_dot - phi_dot)
        return u, -(0.5 * step * self.kp + self.kd), self.max_torque

    @property
    def is_stiff(self) -> bool:
        return True
