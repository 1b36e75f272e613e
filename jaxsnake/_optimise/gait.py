r"""Gradient-based gait optimisation through the rollout: `optimise_gait`.

The objective (`jaxsnake._optimise.objectives`) is maximised over the gait's parameters,
subject to the constraints (`jaxsnake._optimise.constraints`, handled by the augmented
Lagrangian of `jaxsnake._optimise.augmented_lagrangian`) and to bounds (kept by the
reparameterisation of `jaxsnake._optimise.bounds`), by differentiating a whole
closed-loop rollout of (2.35) (`jaxsnake._optimise.rollout`). K starts are optimised
together, their K rollouts integrated as one system. The iterate returned is the best
*feasible* one seen (every $g_j \le 0$), not the last one.

**Gradients through the solve.** Diffrax differentiates the *discretised* solve: the
accepted step sizes are held fixed (its step-size controller stops their gradients), so
the gradient is exact for the steps taken, and agrees with finite differences of the
continuous solution to within the solver's tolerance. Two adjoints serve two shapes of
problem:

- `diffrax.RecursiveCheckpointAdjoint()` (the default everywhere here, as in
  `jaxsnake.simulate`): reverse mode with recursive (binomial) checkpointing of the
  solver's steps. One backward pass costs a few forward passes whatever the number of
  parameters, and memory grows only logarithmically with the number of steps. This is
  the right choice for `jax.grad` of a scalar objective with respect to many parameters
  (19 for `JointGait` on ten links).
- `diffrax.ForwardMode()`: forward-mode (tangent) propagation through the solve, with no
  stored trajectory. One forward pass per parameter, so it pays off for `jax.jacfwd`
  with a handful of parameters and many outputs, e.g. the Jacobian of every observed
  position with respect to two friction coefficients (the Gauss–Newton standard errors
  of `fit_friction`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Unpack

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._engine import check_controller, check_gait, check_robot
from .._solve_options import SolveOptions, SolveShortcuts, solve_options
from ..control import AbstractController
from ..gaits import AbstractGait
from ..robot import SnakeRobot
from .augmented_lagrangian import AugmentedLagrangian, _as_penalty, _np_scales, _penalty
from .bounds import _draw_starts, _from_unconstrained, _frozen_values, _make_spec, _to_unconstrained
from .constraints import AbstractConstraint
from .objectives import AbstractObjective
from .rollout import check_terms, evaluate_terms, make_rollout, save_times, strongly_typed
from .sqp import optimise_sqp, sqp_options
from .steady import make_steady_rollout, steady_terms

__all__ = ["OptimisationHistory", "OptimisationResult", "optimise_gait"]

METHODS = ("adam", "slsqp")
_ALL_FAILED = (
    "optimise_gait: every rollout failed (non-finite state or step budget exhausted); "
    "check the bounds, the gains and max_steps"
)

_TINY = 1e-12

# The rollout's tolerances when `options` leaves them out.
DEFAULT_TOLERANCES = (1e-6, 1e-8)


@eqx.filter_jit
def _gait_value_and_grad(
    z, frozen, spec, rollout, objective, constraints, multipliers, weight, margin, width
):
    """The augmented-Lagrangian loss's gradient per start, with the objective, constraints,
    success flags and the gait leaves at `z`.

    `z` and `frozen` lead with the K starts; the K rollouts are integrated together as one
    system by the engine, and the step sizes carry no gradient, so start k's gradient is
    that of its own loss.
    """
    batch = rollout.batch
    scales = jnp.stack([c.scale for c in constraints]) if constraints else jnp.zeros((0,))

    def loss(z):
        leaves = _from_unconstrained(spec, z, frozen)
        trajectory = rollout(jax.tree_util.tree_unflatten(spec.treedef, leaves))
        f, g = evaluate_terms(objective, constraints, trajectory)
        g_hat = g / scales + margin
        penalty = jnp.sum(_penalty(g_hat, multipliers, weight[:, None], width), -1)
        # -f / |f| (its value held fixed): the objective's relative change, so the penalty
        # weight is relative too, whatever the objective's units and size
        size = jax.lax.stop_gradient(jnp.maximum(jnp.abs(f), _TINY))
        per_start = -f / size + penalty
        success = trajectory.success & jnp.isfinite(per_start)
        return jnp.sum(jnp.where(success, per_start, 0.0)), (f, g, success)

    (_, (f, g, success)), grads = eqx.filter_value_and_grad(loss, has_aux=True)(z)
    # a failed rollout contributes no step (its gradient may hold NaN or inf)
    grads = [jnp.where(_expand(success, a) & jnp.isfinite(a), a, 0.0) for a in grads]
    squared = sum(jnp.sum(a.reshape(batch, -1) ** 2, axis=1) for a in grads)
    grad_norm = jnp.sqrt(squared) if grads else jnp.zeros((batch,), f.dtype)
    return f, g, success, grads, grad_norm, _from_unconstrained(spec, z, frozen)


def _expand(mask, a):
    return mask.reshape(mask.shape + (1,) * (a.ndim - 1))


class OptimisationHistory(eqx.Module):
    """Per-step record of `optimise_gait`, for every start (steps S, starts K, constraints C).

    Row `k` is the iterate at which the k-th gradient was taken (so S = the number of
    forward+backward rollouts per start).

    **Fields:**

    - `objective`: (S, K), the objective (NaN where the rollout failed, see `success`).
    - `constraints`: (S, K, C), each constraint's $g$ (feasible iff <= 0).
    - `grad_norm`: (S, K), the Euclidean norm of the augmented-Lagrangian loss's
      gradient with respect to the unconstrained parameters.
    - `feasible`: (S, K), every $g_j \\le 0$ and the rollout succeeded.
    - `success`: (S, K), the rollout reached its end with a finite state.
    - `penalty_weight`: (S, K), $\\rho$; `multipliers`: (S, K, C), $\\lambda$.
    - `gaits`: the iterates, a gait whose leaves lead with (S, K).
    - `wall_time`: (S,), seconds since the start when each row was recorded.
    """

    objective: np.ndarray
    constraints: np.ndarray
    grad_norm: np.ndarray
    feasible: np.ndarray
    success: np.ndarray
    penalty_weight: np.ndarray
    multipliers: np.ndarray
    gaits: AbstractGait
    wall_time: np.ndarray

    @property
    def steps(self) -> int:
        return self.objective.shape[0]


class OptimisationResult(eqx.Module):
    """What `optimise_gait` found.

    **Fields:**

    - `gait`: the best feasible gait (same class as the initial one); if no start found a
      feasible iterate, the least-violating one, with `feasible=False`.
    - `objective`: its objective value; `constraints`: its constraint values $g$, (C,).
    - `feasible`: whether it satisfies every constraint.
    - `best_start`, `best_step`: where it was found.
    - `start_gaits`: the K initial gaits (leaves lead with K).
    - `best_gaits`, `best_objectives` (K,), `best_constraints` (K, C), `best_feasible`
      (K,): the best iterate of each start.
    - `history`: an `OptimisationHistory`.
    """

    gait: AbstractGait
    objective: float
    constraints: np.ndarray
    feasible: bool
    best_start: int
    best_step: int
    start_gaits: AbstractGait
    best_gaits: AbstractGait
    best_objectives: np.ndarray
    best_constraints: np.ndarray
    best_feasible: np.ndarray
    history: OptimisationHistory

    @property
    def starts(self) -> int:
        return int(self.best_objectives.shape[0])


def optimise_gait(
    robot: SnakeRobot,
    gait: AbstractGait,
    controller: AbstractController,
    objective: AbstractObjective,
    *,
    steps: int,
    optimizer: optax.GradientTransformation | None = None,
    bounds: Mapping[str, tuple[float, float] | None] | None = None,
    constraints: Sequence[AbstractConstraint] = (),
    starts: int = 1,
    key=None,
    learning_rate: float = 0.1,
    penalty: float | AugmentedLagrangian = 10.0,
    progress: bool = False,
    callback: Callable | None = None,
    x0=None,
    t1=None,
    ts=None,
    options: SolveOptions | None = None,
    method: str = "adam",
    **shortcuts: Unpack[SolveShortcuts],
) -> OptimisationResult:
    r"""Maximise `objective` over the gait's parameters, subject to `constraints` and bounds.

    Gradients come from reverse-mode differentiation through the whole rollout (module
    docstring); the constraints are handled by the augmented Lagrangian method, the
    bounds by reparameterisation, and K starts are optimised together, their K rollouts
    integrated as one system.

    **Arguments:**

    - `robot`, `gait`, `controller`: the closed loop; only the gait's leaves change.
    - `objective`: an `AbstractObjective` to maximise (`AverageSpeed`, ...).
    - `steps`: the number of gradient evaluations per start ($\ge 1$); the optimiser
      updates the parameters after each but the last.
    - `optimizer`: an optax `GradientTransformation`; default Adam whose learning rate
      decays from `learning_rate` to 1% of it over the steps (cosine schedule), so the
      iterates settle instead of circling the optimum at a fixed step length.
    - `bounds`: `{leaf name: (lo, hi)}` for gait leaves (`gait_leaf_names(gait)`); a vector
      leaf takes scalar bounds elementwise (or arrays of its shape); `None` freezes a
      leaf. Leaves not named are optimised unbounded.
    - `constraints`: `AbstractConstraint`s, each feasible iff $g \le 0$.
    - `starts`: K. With K > 1 the initial gaits are drawn uniformly inside the bounds
      (unbounded and frozen leaves keep the given gait's values); with K = 1 the given
      gait is the start.
    - `key`: a `jax.random` key for the draws (default `PRNGKey(0)`).
    - `learning_rate`: for the default optimiser, in the unconstrained parameters.
    - `penalty`: the initial penalty weight $\rho_0$ (other settings at their defaults), or
      an `AugmentedLagrangian`.
    - `progress`: show a tqdm progress bar with the objective and the worst constraint.
    - `callback`: `callback(step, info)` after each step, with `info` a dict of the
      step's `objective` (K,), `constraints` (K, C), `grad_norm` (K,) and `gait`
      (leaves lead with K); returning True stops early.
    - `x0`: the initial state (default: at rest, straight).
    - `t1`, `ts`: extra save times; the rollout ends at the latest of these and the
      objective's and constraints' times.
    - `options`, or its shortcuts `solver`, `rtol`, `atol`, `max_steps`, `adjoint`, `dt0`:
      how each rollout is integrated, as for `jaxsnake.simulate`.
    - `method`: `"adam"` (default): the optax optimiser under the augmented Lagrangian,
      K starts together. `"slsqp"`: SciPy's sequential quadratic programming on the
      constraints and bounds as they are (`jaxsnake._optimise.sqp`), one start, `steps`
      rollouts at most (each with its Jacobian); `optimizer`, `learning_rate` and
      `penalty` do not apply, and the history's `penalty_weight` and `multipliers` are
      NaN. For a few to a few tens of parameters it needs far fewer rollouts. Its
      Jacobians are taken in forward mode (`diffrax.ForwardMode`), about three times
      cheaper for three parameters, where no adjoint is given and at most eight entries
      of the gait are free; pass an adjoint to choose.

    **Returns:** an `OptimisationResult`.
    """
    check_robot(robot)
    check_gait(gait)
    check_controller(controller)
    objective, constraints = check_terms(objective, constraints)
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    if isinstance(starts, bool) or not isinstance(starts, (int, np.integer)) or starts < 1:
        raise ValueError(f"starts must be a positive integer, got {starts!r}")
    steps, starts = int(steps), int(starts)
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "slsqp":
        if starts != 1:
            raise ValueError(
                f"method='slsqp' optimises one start, got starts={starts}; call it once per start"
            )
        if optimizer is not None:
            raise ValueError("method='slsqp' takes no optimizer (it is SciPy's SLSQP)")
    penalty = _as_penalty(penalty)
    if optimizer is None:
        if not (learning_rate > 0):
            raise ValueError(f"learning_rate must be positive, got {learning_rate!r}")
        optimizer = optax.adam(optax.cosine_decay_schedule(learning_rate, max(steps - 1, 1), 0.01))

    # Strongly typed, as every result's gait is: a run from a result (a second stage, or a
    # resumed tuning) then reuses the first run's compilation.
    spec, values = strongly_typed(_make_spec(gait, bounds))
    if all(mode == "frozen" for mode in spec.modes):
        raise ValueError("every gait leaf is frozen: nothing to optimise")
    dtype = values[0].dtype
    options = solve_options(options, **shortcuts)
    if method == "slsqp":
        options = sqp_options(options, spec, values)
    if steady_terms(objective, constraints):
        if t1 is not None or ts is not None:
            raise ValueError(
                "steady objectives and constraints read one period on the periodic orbit: "
                "t1 and ts do not apply"
            )
        rollout = make_steady_rollout(robot, gait, controller, x0, starts, options)
    else:
        grid, t_end = save_times((objective, *constraints), t1, ts)
        rollout = make_rollout(
            robot, controller, x0, starts, 0.0, t_end, jnp.asarray(grid, dtype), options,
            default_tolerances=DEFAULT_TOLERANCES,
        )  # fmt: skip

    start_leaves = _draw_starts(spec, values, starts, key)
    if method == "slsqp":
        rows = optimise_sqp(
            spec, values, rollout, objective, constraints, steps, progress, callback
        )
        return _result_of_rows(spec, start_leaves, rows, _np_scales(constraints))
    frozen = _frozen_values(spec, start_leaves)
    # Strongly typed from the start, as every update returns it: one compilation of the step.
    z = strongly_typed(_to_unconstrained(spec, start_leaves))
    opt_state = strongly_typed(jax.vmap(optimizer.init)(z))
    update = jax.jit(jax.vmap(optimizer.update))

    n_con = len(constraints)
    weight = np.full((starts,), penalty.weight)
    multipliers = np.zeros((starts, n_con))
    last_violation = np.full((starts,), np.inf)

    rows: dict[str, list] = {k: [] for k in ("f", "g", "norm", "ok", "feasible", "rho", "lam", "t")}
    gait_rows = []
    best_value = np.full((starts,), -np.inf)
    best_violation = np.full((starts,), np.inf)
    best_is_feasible = np.zeros((starts,), bool)
    best_step = np.zeros((starts,), int)
    best_leaves = [np.array(v) for v in start_leaves]
    best_g = np.zeros((starts, n_con))

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, desc="optimise", unit="step")
    t_begin = time.perf_counter()
    try:
        for step in range(steps):
            f, g, success, grads, grad_norm, leaves = _gait_value_and_grad(
                z,
                frozen,
                spec,
                rollout,
                objective,
                constraints,
                jnp.asarray(multipliers, dtype),
                jnp.asarray(weight, dtype),
                jnp.asarray(penalty.margin, dtype),
                jnp.asarray(penalty.width, dtype),
            )
            f, g, success = np.asarray(f), np.asarray(g), np.asarray(success)
            grad_norm = np.asarray(grad_norm)
            leaves_np = [np.asarray(a) for a in leaves]
            f = np.where(success, f, np.nan)
            feasible = success & np.all(g <= 0, axis=1)
            violation = np.where(
                success, np.sum(np.maximum(g / _np_scales(constraints), 0), 1), np.inf
            )

            rows["f"].append(f)
            rows["g"].append(g)
            rows["norm"].append(grad_norm)
            rows["ok"].append(success)
            rows["feasible"].append(feasible)
            rows["rho"].append(weight.copy())
            rows["lam"].append(multipliers.copy())
            rows["t"].append(time.perf_counter() - t_begin)
            gait_rows.append(leaves_np)

            # best so far per start: feasible beats infeasible; then the objective, or the
            # violation while nothing feasible has been found
            better = np.where(
                feasible,
                ~best_is_feasible | (f > best_value),
                ~best_is_feasible & success & (violation < best_violation),
            )
            for k in np.flatnonzero(better):
                best_value[k] = f[k]
                best_violation[k] = violation[k]
                best_is_feasible[k] = feasible[k]
                best_step[k] = step
                best_g[k] = g[k]
                for j, leaf in enumerate(leaves_np):
                    best_leaves[j][k] = leaf[k]

            if bar is not None:
                k = int(np.nanargmax(np.where(success, f, -np.inf))) if np.any(success) else 0
                postfix = {"objective": f"{f[k]:.5g}"}
                if n_con:
                    postfix["constraint"] = f"{np.max(g[k]):.3g}"
                bar.set_postfix(postfix)
                bar.update(1)
            stop = False
            if callback is not None:
                info = {
                    "objective": f,
                    "constraints": g,
                    "grad_norm": grad_norm,
                    "gait": jax.tree_util.tree_unflatten(spec.treedef, leaves_np),
                }
                stop = bool(callback(step, info))
            if stop or step == steps - 1:
                break

            # augmented Lagrangian: multiplier and weight updates
            if n_con and penalty.updates_at(step):
                shifted = penalty.shifted_violations(g, _np_scales(constraints), success)
                multipliers = penalty.update_multipliers(multipliers, weight, shifted)
                weight, last_violation = penalty.update_penalty(weight, shifted, last_violation)

            updates, opt_state = update(grads, opt_state, z)
            z = optax.apply_updates(z, updates)
    finally:
        if bar is not None:
            bar.close()

    history = OptimisationHistory(
        objective=np.stack(rows["f"]),
        constraints=np.stack(rows["g"]),
        grad_norm=np.stack(rows["norm"]),
        feasible=np.stack(rows["feasible"]),
        success=np.stack(rows["ok"]),
        penalty_weight=np.stack(rows["rho"]),
        multipliers=np.stack(rows["lam"]),
        gaits=jax.tree_util.tree_unflatten(
            spec.treedef, [np.stack([row[j] for row in gait_rows]) for j in range(len(values))]
        ),
        wall_time=np.asarray(rows["t"]),
    )
    if not np.any(np.isfinite(best_value)) and not np.any(best_is_feasible):
        raise RuntimeError(_ALL_FAILED)
    if np.any(best_is_feasible):
        k = int(np.argmax(np.where(best_is_feasible, best_value, -np.inf)))
    else:
        k = int(np.argmin(best_violation))
    best_gaits = jax.tree_util.tree_unflatten(spec.treedef, [jnp.asarray(a) for a in best_leaves])
    return OptimisationResult(
        gait=jax.tree_util.tree_unflatten(spec.treedef, [jnp.asarray(a[k]) for a in best_leaves]),
        objective=float(best_value[k]),
        constraints=best_g[k].copy(),
        feasible=bool(best_is_feasible[k]),
        best_start=k,
        best_step=int(best_step[k]),
        start_gaits=jax.tree_util.tree_unflatten(
            spec.treedef, [jnp.asarray(a) for a in start_leaves]
        ),
        best_gaits=best_gaits,
        best_objectives=best_value.copy(),
        best_constraints=best_g.copy(),
        best_feasible=best_is_feasible.copy(),
        history=history,
    )


def _result_of_rows(spec, start_leaves, rows, scales) -> OptimisationResult:
    """The `OptimisationResult` of one start's evaluations (`method="slsqp"`); `scales`
    (C,) are the constraints' scales, by which the least violating row is chosen where
    none is feasible, as for Adam."""
    n_con = len(scales)
    f = np.stack(rows["f"])
    g = np.stack(rows["g"]).reshape(f.shape[0], 1, n_con)
    feasible, success = np.stack(rows["feasible"]), np.stack(rows["ok"])
    steps = f.shape[0]
    gaits = jax.tree_util.tree_unflatten(
        spec.treedef, [np.stack([row[j] for row in rows["leaves"]]) for j in range(len(spec.modes))]
    )
    history = OptimisationHistory(
        objective=f,
        constraints=g,
        grad_norm=np.stack(rows["norm"]),
        feasible=feasible,
        success=success,
        penalty_weight=np.full((steps, 1), np.nan),
        multipliers=np.full((steps, 1, n_con), np.nan),
        gaits=gaits,
        wall_time=np.asarray(rows["t"]),
    )
    if not np.any(success):
        raise RuntimeError(_ALL_FAILED)
    if np.any(feasible):
        best = int(np.argmax(np.where(feasible[:, 0], f[:, 0], -np.inf)))
    else:
        violation = np.sum(np.maximum(g[:, 0] / scales, 0.0), axis=1)
        best = int(np.argmin(np.where(success[:, 0], violation, np.inf)))
    best_leaves = rows["leaves"][best]  # each leading with the one start
    return OptimisationResult(
        gait=jax.tree_util.tree_unflatten(spec.treedef, [jnp.asarray(a[0]) for a in best_leaves]),
        objective=float(f[best, 0]),
        constraints=g[best, 0].copy(),
        feasible=bool(feasible[best, 0]),
        best_start=0,
        best_step=best,
        start_gaits=jax.tree_util.tree_unflatten(
            spec.treedef, [jnp.asarray(a) for a in start_leaves]
        ),
        best_gaits=jax.tree_util.tree_unflatten(
            spec.treedef, [jnp.asarray(a) for a in best_leaves]
        ),
        best_objectives=f[best].copy(),
        best_constraints=g[best].copy(),
        best_feasible=feasible[best].copy(),
        history=history,
    )
