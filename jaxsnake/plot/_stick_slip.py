r"""Stick and slip of each link under exact Coulomb friction: which links stick, and in
which direction, over time.

A link sticks *across* when its normal velocity $v_n$ vanishes and *along* when its
tangential velocity $v_t$ does, the two components of its link-frame velocity
$\mathbf v_i^{\mathrm{link},i} = (\mathbf R_{\mathrm{link},i}^{\mathrm{global}})^T
[\dot x_i, \dot y_i]^T$ of (2.17), with $\mathbf R$ of (2.3) and the link CM velocities of
(2.12). Under the exact law (2.17)–(2.19) a component that is zero feels a friction force
anywhere within $\pm mg\mu$, and `jaxsnake.MoreauTimeStepping` holds it within
$|v| < 10^{-8}$ m/s.

**Where the scheme imposes stick.** Each step of `MoreauTimeStepping` (step $h$, its
`dt0`) solves for the end-of-step velocities $\dot{\mathbf q}_{n+1}$ with the link
velocities taken in the link frames of the step's midpoint configuration
$\mathbf q_m = \mathbf q_{n+1} - \tfrac h2\dot{\mathbf q}_{n+1}$, which the saved state
gives back exactly. So the link-frame velocities here are those of the state
$(\mathbf q_{n+1} - \tfrac h2\dot{\mathbf q}_{n+1}, \dot{\mathbf q}_{n+1})$: the scheme's own,
in which a stuck component is below $10^{-8}$ m/s. Taken in the end-of-step frames instead
(`dt0=0`), a link that sticks across while it slides along at $v_t$ shows a normal
velocity of order $\tfrac h2\dot\theta_i v_t$, far above the default threshold in lateral
undulation: an artefact of the discretisation, not slip.

The save times must lie on the scheme's step grid, e.g.
`ts = jnp.arange(0.0, t1 + 1e-12, 0.002)` with `dt0=0.002`: between steps the scheme's
output is interpolated linearly, and an interpolated state is not one the scheme solved.
"""

from __future__ import annotations

import math
import numbers
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from .._solvers.moreau_time_stepping import DEFAULT_STEP
from ..kinematics import link_velocities
from ._common import _axes, _colormap, _drawn_joints, _joints_phrase, new_figure

__all__ = ["StickSlip", "stick_masks", "stick_fractions", "plot_stick_slip"]

DEFAULT_THRESHOLD = 1e-6  # m/s: a hundred times the scheme's stick band, far below slip

# The raster's four states: codes, colours and the book's terms.
SLIDING, ACROSS, ALONG, BOTH = 0, 1, 2, 3
STATE_COLOURS = ("#eeeeee", "tab:blue", "tab:orange", "0.15")
STATE_LABELS = (
    "sliding (both components slip)",
    "stuck across: normal $|v_n|$ < threshold",
    "stuck along: tangential $|v_t|$ < threshold",
    "stuck along and across (at rest)",
)
# A link count above which the per-link stick fractions are not written beside the raster.
MAX_FRACTION_LABELS = 20


class StickSlip(NamedTuple):
    r"""The link-frame velocities of one rollout at its save times, and where they stick.

    - `ts`: the save times in the window (s), shape `(T,)`.
    - `v_t`, `v_n`: tangential and normal link-frame velocity of every link (m/s), shape
      `(T, N)`, link 1 the tail and link N the head.
    - `along`: $|v_t|$ < threshold, stuck along the link, shape `(T, N)`.
    - `across`: $|v_n|$ < threshold, stuck across the link, shape `(T, N)`.
    """

    ts: np.ndarray
    v_t: np.ndarray
    v_n: np.ndarray
    along: np.ndarray
    across: np.ndarray

    @property
    def states(self) -> np.ndarray:
        """The raster's code per save time and link, shape `(T, N)`: 0 sliding, 1 stuck
        across, 2 stuck along, 3 both."""
        return np.where(
            self.along & self.across,
            BOTH,
            np.where(self.across, ACROSS, np.where(self.along, ALONG, SLIDING)),
        )


# ----------------------------------------------------------------------------------------
# Checks
# ----------------------------------------------------------------------------------------


def _real(name: str, value, requirement: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real | np.ndarray | jax.Array):
        raise ValueError(f"{name} must be {requirement}, got {value!r}")
    if np.ndim(value) != 0:
        raise ValueError(f"{name} must be {requirement}, got an array of shape {np.shape(value)}")
    return float(value)


