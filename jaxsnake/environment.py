r"""The ground beyond the open flat floor: slopes, pegs and walls.

Chapter 2 puts the robot on an open, level plane. An `Environment` tilts that plane and
places obstacles on it; give it to the robot as `SnakeRobot(..., environment=...)`.

**Slope.** The plane is tilted by $\beta$ about a horizontal axis; `downhill` is the angle
in the plane (from its x axis) of the direction of steepest descent $\mathbf d$. Every link
then feels the in-plane component of gravity, $m g\sin\beta\,\mathbf d$, at its CM, and the
Coulomb laws (2.17)–(2.19) press with the normal load $m g\cos\beta$ instead of $m g$. The
in-plane gravity is uniform over the links, so it has no moment about the CM: under the
linearising controller (2.44) it only accelerates the CM, $\ddot{\mathbf p} \mathrel{+}=
g\sin\beta\,\mathbf d$, and in the joint dynamics (2.33a) it acts through the same terms
as the ground friction force $\mathbf f_R$.

**Obstacles.** Links are capsules: the segment of length $2l$ between the link's ends,
thickened by `link_half_width` $w$. Pegs are discs `(x, y, radius)`; walls are straight
lines `(x, y, angle)` through the point $(x, y)$ whose normal at `angle` points to the
free side. A link touches a peg at the point of its axis nearest the peg's centre, and a
wall at either of its two ends, so each link has one contact with each peg and two with
each wall.

**The contact model** (resolved by `MoreauTimeStepping` inside its implicit step). The
normal force at a contact of gap $g$ (negative when the capsule penetrates) and normal
separation velocity $\dot g$ is Kelvin–Voigt without adhesion,
$$\lambda = \max(0,\; -\kappa\,\bar g - c\,\dot g_{n+1}),$$
with $\bar g$ the gap at the average of the configurations at the step's start and end
(the implicit midpoint rule, which keeps a contact spring conservative) and $\dot g_{n+1}$
the end-of-step velocity. Both are affine in the step's unknowns, so the contact is one
more piecewise-quadratic term in the step's convex problem: stable at any stiffness, with
no stability bound on the step.

- **Penetration.** A contact held with force $\lambda$ penetrates $\lambda/\kappa$ (0.1 mm
  at 10 N with the default $\kappa = 10^5$ N/m). A body of mass $M$ arriving at normal
  speed $v$ penetrates at most $v\sqrt{M/\kappa}$, the depth that stores its kinetic
  energy. The linearising controller holds the shape (2.44) whatever the contact force,
  so a gait whose shape does not fit between obstacles penetrates them as deep as the
  shape demands, with a force of $\kappa$ times that depth, which its torques supply
  (a stiffer contact makes the same depth press harder).
- **Energy.** With `contact_damping_ratio` $\zeta = 0$ and no contact friction the
  contact stores and returns energy, $\kappa\bar g\,(g_{n+1} - g_n) =
  \tfrac\kappa2(g_{n+1}^2 - g_n^2)$ per step, so it is conservative up to the scheme's
  first-order geometry. The damping $c = 2\zeta\sqrt{\kappa m}$ (critical for one link at
  $\zeta = 1$, the default) dissipates $c\,\dot g^2$; contact friction dissipates like the
  ground's.
- **Contact friction.** Without `contact_friction` (the default) contacts are
  frictionless, and each contributes its normal component alone to the step's problem.
  With a coefficient $\mu_c \ge 0$, a contact adds Coulomb friction along its tangent,
  bounded by $\mu_c$ times the contact's normal force of the previous step (so the
  step's problem stays convex), with stick resolved as for the ground. `contact_friction=0`
  moves as the frictionless default does but keeps the tangential components, so that a
  gradient with respect to $\mu_c$ exists; the frictionless default is the cheaper step
  among obstacles (`benchmarks/results/torque-stepping.md`).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._checks import as_float_array, check_finite, check_nonnegative, check_positive, is_traced
from ._schema import PEGS, WALLS, Parameter

__all__ = [
    "Environment",
    "DEFAULT_CONTACT_STIFFNESS",
    "DEFAULT_LINK_HALF_WIDTH",
    "contact_geometry",
]

DEFAULT_CONTACT_STIFFNESS = 1e5  # N/m
DEFAULT_LINK_HALF_WIDTH = 0.03  # m


def _obstacle_array(name: str, value, meaning: str) -> Array:
    array = as_float_array(name, jnp.zeros((0, 3)) if value is None else value)
    if array.ndim < 2 or array.shape[-1] != 3:
        raise ValueError(
            f"{name} must be an array of shape (K, 3), one row {meaning} per obstacle "
            f"(with an optional leading batch axis), got shape {array.shape}"
        )
    return array


class Environment(eqx.Module):
    r"""A tilted plane with pegs and walls (see `jaxsnake.environment` for the model).

    Every number is an array leaf, so a sweep can batch over slopes and obstacle layouts
    (`pegs` and `walls` of shape `(B, K, 3)` are B layouts of K obstacles) and gradients
    flow to the obstacle positions.

    **Arguments:**

    - `slope`: the tilt $\beta$ of the plane (rad), $0 \le \beta < \pi/2$; default 0.
    - `downhill`: the in-plane angle of the direction of steepest descent (rad); default
      0, downhill along the x axis.
    - `pegs`: discs, shape `(K, 3)`, rows `(x, y, radius)` (m); default none.
    - `walls`: straight walls, shape `(W, 3)`, rows `(x, y, angle)`: a point of the wall
      (m) and the angle of its normal towards the free side (rad); default none.
    - `link_half_width`: the half-width $w$ of a link's capsule (m), positive; default
      0.03.
    - `contact_stiffness`: $\kappa$ (N/m), positive; default $10^5$.
    - `contact_damping_ratio`: $\zeta \ge 0$, the damping $c = 2\zeta\sqrt{\kappa m}$;
      default 1.
    - `contact_friction`: the Coulomb coefficient $\mu_c \ge 0$ at a contact, or None
      (the default) for frictionless contacts, whose step has no tangential components.
      Whether contacts have friction is fixed with the environment's structure, so a
      batch of environments either all have it (numbers, zeros included) or none.
    - `g`: the gravitational acceleration of the slope's in-plane pull (m/s²); default
      9.81. The normal load of a Coulomb law uses that law's own `g` times $\cos\beta$.
    """

    # In a configuration, the keys of the [environment] table; `g` is left at its default
    # there (the Coulomb laws' normal load takes their own `friction.g`).
    config_parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("slope", "rad", "tilt of the plane, 0 <= slope < pi/2", default=0.0),
        Parameter("downhill", "rad", "direction of steepest descent, from the x axis", default=0.0),
        Parameter("pegs", "", "discs, rows [x, y, radius] (m)", kind=PEGS),
        Parameter(
            "walls",
            "",
            "straight walls, rows [x, y, angle]: a point (m), the normal to the free side (rad)",
            kind=WALLS,
        ),
        Parameter(
            "link_half_width",
            "m",
            "half-width of a link's capsule",
            default=DEFAULT_LINK_HALF_WIDTH,
        ),
        Parameter("contact_stiffness", "N/m", "of a contact", default=DEFAULT_CONTACT_STIFFNESS),
        Parameter(
            "contact_damping_ratio", "1", "of a contact; 1 is critical for one link", default=1.0
        ),
        Parameter(
            "contact_friction",
            "1",
            "Coulomb coefficient at a contact; leave it out for frictionless contacts",
        ),
    )

    slope: Float[Array, "*batch"]
    downhill: Float[Array, "*batch"]
    pegs: Float[Array, "*batch K 3"] = eqx.field(metadata={"ndim": 2})
    walls: Float[Array, "*batch W 3"] = eqx.field(metadata={"ndim": 2})
    link_half_width: Float[Array, "*batch"]
    contact_stiffness: Float[Array, "*batch"]
    contact_damping_ratio: Float[Array, "*batch"]
    contact_friction: Float[Array, "*batch"] | None
    g: Float[Array, "*batch"]

    def __init__(
        self,
        slope=0.0,
        downhill=0.0,
        pegs=None,
        walls=None,
        link_half_width=DEFAULT_LINK_HALF_WIDTH,
        contact_stiffness=DEFAULT_CONTACT_STIFFNESS,
        contact_damping_ratio=1.0,
        contact_friction=None,
        g=9.81,
    ):
        self.slope = as_float_array("slope", slope)
        self.downhill = as_float_array("downhill", downhill)
        self.pegs = _obstacle_array("pegs", pegs, "(x, y, radius)")
        self.walls = _obstacle_array("walls", walls, "(x, y, angle of the normal)")
        self.link_half_width = as_float_array("link_half_width", link_half_width)
        self.contact_stiffness = as_float_array("contact_stiffness", contact_stiffness)
        self.contact_damping_ratio = as_float_array("contact_damping_ratio", contact_damping_ratio)
        self.contact_friction = (
            None
            if contact_friction is None
            else as_float_array("contact_friction", contact_friction)
        )
        self.g = as_float_array("g", g)

    def __check_init__(self):
        check_nonnegative("slope", self.slope)
        if not is_traced(self.slope) and not bool(jnp.all(self.slope < jnp.pi / 2)):
            raise ValueError(
                f"slope must be below pi/2 rad (a plane the robot can lie on), got {self.slope}"
            )
        check_finite("downhill", self.downhill)
        if self.n_pegs:
            check_finite("pegs", self.pegs)
            check_positive("pegs radius (column 2)", self.pegs[..., 2])
        if self.n_walls:
            check_finite("walls", self.walls)
        check_positive("link_half_width", self.link_half_width)
        check_positive("contact_stiffness", self.contact_stiffness)
        check_nonnegative("contact_damping_ratio", self.contact_damping_ratio)
        if self.contact_friction is not None:
            check_nonnegative("contact_friction", self.contact_friction)
        check_positive("g", self.g)

    @property
    def n_pegs(self) -> int:
        return self.pegs.shape[-2]

    @property
    def n_walls(self) -> int:
        return self.walls.shape[-2]

    @property
    def n_obstacles(self) -> int:
        """K, the pegs and walls: the obstacle axis of the contact outputs (pegs first)."""
        return self.n_pegs + self.n_walls

    @property
    def has_obstacles(self) -> bool:
        return self.n_obstacles > 0

    @property
    def has_contact_friction(self) -> bool:
        """Whether a contact has a tangential (Coulomb) component: `contact_friction` is
        given, even as 0."""
        return self.contact_friction is not None

    def slope_acceleration(self):
        r"""The in-plane gravity per unit mass, $g\sin\beta\,\mathbf d$: `(a_x, a_y)`."""
        pull = self.g * jnp.sin(self.slope)
        return pull * jnp.cos(self.downhill), pull * jnp.sin(self.downhill)

    def normal_load_factor(self):
        r"""$\cos\beta$: the normal load of a link is $m g\cos\beta$."""
        return jnp.cos(self.slope)


def _columns(obstacles: Array) -> Array:
    """`(*B, K, 3)` -> `(3, K, *B)`: each column with the obstacle axis first and the batch
    axes trailing, the engine's batch-minor layout."""
    return jnp.moveaxis(obstacles, (-1, -2), (0, 1))


