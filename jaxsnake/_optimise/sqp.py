r"""Sequential quadratic programming for `optimise_gait(..., method="slsqp")`.

SciPy's SLSQP (Kraft's sequential least-squares quadratic programming: a BFGS model of
the Lagrangian's Hessian, a line search on an exact-penalty merit function) takes the
constraints $g_j \le 0$ and the bounds as they are, with no penalty weight to tune and
no learning rate. Every function evaluation is one rollout with its Jacobian: the
objective and every constraint in one forward pass, differentiated together
(`jax.jacrev` of the vector $(f, g_1, \dots, g_C)$, or `jax.jacfwd`, below). For
problems of a few to a few tens of parameters it reaches a Karush–Kuhn–Tucker point in tens of evaluations
where Adam under the augmented Lagrangian needs hundreds, because the quasi-Newton model
learns how the speed and the power trade along the constraint boundary.

The variables are the non-frozen leaves, bounded ones scaled to $[0, 1]$ of their bounds
and free ones as they are; the objective is $-f/S$ and each constraint
$-(g_j/s_j + m)\ge 0$, with $s_j$ the constraint's scale and $m$ the augmented
Lagrangian's default margin (1e-3), so that a point on the boundary is feasible. The best
feasible evaluation is returned, as for Adam.

**The first step is bounded.** SLSQP's quasi-Newton model of the Hessian starts as the
identity, so its first step is the scaled objective's gradient, and the objective's scale
sets the step's length. $S = \max(|f_0|, \lVert\nabla f_0\rVert / \Delta)$, with $f_0$
and $\nabla f_0$ at the start and $\Delta$ = `FIRST_STEP` (0.05): the first step moves at
most 5 % of the box. (From a feasible start the step solves a quadratic programme whose
feasible set contains the start, so it is at most the gradient's length.) With
$S = |f_0|$ alone, G19C's first steps (19 variables, gradient norm 2.4 $|f_0|$) went to
the bounds, to gaits of zero speed, and the run never left its start; bounded, it reaches
0.497 m/s from the same start (`benchmarks/results/optimisation-coulomb.md`).

**Forward mode for few parameters.** With `adjoint=diffrax.ForwardMode()` the Jacobian is
taken by `jax.jacfwd`, one tangent a variable, with no stored trajectory. On G3C (three
variables, 20 s at 1 ms, one core) it costs 0.40 s against reverse mode's 1.16 s (and
compiles in 9 s against 18 s), with the same values; a forward rollout costs 0.14 s, so
forward mode pays off below about eight variables. So it is the default up to
`FORWARD_MODE_MAX_VARIABLES` variables, where no adjoint is given (`sqp_options`).
"""

from __future__ import annotations

import dataclasses
import time

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .augmented_lagrangian import AugmentedLagrangian
from .bounds import _at_fraction, _fraction_of_bounds
from .rollout import evaluate_terms

__all__: list[str] = []

MARGIN = AugmentedLagrangian().margin
FIRST_STEP = 0.05  # the longest first step, in the variables (fractions of the bounds)
# Up to this many variables SLSQP's Jacobians are taken in forward mode unless an adjoint
# is given: one tangent a variable costs less than a backward pass below about eight.
FORWARD_MODE_MAX_VARIABLES = 8


class _Stop(Exception):
    """The evaluation budget is spent, a rollout failed, or the callback asked to stop."""


def _layout(spec, values):
    """((start, stop) of each leaf in the flat variable vector, None for a frozen one;
    lower; upper) of the non-frozen leaves. The spans are tuples, static under `jit`."""
    spans, lows, highs, start = [], [], [], 0
    for mode, v in zip(spec.modes, values, strict=True):
        if mode == "frozen":
            spans.append(None)
            continue
        size = int(np.size(v))
        spans.append((start, start + size))
        start += size
        bounded = mode == "bounded"
        lows.append(np.zeros(size) if bounded else np.full(size, -np.inf))
        highs.append(np.ones(size) if bounded else np.full(size, np.inf))
    return tuple(spans), np.concatenate(lows), np.concatenate(highs)


def _leaves(spec, spans, values, x):
    """The gait's leaves (batch of one) at the flat variables `x`."""
    out = []
    for mode, lo, hi, v, span in zip(spec.modes, spec.lows, spec.highs, values, spans, strict=True):
        if span is None:
            out.append(v[None])
            continue
        part = x[span[0] : span[1]].reshape(jnp.shape(v))
        if mode == "bounded":
            part = _at_fraction(lo, hi, part)
        out.append(part[None])
    return out


def variable_count(spec, values) -> int:
    """How many variables SLSQP moves: the entries of the gait's leaves that are not
    frozen."""
    spans, _, _ = _layout(spec, values)
    return sum(stop - start for start, stop in filter(None, spans))


def sqp_options(options, spec, values):
    """`options` for SLSQP's rollouts: given no adjoint, forward mode
    (`diffrax.ForwardMode`) for at most `FORWARD_MODE_MAX_VARIABLES` variables; else as
    they are (an adjoint given is kept, and more variables keep the reverse-mode
    default)."""
    if options.adjoint is not None or variable_count(spec, values) > FORWARD_MODE_MAX_VARIABLES:
        return options
    return dataclasses.replace(options, adjoint=diffrax.ForwardMode())


