r"""Joint-angle reference gaits.

A gait gives, at time t, the joint-angle references $\phi_{\mathrm{ref}}(t)$ and their
exact first and second time derivatives, each of shape `(N-1,)`. Every number is an array
leaf, so a gait can be differentiated (gait optimisation), mapped and swept.

A leaf that is naturally a vector (one value per joint) declares it with
`eqx.field(metadata={"ndim": 1})`; `jaxsnake.sweep` reads this to tell a swept leaf (one
more leading axis) from an unswept one.
"""

from __future__ import annotations

import abc
import inspect
import math
from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._checks import (
    as_float_array,
    check_finite,
    check_nonnegative,
    check_positive,
    is_traced,
)
from ._schema import NUMBERS, POINTS, REQUIRED, Parameter, supports_batch_minor
from ._trig import sincos
from .kinematics import check_state, heading
from .robot import SnakeRobot

__all__ = [
    "AbstractGait",
    "LateralUndulation",
    "EelLike",
    "JointGait",
    "CallableGait",
    "HeadingControl",
    "PathFollowing",
    "cross_track_error",
]

Reference = tuple[Float[Array, " n-1"], Float[Array, " n-1"], Float[Array, " n-1"]]


class AbstractGait(eqx.Module):
    """A joint-angle reference $(\\phi_{ref}, \\dot\\phi_{ref}, \\ddot\\phi_{ref})$ as a function of time."""

    # Whether this class's code is written for trailing batch axes on its array leaves
    # (elementwise, with sums and products along the link axis only), so that the engine
    # may evaluate a batch of it in the batch-minor layout. A class opts in in its own
    # body; the declaration is not inherited (see `jaxsnake._engine`).
    supports_batch_minor: ClassVar[bool] = False

    @abc.abstractmethod
    def __call__(self, t: Float[Array, ""], n_joints: int) -> Reference:
        """The references at time `t` for `n_joints` = N − 1 joints, each of shape `(N-1,)`."""

    def reference(
        self, t: Float[Array, ""], robot: SnakeRobot, x: Float[Array, " 2*n+4"]
    ) -> Reference:
        """The references the controller tracks at time `t` and state `x`.

        Open-loop gaits ignore the state; `HeadingControl` uses it.
        """
        del x
        return self(t, robot.n_links - 1)

    @property
    def period(self) -> Float[Array, "*batch"] | None:
        """The gait period $2\\pi/\\omega$ (s), or None for a gait without one."""
        return None


def _joint_axis(values: Array, gait: LateralUndulation) -> Array:
    """Per-joint `values` shaped to lead the gait's parameters: `(N-1, *batch)` when the
    scalar parameters carry batch axes (the batch-minor layout of the rollout engine, `jaxsnake._engine`)."""
    leaves = (gait.amplitude, gait.angular_frequency, gait.phase_shift, gait.offset)
    batch_ndim = max(jnp.ndim(leaf) for leaf in leaves)
    return jnp.reshape(values, values.shape + (1,) * batch_ndim)


def _sinusoid(amplitude, omega, phase, offset, t) -> Reference:
    # sin(wt + phase) by angle addition: one sine and cosine of wt per rollout, and the
    # phases' sines and cosines, which do not depend on t, are hoisted out of the solver
    # loop by XLA.
    s_t, c_t = sincos(omega * t)
    s_p, c_p = sincos(phase)
    s = s_t * c_p + c_t * s_p
    c = c_t * c_p - s_t * s_p
    return amplitude * s + offset, amplitude * omega * c, -amplitude * omega**2 * s


