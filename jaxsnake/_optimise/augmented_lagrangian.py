r"""The augmented Lagrangian method for the inequality constraints of `optimise_gait`.

Powell–Hestenes–Rockafellar; Nocedal and Wright, *Numerical Optimization*, 2nd ed.,
§17.4. With the constraints normalised by their limits, $\hat g_j = g_j / s_j$, each
step descends

$$\mathcal L(z) = -\frac{f}{|\bar f|} + \sum_j \frac{\rho}{2}\Big[\max\big(0,
\lambda_j/\rho + \hat g_j + m\big)^2 - (\lambda_j/\rho)^2\Big]$$

in the unconstrained parameters $z$ with the optax optimiser, where $|\bar f|$ is the
objective's magnitude at the current iterate held constant (so the objective enters
through its relative change and the weight $\rho$ means the same whatever the
objective's units; for a positive objective this is the gradient of $\log f$), and $m$ is
a small relative margin that keeps the iterates settling on a constraint boundary on its
feasible side. Beyond a relative violation $w$ (`AugmentedLagrangian.width`) the
penalty continues linearly with the slope $\lambda_j + \rho w$ it has there, which bounds
its gradient however far outside the feasible set a start begins. Every
`AugmentedLagrangian.update_every` steps the multipliers are updated,
$\lambda_j \leftarrow \max(0, \lambda_j + \rho\min(\hat g_j + m, 1))$ (the step capped at a
100% violation; `AugmentedLagrangian.update_multipliers`), and the penalty weight
grows, $\rho \leftarrow \min(\gamma\rho, \rho_{max})$, whenever the violation has not
halved since the previous update (`AugmentedLagrangian.update_penalty`). The multipliers
converge to the Karush–Kuhn–Tucker multipliers, so the iterates settle on the constraint
boundary rather than just outside it (as a pure quadratic penalty would leave them).
"""

from __future__ import annotations

import math
import numbers

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._checks import as_count

__all__ = ["AugmentedLagrangian"]