def _check_threshold(threshold) -> float:
    value = _real("threshold", threshold, "a positive speed (m/s)")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"threshold must be a positive speed (m/s), got {threshold!r}")
    return value


def _one_rollout(trajectory, rollout):
    """The rollout to draw: `trajectory` itself, or rollout `rollout` of a batch."""
    batched = np.ndim(trajectory.x) == 3
    if not batched:
        if rollout is not None:
            raise ValueError(
                f"rollout picks one rollout of a batch, but this trajectory is one rollout; "
                f"leave rollout=None (got {rollout!r})"
            )
        return trajectory
    count = np.shape(trajectory.x)[0]
    if rollout is None:
        raise ValueError(
            f"the trajectory is a batch of {count} rollouts: pick one with rollout=i, "
            f"0 <= i < {count}"
        )
    if isinstance(rollout, bool) or not isinstance(rollout, numbers.Integral):
        raise ValueError(f"rollout must be an integer index, got {rollout!r}")
    if not 0 <= int(rollout) < count:
        raise ValueError(
            f"rollout must be an index in [0, {count - 1}] of the batch of {count}, got {rollout!r}"
        )
    i = int(rollout)
    return jax.tree_util.tree_map(lambda a: a[i] if eqx.is_array(a) else a, trajectory)


def _step(robot, dt0) -> float:
    """The step `h` whose midpoint frames the velocities are taken in (see the module)."""
    if dt0 is None:
        exact = robot.friction.sliding_force_bounds(robot.mass) is not None
        return DEFAULT_STEP if exact else 0.0
    value = _real("dt0", dt0, "the rollout's constant step (s), non-negative")
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"dt0 must be the rollout's constant step (s), non-negative, got {dt0!r}")
    return value


def _window_indices(ts: np.ndarray, window) -> np.ndarray:
    if window is None:
        return np.arange(len(ts))
    try:
        t_start, t_end = (float(t) for t in window)
    except (TypeError, ValueError):
        raise ValueError(
            f"window must be None or a pair (t_start, t_end) in s, got {window!r}"
        ) from None
    if not (math.isfinite(t_start) and math.isfinite(t_end) and t_start < t_end):
        raise ValueError(
            f"window must be a pair (t_start, t_end) with t_start < t_end, got {window!r}"
        )
    # A save time on the window's edge belongs to it, whatever the rounding of the times.
    slack = 1e-9 * max(1.0, abs(t_start), abs(t_end))
    inside = np.flatnonzero((ts >= t_start - slack) & (ts <= t_end + slack))
    if len(inside) == 0:
        raise ValueError(
            f"window {window!r} holds none of the save times, which run from {ts[0]:.6g} "
            f"to {ts[-1]:.6g} s"
        )
    return inside


# ----------------------------------------------------------------------------------------
# The numbers
# ----------------------------------------------------------------------------------------


@eqx.filter_jit
def _link_frame_velocities(robot, x, h):
    r"""$(v_t, v_n)$ of every link at every saved state, in the frames of the midpoint
    configuration $\mathbf q - \tfrac h2\dot{\mathbf q}$: (2.12), then $\mathbf R^T$ of (2.3)."""
    n = robot.n_links

    def one(x):
        q, q_dot = x[: n + 2], x[n + 2 :]
        x_mid = jnp.concatenate([q - 0.5 * h * q_dot, q_dot])
        x_dot, y_dot = link_velocities(robot, x_mid)
        theta = x_mid[:n]
        c, s = jnp.cos(theta), jnp.sin(theta)
        return c * x_dot + s * y_dot, -s * x_dot + c * y_dot

    return jax.vmap(one)(x)