class LateralUndulation(AbstractGait):
    r"""Lateral undulation, the serpentine gait of biological snakes (Liljebäck et al. 2013).

    $\phi_{i,\mathrm{ref}}(t) = \alpha\sin(\omega t + (i-1)\delta) + \phi_0$,
    $i = 1, \dots, N-1$: a wave of amplitude $\alpha$ travelling along the body with phase
    shift $\delta$ between neighbouring joints.

    **Arguments:**

    - `amplitude`: $\alpha$ (rad), non-negative.
    - `angular_frequency`: $\omega$ (rad/s), positive.
    - `phase_shift`: $\delta$ (rad) between consecutive joints.
    - `offset`: $\phi_0$ (rad), added to every joint; a non-zero offset turns the robot.
    """

    supports_batch_minor: ClassVar[bool] = True

    config_name: ClassVar[str] = "lateral_undulation"
    config_parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("amplitude", "rad", "amplitude of the joint wave", default=math.radians(30.0)),
        Parameter("angular_frequency", "rad/s", "angular frequency", default=math.pi),
        Parameter("phase_shift", "rad", "between neighbouring joints", default=math.radians(30.0)),
        Parameter("offset", "rad", "added to every joint", default=0.0),
    )

    amplitude: Float[Array, "*batch"]
    angular_frequency: Float[Array, "*batch"]
    phase_shift: Float[Array, "*batch"]
    offset: Float[Array, "*batch"]

    def __init__(self, amplitude, angular_frequency, phase_shift, offset=0.0):
        self.amplitude = as_float_array("amplitude", amplitude)
        self.angular_frequency = as_float_array("angular_frequency", angular_frequency)
        self.phase_shift = as_float_array("phase_shift", phase_shift)
        self.offset = as_float_array("offset", offset)

    def __check_init__(self):
        check_nonnegative("amplitude", self.amplitude)
        check_positive("angular_frequency", self.angular_frequency)
        check_finite("phase_shift", self.phase_shift)
        check_finite("offset", self.offset)

    def _amplitudes(self, n_joints: int) -> Array:
        return self.amplitude * _joint_axis(
            jnp.ones(n_joints, jnp.result_type(self.amplitude)), self
        )

    def __call__(self, t, n_joints):
        i = _joint_axis(jnp.arange(n_joints, dtype=jnp.result_type(self.phase_shift)), self)
        return _sinusoid(
            self._amplitudes(n_joints), self.angular_frequency, i * self.phase_shift, self.offset, t
        )

    @property
    def period(self):
        return 2 * jnp.pi / self.angular_frequency


class EelLike(LateralUndulation):
    r"""Eel-like motion: lateral undulation whose amplitude grows towards the tail.

    $\phi_{i,\mathrm{ref}}(t) = \alpha\frac{N-i}{N+1}\sin(\omega t + (i-1)\delta) + \phi_0$,
    $i = 1, \dots, N-1$ (joint 1 is nearest the tail link 1). Arguments as
    `LateralUndulation`.
    """

    supports_batch_minor: ClassVar[bool] = True

    config_name: ClassVar[str] = "eel_like"

    def _amplitudes(self, n_joints: int) -> Array:
        n = n_joints + 1
        i = _joint_axis(jnp.arange(1, n, dtype=jnp.result_type(self.amplitude)), self)
        return self.amplitude * (n - i) / (n + 1)


class JointGait(AbstractGait):
    r"""An independent sinusoid per joint: $\phi_{i,\mathrm{ref}}(t) = a_i\sin(\omega t + \psi_i) + o_i$.

    The many-parameter gait for optimisation: lateral undulation is the special case
    $a_i = \alpha$, $\psi_i = (i-1)\delta$, $o_i = \phi_0$.

    **Arguments:**

    - `amplitudes`: $a_i$ (rad), shape `(N-1,)`, non-negative.
    - `phases`: $\psi_i$ (rad), shape `(N-1,)`.
    - `angular_frequency`: the common $\omega$ (rad/s), positive.
    - `offsets`: $o_i$ (rad), shape `(N-1,)`; defaults to zeros.
    """

    config_name: ClassVar[str] = "joint_gait"
    config_parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("amplitudes", "rad", "one per joint", default=REQUIRED, kind=NUMBERS),
        Parameter("phases", "rad", "one per joint", default=REQUIRED, kind=NUMBERS),
        Parameter("angular_frequency", "rad/s", "angular frequency", default=math.pi),
        Parameter("offsets", "rad", "one per joint; zeros when omitted", kind=NUMBERS),
    )

    amplitudes: Float[Array, "*batch n-1"] = eqx.field(metadata={"ndim": 1})
    phases: Float[Array, "*batch n-1"] = eqx.field(metadata={"ndim": 1})
    angular_frequency: Float[Array, "*batch"]
    offsets: Float[Array, "*batch n-1"] = eqx.field(metadata={"ndim": 1})

    def __init__(self, amplitudes, phases, angular_frequency, offsets=None):
        self.amplitudes = as_float_array("amplitudes", amplitudes)
        self.phases = as_float_array("phases", phases)
        self.angular_frequency = as_float_array("angular_frequency", angular_frequency)
        if offsets is None:
            offsets = jnp.zeros_like(self.amplitudes)
        self.offsets = as_float_array("offsets", offsets)
        if self.amplitudes.ndim == 0 or self.amplitudes.shape != self.phases.shape:
            raise ValueError(
                "amplitudes and phases must be arrays of the same shape (N-1,), got shapes "
                f"{self.amplitudes.shape} and {self.phases.shape}"
            )
        if self.offsets.shape != self.amplitudes.shape:
            raise ValueError(
                f"offsets must have the shape {self.amplitudes.shape} of amplitudes, "
                f"got {self.offsets.shape}"
            )

    def __check_init__(self):
        check_nonnegative("amplitudes", self.amplitudes)
        check_positive("angular_frequency", self.angular_frequency)
        check_finite("phases", self.phases)
        check_finite("offsets", self.offsets)

    def __call__(self, t, n_joints):
        if self.amplitudes.shape[-1] != n_joints:
            raise ValueError(
                f"amplitudes has {self.amplitudes.shape[-1]} entries but the robot has "
                f"{n_joints} joints"
            )
        return _sinusoid(self.amplitudes, self.angular_frequency, self.phases, self.offsets, t)

    @property
    def period(self):
        return 2 * jnp.pi / self.angular_frequency

    @classmethod
    def from_lateral_undulation(cls, gait: LateralUndulation, n_joints: int) -> JointGait:
        """The `JointGait` equal to `gait` on a robot with `n_joints` joints."""
        i = jnp.arange(n_joints, dtype=jnp.result_type(gait.phase_shift))
        return cls(
            gait._amplitudes(n_joints),
            i * gait.phase_shift,
            gait.angular_frequency,
            gait.offset * jnp.ones(n_joints, jnp.result_type(gait.offset)),
        )