def _variables(spec, spans, values) -> np.ndarray:
    """The flat variables of the gait leaves `values` (bounded ones as fractions of their
    bounds)."""
    parts = []
    for mode, lo, hi, v, span in zip(spec.modes, spec.lows, spec.highs, values, spans, strict=True):
        if span is None:
            continue
        if mode == "bounded":
            v = _fraction_of_bounds(lo, hi, v)
        parts.append(np.asarray(v, float).ravel())
    return np.concatenate(parts)


@eqx.filter_jit
def _terms_and_jacobian(x, spec, spans, values, rollout, objective, constraints):
    """The objective and constraints `(1 + C,)` at `x`, their Jacobian, the rollout's
    success and the gait's leaves."""

    def terms(x):
        leaves = _leaves(spec, spans, values, x)
        trajectory = rollout(jax.tree_util.tree_unflatten(spec.treedef, leaves))
        f, g = evaluate_terms(objective, constraints, trajectory)
        out = jnp.concatenate([f, g[0]])
        return out, (out, trajectory.success[0], leaves)

    # One pass, differentiated for the objective and every constraint together: reverse
    # mode, or forward mode (one tangent a variable) under `diffrax.ForwardMode`.
    forward = isinstance(rollout.options.adjoint, diffrax.ForwardMode)
    differentiate = jax.jacfwd if forward else jax.jacrev
    jacobian, (value, success, leaves) = differentiate(terms, has_aux=True)(x)
    return value, jacobian, success, leaves


def optimise_sqp(spec, values, rollout, objective, constraints, steps, progress, callback):
    """SLSQP from the gait `values`; returns the rows of `optimise_gait`'s history, one an
    evaluation. Internal to `optimise_gait`."""
    import scipy.optimize

    spans, lower, upper = _layout(spec, values)
    scales = np.asarray([float(c.scale) for c in constraints])
    n_con = len(constraints)
    x0 = _variables(spec, spans, values)
    rows = {k: [] for k in ("f", "g", "norm", "ok", "feasible", "t", "leaves")}
    cache: dict[bytes, tuple] = {}
    size = [None, None]  # S and |f_0|, set at the start
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, desc="optimise (slsqp)", unit="evaluation")
    t_begin = time.perf_counter()

    def evaluate(x):
        key = np.asarray(x, float).tobytes()
        if key in cache:
            return cache[key]
        if len(rows["f"]) >= steps:
            raise _Stop
        x = np.clip(np.asarray(x, float), lower, upper)
        f_g, jacobian, success, leaves = _terms_and_jacobian(
            jnp.asarray(x, rollout.x0.dtype),
            spec,
            spans,
            values,
            rollout,
            objective,
            constraints,
        )
        f_g, jacobian = np.asarray(f_g), np.asarray(jacobian)
        success = (
            bool(success) and bool(np.all(np.isfinite(f_g))) and bool(np.all(np.isfinite(jacobian)))
        )
        f, g = float(f_g[0]), f_g[1:]
        feasible = success and bool(np.all(g <= 0))
        if size[0] is None and success:
            # The objective's scale S of the module docstring, from the start, and |f_0|,
            # against which the history's gradient norms are relative.
            start = max(abs(f), 1e-12)
            size[:] = max(start, float(np.linalg.norm(jacobian[0])) / FIRST_STEP), start
        norm = float(np.linalg.norm(jacobian[0])) / (size[1] or 1.0) if success else np.nan
        rows["f"].append(np.array([f if success else np.nan]))
        rows["g"].append(g[None].copy())
        rows["norm"].append(np.array([norm]))
        rows["ok"].append(np.array([success]))
        rows["feasible"].append(np.array([feasible]))
        rows["t"].append(time.perf_counter() - t_begin)
        rows["leaves"].append([np.asarray(a) for a in leaves])
        if bar is not None:
            bar.set_postfix(
                {"objective": f"{f:.5g}", **({"constraint": f"{g.max():.3g}"} if n_con else {})}
            )
            bar.update(1)
        if callback is not None:
            info = {
                "objective": rows["f"][-1],
                "constraints": rows["g"][-1],
                "grad_norm": rows["norm"][-1],
                "gait": jax.tree_util.tree_unflatten(spec.treedef, rows["leaves"][-1]),
            }
            if callback(len(rows["f"]) - 1, info):
                raise _Stop
        if not success:
            raise _Stop
        cache[key] = (f, g, jacobian[0], jacobian[1:])
        return cache[key]

    def scaled_objective(x):
        f, _, _, _ = evaluate(x)
        return -f / size[0]

    def scaled_objective_gradient(x):
        _, _, df, _ = evaluate(x)
        return -df / size[0]

    def scaled_constraints(x):
        _, g, _, _ = evaluate(x)
        return -(g / scales + MARGIN)

    def scaled_constraint_jacobian(x):
        _, _, _, dg = evaluate(x)
        return -dg / scales[:, None]

    bounds = list(
        zip(
            np.where(np.isfinite(lower), lower, None),
            np.where(np.isfinite(upper), upper, None),
            strict=True,
        )
    )
    kwargs = {}
    if n_con:
        kwargs["constraints"] = [
            {"type": "ineq", "fun": scaled_constraints, "jac": scaled_constraint_jacobian}
        ]
    try:
        evaluate(x0)
        scipy.optimize.minimize(
            scaled_objective,
            x0,
            jac=scaled_objective_gradient,
            method="SLSQP",
            bounds=bounds,
            options={"maxiter": steps, "ftol": 1e-9},
            **kwargs,
        )
    except _Stop:
        pass
    finally:
        if bar is not None:
            bar.close()
    return rows
