r"""Joint-angle reference gaits.

A gait gives, at time t, the joint-angle references $\phi_{\mathrm{ref}}(t)$ and their
exact first and second time derivatives, each of shape `(N-1,)`. Every number is an array
leaf, so a gait can be differentiated (gait optimisation), mapped and swept.

A leaf that is naturally a vector (one value per joint) declares it with
`eqx.field(metadata={"ndim": 1})`; `jaxsnake.sweep` reads this to tell a swept leaf (one
more leading axis) from an unswept one.

Gaits that steer by state feedback, `HeadingControl` and `PathFollowing` (line-of-sight
guidance), are in `jaxsnake.guidance`.
"""

from __future__ import annotations

import abc
import inspect
import math
from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._checks import (
    as_float_array,
    check_finite,
    check_nonnegative,
    check_positive,
)
from ._schema import NUMBERS, REQUIRED, Parameter
from ._trig import sincos
from .robot import SnakeRobot

__all__ = [
    "AbstractGait",
    "LateralUndulation",
    "EelLike",
    "JointGait",
    "CallableGait",
    "as_gait",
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


def as_gait(gait) -> AbstractGait:
    """`gait` itself if it is an `AbstractGait`, else a `CallableGait` wrapping it."""
    if isinstance(gait, AbstractGait):
        return gait
    if callable(gait):
        return CallableGait(gait)
    raise TypeError(
        f"gait must be a jaxsnake gait or a callable of time, got {type(gait).__name__}"
    )
