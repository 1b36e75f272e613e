"""The snake robot's parameters, Sect. 2.3 and Table 2.1."""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._checks import as_count, as_float_array, check_positive, is_traced, largest_integer
from ._schema import INTEGER, Parameter
from .environment import Environment
from .friction import AbstractFriction

__all__ = ["SnakeRobot"]


class SnakeRobot(eqx.Module):
    r"""An N-link planar snake robot on a flat surface (Sect. 2.3).

    N rigid links of length $2l$, mass $m$ and moment of inertia $J$ about their CM,
    joined by N − 1 motorised joints, with a ground friction law acting at each link CM.
    `n_links` is static structure; every number is an array leaf, so one robot can be
    differentiated with `jax.grad`, mapped with `jax.vmap` and swept with
    `jaxsnake.sweep` (give any leaf a leading batch axis).

    **Arguments:**

    - `n_links`: the number of links N, an integer ≥ 2.
    - `half_length`: half the length of a link, the book's $l$ (m), positive.
    - `mass`: the mass $m$ of each link (kg), positive.
    - `friction`: the ground friction law, an `AbstractFriction` such as
      `ViscousFriction` or `CoulombFriction`.
    - `inertia`: the moment of inertia $J$ of each link about its CM (kg m²), positive;
      defaults to $J = m l^2 / 3$ as in Sect. 2.3.
    - `environment`: a `jaxsnake.Environment` (a slope, pegs, walls), or None (default)
      for the book's open, level plane.
    """

    config_parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("n_links", "", "number of links N", default=10, kind=INTEGER),
        Parameter("half_length", "m", "half the length of a link", default=0.07),
        Parameter("mass", "kg", "mass of a link", default=1.0),
        Parameter("inertia", "kg m²", "moment of inertia of a link; m l²/3 when omitted"),
    )

    n_links: int = eqx.field(static=True)
    half_length: Float[Array, "*batch"]
    mass: Float[Array, "*batch"]
    inertia: Float[Array, "*batch"]
    friction: AbstractFriction
    environment: Environment | None

    def __init__(self, n_links, half_length, mass, friction, inertia=None, environment=None):
        # The state of 2N + 4 entries must be indexable by JAX's default integer.
        n_links = as_count("n_links", n_links, minimum=2, maximum=(largest_integer() - 4) // 2)
        if not isinstance(friction, AbstractFriction):
            raise TypeError(
                "friction must be a jaxsnake friction law (ViscousFriction, CoulombFriction, "
                f"DirectionalCoulombFriction), got {type(friction).__name__}"
            )
        self.n_links = n_links
        self.half_length = as_float_array("half_length", half_length)
        self.mass = as_float_array("mass", mass)
        self.friction = friction
        if environment is not None and not isinstance(environment, Environment):
            raise TypeError(
                f"environment must be a jaxsnake.Environment or None, got {type(environment).__name__}"
            )
        self.environment = environment
        if inertia is None:
            check_positive("half_length", self.half_length)
            check_positive("mass", self.mass)
            _check_batch_shapes(self.half_length, self.mass)
            self.inertia = self.mass * self.half_length**2 / 3
            if not is_traced(self.inertia) and not jnp.all(jnp.isfinite(self.inertia)):
                raise ValueError(
                    "half_length and mass are too large: the inertia m l²/3 they give "
                    "overflows; give inertia or smaller values"
                )
        else:
            self.inertia = as_float_array("inertia", inertia)

    def __check_init__(self):
        check_positive("half_length", self.half_length)
        check_positive("mass", self.mass)
        check_positive("inertia", self.inertia)
        _check_batch_shapes(self.half_length, self.mass, self.inertia)

    @property
    def state_size(self) -> int:
        """Length 2N + 4 of the state of (2.35) and (2.47)."""
        return 2 * self.n_links + 4

    @property
    def normal_load_mass(self) -> Float[Array, "*batch"]:
        r"""The mass whose weight presses a link on the ground: $m\cos\beta$ on a slope of
        angle $\beta$, $m$ on the level; the friction laws take it as their `mass`."""
        if self.environment is None:
            return self.mass
        return self.mass * self.environment.normal_load_factor()

    @property
    def has_obstacles(self) -> bool:
        return self.environment is not None and self.environment.has_obstacles

    @property
    def total_mass(self) -> Float[Array, "*batch"]:
        """Total mass N m of the robot."""
        return self.n_links * self.mass

    @property
    def total_length(self) -> Float[Array, "*batch"]:
        """Length 2 N l of the straightened robot."""
        return 2 * self.n_links * self.half_length


def _check_batch_shapes(*leaves) -> None:
    """ValueError naming the leaves unless their batch shapes broadcast together."""
    names = ("half_length", "mass", "inertia")[: len(leaves)]
    shapes = [jnp.shape(leaf) for leaf in leaves]
    try:
        jnp.broadcast_shapes(*shapes)
    except ValueError:
        described = ", ".join(f"{n} {s}" for n, s in zip(names, shapes, strict=True))
        raise ValueError(
            f"{', '.join(names[:-1])} and {names[-1]} must have batch shapes that broadcast "
            f"together, got {described}"
        ) from None
