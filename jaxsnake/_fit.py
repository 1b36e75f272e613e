r"""Friction identification through the rollout: `fit_friction`.

The friction law's coefficients are fitted by least squares on the observed positions
(CM and/or link positions), through a differentiated rollout of (2.35) as in
`optimise_gait` (`jaxsnake._optimise.gait` on gradients through the solve). The fit is in
the logarithms of the coefficients, so they stay positive.

By default the fit is Levenberg–Marquardt's: each step takes the residual and its Jacobian
in the coefficients from one forward-mode rollout (`diffrax.ForwardMode` with
`jax.jacfwd`, a tangent per coefficient), which pays off for a handful of coefficients and
many observed positions. The same compiled program gives the Gauss–Newton standard errors
at the end. Any optax optimiser may be given instead; it steps on the gradient of the mean
squared residual, taken in reverse mode.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Unpack

import diffrax
import equinox as eqx
import jax.numpy as jnp
import numpy as np
import optax

from ._checks import refuse_non_numeric
from ._engine import check_controller, check_gait, check_robot
from ._fit_methods import (
    _fit_trajectory,
    _FitProblem,
    _levenberg_marquardt,
    _linearise,
    _observation_arrays,
    _optax_fit,
    _with_coefficients,
)
from ._optimise.rollout import make_rollout
from ._solve_options import SolveOptions, SolveShortcuts, solve_options
from ._trajectory import Trajectory
from .control import AbstractController
from .friction import (
    AbstractFriction,
)
from .gaits import AbstractGait
from .robot import SnakeRobot

__all__ = ["FitHistory", "FitResult", "fit_friction", "friction_coefficients"]

# The rollout's tolerances when `options` leaves them out: tighter than simulate's, so that
# the solver's error stays well below the observations' noise.
DEFAULT_TOLERANCES = (1e-8, 1e-10)


def friction_coefficients(friction: AbstractFriction) -> tuple[str, ...]:
    """The coefficients `fit_friction` identifies for a friction law: those its class
    declares as `fitted_coefficients` (`(ct, cn)` for `ViscousFriction`, `(mu_t, mu_n)`
    for `CoulombFriction`, the three coefficients of `DirectionalCoulombFriction`; gravity
    and smoothing are held fixed)."""
    names = tuple(getattr(type(friction), "fitted_coefficients", ()))
    if not names:
        raise TypeError(
            "fit_friction identifies the coefficients a friction law declares as "
            f"fitted_coefficients; {type(friction).__name__} declares none"
        )
    return names


class FitHistory(eqx.Module):
    """Per-step record of `fit_friction`: `rms` (S,) the RMS position residual (m) and
    `coefficients` (S, P) the coefficients at each step, with `names` their names."""

    rms: np.ndarray
    coefficients: np.ndarray
    names: tuple[str, ...] = eqx.field(static=True)


class FitResult(eqx.Module):
    r"""What `fit_friction` found.

    **Fields:**

    - `friction`: the fitted friction law; `robot`: the robot with it.
    - `coefficients`: `{name: value}` of the fitted coefficients.
    - `rms`: the RMS position residual at the fit (m).
    - `standard_errors`: `{name: value}`, the Gauss–Newton standard errors
      $\sqrt{\mathrm{diag}(\hat\sigma^2 (J^TJ)^{-1})}$ with
      $\hat\sigma^2 = \|r\|^2/(m - p)$, or None when not requested.
    - `history`: a `FitHistory`.
    - `trajectory`: the rollout with the fitted friction, saved at the observation times.
    """

    friction: AbstractFriction
    robot: SnakeRobot
    coefficients: dict
    rms: float
    standard_errors: dict | None
    history: FitHistory
    trajectory: Trajectory


def fit_friction(
    robot: SnakeRobot,
    gait: AbstractGait,
    controller: AbstractController,
    ts,
    observed,
    *,
    observe: str = "cm",
    steps: int = 100,
    optimizer: optax.GradientTransformation | None = None,
    initial: AbstractFriction | Mapping[str, float] | None = None,
    xtol: float = 1e-9,
    standard_errors: bool = True,
    progress: bool = False,
    x0=None,
    t0=0.0,
    options: SolveOptions | None = None,
    **shortcuts: Unpack[SolveShortcuts],
) -> FitResult:
    r"""Identify the friction coefficients from observed positions by least squares through
    the rollout.

    Minimises the mean squared position residual
    $\frac1m\sum_k |\hat{\mathbf r}_k(c) - \mathbf r_k|^2$ over the observed positions
    $\mathbf r_k$ (CM positions $\mathbf p(t)$, and/or link positions (2.11)) in the
    logarithms of the coefficients $c$ (so they stay positive). The friction law's
    class, its gravity and its smoothing are those of `robot.friction` (or `initial`);
    see `friction_coefficients` for which coefficients are fitted.

    By default the fit is Levenberg–Marquardt's: each step solves
    $(J^TJ + \lambda\,\mathrm{diag}\,J^TJ)\,\delta = -J^T r$ with the residual $r$ and its
    Jacobian $J$ from one forward-mode rollout (a tangent per coefficient), keeps $\delta$
    when the residual falls (the damping $\lambda$ then falls by Nielsen's rule) and raises
    $\lambda$ when it does not. The loss is a narrow curved valley, the overall friction
    scale being much less observable than the ratio $c_n/c_t$ that propels the robot; the
    Gauss–Newton curvature $J^TJ$ spans it from the first step. The same compiled
    Jacobian gives the standard errors, so a fit compiles one program. An optax optimiser
    (`optimizer=optax.lbfgs()`, `optax.adam(0.05)`) steps on the gradient of the loss
    instead, taken in reverse mode with `adjoint`.

    **Arguments:**

    - `robot`, `gait`, `controller`: the closed loop that produced the observations.
    - `ts`: the observation times (s), shape (T,), non-decreasing, in `[t0, ...]`.
    - `observed`: for `observe="cm"` the CM positions, (T, 2); for `"links"` the link
      positions as `(X, Y)` each (T, N) or one (T, N, 2) array; for `"both"` the pair
      `(cm, links)`.
    - `observe`: which positions were observed.
    - `steps`: the most steps: rollouts with their Jacobian for Levenberg–Marquardt (a
      rejected trial counts as one), optimiser steps for an optax optimiser.
    - `optimizer`: None for Levenberg–Marquardt, or an optax optimiser.
    - `initial`: the first guess, a friction law of the robot's class or `{name: value}`;
      default the robot's own coefficients.
    - `xtol`: stop once a step changes no log-coefficient by more than this.
    - `standard_errors`: also compute the Gauss–Newton standard errors (from the last
      step's Jacobian under Levenberg–Marquardt; one more forward-mode Jacobian after an
      optax optimiser).
    - `progress`: show a tqdm progress bar.
    - `x0`, `t0`, and `options` or its shortcuts `solver`, `rtol`, `atol`, `max_steps`,
      `adjoint`, `dt0`: the rollout, as for `jaxsnake.simulate` (tolerances tighter by
      default, 1e-8 and 1e-10, so the solver's error stays well below the observations'
      noise). The Jacobians are taken in forward mode (`diffrax.ForwardMode`) whatever
      `adjoint` is: it applies to an optax optimiser's gradient.

    **History:** under Levenberg–Marquardt `history` has a row per rollout, the point
    accepted so far, so that its RMS never rises; under an optax optimiser, a row per
    step, the point the step started from.

    **Returns:** a `FitResult`.
    """
    check_robot(robot)
    check_gait(gait)
    check_controller(controller)
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    if isinstance(initial, AbstractFriction):
        robot = eqx.tree_at(lambda r: r.friction, robot, initial)
    elif initial is not None and not isinstance(initial, Mapping):
        raise TypeError(
            f"initial must be a friction law or a mapping of coefficients, got {initial!r}"
        )
    friction = robot.friction
    names = friction_coefficients(friction)
    start = {n: float(getattr(friction, n)) for n in names}
    if isinstance(initial, Mapping):
        unknown = sorted(set(initial) - set(names))
        if unknown:
            raise ValueError(
                f"initial names {unknown} that {type(friction).__name__} does not fit; it fits {list(names)}"
            )
        start.update({n: float(v) for n, v in initial.items()})
    for n, v in start.items():
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(
                f"initial {n} must be positive (the fit is in its logarithm), got {v!r}"
            )

    refuse_non_numeric("ts", ts)
    ts_np = np.atleast_1d(np.asarray(ts, float))
    if ts_np.ndim != 1 or ts_np.size < 2:
        raise ValueError(
            f"ts must be a 1-d array of at least two observation times, got {ts_np.shape}"
        )
    if not ts_np[-1] > float(t0):
        raise ValueError(f"ts must end after t0 = {float(t0)}")
    dtype = jnp.result_type(float)
    cm, links = _observation_arrays(observe, observed, robot.n_links, ts_np.size)
    target = jnp.asarray(
        np.concatenate([a.reshape(-1) for a in (cm, links) if a is not None]), dtype
    )
    rollout = make_rollout(
        robot,
        controller,
        x0,
        1,
        t0,
        ts_np[-1],
        jnp.asarray(ts_np, dtype),
        solve_options(options, **shortcuts),
        default_tolerances=DEFAULT_TOLERANCES,
    )
    problem = _FitProblem(rollout, gait, target, names, cm is not None, links is not None)

    if optimizer is not None and not isinstance(optimizer, optax.GradientTransformation):
        raise TypeError(f"optimizer must be an optax GradientTransformation, got {optimizer!r}")
    log_c = jnp.log(jnp.asarray([start[n] for n in names], dtype))
    # Forward mode for the Jacobians (Levenberg–Marquardt's and the standard errors').
    forward = eqx.tree_at(lambda p: p.rollout.options.adjoint, problem, diffrax.ForwardMode())

    def named(log_c):
        return dict(zip(names, np.exp(np.asarray(log_c)).tolist(), strict=True))

    def failed(log_c):
        return RuntimeError(
            f"fit_friction: the rollout failed at coefficients {named(log_c)}; "
            "try a closer initial guess or another optimizer"
        )

    def not_differentiable(log_c):
        return ValueError(
            "fit_friction: the rollout is finite but its forward-mode Jacobian in the "
            f"coefficients is not, at {named(log_c)}: the derivative of "
            f"{type(friction).__name__} is NaN or infinite somewhere on the rollout (the usual "
            "cause is jnp.sqrt(v_t**2 + v_n**2) at rest); write the friction law with a "
            "finite derivative there, or pass optimizer=optax.lbfgs() to fit by the "
            "reverse-mode gradient"
        )

    rms_rows, coefficient_rows = [], []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, desc="fit", unit="step")

    def record(rms, log_c):
        rms_rows.append(rms)
        coefficient_rows.append(np.exp(np.asarray(log_c)))
        if bar is not None:
            bar.set_postfix(rms=f"{rms:.3g}")
            bar.update(1)

    size = int(target.size)
    point = None
    try:
        if optimizer is None:
            first = _linearise(log_c, forward)
            if not math.isfinite(first.cost):
                if np.all(np.isfinite(first.residual)):
                    raise not_differentiable(log_c)
                raise failed(log_c)
            point = _levenberg_marquardt(
                first, forward, steps, xtol, lambda p: record(math.sqrt(2 * p.cost / size), p.log_c)
            )
            rms, log_c = math.sqrt(2 * point.cost / size), jnp.asarray(point.log_c, dtype)
        else:
            rms, log_c = _optax_fit(problem, optimizer, log_c, steps, xtol, record, failed)
    finally:
        if bar is not None:
            bar.close()

    coefficients = jnp.exp(log_c)
    fitted = _with_coefficients(robot.friction, names, tuple(coefficients))
    errors = None
    if standard_errors:
        if point is None:
            point = _linearise(log_c, forward)
        # The Jacobian in the coefficients c from that in log c: dr/dc = dr/dlog c / c.
        r, jac = point.residual, point.jacobian / np.exp(point.log_c)
        sigma2 = float(r @ r) / max(r.size - len(names), 1)
        if not np.all(np.isfinite(jac)):
            # Only after an optax fit (Levenberg–Marquardt accepts finite Jacobians only):
            # the fit stands, and the standard errors say they could not be computed.
            warnings.warn(
                f"{not_differentiable(log_c)}; its standard errors are NaN",
                RuntimeWarning,
                stacklevel=2,
            )
            errors = {n: math.nan for n in names}
        else:
            try:
                covariance = sigma2 * np.linalg.inv(jac.T @ jac)
                errors = {
                    n: float(np.sqrt(max(covariance[i, i], 0.0))) for i, n in enumerate(names)
                }
            except np.linalg.LinAlgError:
                errors = {n: math.inf for n in names}
    trajectory = point.trajectory if point is not None else _fit_trajectory(coefficients, problem)
    return FitResult(
        friction=fitted,
        robot=eqx.tree_at(lambda r: r.friction, robot, fitted),
        coefficients={n: float(c) for n, c in zip(names, np.asarray(coefficients), strict=True)},
        rms=float(rms),
        standard_errors=errors,
        history=FitHistory(np.asarray(rms_rows), np.stack(coefficient_rows), names),
        trajectory=trajectory,
    )