def stick_masks(
    trajectory,
    *,
    threshold: float = DEFAULT_THRESHOLD,
    window=None,
    rollout: int | None = None,
    dt0: float | None = None,
) -> StickSlip:
    r"""Which links stick, along or across, at each save time of a rollout.

    A link sticks across where $|v_n|$ < `threshold` and along where $|v_t|$ < `threshold`,
    with $(v_t, v_n)$ its link-frame velocity $\mathbf v_i^{\mathrm{link},i}$ of (2.17):
    (2.12) rotated by (2.3). They are taken where `jaxsnake.MoreauTimeStepping` imposes
    stick: the saved velocities $\dot{\mathbf q}$ in the link frames of the step's midpoint
    configuration $\mathbf q - \tfrac h2\dot{\mathbf q}$, $h$ = `dt0`. (In the end-of-step
    frames a link that sticks across while sliding along at $v_t$ seems to creep sideways
    at about $\tfrac h2\dot\theta_i v_t$, far above the threshold.) Save the rollout on the
    scheme's step grid, e.g. `ts = jnp.arange(0.0, t1 + 1e-12, 0.002)` with `dt0=0.002`:
    between steps the scheme's output is interpolated linearly and stick is no longer
    exact.

    **Arguments:**

    - `trajectory`: a `jaxsnake.Trajectory`, one rollout or a batch.
    - `threshold`: the speed (m/s) below which a component counts as stuck; positive,
      default 1e-6 (the scheme holds a stuck component below 1e-8).
    - `window`: `(t_start, t_end)` in s, the save times to keep (edges included), or None
      for all of them.
    - `rollout`: for a batch, the index of the rollout to use; None for one rollout.
    - `dt0`: the constant step (s) the rollout was simulated with. None: the scheme's
      default (1 ms) under an exact Coulomb-type law, and 0 (the saved configuration) under
      a smooth law such as viscous or smoothed Coulomb friction.

    **Returns:** a `StickSlip` of NumPy arrays: `ts`, `v_t`, `v_n`, `along`, `across`.

    **Raises:** `ValueError` naming `threshold`, `window`, `rollout` or `dt0` when it is not
    usable.
    """
    threshold = _check_threshold(threshold)
    trajectory = _one_rollout(trajectory, rollout)
    h = _step(trajectory.robot, dt0)
    ts = np.asarray(trajectory.ts)
    keep = _window_indices(ts, window)
    # All save times and h as an array, so that one compilation serves every window and step.
    velocities = _link_frame_velocities(trajectory.robot, trajectory.x, jnp.asarray(h))
    v_t, v_n = (np.asarray(v)[keep] for v in velocities)
    return StickSlip(ts[keep], v_t, v_n, np.abs(v_t) < threshold, np.abs(v_n) < threshold)


def stick_fractions(
    trajectory,
    threshold: float = DEFAULT_THRESHOLD,
    *,
    window=None,
    rollout: int | None = None,
    dt0: float | None = None,
) -> dict[str, np.ndarray]:
    """Per link, the fraction of the save times in `window` at which it sticks: the fraction
    of time when the save times are evenly spaced. Arguments as for `stick_masks`.

    **Returns:** a dict of arrays of shape `(N,)` (link 1 the tail, link N the head):
    `along` ($|v_t|$ < threshold), `across` ($|v_n|$ < threshold), `both` (at rest) and
    `sliding` (neither component stuck); `along` and `across` each include `both`.
    """
    masks = stick_masks(trajectory, threshold=threshold, window=window, rollout=rollout, dt0=dt0)
    return {
        "along": masks.along.mean(axis=0),
        "across": masks.across.mean(axis=0),
        "both": (masks.along & masks.across).mean(axis=0),
        "sliding": (~masks.along & ~masks.across).mean(axis=0),
    }


# ----------------------------------------------------------------------------------------
# The picture
# ----------------------------------------------------------------------------------------


def _edges(centres: np.ndarray) -> np.ndarray:
    """Cell edges around centres: midway between neighbours, half a spacing beyond the ends."""
    if len(centres) == 1:
        return np.array([centres[0] - 0.5, centres[0] + 0.5])
    middle = 0.5 * (centres[1:] + centres[:-1])
    return np.concatenate([[2 * centres[0] - middle[0]], middle, [2 * centres[-1] - middle[-1]]])


