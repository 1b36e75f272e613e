"""Section `gradient`: the reverse-mode gradient of the batch's mean forward velocity (2.5)
with respect to every gait parameter, through the public batched call
(`jaxsnake.simulate` on a batch), against its forward evaluation; a directional finite
difference checks it. The same batch through `jaxsnake.sweep` gives the forward pass the
batched call is compared with."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import jaxsnake
from benchmarks._util import log, measure, per_rollout
from benchmarks.workload import (
    N_LINKS,
    T1,
    controller,
    draw_parameters,
    make_gait,
    make_robot,
    timed_sweep,
)


def run(cfg, results, cache):
    batch = cfg["grad_batch"]
    params = jnp.asarray(draw_parameters(batch))
    robot, ctrl = make_robot(), controller()
    x0 = jnp.zeros((batch, 2 * N_LINKS + 4))
    ts = jnp.linspace(T1 / 2, T1, 51)

    def objective(amplitude, angular_frequency, phase_shift):
        gait = jaxsnake.LateralUndulation(
            amplitude, angular_frequency, phase_shift, jnp.zeros_like(amplitude)
        )
        trajectory = jaxsnake.simulate(robot, gait, ctrl, T1, ts=ts, x0=x0)
        # The batch's mean forward velocity (2.5) over the second half of the rollout.
        return jnp.mean(trajectory.forward_velocity())

    args = (params[:, 0], params[:, 1], params[:, 2])
    forward = jax.jit(objective)
    value_and_grad = jax.jit(jax.value_and_grad(objective, argnums=(0, 1, 2)))
    log(f"  forward and reverse-mode gradient, B = {batch}, 3 x {batch} parameters")
    t_fwd, value = measure(lambda: forward(*args), repeats=cfg["repeats"])
    t_grad, (value2, grads) = measure(lambda: value_and_grad(*args), repeats=cfg["repeats"])
    # A directional finite-difference check that the gradient is the gradient.
    rng = np.random.default_rng(1)
    direction = [jnp.asarray(rng.normal(size=batch)) for _ in range(3)]
    h = 1e-4
    plus = forward(*(a + h * d for a, d in zip(args, direction, strict=True)))
    minus = forward(*(a - h * d for a, d in zip(args, direction, strict=True)))
    fd = float((plus - minus) / (2 * h))
    ad = float(sum(jnp.sum(g * d) for g, d in zip(grads, direction, strict=True)))
    t_sweep, _ = timed_sweep(
        robot, make_gait(np.asarray(params)), ctrl, T1, ts=ts, repeats=cfg["repeats"]
    )
    out = {
        "batch": batch,
        "call": "jaxsnake.simulate on a batch",
        "sweep_forward": per_rollout(t_sweep, batch),
        "forward_over_sweep_cpu": t_fwd.cpu_median / t_sweep.cpu_median,
        "forward_over_sweep_wall": t_fwd.wall_median / t_sweep.wall_median,
        "target_forward_over_sweep": 1.5,
        "parameters": 3 * batch,
        "objective": float(value),
        "forward": per_rollout(t_fwd, batch),
        "value_and_grad": per_rollout(t_grad, batch),
        "ratio_wall": t_grad.wall_median / t_fwd.wall_median,
        "ratio_cpu": t_grad.cpu_median / t_fwd.cpu_median,
        "target_ratio": 3.0,
        "directional_derivative_ad": ad,
        "directional_derivative_fd": fd,
        "relative_difference_fd": abs(ad - fd) / max(abs(fd), 1e-300),
    }
    out["met"] = bool(out["ratio_cpu"] <= 3.0)
    # Working memory per rollout of each compiled call (XLA's temporary buffers, arguments
    # and outputs left out), read from the compilation: what the gradient's route keeps.
    for name, fn in (("forward", forward), ("value_and_grad", value_and_grad)):
        analysis = fn.lower(*args).compile().memory_analysis()
        temp = getattr(analysis, "temp_size_in_bytes", None) if analysis is not None else None
        out[f"{name}_memory_mib_per_rollout"] = None if temp is None else temp / 2**20 / batch
    log(
        f"    forward {t_fwd.wall_median:.2f} s, value_and_grad {t_grad.wall_median:.2f} s wall "
        f"(ratio {out['ratio_wall']:.2f} wall, {out['ratio_cpu']:.2f} CPU); compile forward "
        f"{t_fwd.compile_estimate:.1f} s, gradient {t_grad.compile_estimate:.1f} s; "
        f"AD vs FD {out['relative_difference_fd']:.1e}; forward / sweep "
        f"{out['forward_over_sweep_cpu']:.2f} CPU, {out['forward_over_sweep_wall']:.2f} wall; "
        f"memory per rollout {out['forward_memory_mib_per_rollout']} MiB forward, "
        f"{out['value_and_grad_memory_mib_per_rollout']} MiB gradient"
    )
    results["gradient"] = out