def contact_geometry(environment: Environment, x_centres, y_centres, c, s, half_length):
    r"""The contacts of every link with every obstacle, in any trailing batch layout.

    **Arguments:** the link CMs `x_centres`, `y_centres` and $\cos\theta_i$, $\sin\theta_i$,
    each of shape `(N, *B)`; `half_length` $l$ (broadcasting with `*B`). The obstacles'
    arrays must broadcast with `*B` after their own axes are moved first, as `pegs` of
    shape `(*B, K, 3)` (the batch leading, as the engine holds every leaf) or `(K, 3)`.

    **Returns:** `(gap, normal_x, normal_y, lever_x, lever_y)`, each of shape `(C, N, *B)`
    with C = K_pegs + 2 K_walls contacts per link (the pegs first, then each wall's contact
    at the link's tail and at its head): the gap (m, negative when penetrating), the unit
    normal from the obstacle towards the link, and the contact point on the link's
    capsule relative to the link's CM.
    """
    w = environment.link_half_width
    rows = []
    if environment.n_pegs:
        peg_x, peg_y, radius = (a[:, None] for a in _columns(environment.pegs))  # (K, 1, *B)
        dx, dy = peg_x - x_centres, peg_y - y_centres
        # The point of the link's axis nearest the peg's centre.
        along = jnp.clip(dx * c + dy * s, -half_length, half_length)
        point_x, point_y = along * c, along * s  # relative to the link's CM
        sep_x, sep_y = point_x - dx, point_y - dy  # from the peg's centre to that point
        distance = jnp.sqrt(sep_x**2 + sep_y**2 + 1e-30)
        nx, ny = sep_x / distance, sep_y / distance
        rows.append((distance - radius - w, nx, ny, point_x - w * nx, point_y - w * ny))
    if environment.n_walls:
        wall_x, wall_y, angle = (a[:, None] for a in _columns(environment.walls))
        nx, ny = jnp.cos(angle), jnp.sin(angle)
        for end in (-1.0, 1.0):  # the tail and the head of the link
            point_x, point_y = end * half_length * c, end * half_length * s
            gap = (x_centres + point_x - wall_x) * nx + (y_centres + point_y - wall_y) * ny - w
            shape = jnp.broadcast_shapes(gap.shape, nx.shape)
            nx_b, ny_b = jnp.broadcast_to(nx, shape), jnp.broadcast_to(ny, shape)
            rows.append((gap, nx_b, ny_b, point_x - w * nx_b, point_y - w * ny_b))
    if not rows:
        raise ValueError("the environment has no obstacles")
    if environment.n_walls:
        # Interleave per wall: (pegs..., wall 1 tail, wall 1 head, wall 2 tail, ...).
        pegs_part = [rows[0]] if environment.n_pegs else []
        tail, head = rows[-2], rows[-1]
        wall_part = [
            tuple(
                jnp.stack([a, b], axis=1).reshape((-1,) + a.shape[1:])
                for a, b in zip(tail, head, strict=True)
            )
        ]
        rows = pegs_part + wall_part
    shape = jnp.broadcast_shapes(*(a.shape[1:] for row in rows for a in row))
    return tuple(
        jnp.concatenate([jnp.broadcast_to(row[k], row[k].shape[:1] + shape) for row in rows])
        for k in range(5)
    )
