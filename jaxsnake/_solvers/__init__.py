"""The engine's own Diffrax solvers, one to a module, with the pieces of their steps.

- `moreau_time_stepping`: `MoreauTimeStepping`, implicit time-stepping for exact friction
  and obstacles; its steps `prescribed_step` (under a linearising controller) and
  `torque_step` (under a torque controller), their shared terms `step_terms`, their
  convex problem `piecewise`, with a smoothed law `smooth_impulse`.
- `closed_loop_rosenbrock`: `ClosedLoopRosenbrock`, a Rosenbrock solver for the stiff
  closed loop of `TorquePD`, with its tableaus in `rosenbrock_tableaus`.
- `base`: `EngineLayout`, what a solver declares to the engine.

Every solver here steps a `jaxsnake.ClosedLoopTerm` (its `term_structure`) and reads the
models and the state's layout from it.
"""
