"""The Floquet multipliers of a periodic orbit in the complex plane."""

from __future__ import annotations

import numpy as np

from ._common import new_figure

__all__ = ["plot_multipliers"]


def plot_multipliers(orbit, ax=None):
    """The Floquet multipliers of a `jaxsnake.PeriodicOrbit` in the complex plane, with the
    unit circle: the orbit is exponentially stable when every one lies inside it.

    **Arguments:** `orbit`, a `PeriodicOrbit`; `ax`, a Matplotlib `Axes` to draw on (default
    a new figure).

    **Returns:** the `Figure`.
    """
    if ax is None:
        figure = new_figure(figsize=(5.0, 5.0))
        ax = figure.add_subplot()
    else:
        figure = ax.figure
    multipliers = np.asarray(orbit.multipliers)
    circle = np.linspace(0.0, 2 * np.pi, 361)
    ax.plot(np.cos(circle), np.sin(circle), color="0.6", linewidth=1.0, label="unit circle")
    ax.axhline(0.0, color="0.85", linewidth=0.8, zorder=0)
    ax.axvline(0.0, color="0.85", linewidth=0.8, zorder=0)
    outside = np.abs(multipliers) >= 1.0
    ax.scatter(multipliers.real[~outside], multipliers.imag[~outside], color="C0", zorder=3,
               label="inside")  # fmt: skip
    if np.any(outside):
        ax.scatter(multipliers.real[outside], multipliers.imag[outside], color="C3", marker="x",
                   zorder=3, label="on or outside")  # fmt: skip
    reach = max(1.1, 1.1 * float(np.max(np.abs(multipliers), initial=0.0)))
    ax.set_xlim(-reach, reach)
    ax.set_ylim(-reach, reach)
    ax.set_aspect("equal")
    ax.set_xlabel("real part")
    ax.set_ylabel("imaginary part")
    radius = float(np.max(np.abs(multipliers), initial=0.0))
    verdict = "stable" if radius < 1.0 else "not stable"
    ax.set_title(f"Floquet multipliers: largest |μ| = {radius:.4g} ({verdict})")
    ax.legend(loc="upper right", fontsize="small")
    return figure