def _link_axis(ax, drawn: np.ndarray, n_links: int) -> None:
    ticks = drawn + 1 if len(drawn) <= 12 else drawn[:: max(1, len(drawn) // 10)] + 1
    ax.set_yticks(ticks)
    ax.set_ylabel(f"link i (1 tail … {n_links} head)")


def plot_stick_slip(
    trajectory,
    *,
    window=None,
    threshold: float = DEFAULT_THRESHOLD,
    ax=None,
    rollout: int | None = None,
    dt0: float | None = None,
    slip_panel: bool = True,
) -> Figure:
    r"""Stick and slip of every link over time: a raster with links on one axis and time
    on the other, coloured by whether the link sticks across ($|v_n|$ < `threshold`), along
    ($|v_t|$ < `threshold`), both, or slides, with $(v_t, v_n)$ its link-frame velocity
    $\mathbf v_i^{\mathrm{link},i}$ of (2.17) (see `stick_masks`); each link's fractions of
    time stuck across and along are written beside it. A second panel below shows the
    normal slip speed $|v_n|$ of every link on a logarithmic scale.

    Save the rollout on the step grid of `jaxsnake.MoreauTimeStepping` (e.g.
    `ts = jnp.arange(0.0, t1 + 1e-12, 0.002)` with `dt0=0.002`): between steps its output
    is interpolated linearly and stick is no longer exact.

    **Arguments:**

    - `trajectory`: a `jaxsnake.Trajectory`; for a batch, pick one with `rollout`.
    - `window`: `(t_start, t_end)` in s, e.g. one gait period after the start-up transient;
      None for the whole rollout.
    - `threshold`: the speed (m/s) below which a component counts as stuck (default 1e-6).
    - `ax`: an `Axes` for the raster alone, or None for a new figure with both panels.
    - `rollout`, `dt0`: as for `stick_masks`.
    - `slip_panel`: whether a new figure has the panel of $|v_n|$.

    **Returns:** the `Figure`.
    """
    masks = stick_masks(trajectory, threshold=threshold, window=window, rollout=rollout, dt0=dt0)
    ts, states = masks.ts, masks.states
    n_links = states.shape[1]
    drawn = _drawn_joints(n_links)
    if ax is None:
        if slip_panel:
            figure = new_figure((10.0, 6.8))
            ax, ax_slip = figure.subplots(2, 1, sharex=True)
        else:
            figure, ax = _axes(None, (10.0, 4.2))
            ax_slip = None
    else:
        figure, ax_slip = ax.figure, None

    t_edges = _edges(ts)
    link_edges = _edges((drawn + 1).astype(float))
    raster = ax.pcolormesh(
        t_edges,
        link_edges,
        states[:, drawn].T,
        cmap=ListedColormap(STATE_COLOURS),
        norm=BoundaryNorm(np.arange(5) - 0.5, 4),
        shading="flat",
        rasterized=True,
    )
    raster.set_label("stick states")
    _link_axis(ax, drawn, n_links)
    ax.set_xlim(t_edges[0], t_edges[-1])
    shown = "" if len(drawn) == n_links else f" ({_joints_phrase(drawn, n_links)})"
    shown = shown.replace("joints", "links")
    ax.set_title(
        f"Stick and slip of each link{shown}, t = {ts[0]:.3g}–{ts[-1]:.3g} s "
        f"(stuck: speed below {threshold:g} m/s)"
    )
    handles = [
        Patch(facecolor=colour, edgecolor="0.5", label=label)
        for colour, label in zip(STATE_COLOURS, STATE_LABELS, strict=True)
    ]
    ax.legend(
        handles=handles,
        loc="lower left",
        bbox_to_anchor=(0.0, 1.08),
        ncol=2,
        fontsize="small",
        frameon=False,
    )
    if n_links <= MAX_FRACTION_LABELS:
        across, along = masks.across.mean(axis=0), masks.along.mean(axis=0)
        transform = ax.get_yaxis_transform()
        ax.text(
            1.01,
            1.0,
            "time stuck\nacross / along",
            transform=ax.transAxes,
            fontsize="x-small",
            va="bottom",
        )
        for i in range(n_links):
            ax.text(
                1.01,
                i + 1,
                f"{100 * across[i]:3.0f} % / {100 * along[i]:3.0f} %",
                transform=transform,
                fontsize="x-small",
                va="center",
            )
    if ax_slip is None:
        ax.set_xlabel("time t (s)")
        return figure

    speed = np.abs(masks.v_n[:, drawn]).T
    top = float(np.max(speed))
    cmap = _colormap("magma_r").with_extremes(under="white")
    mesh = ax_slip.pcolormesh(
        t_edges,
        link_edges,
        speed,
        cmap=cmap,
        norm=LogNorm(vmin=threshold, vmax=max(top, 10 * threshold)),
        shading="flat",
        rasterized=True,
    )
    colorbar = figure.colorbar(mesh, ax=ax_slip, extend="min", pad=0.01)
    colorbar.set_label("normal slip speed $|v_n|$ (m/s)\n(white: stuck across)")
    _link_axis(ax_slip, drawn, n_links)
    ax_slip.set_xlabel("time t (s)")
    ax_slip.set_title("Normal slip speed $|v_n|$ of each link, link frame of (2.17)")
    return figure
