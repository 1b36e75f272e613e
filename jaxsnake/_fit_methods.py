r"""The friction fit's problem and its two methods, for `jaxsnake._fit.fit_friction`.

`_FitProblem` holds the fixed parts of a fit: the rollout, the gait and the observed
positions, whose residual it gives for any coefficients. The fit steps on it by
Levenberg–Marquardt (the default: the residual and its forward-mode Jacobian in the
log-coefficients from one rollout per step, `_levenberg_marquardt`) or by an optax
optimiser on the mean squared residual's reverse-mode gradient (`_optax_fit`).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array

from ._checks import refuse_non_numeric
from ._engine import broadcast_batch_axis
from ._optimise.rollout import Rollout, strongly_typed
from ._trajectory import Trajectory
from .gaits import AbstractGait


def _with_coefficients(friction, names, values):
    return eqx.tree_at(lambda fr: tuple(getattr(fr, n) for n in names), friction, tuple(values))


def _observation_arrays(observe: str, observed, n_links: int, n_times: int):
    """(cm (T,2) or None, links (T,N,2) or None), checked."""
    if observe not in ("cm", "links", "both"):
        raise ValueError(f"observe must be 'cm', 'links' or 'both', got {observe!r}")

    def cm_array(value):
        refuse_non_numeric("observed", value)
        a = np.asarray(value, float)
        if a.shape != (n_times, 2):
            raise ValueError(f"observed CM positions must have shape ({n_times}, 2), got {a.shape}")
        return a

    def link_array(value):
        refuse_non_numeric("observed", value)
        if isinstance(value, (tuple, list)) and len(value) == 2:
            a = np.stack([np.asarray(value[0], float), np.asarray(value[1], float)], -1)
        else:
            a = np.asarray(value, float)
        if a.shape != (n_times, n_links, 2):
            raise ValueError(
                f"observed link positions must be (X, Y) each of shape ({n_times}, {n_links}) "
                f"or one array of shape ({n_times}, {n_links}, 2), got {a.shape}"
            )
        return a

    if observe == "cm":
        cm, links = cm_array(observed), None
    elif observe == "links":
        cm, links = None, link_array(observed)
    else:
        try:
            cm_value, link_value = observed
        except (TypeError, ValueError) as error:
            raise ValueError("observe='both' needs observed = (cm, (X, Y))") from error
        cm, links = cm_array(cm_value), link_array(link_value)
    for name, a in (("CM", cm), ("link", links)):
        if a is not None and not np.all(np.isfinite(a)):
            raise ValueError(f"observed {name} positions must be finite")
    return cm, links


def _predicted(trajectory: Trajectory, with_cm: bool, with_links: bool) -> Array:
    parts = []
    if with_cm:
        parts.append(trajectory.position.reshape(-1))
    if with_links:
        x, y = trajectory.link_positions()
        parts.append(jnp.stack([x, y], -1).reshape(-1))
    return jnp.concatenate(parts)


class _FitProblem(eqx.Module):
    """The fixed parts of a friction fit: the rollout (batch of one), gait and target."""

    rollout: Rollout
    gait: AbstractGait
    target: Array
    names: tuple[str, ...] = eqx.field(static=True)
    with_cm: bool = eqx.field(static=True)
    with_links: bool = eqx.field(static=True)

    def trajectory(self, coefficients) -> Trajectory:
        """The (unbatched) rollout with the friction coefficients `coefficients` (P,)."""
        robot = self.rollout.robot
        friction = _with_coefficients(robot.friction, self.names, tuple(coefficients))
        robot = eqx.tree_at(lambda r: r.friction, robot, friction)
        trajectory = self.rollout(broadcast_batch_axis(self.gait, 1), robot)
        return jax.tree_util.tree_map(lambda a: a[0] if eqx.is_array(a) else a, trajectory)

    def residual(self, coefficients) -> tuple[Array, Array]:
        trajectory = self.trajectory(coefficients)
        return _predicted(
            trajectory, self.with_cm, self.with_links
        ) - self.target, trajectory.success


def _fit_loss(log_c, problem: _FitProblem):
    residual, _ = problem.residual(jnp.exp(log_c))
    return jnp.mean(residual**2)


@eqx.filter_jit
def _fit_step(log_c, opt_state, problem: _FitProblem, optimizer, uses_value: bool):
    """One optimiser step: the loss and its gradient at `log_c`, then the update.

    Optimisers that take the loss (`optax.lbfgs`, whose line search evaluates it again)
    get `value`, `grad` and `value_fn`; the loss and gradient at the current point are
    then read back from the line search's state where it holds them.
    """
    loss = lambda lc: _fit_loss(lc, problem)
    if uses_value:
        value, grad = optax.value_and_grad_from_state(loss)(log_c, state=opt_state)
        updates, opt_state = optimizer.update(
            grad, opt_state, log_c, value=value, grad=grad, value_fn=loss
        )
    else:
        value, grad = jax.value_and_grad(loss)(log_c)
        updates, opt_state = optimizer.update(grad, opt_state, log_c)
    return value, optax.apply_updates(log_c, updates), opt_state


@eqx.filter_jit
def _fit_linearisation(log_c, problem: _FitProblem):
    """The residual at the coefficients exp(`log_c`), its forward-mode Jacobian in `log_c`,
    and the trajectory. A failed rollout's residual is NaN."""

    def residual(lc):
        trajectory = problem.trajectory(jnp.exp(lc))
        r = _predicted(trajectory, problem.with_cm, problem.with_links) - problem.target
        r = jnp.where(trajectory.success, r, jnp.nan)
        return r, (r, trajectory)

    jac, (r, trajectory) = jax.jacfwd(residual, has_aux=True)(log_c)
    return r, jac, trajectory


