"""Pictures of an optimisation and of a friction fit: `plot_history` (what
`jaxsnake optimise` writes as `history.png`) and `plot_fit` (`jaxsnake fit`'s `fit.png`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

from ._common import new_figure

__all__ = ["plot_history", "plot_fit"]


def plot_history(
    result, objective_name: str = "objective", constraint_labels: Sequence[str] = ()
) -> Figure:
    """The objective, the constraint values $g$ (when there are constraints) and the
    gradient norm against the step, one line per start, of a `jaxsnake.optimise_gait`
    result; the best (feasible) iterate starred.

    `constraint_labels` names the constraints, in the order of the result's columns.
    """
    h = result.history
    n_constraints = h.constraints.shape[-1] if h.constraints.ndim == 3 else 0
    panels = 3 if n_constraints else 2
    figure = new_figure(figsize=(7.0, 2.4 * panels))
    axes = figure.subplots(panels, 1, sharex=True)
    steps = np.arange(h.objective.shape[0])
    for k in range(h.objective.shape[1]):
        colour = f"C{k % 10}"
        axes[0].plot(steps, h.objective[:, k], color=colour, lw=1)
        for j in range(n_constraints):
            axes[1].plot(steps, h.constraints[:, k, j], color=colour, lw=1, ls="-:--"[j % 3])
        axes[-1].semilogy(steps, np.maximum(h.grad_norm[:, k], 1e-300), color=colour, lw=1)
    axes[0].plot(
        [result.best_step],
        [result.objective],
        "k*",
        ms=10,
        label="best feasible" if result.feasible else "best",
    )
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_ylabel(objective_name.replace("_", " "))
    if n_constraints:
        axes[1].axhline(0.0, color="k", lw=0.8)
        labels = ", ".join(constraint_labels) if constraint_labels else "g"
        axes[1].set_ylabel(f"constraint g\n({labels}; ≤ 0)", fontsize=8)
    axes[-1].set_ylabel("gradient norm")
    axes[-1].set_xlabel("step")
    for ax in axes:
        ax.grid(alpha=0.3)
    figure.suptitle(f"optimisation history ({h.objective.shape[1]} start(s))")
    return figure


def plot_fit(result, cm=None, links=None) -> Figure:
    """The observed positions (dots) against the paths of a `jaxsnake.fit_friction`
    result's fitted rollout (lines): the CM, and the links when `links` is given.

    `cm` has shape `(T, 2)` and `links` shape `(T, N, 2)`, at the fit's save times.
    """
    trajectory = result.trajectory
    figure = new_figure(figsize=(7.5, 5.0))
    ax = figure.add_subplot()
    if links is not None:
        X, Y = (np.asarray(a) for a in trajectory.link_positions())
        for i in range(X.shape[1]):
            label = "links, fitted" if i == 0 else None
            ax.plot(X[:, i], Y[:, i], color="C0", lw=0.8, alpha=0.6, label=label)
            label = "links, observed" if i == 0 else None
            ax.plot(links[:, i, 0], links[:, i, 1], ".", color="C0", ms=2, label=label)
    p = np.asarray(trajectory.position)
    ax.plot(p[:, 0], p[:, 1], color="C3", lw=1.5, label="CM, fitted")
    if cm is not None:
        ax.plot(cm[:, 0], cm[:, 1], "o", color="C3", ms=3, mfc="none", label="CM, observed")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    fitted = ", ".join(f"{k} = {v:.4g}" for k, v in result.coefficients.items())
    ax.set_title(
        f"observed and fitted paths: {fitted}; RMS residual {result.rms:.3g} m", fontsize=9
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return figure
