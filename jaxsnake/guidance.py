r"""Gaits that steer by state feedback: heading control and line-of-sight path following.

Each wraps an open-loop gait of `jaxsnake.gaits` and offsets its joint references by a
steering term computed from the robot's state, as chapter 2's controllers are closed
around the references: `HeadingControl` towards a reference heading, `PathFollowing`
along a path of waypoints by line-of-sight guidance (Liljebäck et al., 2011), with
`cross_track_error` the offset of the CM from the path.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._checks import as_float_array, check_finite, check_nonnegative, check_positive, is_traced
from ._schema import POINTS, Parameter, supports_batch_minor
from .gaits import AbstractGait, Reference, as_gait
from .kinematics import check_state, heading

__all__ = ["HeadingControl", "PathFollowing", "cross_track_error"]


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
