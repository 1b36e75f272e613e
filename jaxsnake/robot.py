"""The snake robot's parameters, Sect. 2.3 and Table 2.1."""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
from jaxtyping import Array, Float

from ._checks import as_float_array, check_positive
from ._schema import INTEGER, Parameter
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

    def __init__(self, n_links, half_length, mass, friction, inertia=None):
        if isinstance(n_links, bool) or not isinstance(n_links, int):
            try:
                is_whole = int(n_links) == n_links
            except (TypeError, ValueError):
                is_whole = False
            if isinstance(n_links, bool) or not is_whole:
                raise TypeError(f"n_links must be an integer, got {n_links!r}")
            n_links = int(n_links)
        if n_links < 2:
            raise ValueError(f"n_links must be at least 2, got {n_links}")
        if not isinstance(friction, AbstractFriction):
            raise TypeError(
                "friction must be a jaxsnake friction law (ViscousFriction, CoulombFriction, "
                f"DirectionalCoulombFriction), got {type(friction).__name__}"
            )
        self.n_links = n_links
        self.half_length = as_float_array("half_length", half_length)
        self.mass = as_float_array("mass", mass)
        self.friction = friction
        if inertia is None:
            check_positive("half_length", self.half_length)
            check_positive("mass", self.mass)
            self.inertia = self.mass * self.half_length**2 / 3
        else:
            self.inertia = as_float_array("inertia", inertia)

    def __check_init__(self):
        check_positive("half_length", self.half_length)
        check_positive("mass", self.mass)
        check_positive("inertia", self.inertia)

    @property
    def state_size(self) -> int:
        """Length 2N + 4 of the state of (2.35) and (2.47)."""
        return 2 * self.n_links + 4

    @property
    def total_mass(self) -> Float[Array, "*batch"]:
        """Total mass N m of the robot."""
        return self.n_links * self.mass

    @property
    def total_length(self) -> Float[Array, "*batch"]:
        """Length 2 N l of the straightened robot."""
        return 2 * self.n_links * self.half_length
