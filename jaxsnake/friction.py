r"""Ground friction laws of Sect. 2.5, and one beyond the book.

Each law maps the link angles $\theta$ and the global-frame link CM velocities
$(\dot X, \dot Y)$ of all links to the global-frame friction forces
$(\mathbf f_{R,x}, \mathbf f_{R,y})$ of (2.16). The laws are written once, in the link
frame of (2.3): the velocity is rotated into the link frame, the law is applied to the
tangential and normal components, and the force is rotated back, which is (2.18) for
Coulomb friction and (2.23) for viscous friction.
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
from ._trig import sincos

__all__ = [
    "AbstractFriction",
    "ViscousFriction",
    "CoulombFriction",
    "DirectionalCoulombFriction",
]


class AbstractFriction(eqx.Module):
    """A ground friction law acting at the CM of every link (Sect. 2.5.1)."""

    # The force has a kink or a steep region at zero slip (the Coulomb laws), where an
    # explicit step is bounded by stability; `default_solver` then picks a low-order method.
    nonsmooth: ClassVar[bool] = False
    # What `fit_friction` identifies (gravity and smoothing are held fixed); empty for a
    # law it cannot fit.
    fitted_coefficients: ClassVar[tuple[str, ...]] = ()

    # Whether this class's code is written for trailing batch axes on its array leaves
    # (elementwise, with sums and products along the link axis only), so that the engine
    # may evaluate a batch of it in the batch-minor layout. A class opts in in its own
    # body; the declaration is not inherited (see `jaxsnake._engine`).
    supports_batch_minor: ClassVar[bool] = False

    def sliding_force_bounds(self, mass) -> tuple[Array, Array, Array] | None:
        r"""The sliding-force magnitudes of an exact, rate-independent law, or None.

        For a law whose link-frame force is $-F^+$ for $v > 0$, $+F^-$ for $v < 0$ and any
        value in $[-F^+, F^-]$ at $v = 0$ (a set-valued sign, so the force is the
        subdifferential of the convex dissipation $F^+\max(v, 0) + F^-\max(-v, 0)$),
        the three magnitudes $(F_t^+, F_t^-, F_n)$, the normal component symmetric. The
        implicit time-stepping of `jaxsnake.MoreauTimeStepping` resolves stick and slip
        from these. None (the default) for laws that are not of this kind, such as viscous
        or smoothed friction.
        """
        del mass
        return None

    def viscous_coefficients(self) -> tuple[Array, Array] | None:
        r"""$(c_t, c_n)$ of a linear viscous law (2.25), whose force is
        $-\mathrm{diag}(c_t, c_n)\mathbf v$, or None (the default) for other laws.
        `jaxsnake.MoreauTimeStepping` takes such a law as one more quadratic term of its
        step's convex problem."""
        return None

    def smooth_dissipative(self) -> bool:
        r"""Whether the law is smooth, separable and dissipative: its tangential force
        depends on $v_t$ alone and its normal force on $v_n$ alone, each differentiable
        and non-increasing, so that each is minus the derivative of a smooth convex
        dissipation. `jaxsnake.MoreauTimeStepping` then takes the law's
        `link_frame_force` and its forward-mode derivative as smooth terms of its step's
        convex problem, by an outer Newton loop. False (the default) for other laws."""
        return False

    @abc.abstractmethod
    def link_frame_force(
        self, mass: Float[Array, ""], v_t: Float[Array, " n"], v_n: Float[Array, " n"]
    ) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
        """Friction force in each link's own frame, from the link-frame velocity.

        **Arguments:**

        - `mass`: the mass $m$ of one link.
        - `v_t`, `v_n`: tangential and normal components of each link's CM velocity,
          $\\mathbf v_i^{\\mathrm{link},i}$ of (2.17) and (2.22).

        **Returns:** the tangential and normal force components, each of shape `(n,)`.
        """

    def __call__(
        self,
        mass: Float[Array, ""],
        theta: Float[Array, " n"],
        x_dot: Float[Array, " n"],
        y_dot: Float[Array, " n"],
    ) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
        """Global-frame friction forces $(\\mathbf f_{R,x}, \\mathbf f_{R,y})$, (2.16).

        **Arguments:**

        - `mass`: the link mass $m$.
        - `theta`: the link angles $\\theta$, shape `(n,)`.
        - `x_dot`, `y_dot`: the global link CM velocities $\\dot X, \\dot Y$, (2.12).

        **Returns:** `(f_x, f_y)`, each of shape `(n,)`.
        """
        sin, cos = sincos(theta)
        # (R_link^global)^T [x_dot, y_dot], with R of (2.3).
        v_t = cos * x_dot + sin * y_dot
        v_n = -sin * x_dot + cos * y_dot
        f_t, f_n = self.link_frame_force(mass, v_t, v_n)
        return cos * f_t - sin * f_n, sin * f_t + cos * f_n


