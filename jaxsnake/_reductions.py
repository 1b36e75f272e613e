r"""The plane's symmetries that a steady gait's orbit is reduced by.

On open, level ground the model of chapter 2 is invariant under translations and
rotations of the plane. A gait of time alone keeps both symmetries, and its reduced state
is $(\phi, \dot\phi, \mathbf R(-\bar\theta)\dot{\mathbf p}, \dot{\bar\theta})$ (2N+1
numbers); `HeadingControl` sees the heading and keeps the shifts only, $(\theta, \dot\theta,
\dot{\mathbf p})$; `PathFollowing` on a straight path keeps the shifts along it, $(\theta,
e, \dot\theta, \dot{\mathbf p})$ with $e$ the cross-track offset. `check_reducible` says
at the boundary why a case has no symmetry; `reduction_of` builds the reduction and its
lift, traceable, for `jaxsnake._periodic` and the steady objectives.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .gaits import AbstractGait
from .guidance import HeadingControl, PathFollowing
from .kinematics import _t_matrix
from .robot import SnakeRobot

__all__ = [
    "Reduction",
    "check_reducible",
    "heading_frame_displacement",
    "reduced_state",
    "reduction_of",
    "state_of_reduced",
]


def _rotation(angle, v):
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def heading_frame_displacement(n, start, end):
    """The CM's displacement in the heading frame at `start`, and the turn."""
    heading = jnp.mean(start[:n])
    shift = _rotation(-heading, end[n : n + 2] - start[n : n + 2])
    return jnp.concatenate([shift, (jnp.mean(end[:n]) - heading)[None]])


def reduced_state(robot: SnakeRobot, x: Float[Array, " 2*n+4"]) -> Float[Array, " 2*n+1"]:
    r"""The reduced state $(\phi, \dot\phi, \mathbf R(-\bar\theta)\dot{\mathbf p},
    \dot{\bar\theta})$ of a state (2.35): what the dynamics on open, level ground see."""
    n = robot.n_links
    theta, theta_dot, p_dot = x[:n], x[n + 2 : 2 * n + 2], x[2 * n + 2 :]
    heading = jnp.mean(theta)
    return jnp.concatenate(
        [
            theta[:-1] - theta[1:],
            theta_dot[:-1] - theta_dot[1:],
            _rotation(-heading, p_dot),
            jnp.mean(theta_dot, keepdims=True),
        ]
    )


def state_of_reduced(robot: SnakeRobot, r: Float[Array, " 2*n+1"]) -> Float[Array, " 2*n+4"]:
    """The state (2.35) with heading 0 and the CM at the origin whose reduced state is `r`."""
    n = robot.n_links
    t_inverse = jnp.asarray(np.linalg.inv(_t_matrix(n)), r.dtype)
    phi, phi_dot = r[: n - 1], r[n - 1 : 2 * n - 2]
    p_dot, heading_rate = r[2 * n - 2 : 2 * n], r[2 * n :]
    theta = t_inverse @ jnp.concatenate([phi, jnp.zeros(1, r.dtype)])
    theta_dot = t_inverse @ jnp.concatenate([phi_dot, heading_rate])
    return jnp.concatenate([theta, jnp.zeros(2, r.dtype), theta_dot, p_dot])


class Reduction(NamedTuple):
    """How a gait's symmetry reduces the state: `reduce(x) -> r`, `lift(r) -> x`."""

    reduce: Callable
    lift: Callable


def _planar(robot: SnakeRobot) -> Reduction:
    """Turns and shifts of the plane (gaits of time alone): (2N+1) numbers."""
    return Reduction(lambda x: reduced_state(robot, x), lambda r: state_of_reduced(robot, r))


def _shifts(robot: SnakeRobot) -> Reduction:
    """Shifts of the plane alone (`HeadingControl`, which sees the heading): the angles,
    the rates and the CM velocity, (2N+2) numbers; lifted with the CM at the origin."""
    n = robot.n_links

    def reduce(x):
        return jnp.concatenate([x[:n], x[n + 2 :]])

    def lift(r):
        return jnp.concatenate([r[:n], jnp.zeros(2, r.dtype), r[n:]])

    return Reduction(reduce, lift)


def _shifts_along(robot: SnakeRobot, start, direction) -> Reduction:
    """Shifts along a straight path (`PathFollowing` on one segment, an infinite line):
    the angles, the signed cross-track offset of the CM, the rates and the CM velocity,
    (2N+3) numbers; lifted with the CM's projection on the path at its first waypoint."""
    n = robot.n_links
    normal = jnp.stack([-direction[1], direction[0]])  # to the left of the path

    def reduce(x):
        offset = jnp.dot(x[n : n + 2] - start, normal)
        return jnp.concatenate([x[:n], offset[None], x[n + 2 :]])

    def lift(r):
        return jnp.concatenate([r[:n], start + r[n] * normal, r[n + 1 :]])

    return Reduction(reduce, lift)


def check_reducible(robot: SnakeRobot, gait) -> None:
    """A ValueError that says why, unless the ground and the gait have a symmetry that
    `reduction_of` reduces by (open, level ground; a periodic gait of time alone, or one
    steered by `HeadingControl` or by `PathFollowing` on a straight path)."""
    environment = robot.environment
    if environment is not None:
        if environment.has_obstacles:
            raise ValueError(
                "periodic_orbit needs open ground: obstacles (pegs, walls) break the plane's "
                "symmetry, so there is no reduced state; simulate a long rollout instead"
            )
        slope = np.asarray(environment.slope)
        if np.any(slope != 0):
            raise ValueError(
                "periodic_orbit needs level ground: a slope (environment.slope = "
                f"{slope}) pulls in one direction, which breaks the plane's rotation "
                "symmetry; simulate a long rollout instead"
            )
    if not isinstance(gait, AbstractGait) or gait.period is None:
        raise ValueError(
            "gait must be a periodic gait (one with a period, such as LateralUndulation or "
            f"JointGait), got {type(gait).__name__}"
        )
    inner = getattr(gait, "gait", None)
    if inner is not None and hasattr(inner, "gait"):
        raise ValueError(
            f"gait {type(gait).__name__} steers a steering gait ({type(inner).__name__}): "
            "periodic_orbit takes one level of steering"
        )
    if isinstance(gait, PathFollowing):
        waypoints = np.asarray(gait.waypoints)
        if waypoints.shape != (2, 2):
            raise ValueError(
                "periodic_orbit follows a straight path: PathFollowing with two waypoints "
                f"(one segment, an infinite line), got waypoints of shape {waypoints.shape}"
            )
    elif inner is not None and not isinstance(gait, HeadingControl):
        raise ValueError(
            f"gait {type(gait).__name__} steers by the state in a way periodic_orbit does "
            "not reduce: it takes gaits of time alone, HeadingControl, and PathFollowing on "
            "a straight path"
        )


def reduction_of(robot: SnakeRobot, gait) -> Reduction:
    """The reduction by the symmetry that the gait leaves (after `check_reducible`); traceable,
    so that the gait's leaves may be traced (the steady objectives optimise them)."""
    if isinstance(gait, HeadingControl):
        return _shifts(robot)
    if isinstance(gait, PathFollowing):
        waypoints = jnp.asarray(gait.waypoints)
        direction = waypoints[1] - waypoints[0]
        return _shifts_along(robot, waypoints[0], direction / jnp.linalg.norm(direction))
    return _planar(robot)
