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
from .._grid_sweep import MEASURES
from .._schema import config_models
from ..control import AbstractController
from ..environment import Environment
from ..friction import AbstractFriction
from ..gaits import AbstractGait, as_gait
from ..guidance import HeadingControl, PathFollowing
from ..robot import SnakeRobot

__all__ = ["new_figure", "save_figure"]

# Long names and units of the variables of `jaxsnake.grid_sweep`.
VARIABLES = {name: (label, unit) for name, (label, unit, _) in MEASURES.items()}


def _declared_units() -> dict[str, str]:
    """The unit of every parameter the models declare (`jaxsnake._schema`), by name; a name
    whose unit differs between models (the gains of the two controllers) is left out."""
    families = (AbstractFriction, AbstractGait, AbstractController)
    classes = [SnakeRobot, HeadingControl, PathFollowing, Environment]
    classes += [cls for family in families for cls in config_models(family).values()]
    units: dict[str, str] = {}
    ambiguous = set()
    for cls in classes:
        for parameter in cls.config_parameters:
            if units.setdefault(parameter.name, parameter.unit) != parameter.unit:
                ambiguous.add(parameter.name)
    return {name: unit for name, unit in units.items() if name not in ambiguous}


# Units of the parameters a sweep can vary, for a Dataset whose coordinates carry none
# (`grid_sweep` records each coordinate's unit).
PARAMETERS = _declared_units()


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


# The most joints a picture draws a curve for; a longer robot is shown by this many joints,
# evenly spaced from tail to head, so that a picture costs the same whatever N.
MAX_JOINT_CURVES = 100


def _drawn_joints(n_joints: int) -> np.ndarray:
    """The joints a per-joint panel draws: all of them, or `MAX_JOINT_CURVES` evenly spaced
    ones (the first and last included) on a longer robot."""
    if n_joints <= MAX_JOINT_CURVES:
        return np.arange(n_joints)
    return np.unique(np.round(np.linspace(0, n_joints - 1, MAX_JOINT_CURVES)).astype(int))


def _joints_phrase(drawn: np.ndarray, n_joints: int) -> str:
    """'all 9 joints' or '100 of 99999 joints, evenly spaced'."""
    if len(drawn) == n_joints:
        return f"all {n_joints} joints"
    return f"{len(drawn)} of {n_joints} joints, evenly spaced"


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