def _sign(v: Array, smoothing: Array | None) -> Array:
    """sgn(v) of (2.17), or its smooth stand-in tanh(v / smoothing)."""
    if smoothing is None:
        return jnp.sign(v)
    return jnp.tanh(v / smoothing)


_SMOOTHING = Parameter(
    "smoothing", "m/s", "tanh smoothing of sgn(v); omit for the exact sign", default=None
)


class ViscousFriction(AbstractFriction):
    r"""Anisotropic viscous friction, (2.22)–(2.25).

    $\mathbf f_{R,i}^{\mathrm{link},i} = -\mathrm{diag}(c_t, c_n)\,\mathbf v_i^{\mathrm{link},i}$.
    With $c_t = c_n = c$ this is isotropic viscous friction, (2.20)–(2.21), under which
    the CM cannot be propelled: $\ddot{\mathbf p} = -(c/m)\dot{\mathbf p}$.

    **Arguments:**

    - `ct`: tangential viscous coefficient $c_t \ge 0$ (N s/m).
    - `cn`: normal viscous coefficient $c_n \ge 0$ (N s/m).
    """

    supports_batch_minor: ClassVar[bool] = True

    config_name: ClassVar[str] = "viscous"
    config_parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("ct", "N s/m", "tangential viscous coefficient", default=1.0),
        Parameter("cn", "N s/m", "normal viscous coefficient", default=10.0),
    )
    fitted_coefficients: ClassVar[tuple[str, ...]] = ("ct", "cn")

    ct: Float[Array, "*batch"]
    cn: Float[Array, "*batch"]

    def __init__(self, ct, cn):
        self.ct = as_float_array("ct", ct)
        self.cn = as_float_array("cn", cn)

    def __check_init__(self):
        check_nonnegative("ct", self.ct)
        check_nonnegative("cn", self.cn)

    def viscous_coefficients(self):
        return self.ct, self.cn

    def link_frame_force(self, mass, v_t, v_n):
        del mass
        return -self.ct * v_t, -self.cn * v_n


class CoulombFriction(AbstractFriction):
    r"""Anisotropic Coulomb friction, (2.17)–(2.19).

    $\mathbf f_{R,i}^{\mathrm{link},i} = -mg\,\mathrm{diag}(\mu_t, \mu_n)\,
    \mathrm{sgn}(\mathbf v_i^{\mathrm{link},i})$, with the exact sign function when
    `smoothing` is None, and with $\mathrm{sgn}(v)$ replaced by $\tanh(v/\varepsilon)$,
    $\varepsilon$ = `smoothing` (m/s), otherwise. The smoothed law is differentiable
    everywhere and tends to the exact one as $\varepsilon \to 0$ away from $v = 0$; small
    $\varepsilon$ makes the dynamics stiff, see `jaxsnake.default_solver`.

    **Arguments:**

    - `mu_t`: tangential Coulomb coefficient $\mu_t \ge 0$.
    - `mu_n`: normal Coulomb coefficient $\mu_n \ge 0$.
    - `g`: gravitational acceleration (m/s²), positive.
    - `smoothing`: None for the exact sign, or a positive velocity scale $\varepsilon$.
    """

    supports_batch_minor: ClassVar[bool] = True

    config_name: ClassVar[str] = "coulomb"
    config_parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("mu_t", "1", "tangential Coulomb coefficient", default=0.1),
        Parameter("mu_n", "1", "normal Coulomb coefficient", default=0.5),
        Parameter("g", "m/s²", "gravitational acceleration", default=9.81),
        _SMOOTHING,
    )
    fitted_coefficients: ClassVar[tuple[str, ...]] = ("mu_t", "mu_n")
    nonsmooth: ClassVar[bool] = True

    mu_t: Float[Array, "*batch"]
    mu_n: Float[Array, "*batch"]
    g: Float[Array, "*batch"]
    smoothing: Float[Array, "*batch"] | None

    def __init__(self, mu_t, mu_n, g=9.81, smoothing=None):
        self.mu_t = as_float_array("mu_t", mu_t)
        self.mu_n = as_float_array("mu_n", mu_n)
        self.g = as_float_array("g", g)
        self.smoothing = None if smoothing is None else as_float_array("smoothing", smoothing)

    def __check_init__(self):
        check_nonnegative("mu_t", self.mu_t)
        check_nonnegative("mu_n", self.mu_n)
        check_positive("g", self.g)
        if self.smoothing is not None:
            check_positive("smoothing", self.smoothing)

    def sliding_force_bounds(self, mass):
        r"""$(mg\mu_t, mg\mu_t, mg\mu_n)$ of (2.17) for the exact law; None when smoothed."""
        if self.smoothing is not None:
            return None
        weight = mass * self.g
        return weight * self.mu_t, weight * self.mu_t, weight * self.mu_n

    def smooth_dissipative(self) -> bool:
        r"""True when smoothed: $-mg\mu\tanh(v/\varepsilon)$ is minus the derivative of
        $mg\mu\varepsilon\log\cosh(v/\varepsilon)$, component by component."""
        return self.smoothing is not None

    def link_frame_force(self, mass, v_t, v_n):
        weight = mass * self.g
        return (
            -weight * self.mu_t * _sign(v_t, self.smoothing),
            -weight * self.mu_n * _sign(v_n, self.smoothing),
        )


