"""What every picture shares: figures drawn without `pyplot`, atomic saving, colours,
the long names and units of sweep variables and parameters, and one rollout's arrays.

`new_figure` makes a `matplotlib.figure.Figure` rendered by the Agg backend, without
`pyplot`, so that nothing here changes the backend of an interactive session;
`save_figure` writes it atomically: to a temporary file in the destination's directory,
then `os.replace`.
"""

from __future__ import annotations

import os

import equinox as eqx
import jax
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .._files import atomic_path
from ..gaits import as_gait

__all__ = ["new_figure", "save_figure"]

# Long names and units of the variables of `jaxsnake.grid_sweep`.
VARIABLES = {
    "average_forward_velocity": ("average forward velocity", "m/s"),
    "average_speed": ("average speed", "m/s"),
    "mean_power": ("mean actuator power", "W"),
    "cost_of_transport": ("cost of transport", "1"),
    "final_x": ("final CM x", "m"),
    "final_y": ("final CM y", "m"),
    "success": ("rollout succeeded", "1"),
}

# Units of the parameters a sweep can vary.
PARAMETERS = {
    "amplitude": "rad",
    "angular_frequency": "rad/s",
    "phase_shift": "rad",
    "offset": "rad",
    "ct": "N s/m",
    "cn": "N s/m",
    "mu_t": "1",
    "mu_n": "1",
    "mu_forward": "1",
    "mu_backward": "1",
    "mu_normal": "1",
    "g": "m/s²",
    "smoothing": "m/s",
    "half_length": "m",
    "mass": "kg",
    "inertia": "kg m²",
    "gain": "1",
    "heading": "rad",
    "max_torque": "N m",
}


def new_figure(figsize=(6.4, 4.8), **kwargs) -> Figure:
    """A `Figure` with constrained layout, drawn by the Agg backend (no `pyplot`)."""
    figure = Figure(figsize=figsize, layout="constrained", **kwargs)
    FigureCanvasAgg(figure)
    return figure


def save_figure(figure: Figure, path: str | os.PathLike, *, dpi: float = 150, **kwargs) -> None:
    """Save `figure` to `path` (format from its suffix: .png, .pdf, .svg, ...), atomically."""
    path = os.fspath(path)
    fmt = os.path.splitext(path)[1].lstrip(".").lower() or "png"
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format=fmt, dpi=dpi, **kwargs)


def _axes(ax, figsize=(6.4, 4.8)):
    if ax is None:
        figure = new_figure(figsize)
        return figure, figure.add_subplot()
    return ax.figure, ax


def _colormap(name):
    import matplotlib

    return matplotlib.colormaps[name]


def _body_colours(n: int):
    """One colour per joint or link, tail (dark) to head (light)."""
    return _colormap("viridis")(np.linspace(0.0, 0.9, n))


@eqx.filter_jit
def _rollout_data(trajectory, gait):
    X, Y = trajectory.link_positions()
    phi, phi_dot = trajectory.joint_angles()
    data = {
        "ts": trajectory.ts,
        "theta": trajectory.theta,
        "X": X,
        "Y": Y,
        "p": trajectory.position,
        "heading": trajectory.heading(),
        "phi": phi,
        "phi_dot": phi_dot,
        "u": trajectory.u,
    }
    if gait is not None:
        robot = trajectory.robot
        data["phi_ref"] = jax.vmap(lambda t, x: gait.reference(t, robot, x)[0])(
            trajectory.ts, trajectory.x
        )
    return data


def _rollout_arrays(trajectory, gait=None) -> dict:
    """NumPy arrays of one rollout, from one compiled call: ts, theta, link CMs X and Y,
    p, heading, phi, phi_dot, u and, given the gait, its references phi_ref."""
    gait = None if gait is None else as_gait(gait)
    return {k: np.asarray(v) for k, v in _rollout_data(trajectory, gait).items()}


def _snapshot_indices(count: int, n: int) -> np.ndarray:
    """At most `n` indices of `count` save times, evenly spaced from the first to the last."""
    n = max(1, min(int(n), count))
    return np.unique(np.round(np.linspace(0, count - 1, n)).astype(int))
