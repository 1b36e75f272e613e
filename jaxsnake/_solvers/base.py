"""What a solver declares to the engine: its `EngineLayout`."""

from __future__ import annotations

import diffrax
import equinox as eqx

__all__ = ["DEFAULT_CHUNK_SIZE", "EngineLayout", "engine_layout"]

# Rollouts integrated together on a CPU device: small enough that a chunk's arrays stay in
# cache (`benchmarks/results/throughput.md` has the measurements behind this choice).
DEFAULT_CHUNK_SIZE = 128


class EngineLayout(eqx.Module):
    """What a solver declares to the engine, through a method `engine_layout(self)` that
    returns it (as `MoreauTimeStepping` does); a solver without one has the default.

    - `carries_torques`: the engine's state carries the joint torques, which the
      solver's own step sets (from the closed loop's at the start) and `Trajectory.u`
      reads, instead of the torques being evaluated from the saved states
      (`jaxsnake.ClosedLoopTerm` holds them as its last rows).
    - `constant_step`: None for an adaptive step under the tolerances; else the solver
      steps at a constant `dt0`, this by default, with the step budget the horizon needs.
    - `default_chunk_size`: the rollouts integrated together per device by default.
    """

    carries_torques: bool = False
    constant_step: float | None = None
    default_chunk_size: int = DEFAULT_CHUNK_SIZE


def engine_layout(solver: diffrax.AbstractSolver) -> EngineLayout:
    """The `EngineLayout` that `solver` declares through its method `engine_layout`; any
    other Diffrax solver has the default one.

    **Raises:** `TypeError` if the method does not return an `EngineLayout`.
    """
    declare = getattr(solver, "engine_layout", None)
    if declare is None:
        return EngineLayout()
    layout = declare()
    if not isinstance(layout, EngineLayout):
        raise TypeError(
            f"{type(solver).__name__}.engine_layout() must return a jaxsnake.EngineLayout, "
            f"got {type(layout).__name__}"
        )
    return layout