class DirectionalCoulombFriction(AbstractFriction):
    r"""Coulomb friction that differs forward and backward along each link.

    Snake belly scales make sliding towards the head easier than sliding towards the
    tail (Hu, Nirody, Scott and Shelley, *PNAS* 106, 2009). Beyond the book's (2.17),
    the tangential force is
    $f_t = -mg\,s\,(\bar\mu + \Delta\mu\,s)$ with $s = \mathrm{sgn}(v_t)$ (or
    $\tanh(v_t/\varepsilon)$), $\bar\mu = (\mu_f + \mu_b)/2$ and
    $\Delta\mu = (\mu_f - \mu_b)/2$: exactly $-mg\mu_f$ for $v_t > 0$ and $+mg\mu_b$ for
    $v_t < 0$, and smooth when smoothed. The normal force is Coulomb with $\mu_n$.
    "Forward" is the link's tangential axis, pointing from link 1 (tail) towards
    link N (head). With $\mu_f = \mu_b$ it is `CoulombFriction(mu_f, mu_normal)`.

    **Arguments:**

    - `mu_forward`: tangential coefficient for motion towards the head, $\mu_f \ge 0$.
    - `mu_backward`: tangential coefficient for motion towards the tail, $\mu_b \ge 0$.
    - `mu_normal`: normal coefficient $\mu_n \ge 0$.
    - `g`: gravitational acceleration (m/s²), positive.
    - `smoothing`: None for the exact sign, or a positive velocity scale $\varepsilon$.
    """

    supports_batch_minor: ClassVar[bool] = True

    config_name: ClassVar[str] = "directional_coulomb"
    config_parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("mu_forward", "1", "tangential coefficient towards the head", default=0.1),
        Parameter("mu_backward", "1", "tangential coefficient towards the tail", default=0.2),
        Parameter("mu_normal", "1", "normal Coulomb coefficient", default=0.5),
        Parameter("g", "m/s²", "gravitational acceleration", default=9.81),
        _SMOOTHING,
    )
    fitted_coefficients: ClassVar[tuple[str, ...]] = ("mu_forward", "mu_backward", "mu_normal")
    nonsmooth: ClassVar[bool] = True

    mu_forward: Float[Array, "*batch"]
    mu_backward: Float[Array, "*batch"]
    mu_normal: Float[Array, "*batch"]
    g: Float[Array, "*batch"]
    smoothing: Float[Array, "*batch"] | None

    def __init__(self, mu_forward, mu_backward, mu_normal, g=9.81, smoothing=None):
        self.mu_forward = as_float_array("mu_forward", mu_forward)
        self.mu_backward = as_float_array("mu_backward", mu_backward)
        self.mu_normal = as_float_array("mu_normal", mu_normal)
        self.g = as_float_array("g", g)
        self.smoothing = None if smoothing is None else as_float_array("smoothing", smoothing)

    def __check_init__(self):
        check_nonnegative("mu_forward", self.mu_forward)
        check_nonnegative("mu_backward", self.mu_backward)
        check_nonnegative("mu_normal", self.mu_normal)
        check_positive("g", self.g)
        if self.smoothing is not None:
            check_positive("smoothing", self.smoothing)

    def sliding_force_bounds(self, mass):
        r"""$(mg\mu_f, mg\mu_b, mg\mu_n)$ for the exact law; None when smoothed."""
        if self.smoothing is not None:
            return None
        weight = mass * self.g
        return weight * self.mu_forward, weight * self.mu_backward, weight * self.mu_normal

    def smooth_dissipative(self) -> bool:
        r"""True when smoothed and the tangential force does not increase with $v_t$:
        its slope is $-mg(\bar\mu + 2\Delta\mu s)\,ds/dv_t$ with $s \in (-1, 1)$, which
        holds for every $v_t$ exactly when $\bar\mu \ge 2|\Delta\mu|$, i.e. when the
        larger tangential coefficient is at most three times the smaller. Traced
        coefficients are taken to satisfy it."""
        if self.smoothing is None:
            return False
        leaves = (self.mu_forward, self.mu_backward)
        if any(isinstance(a, jax.core.Tracer) for a in leaves):
            return True
        forward, backward = (np.asarray(a) for a in leaves)
        return bool(np.all(forward + backward >= 2 * np.abs(forward - backward)))

    def link_frame_force(self, mass, v_t, v_n):
        weight = mass * self.g
        s_t = _sign(v_t, self.smoothing)
        mu_mean = 0.5 * (self.mu_forward + self.mu_backward)
        mu_half_difference = 0.5 * (self.mu_forward - self.mu_backward)
        return (
            -weight * s_t * (mu_mean + mu_half_difference * s_t),
            -weight * self.mu_normal * _sign(v_n, self.smoothing),
        )