class AugmentedLagrangian(eqx.Module):
    r"""Settings of the augmented Lagrangian constraint handling (module docstring), and
    its updates of the multipliers $\lambda$ and the penalty weight $\rho$.

    **Arguments:**

    - `weight`: the initial penalty weight $\rho_0 > 0$, in units of the objective per
      squared relative violation.
    - `growth`: the factor $\gamma \ge 1$ by which $\rho$ grows at a multiplier update when
      the largest relative violation exceeds `margin` and has not halved since the
      previous update.
    - `max_weight`: the cap $\rho_{max}$.
    - `update_every`: steps between multiplier updates (the inner iterations).
    - `margin`: the constraints are driven to $\hat g_j \le -$`margin` rather than to
      $\hat g_j \le 0$, so that the iterates that settle on a constraint boundary are
      feasible rather than feasible only half the time; a relative margin of 1e-3 costs
      about that fraction of the objective.
    - `width`: beyond this relative violation the penalty grows linearly, its gradient
      bounded by $\lambda + \rho w$; Adam's step scaling, which remembers past
      gradients, would otherwise shrink the steps that follow a large violation.
    """

    weight: float = eqx.field(static=True, default=10.0)
    growth: float = eqx.field(static=True, default=2.0)
    max_weight: float = eqx.field(static=True, default=1e3)
    update_every: int = eqx.field(static=True, default=10)
    margin: float = eqx.field(static=True, default=1e-3)
    width: float = eqx.field(static=True, default=0.1)

    def __check_init__(self):
        for name in ("weight", "growth", "max_weight", "margin", "width"):
            value = getattr(self, name)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
                raise TypeError(f"penalty {name} must be a number, got {value!r}")
            try:
                finite = math.isfinite(value)
            except OverflowError:  # a Python integer beyond any float
                finite = False
            if not finite:
                raise ValueError(f"penalty {name} must be finite, got {value!r}")
        as_count("penalty update_every", self.update_every)
        if not (self.weight > 0 and math.isfinite(self.weight)):
            raise ValueError(f"penalty weight must be positive and finite, got {self.weight!r}")
        if not self.growth >= 1:
            raise ValueError(f"penalty growth must be >= 1, got {self.growth!r}")
        if not self.max_weight >= self.weight:
            raise ValueError("penalty max_weight must be at least its initial weight")
        if not (self.width > 0):
            raise ValueError(f"penalty width must be positive, got {self.width!r}")
        if not (0 <= self.margin < 1):
            raise ValueError(f"penalty margin must be in [0, 1), got {self.margin!r}")

    def updates_at(self, step: int) -> bool:
        """Whether the multipliers and the penalty weight are updated after step `step`
        (counted from 0): after every `update_every` steps."""
        return (step + 1) % self.update_every == 0

    def shifted_violations(self, g, scales, success) -> np.ndarray:
        r"""$\hat g_j + m$, (K, C): each constraint's $g_j$ relative to its scale $s_j$,
        plus the margin $m$, for K starts; a failed rollout (`success` False) counts as
        $\hat g_j = 0$.

        **Arguments:** `g` (K, C), `scales` (C,), `success` (K,).
        """
        return np.where(success[:, None], g / scales, 0.0) + self.margin

    def update_multipliers(self, multipliers, weight, shifted) -> np.ndarray:
        r"""The multipliers after an update,
        $\lambda_j \leftarrow \max(0, \lambda_j + \rho\min(\hat g_j + m, 1))$.

        **Arguments:** `multipliers` (K, C), $\lambda$; `weight` (K,), $\rho$ before its
        update; `shifted` (K, C), $\hat g_j + m$ (`shifted_violations`).
        """
        # the step is capped at a violation of 100%, so that a start far outside
        # the feasible set does not build a multiplier that then drives it deep inside
        step = np.minimum(shifted, 1.0)
        return np.maximum(0.0, multipliers + weight[:, None] * step)

    def update_penalty(self, weight, shifted, last_violation) -> tuple[np.ndarray, np.ndarray]:
        r"""The penalty weight after an update, $\rho \leftarrow \min(\gamma\rho, \rho_{max})$
        for each start whose largest violation $\max_j \max(0, \hat g_j + m)$ exceeds
        `margin` and has not halved since the previous update (`last_violation`).

        **Arguments:** `weight` (K,), $\rho$; `shifted` (K, C), $\hat g_j + m$;
        `last_violation` (K,), the largest violation at the previous update (inf before
        the first, so that the first update keeps $\rho_0$).

        **Returns:** `(weight, violation)`: the new $\rho$ (K,) and the largest violation
        now (K,), the `last_violation` of the next update.
        """
        violation = np.max(np.maximum(shifted, 0.0), 1)
        grow = (violation > self.margin) & (violation > 0.5 * last_violation)
        return np.where(grow, np.minimum(weight * self.growth, self.max_weight), weight), violation


def _penalty(g_hat, lam, rho, width):
    r"""The augmented Lagrangian's penalty term, continued linearly beyond `width`.

    Up to a relative violation `width` it is the classical
    $\frac{\rho}{2}\max(0, \lambda/\rho + \hat g)^2 - \lambda^2/(2\rho)$; beyond, it
    grows with the slope $\lambda + \rho w$ it has there. The gradient is then bounded, so
    that a start far outside the feasible set does not fill Adam's second-moment
    estimates with gradients that dwarf the objective's (and shrink its steps) long
    after it has become feasible.
    """
    inner = jnp.minimum(g_hat, width)
    classical = 0.5 * rho * jnp.maximum(0.0, lam / rho + inner) ** 2 - 0.5 * lam**2 / rho
    return classical + (lam + rho * width) * jnp.maximum(g_hat - width, 0.0)


def _as_penalty(penalty) -> AugmentedLagrangian:
    if isinstance(penalty, AugmentedLagrangian):
        return penalty
    try:
        return AugmentedLagrangian(weight=float(penalty))
    except (TypeError, ValueError) as error:
        raise TypeError(
            f"penalty must be a positive number or an AugmentedLagrangian, got {penalty!r}"
        ) from error


def _np_scales(constraints) -> np.ndarray:
    if not constraints:
        return np.ones((0,))
    return np.asarray([float(c.scale) for c in constraints])
