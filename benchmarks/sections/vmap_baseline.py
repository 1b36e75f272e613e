"""Section `vmap`: baseline 3, `jax.jit(jax.vmap(jaxsnake.simulate))` over W's gait
parameters."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import jaxsnake
from benchmarks._util import log, measure, per_rollout
from benchmarks.workload import (
    ATOL,
    N_LINKS,
    RTOL,
    T1,
    controller,
    draw_parameters,
    make_robot,
)


def run(cfg, results, cache):
    batch = cfg["vmap_batch"]
    params = jnp.asarray(draw_parameters(batch))
    robot, ctrl = make_robot(), controller()

    def one(a, w, d):
        trajectory = jaxsnake.simulate(
            robot, jaxsnake.LateralUndulation(a, w, d), ctrl, T1, rtol=RTOL, atol=ATOL
        )
        return trajectory.x[-1, N_LINKS : N_LINKS + 2], trajectory.num_steps

    fn = jax.jit(jax.vmap(one))
    log(f"  jax.jit(jax.vmap(jaxsnake.simulate)), B = {batch}")
    timing, (positions, steps) = measure(
        lambda: fn(params[:, 0], params[:, 1], params[:, 2]), repeats=cfg["repeats"]
    )
    out = {
        "batch": batch,
        **per_rollout(timing, batch),
        "steps_max": int(np.max(steps)),
        "steps_mean": float(np.mean(steps)),
    }
    jax_positions = cache.get("jaxsnake_positions")
    if jax_positions is not None and jax_positions.shape[0] >= batch:
        out["max_difference_from_sweep_m"] = float(
            np.linalg.norm(np.asarray(positions) - jax_positions[:batch, -1], axis=1).max()
        )
    log(
        f"    {out['wall_ms']:.3f} ms/rollout wall, {out['cpu_ms']:.3f} ms CPU, "
        f"compile {out['compile_s']:.1f} s, steps max {out['steps_max']} mean {out['steps_mean']:.0f}"
    )
    results["vmap"] = out