class CallableGait(AbstractGait):
    """A user's gait: any callable `fn(t) -> (phi_ref, phi_ref_dot, phi_ref_ddot)`."""

    fn: Callable

    def __check_init__(self):
        try:
            signature = inspect.signature(self.fn)
        except (TypeError, ValueError):  # a builtin without a signature: checked when called
            return
        try:
            signature.bind(0.0)
        except TypeError:
            raise TypeError(
                f"gait: a callable gait is called as fn(t) with the time alone, but "
                f"{_callable_name(self.fn)} has the signature {signature}"
            ) from None

    def __call__(self, t, n_joints):
        out = self.fn(t)
        if not (isinstance(out, (tuple, list)) and len(out) == 3):
            raise TypeError(
                f"gait: {_callable_name(self.fn)}(t) must return (phi_ref, phi_ref_dot, "
                f"phi_ref_ddot), got {type(out).__name__}"
                + (f" of length {len(out)}" if isinstance(out, (tuple, list)) else "")
            )
        for label, value in zip(("phi_ref", "phi_ref_dot", "phi_ref_ddot"), out, strict=True):
            shape = jnp.shape(value)
            if shape not in ((), (n_joints,)):
                raise ValueError(
                    f"gait: {_callable_name(self.fn)}(t) returned {label} of shape {shape}, "
                    f"but the robot has {n_joints} joints (shape ({n_joints},) or a scalar)"
                )
        phi, phi_dot, phi_ddot = out
        return phi, phi_dot, phi_ddot


def _callable_name(fn) -> str:
    return getattr(fn, "__qualname__", None) or type(fn).__name__


class HeadingControl(AbstractGait):
    r"""Steer any gait to a heading with a joint offset proportional to the heading error,
    $\phi_0 = k_\theta(\bar\theta - \theta_{\mathrm{ref}})$, added to every joint reference,
    with $\bar\theta$ the heading (2.2).

    The sign follows the chapter's conventions: with $\phi_i = \theta_i - \theta_{i+1}$ (2.1)
    and the robot travelling towards link N under `LateralUndulation` with a positive phase
    shift, a positive offset bends the body so that the heading decreases (the robot turns
    clockwise). An offset of the same sign as the heading error therefore turns the robot
    back towards $\theta_{\mathrm{ref}}$; the opposite sign makes the heading run away. The
    offset's time derivatives are left out of $\dot\phi_{ref}$ and $\ddot\phi_{ref}$ (they
    would depend on the accelerations being computed); the offset changes slowly against
    the gait, and the closed loop still converges to the heading.

    **Arguments:**

    - `gait`: the gait to steer (its own offset is kept and added to).
    - `gain`: $k_\theta \ge 0$.
    - `heading`: the reference heading $\theta_{ref}$ (rad).
    - `max_offset`: bound on $|\phi_0|$ (rad), or None for none.
    """

    # In a configuration these keys of the [gait] table wrap its gait in HeadingControl.
    config_parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("gain", "1", "heading gain (adds heading control)", config_key="heading_gain"),
        Parameter("heading", "rad", "reference heading", default=0.0),
    )

    gait: AbstractGait
    gain: Float[Array, "*batch"]
    heading: Float[Array, "*batch"]
    max_offset: Float[Array, "*batch"] | None

    def __init__(self, gait, gain, heading, max_offset=None):
        self.gait = as_gait(gait)
        self.gain = as_float_array("gain", gain)
        self.heading = as_float_array("heading", heading)
        self.max_offset = None if max_offset is None else as_float_array("max_offset", max_offset)

    def __check_init__(self):
        check_nonnegative("gain", self.gain)
        check_finite("heading", self.heading)
        if self.max_offset is not None:
            check_positive("max_offset", self.max_offset)

    def __call__(self, t, n_joints):
        return self.gait(t, n_joints)

    def reference(self, t, robot, x):
        reference = self.gait.reference(t, robot, x)
        return _steer(reference, heading(robot, x) - self.heading, self.gain, self.max_offset)

    @property
    def period(self):
        return self.gait.period


