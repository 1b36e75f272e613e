r"""The robot's surroundings drawn: pegs as filled discs, walls as thick lines with their
blocked side hatched, a slope's downhill direction and angle, and the contact forces of
the obstacles on the links as arrows at the contact points (`jaxsnake.environment`).

A rollout saves the contact impulses, not forces: the force drawn at save time
$t_k$ is `Trajectory.contact_forces()` row $k-1$, the mean force over
$(t_{k-1}, t_k)$ (row 0 at $t_0$), at the contact points of the configuration at $t_k$.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.collections import PatchCollection
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Polygon
from matplotlib.transforms import offset_copy

from ..environment import contact_geometry
from ..kinematics import link_positions

__all__ = ["draw_environment"]

PEG_COLOUR = "0.55"
WALL_COLOUR = "0.2"
CONTACT_COLOUR = "tab:purple"


def _require_one_environment(environment) -> None:
    if environment.pegs.ndim != 2 or environment.walls.ndim != 2:
        raise ValueError(
            "environment must hold one layout to draw, got pegs of shape "
            f"{tuple(environment.pegs.shape)} and walls of shape {tuple(environment.walls.shape)}; "
            "select one layout of a batch first"
        )


def _obstacle_arrays(environment):
    return np.asarray(environment.pegs, dtype=float), np.asarray(environment.walls, dtype=float)


def nearby_peg_extents(environment, low, high, pad: float) -> np.ndarray:
    """The corners of the pegs' bounding boxes for the pegs that reach within `pad` of the
    box `(low, high)`: the points a view that shows the robot adds to show the pegs about
    it, shape `(2 M, 2)`."""
    if environment is None or environment.n_pegs == 0:
        return np.zeros((0, 2))
    _require_one_environment(environment)
    pegs, _ = _obstacle_arrays(environment)
    centre, radius = pegs[:, :2], pegs[:, 2:3]
    near = np.all((centre + radius >= low - pad) & (centre - radius <= high + pad), axis=1)
    return np.concatenate([centre[near] - radius[near], centre[near] + radius[near]])


class _EnvironmentArtists:
    """The artists of one environment; walls span a square of half-size `reach` about the
    point of each wall nearest `centre`, so they cross any view of the scene."""

    def __init__(self, ax, environment, centre, reach: float, *, zorder: float = 1.5):
        _require_one_environment(environment)
        self.pegs = None
        self.walls: list = []
        self.slope = None
        pegs, walls = _obstacle_arrays(environment)
        if len(pegs):
            discs = [Circle((x, y), r) for x, y, r in pegs]
            self.pegs = PatchCollection(
                discs,
                facecolors=PEG_COLOUR,
                edgecolors="0.25",
                linewidths=0.8,
                zorder=zorder,
                gid="pegs",
            )
            ax.add_collection(self.pegs, autolim=False)
        centre = np.asarray(centre, dtype=float)
        for x, y, angle in walls:
            normal = np.array([math.cos(angle), math.sin(angle)])  # towards the free side
            along = np.array([-normal[1], normal[0]])
            point = np.array([x, y])
            foot = centre - np.dot(centre - point, normal) * normal
            a, b = foot - reach * along, foot + reach * along
            blocked = Polygon(
                [a, b, b - reach * normal, a - reach * normal],
                closed=True,
                facecolor="0.92",
                edgecolor="0.55",
                hatch="///",
                linewidth=0.0,
                zorder=zorder - 0.1,
                gid="wall side",
            )
            ax.add_artist(blocked)  # not add_patch: a wall must not set the view
            line = Line2D(
                [a[0], b[0]],
                [a[1], b[1]],
                color=WALL_COLOUR,
                lw=2.5,
                solid_capstyle="butt",
                zorder=zorder,
                gid="wall",
            )
            ax.add_artist(line)
            self.walls += [blocked, line]
        slope = np.asarray(environment.slope, dtype=float)
        if slope.ndim == 0 and slope > 0:
            self.slope = _slope_note(ax, float(slope), float(environment.downhill))

    @property
    def artists(self):
        """What moves on the screen when the view follows the robot."""
        return [a for a in (self.pegs, *self.walls) if a is not None]


def _slope_note(ax, slope: float, downhill: float):
    """An arrow pointing downhill in the lower right corner, labelled with the slope."""
    d = np.array([math.cos(downhill), math.sin(downhill)])
    half = 10.0  # points
    # The arrow's centre, 20 points in from the corner (points: the arrow keeps its
    # direction on equal axes whatever the axes' shape).
    centre = offset_copy(ax.transAxes, fig=ax.figure, x=-20.0, y=20.0, units="points")
    tip = offset_copy(
        ax.transAxes, fig=ax.figure, x=-20.0 + half * d[0], y=20.0 + half * d[1], units="points"
    )
    note = ax.annotate(
        "",
        xy=(1.0, 0.0),
        xycoords=tip,
        xytext=(-2 * half * d[0], -2 * half * d[1]),
        textcoords="offset points",
        arrowprops={"arrowstyle": "-|>", "color": "tab:brown", "lw": 2.0, "mutation_scale": 12},
        zorder=6,
        gid="slope",
    )
    ax.annotate(
        f"downhill, slope {math.degrees(slope):.3g}°",
        xy=(1.0, 0.0),
        xycoords=centre,
        xytext=(-half - 6, 0),
        textcoords="offset points",
        ha="right",
        va="center",
        fontsize="small",
        color="tab:brown",
        zorder=6,
    )
    return note


def draw_environment(ax, environment, *, bounds=None):
    r"""Draw `environment` (a `jaxsnake.Environment`) on `ax`: pegs as filled discs, walls
    as thick lines with the blocked side hatched, and on a slope an arrow pointing
    downhill with the slope's angle $\beta$. Nothing here changes the view.

    **Arguments:** `ax`, a Matplotlib `Axes`; `environment`, one layout (not a batch);
    `bounds`, `((x_min, y_min), (x_max, y_max))` of the scene the walls must cross
    (default: the axes' current view).

    **Returns:** the artists drawn (the pegs' `PatchCollection` first, then each wall's
    hatched side and line), and the slope's arrow last when there is one.
    """
    if bounds is None:
        bounds = np.array(
            [[ax.get_xlim()[0], ax.get_ylim()[0]], [ax.get_xlim()[1], ax.get_ylim()[1]]]
        )
    low, high = (np.asarray(b, dtype=float) for b in bounds)
    centre, reach = _wall_frame(low, high)
    artists = _EnvironmentArtists(ax, environment, centre, reach)
    return artists.artists + ([artists.slope] if artists.slope is not None else [])


def _wall_frame(low, high) -> tuple[np.ndarray, float]:
    """The centre and the half-size of the square a wall spans for the scene `(low, high)`:
    ten times the scene, so that it crosses every view of it."""
    span = float(np.max(np.asarray(high) - np.asarray(low)))
    return 0.5 * (np.asarray(low) + np.asarray(high)), 10.0 * max(span, 1e-3)


@eqx.filter_jit
def _contact_points(robot, xs):
    """Where each obstacle acts on each link in each state of `xs` (T, 2N+4): shape
    `(T, N, K, 2)`. A peg acts at the point of the link's capsule nearest it; a wall at
    the link's end that penetrates it, or between both ends weighted by their
    penetrations, or at the nearer end when neither penetrates."""
    environment = robot.environment
    n_pegs, n_walls = environment.n_pegs, environment.n_walls

    def one(x):
        theta = x[: robot.n_links]
        X, Y = link_positions(robot, x)
        gap, _, _, lever_x, lever_y = contact_geometry(
            environment, X, Y, jnp.cos(theta), jnp.sin(theta), robot.half_length
        )
        points = jnp.stack([X + lever_x, Y + lever_y], axis=-1)  # (C, N, 2)
        parts = [points[:n_pegs]]
        if n_walls:
            ends = points[n_pegs:].reshape((n_walls, 2) + points.shape[1:])  # (W, 2, N, 2)
            depth = jnp.maximum(-gap[n_pegs:].reshape((n_walls, 2) + gap.shape[1:]), 0.0)
            nearer = jax.nn.one_hot(
                jnp.argmin(gap[n_pegs:].reshape((n_walls, 2) + gap.shape[1:]), axis=1), 2, axis=1
            )
            total = depth.sum(axis=1, keepdims=True)
            weight = jnp.where(total > 0, depth / jnp.where(total > 0, total, 1.0), nearer)
            parts.append((weight[..., None] * ends).sum(axis=1))
        return jnp.swapaxes(jnp.concatenate(parts), 0, 1)  # (N, K, 2)

    return jax.vmap(one)(xs)


def contact_points(robot, xs) -> np.ndarray:
    """NumPy `(T, N, K, 2)`: `_contact_points` for states `xs` of shape `(T, 2N+4)`."""
    return np.asarray(_contact_points(robot, jnp.asarray(xs)))


def frame_contact_forces(trajectory) -> np.ndarray:
    """The contact force drawn at each save time, `(T, N, K, 2)`: row k is
    `contact_forces()` row k-1, row 0 is its row 0 (zeros for a single save time)."""
    impulse = np.asarray(trajectory.contact_impulse)
    if impulse.shape[0] < 2:
        return np.zeros_like(impulse)
    forces = np.asarray(trajectory.contact_forces())
    return np.concatenate([forces[:1], forces])


def nice_value(value: float) -> float:
    """A 1-2-5 number not above `value` (positive)."""
    power = 10.0 ** math.floor(math.log10(value))
    return max(m * power for m in (1, 2, 5) if m * power <= value * (1 + 1e-12))


# The default arrow scale: this percentile of the loaded pairs' forces is drawn 0.8 link
# lengths long, so that a few very large forces (a body wedged between pegs, held in shape
# by the controller (2.44), is resisted only by the contacts' stiffness) do not shrink the
# others to nothing; any arrow is cut at `CONTACT_ARROW_CAP` link lengths.
CONTACT_REFERENCE_PERCENTILE = 90.0
CONTACT_ARROW_CAP = 2.0


def contact_arrow_scale(forces, l: float, scale: float | None = None) -> tuple[float, float]:
    """`(scale, reference)`: the arrow length per newton (m/N), `scale` if given, and the
    reference force (N), the `CONTACT_REFERENCE_PERCENTILE` of the nonzero forces in
    `forces` (..., 2); (0, 0) when no pair is loaded and no scale is given."""
    forces = np.asarray(forces, dtype=float)
    magnitude = np.hypot(forces[..., 0], forces[..., 1]).ravel()
    loaded = magnitude[magnitude > 0]
    reference = float(np.percentile(loaded, CONTACT_REFERENCE_PERCENTILE)) if len(loaded) else 0.0
    if scale is not None:
        return float(scale), reference
    return (1.6 * l / reference if reference > 0 else 0.0), reference


class _ContactArrows:
    """One arrow per (link, obstacle) pair, at the contact point, along the force on the
    link, `scale` m/N long and cut at `CONTACT_ARROW_CAP` link lengths; pairs without
    force draw nothing. `key` adds a scale arrow of a round force in the lower left."""

    def __init__(self, ax, scale: float, reference: float, l: float, *, zorder, key=True):
        self.ax, self.scale, self.reference, self.zorder, self.key = (
            ax,
            scale,
            reference,
            zorder,
            key,
        )
        self.cap = CONTACT_ARROW_CAP * 2 * l
        self.quiver = None
        self.quiver_key = None

    def update(self, points, forces):
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        arrows = np.asarray(forces, dtype=float).reshape(-1, 2) * self.scale
        length = np.hypot(arrows[:, 0], arrows[:, 1])
        arrows *= np.minimum(1.0, self.cap / np.where(length > 0, length, 1.0))[:, None]
        if self.quiver is None:
            self.quiver = self.ax.quiver(
                points[:, 0],
                points[:, 1],
                arrows[:, 0],
                arrows[:, 1],
                angles="xy",
                scale_units="xy",
                scale=1.0,
                minlength=0.0,  # a pair out of contact draws nothing, not a dot
                color=CONTACT_COLOUR,
                width=0.005,
                zorder=self.zorder,
                gid="contact forces",
            )
            if self.key and self.scale > 0 and self.reference > 0:
                force = nice_value(self.reference)
                self.quiver_key = self.ax.quiverkey(
                    self.quiver,
                    0.05,
                    0.1,
                    force * self.scale,
                    f"contact force {force:g} N",
                    labelpos="E",
                    coordinates="axes",
                    fontproperties={"size": "small"},
                    color=CONTACT_COLOUR,
                )
        else:
            self.quiver.set_offsets(points)
            self.quiver.set_UVC(arrows[:, 0], arrows[:, 1])