@eqx.filter_jit
def _fit_trajectory(coefficients, problem: _FitProblem):
    return problem.trajectory(coefficients)


# Levenberg–Marquardt's damping (Marquardt's scaling by diag(J^T J), Nielsen's update):
# the first damping, and the damping past which no step can make progress.
INITIAL_DAMPING = 1e-3
MAX_DAMPING = 1e16


class _Linearisation(eqx.Module):
    """The residual r, the Jacobian J and half the squared residual at one point."""

    log_c: np.ndarray
    residual: np.ndarray
    jacobian: np.ndarray
    trajectory: Trajectory

    @property
    def cost(self) -> float:
        cost = 0.5 * float(self.residual @ self.residual)
        return cost if math.isfinite(cost) and np.all(np.isfinite(self.jacobian)) else math.inf


def _linearise(log_c, problem: _FitProblem) -> _Linearisation:
    r, jac, trajectory = _fit_linearisation(jnp.asarray(log_c), problem)
    return _Linearisation(np.asarray(log_c, float), np.asarray(r), np.asarray(jac), trajectory)


def _levenberg_marquardt(
    start: _Linearisation, problem: _FitProblem, steps: int, xtol: float, record
):
    """Levenberg–Marquardt from `start` (already evaluated, the first of the `steps`
    evaluations): each step solves (JᵀJ + λ diag JᵀJ) δ = −Jᵀr, takes δ when the cost
    falls (Nielsen's gain ratio then sets λ) and raises λ when it does not (or the rollout
    fails there). `record(point)` is called with the accepted point after every
    evaluation. Stops once an accepted step moves no log-coefficient by more than `xtol`,
    or once λ can no longer give a step. Returns the last accepted point."""
    point, damping, growth = start, INITIAL_DAMPING, 2.0
    record(point)
    for _ in range(steps - 1):
        gradient = point.jacobian.T @ point.residual
        curvature = point.jacobian.T @ point.jacobian
        scale = np.maximum(np.diag(curvature), np.finfo(float).tiny)
        try:
            step = np.linalg.solve(curvature + damping * np.diag(scale), -gradient)
        except np.linalg.LinAlgError:
            step = np.full_like(gradient, np.nan)
        trial = _linearise(point.log_c + step, problem) if np.all(np.isfinite(step)) else None
        predicted = 0.5 * float(step @ (damping * scale * step - gradient))
        gain = (
            (point.cost - trial.cost) / predicted if trial is not None and predicted > 0 else -1.0
        )
        if gain > 0:
            point, damping, growth = trial, damping * max(1 / 3, 1 - (2 * gain - 1) ** 3), 2.0
            record(point)
            if np.max(np.abs(step)) <= xtol:
                break
        else:
            damping, growth = damping * growth, 2 * growth
            record(point)
            if damping > MAX_DAMPING:
                break
    return point


def _takes_value(optimizer, opt_state) -> bool:
    """Whether the optimiser keeps the loss and its gradient in its state (`optax.lbfgs`'s
    line search does), and so takes `value`, `grad` and `value_fn`."""
    if not isinstance(optimizer, optax.GradientTransformationExtraArgs):
        return False
    try:
        # None where the state holds no such entry (optax's default), rather than an error.
        value = optax.tree_utils.tree_get(opt_state, "value")
        grad = optax.tree_utils.tree_get(opt_state, "grad")
    except (KeyError, ValueError):
        return False
    return value is not None and grad is not None


def _optax_fit(problem: _FitProblem, optimizer, log_c, steps: int, xtol: float, record, failed):
    """Steps of an optax `optimizer` from `log_c` on the mean squared residual, its gradient
    in reverse mode; `record(rms, log_c)` after each. Returns (the best RMS, its log c)."""
    opt_state = strongly_typed(optimizer.init(log_c))
    uses_value = _takes_value(optimizer, opt_state)
    best = (math.inf, log_c)
    for _ in range(steps):
        value, new_log_c, opt_state = _fit_step(log_c, opt_state, problem, optimizer, uses_value)
        value = float(value)
        if not math.isfinite(value):
            raise failed(log_c)
        rms = math.sqrt(value)
        record(rms, log_c)
        if rms < best[0]:
            best = (rms, log_c)
        change = float(jnp.max(jnp.abs(new_log_c - log_c)))
        log_c = new_log_c
        if not math.isfinite(change) or change <= xtol:
            break
    return best