def _steer(reference: Reference, error, gain, max_offset) -> Reference:
    r"""`reference` with the joint offset $\phi_0 = k_\theta e$ added to every joint, $e$ a
    heading error (rad) and $|\phi_0|$ clipped to `max_offset` when given; the steering of
    `HeadingControl` and `PathFollowing`. `error` may carry trailing batch axes, which
    broadcast against the references' `(N-1, *batch)`."""
    phi, phi_dot, phi_ddot = reference
    offset = gain * error
    if max_offset is not None:
        offset = jnp.clip(offset, -max_offset, max_offset)
    return phi + offset, phi_dot, phi_ddot


def _wrap_angle(angle):
    r"""`angle` wrapped to $(-\pi, \pi]$, with derivative 1."""
    return angle - 2 * jnp.pi * jnp.ceil((angle - jnp.pi) / (2 * jnp.pi))


@jax.jit  # one compiled call when used eagerly (plots, tests), inlined under a trace
def _active_segment(waypoints, position):
    r"""The signed cross-track error $e$ and the angle $\gamma_k$ of the active segment.

    `waypoints` `(*batch, P, 2)` and `position` `(*batch, 2)`; their batch axes broadcast.
    The active segment is the one nearest to `position`, the first extended backwards
    beyond its start and the last forwards beyond its end to infinity. Outside a corner
    both segments' nearest point is the corner itself; of such equally near segments the
    one `position` lies less far beyond (along the segment) is active, so that the
    corner's bisector divides them there as it does inside the corner.
    """
    starts, ends = waypoints[..., :-1, :], waypoints[..., 1:, :]
    direction = ends - starts
    length = jnp.hypot(direction[..., 0], direction[..., 1])
    tangent = direction / length[..., None]
    r = position[..., None, :] - starts  # (*batch, P-1, 2)
    along = jnp.sum(r * tangent, axis=-1)
    cross = tangent[..., 0] * r[..., 1] - tangent[..., 1] * r[..., 0]
    index = jnp.arange(length.shape[-1])
    before = (along < 0) & (index > 0)
    after = (along > length) & (index < length.shape[-1] - 1)
    # Squared distances to the vertices, computed once, so that the two segments meeting
    # at a corner see exactly the same distance there and the tie is broken by `outside`
    # alone, not by rounding (which would switch between them at every evaluation).
    to_vertex = jnp.sum((position[..., None, :] - waypoints) ** 2, axis=-1)
    distance = jnp.where(
        before, to_vertex[..., :-1], jnp.where(after, to_vertex[..., 1:], cross**2)
    )
    outside = jnp.where(before, -along, jnp.where(after, along - length, 0.0))
    nearest = distance == jnp.min(distance, axis=-1, keepdims=True)
    active = jnp.argmin(jnp.where(nearest, outside, jnp.inf), axis=-1)[..., None]
    gamma = jnp.broadcast_to(jnp.arctan2(direction[..., 1], direction[..., 0]), cross.shape)
    pick = lambda values: jnp.take_along_axis(values, active, axis=-1)[..., 0]
    return pick(cross), pick(gamma)


def _check_waypoints(name: str, waypoints) -> Array:
    waypoints = as_float_array(name, waypoints)
    if waypoints.ndim < 2 or waypoints.shape[-1] != 2 or waypoints.shape[-2] < 2:
        raise ValueError(
            f"{name} must have shape (P, 2) with P >= 2 (the path's vertices in the plane, "
            f"m; (B, P, 2) for a batch of paths), got shape {waypoints.shape}"
        )
    return waypoints


