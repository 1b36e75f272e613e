"""How fast each rollout's gait references move, and the order that groups rollouts of
similar pace.

When rollouts are integrated together as one system, the shared adaptive step is the
smallest any of them needs; a chunk of rollouts therefore runs fastest when its gaits move
at similar rates. `sweep` and a batched `simulate` both cut their batch into chunks in the
order of `reference_rates`: the RMS of $\\ddot\\phi_{\\mathrm{ref}}$ over the RMS of
$\\dot\\phi_{\\mathrm{ref}}$ on $[t_0, t_1]$, the angular frequency of a sinusoidal gait.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["RATE_SAMPLES", "reference_rates", "rate_order"]

# Times at which the gait references are sampled to rank the rollouts by their rate.
RATE_SAMPLES = 64


@eqx.filter_jit
def reference_rates(gait, n_joints: int, t0, t1) -> jax.Array:
    """Every rollout's RMS of phi_ddot_ref over RMS of phi_dot_ref on [t0, t1], shape (B,).

    Every array leaf of `gait` leads with B. It is the angular frequency of a sinusoidal
    gait, and 0 for a gait that does not move.
    """
    ts = jnp.linspace(t0, t1, RATE_SAMPLES)

    def rate(gait):
        _, phi_dot, phi_ddot = jax.vmap(lambda t: gait(t, n_joints))(ts)
        speed, acceleration = jnp.sum(phi_dot**2), jnp.sum(phi_ddot**2)
        return jnp.where(speed > 0, jnp.sqrt(acceleration / jnp.where(speed > 0, speed, 1)), 0)

    return eqx.filter_vmap(rate, in_axes=eqx.if_array(0))(gait)


def rate_order(rates):
    """The rollouts sorted by rate, slowest first (stable: ties keep their order), with
    non-finite rates last. The rates are rounded to single precision first, so that
    processes whose last bits differ agree on the order. Works on NumPy and JAX arrays."""
    if isinstance(rates, jax.Array):
        rates = rates.astype(jnp.float32)
        return jnp.argsort(jnp.where(jnp.isfinite(rates), rates, jnp.inf), stable=True)
    rates = np.asarray(rates).astype(np.float32)
    return np.argsort(np.where(np.isfinite(rates), rates, np.inf), kind="stable")