def cross_track_error(waypoints, positions) -> Float[Array, "*batch"]:
    r"""The signed cross-track error (m) of `positions` from the path through `waypoints`,
    measured from the active segment of `PathFollowing` (the nearest, the first and last
    extended to infinity): positive to the left of the path's direction.

    **Arguments:**

    - `waypoints`: the path's vertices, shape `(P, 2)` (or `(*batch, P, 2)`), P >= 2.
    - `positions`: points in the plane, shape `(..., 2)`, e.g. `trajectory.position`
      of shape `(T, 2)`. Batch axes broadcast as in NumPy: for a batch of trajectories
      `(B, T, 2)` along a batch of paths `(B, P, 2)`, pass `waypoints[:, None]`.

    **Returns:** $e$, of shape `positions.shape[:-1]` (broadcast with the waypoints').
    """
    waypoints = _check_waypoints("waypoints", waypoints)
    positions = as_float_array("positions", positions)
    if positions.ndim < 1 or positions.shape[-1] != 2:
        raise ValueError(f"positions must have shape (..., 2), got shape {positions.shape}")
    return _active_segment(waypoints, positions)[0]


class PathFollowing(AbstractGait):
    r"""Follow a path of straight segments by line-of-sight (LOS) guidance of the heading.

    The reference heading is the LOS guidance law
    $\theta_{\mathrm{ref}} = \gamma_k - \arctan(e/\Delta)$, where $\gamma_k$ is the angle
    of the active segment $k$ from $\mathbf w_k$ to $\mathbf w_{k+1}$, $e$ the signed
    cross-track error of the CM $\mathbf p$ from it and $\Delta$ the look-ahead distance:
    the robot steers at the point $\Delta$ ahead of its projection on the path. For a
    path along the x axis ($\gamma = 0$, $e = p_y$) this is the line-of-sight guidance
    law $\theta_{\mathrm{ref}} = -\arctan(p_y/\Delta)$ of the path-following chapter of
    Liljebäck et al. (2013).

    **Convention.** $e = \mathbf t_k \times (\mathbf p - \mathbf w_k)
    = t_x (p_y - w_{k,y}) - t_y (p_x - w_{k,x})$, with $\mathbf t_k$ the unit vector
    along segment $k$: positive when the CM is to the left of the path's direction. A
    robot to the left then gets a reference heading turned clockwise from the path
    ($\theta_{\mathrm{ref}} < \gamma_k$), towards the path, and one to the right a
    heading turned anticlockwise, so the robot converges from either side.

    **Active segment.** Stateless, a function of the CM alone: the segment nearest to
    $\mathbf p$, the first extended backwards beyond $\mathbf w_1$ and the last forwards
    beyond $\mathbf w_P$ to infinity. Outside a corner, where the corner itself is the
    nearest point of both its segments, the one that $\mathbf p$ lies less far beyond
    along its direction is active. Near a corner the active segment therefore changes
    where the CM crosses the corner's bisector, on either side of the path, and
    $\theta_{\mathrm{ref}}$ jumps there (once, as the robot passes). A straight path is
    one segment, an infinite line.

    **Steering.** As in `HeadingControl`: the joint offset
    $\phi_0 = k_\theta\,\mathrm{wrap}(\bar\theta - \theta_{\mathrm{ref}})$ is added to
    every joint reference of `gait`, with $\bar\theta$ the heading (2.2) and the error
    wrapped to $(-\pi, \pi]$, since $\bar\theta$ is an unwrapped mean of the link angles
    and the shortest turn is wanted; $|\phi_0|$ is clipped to `max_offset` when given.
    The sign is that of `HeadingControl` (see there). Its time derivatives are likewise
    left out of $\dot\phi_{ref}$ and $\ddot\phi_{ref}$.

    **Arguments:**

    - `gait`: the gait to steer (its own offset is kept and added to).
    - `waypoints`: the path's vertices $\mathbf w_1, \dots, \mathbf w_P$ (m), shape
      `(P, 2)`, P >= 2, finite, no two consecutive ones equal; the path runs from the
      first to the last.
    - `look_ahead`: $\Delta > 0$ (m). A shorter look-ahead turns the robot onto the path
      more sharply.
    - `gain`: $k_\theta \ge 0$.
    - `max_offset`: bound on $|\phi_0|$ (rad), or None for none.

    A batch (`jaxsnake.sweep`) may sweep paths: `waypoints` of shape `(B, P, 2)`.
    """

    # The guidance is elementwise in the rollouts with reductions over the link and
    # waypoint axes only; a wrapped gait without batch-minor code is mapped per rollout.
    supports_batch_minor: ClassVar[bool] = True
    # In a configuration these keys of the [gait] table wrap its gait in PathFollowing.
    config_parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter(
            "waypoints",
            "",
            "the path to follow, rows [x, y] (m) (adds path following)",
            kind=POINTS,
            config_key="path",
        ),
        Parameter("look_ahead", "m", "look-ahead distance of the line-of-sight guidance"),
        Parameter("gain", "1", "heading gain of path following", config_key="path_gain"),
    )

    gait: AbstractGait
    waypoints: Float[Array, "*batch P 2"] = eqx.field(metadata={"ndim": 2})
    look_ahead: Float[Array, "*batch"]
    gain: Float[Array, "*batch"]
    max_offset: Float[Array, "*batch"] | None

    def __init__(self, gait, waypoints, look_ahead, gain, max_offset=None):
        self.gait = as_gait(gait)
        self.waypoints = _check_waypoints("waypoints", waypoints)
        self.look_ahead = as_float_array("look_ahead", look_ahead)
        self.gain = as_float_array("gain", gain)
        self.max_offset = None if max_offset is None else as_float_array("max_offset", max_offset)

    def __check_init__(self):
        check_finite("waypoints", self.waypoints)
        if not is_traced(self.waypoints):
            with np.errstate(over="ignore"):  # an overflowing length is refused below
                steps = np.diff(np.asarray(self.waypoints), axis=-2)
                lengths = np.hypot(steps[..., 0], steps[..., 1])
            if np.any(lengths == 0):
                k = int(np.argwhere(lengths == 0)[0, -1])
                raise ValueError(
                    f"waypoints must not repeat a point: waypoints[{k}] and waypoints[{k + 1}] "
                    "are equal"
                )
            if not np.all(np.isfinite(lengths)):
                raise ValueError(
                    "waypoints must be within floating-point range of each other: "
                    "a segment's length overflows"
                )
        check_positive("look_ahead", self.look_ahead)
        check_nonnegative("gain", self.gain)
        if self.max_offset is not None:
            check_positive("max_offset", self.max_offset)

    def __call__(self, t, n_joints):
        return self.gait(t, n_joints)

    def heading_reference(self, position: Float[Array, "*batch 2"]) -> Float[Array, "*batch"]:
        r"""The LOS reference heading $\theta_{\mathrm{ref}} = \gamma_k - \arctan(e/\Delta)$
        (rad) for the CM at `position`, shape `(..., 2)`."""
        error, gamma = _active_segment(self.waypoints, jnp.asarray(position))
        return gamma - jnp.arctan(error / self.look_ahead)

    def reference(self, t, robot, x):
        """The steered references at time `t` and state `x`: one rollout's `(2N+4,)`, or
        a batch's `(2N+4, B)` in the batch-minor layout (every array leaf leading with B),
        giving references of shape `(N-1, B)`."""
        n = robot.n_links
        if jnp.ndim(x) == 1:
            x = check_state(robot, x)
            reference = self.gait.reference(t, robot, x)
        elif supports_batch_minor(self.gait):
            reference = self.gait.reference(t, robot, x)
        else:
            mapped = eqx.if_array(0)
            one = lambda robot, gait, x: gait.reference(t, robot, x)
            per_rollout = eqx.filter_vmap(one, in_axes=(mapped, mapped, 1), out_axes=1)
            reference = per_rollout(robot, self.gait, x)
        theta_bar = jnp.mean(x[:n], axis=0)  # the heading (2.2), per rollout
        position = jnp.moveaxis(x[n : n + 2], 0, -1)
        error = _wrap_angle(theta_bar - self.heading_reference(position))
        return _steer(reference, error, self.gain, self.max_offset)

    @property
    def period(self):
        return self.gait.period


def as_gait(gait) -> AbstractGait:
    """`gait` itself if it is an `AbstractGait`, else a `CallableGait` wrapping it."""
    if isinstance(gait, AbstractGait):
        return gait
    if callable(gait):
        return CallableGait(gait)
    raise TypeError(
        f"gait must be a jaxsnake gait or a callable of time, got {type(gait).__name__}"
    )
