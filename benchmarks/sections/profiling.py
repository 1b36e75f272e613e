"""Section `profile`: where the time goes. sin and cos per element (XLA, jaxsnake's
polynomial, NumPy); the steps of rollouts alone against the shared step of a batch; in a new
process, the batch-minor vector field per evaluation, W as one system, W through `sweep` and
the gradient ratio; W on 1 and 2 host devices.

The new processes run `throughput.py` with a hidden worker flag, so that they start with
the same XLA flags and nothing traced before can be reused.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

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
    broadcast_leaves,
    controller,
    draw_parameters,
    make_gait,
    make_robot,
    polynomial_sincos,
    sweep_engines,
    timed_sweep,
    vector_field,
)

# The benchmark's command line, which runs the workers when given their hidden flags.
# The worker is `throughput.py` itself, run as a module from the repository root.
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _vector_field_loop(batch: int, evaluations: int):
    """A fresh loop of `evaluations` evaluations of the engine's vector field on W, on a
    batch-minor state `(2N+6, B)` as the engine integrates it.

    **Returns:** `(loop, args)`; `jax.jit(loop)(*args)` runs it.
    """
    params = draw_parameters(batch)
    robot = broadcast_leaves(make_robot(), batch)
    gait = broadcast_leaves(make_gait(params), batch)
    ctrl = broadcast_leaves(controller(), batch)
    y = jnp.asarray(np.random.default_rng(0).normal(size=(2 * N_LINKS + 6, batch)) * 0.3)

    def loop(robot, gait, ctrl, y):
        body = lambda i, y: y + 1e-9 * vector_field(robot, gait, ctrl, 0.01 * i, y)
        return jax.lax.fori_loop(0, evaluations, body, y)

    return loop, (robot, gait, ctrl, y)


def _count_trig(args) -> dict:
    """The XLA sine and cosine ops compiled into the vector field."""
    robot, gait, ctrl, x = args
    compiled = jax.jit(lambda r, g, c, x: vector_field(r, g, c, 0.3, x)).lower(robot, gait, ctrl, x)
    text = compiled.compile().as_text()
    return {"sine": text.count(" sine("), "cosine": text.count(" cosine(")}


def _trig_micro(batch: int) -> dict:
    x = jnp.asarray(np.random.default_rng(0).uniform(-3, 3, (batch, N_LINKS)))
    reps = 50
    out = {}
    for label, fn in (
        ("xla_sin_plus_cos", lambda v: jnp.sin(v) + jnp.cos(v)),
        ("polynomial_sin_plus_cos", lambda v: sum(polynomial_sincos(v))),
    ):
        loop = jax.jit(lambda v, fn=fn: jax.lax.fori_loop(0, reps, lambda i, v: fn(v) * 0.5, v))
        timing, _ = measure(lambda loop=loop: loop(x), repeats=5)
        out[label + "_ns_per_element_cpu"] = 1e9 * timing.cpu_median / (reps * x.size)
    xn = np.asarray(x)
    c0 = time.process_time()
    for _ in range(reps):
        np.sin(xn) + np.cos(xn)
    out["numpy_sin_plus_cos_ns_per_element_cpu"] = (
        1e9 * (time.process_time() - c0) / (reps * xn.size)
    )
    xs = np.linspace(-60, 60, 400001)
    s, c = polynomial_sincos(jnp.asarray(xs))
    out["polynomial_max_abs_error"] = float(
        max(np.max(np.abs(np.asarray(s) - np.sin(xs))), np.max(np.abs(np.asarray(c) - np.cos(xs))))
    )
    return out


def _engine_objective(batch: int, ts):
    """W as one system: the public batched `jaxsnake.simulate` with `chunk_size` = B, as a
    function of the gait parameters (for the final CM positions, steps, forward velocity)."""
    params = jnp.asarray(draw_parameters(batch))
    robot, ctrl = make_robot(), controller()

    def solve(amplitude, angular_frequency, phase_shift):
        gait = jaxsnake.LateralUndulation(
            amplitude, angular_frequency, phase_shift, jnp.zeros_like(amplitude)
        )
        return jaxsnake.simulate(
            robot, gait, ctrl, T1, ts=ts, rtol=RTOL, atol=ATOL, chunk_size=batch
        )

    return solve, (params[:, 0], params[:, 1], params[:, 2])


def profile_worker(batch: int, grad_batch: int) -> None:
    """The vector field, the engine and its gradient on W; print JSON (a subprocess, so
    that nothing traced before can be reused)."""
    out = {"batch": batch}
    evaluations = 20
    loop, args = _vector_field_loop(batch, evaluations)
    fn = jax.jit(loop).lower(*args).compile()
    timing, _ = measure(lambda: fn(*args), repeats=5)
    out["vector_field_ns_per_rollout_eval_cpu"] = 1e9 * timing.cpu_median / (evaluations * batch)
    out["vector_field_ns_per_rollout_eval_wall"] = 1e9 * timing.wall_median / (evaluations * batch)
    out["trig_in_compiled_vector_field"] = _count_trig(args)

    solve, args = _engine_objective(batch, jnp.asarray([T1]))

    def final_state(*a):
        trajectory = solve(*a)
        return trajectory.x[:, -1, N_LINKS : N_LINKS + 2], trajectory.num_steps

    final = jax.jit(final_state)
    timing, (_, steps) = measure(lambda: final(*args), repeats=2)
    out["engine"] = {**per_rollout(timing, batch), "steps": int(np.max(steps))}
    if sweep_engines() != (None,):
        # The sweep's default engine, traced here for the first time.
        params = draw_parameters(batch)
        timing, trajectory = timed_sweep(
            make_robot(), make_gait(params), controller(), T1, repeats=2
        )
        out["sweep_default_engine"] = {
            **per_rollout(timing, batch),
            "steps_max": int(np.max(np.asarray(trajectory.num_steps))),
        }

    if grad_batch:
        solve, args = _engine_objective(grad_batch, jnp.linspace(T1 / 2, T1, 51))
        objective = lambda *a: jnp.mean(solve(*a).forward_velocity())
        forward = jax.jit(objective)
        value_and_grad = jax.jit(jax.value_and_grad(objective, argnums=(0, 1, 2)))
        t_fwd, _ = measure(lambda: forward(*args), repeats=2)
        t_grad, _ = measure(lambda: value_and_grad(*args), repeats=2)
        out["gradient"] = {
            "batch": grad_batch,
            "forward": per_rollout(t_fwd, grad_batch),
            "value_and_grad": per_rollout(t_grad, grad_batch),
            "ratio_cpu": t_grad.cpu_median / t_fwd.cpu_median,
            "ratio_wall": t_grad.wall_median / t_fwd.wall_median,
        }
    print(json.dumps(out))


def device_worker(batch: int) -> None:
    """W through `jaxsnake.sweep`, one chunk sharded over every device; print JSON."""
    params = draw_parameters(batch)
    robot, gait, ctrl = make_robot(), make_gait(params), controller()
    timing, trajectory = measure(
        lambda: jaxsnake.sweep(robot, gait, ctrl, T1, rtol=RTOL, atol=ATOL, chunk_size=batch),
        repeats=2,
    )
    steps = sorted(set(int(s) for s in np.asarray(trajectory.num_steps)))
    result = {"devices": len(jax.devices()), "batch": batch, **per_rollout(timing, batch)}
    print(json.dumps({**result, "steps": steps}))


def _subprocess_json(arguments: list[str], env_flags: str = "") -> dict:
    env = dict(os.environ)
    if env_flags:
        # The worker's own flags replace this process's device count.
        inherited = " ".join(
            flag
            for flag in env.get("XLA_FLAGS", "").split()
            if not flag.startswith("--xla_force_host_platform_device_count")
        )
        env["XLA_FLAGS"] = (inherited + " " + env_flags).strip()
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks.throughput", *arguments],
        capture_output=True, text=True, env=env, timeout=1200, cwd=ROOT,
    )  # fmt: skip
    if proc.returncode != 0:
        return {"failed": proc.stderr[-2000:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run(cfg, results, cache):
    batch = cfg["profile_batch"]
    out = {"batch": batch}
    out["trig_micro"] = _trig_micro(batch)
    log(f"  sin + cos per element: {out['trig_micro']}")

    # Steps: each rollout alone against the batch that shares one step.
    solo_n = min(64, batch)
    params = draw_parameters(solo_n)
    solo = jaxsnake.sweep(make_robot(), make_gait(params), controller(), T1, chunk_size=1)
    solo_steps = np.asarray(solo.num_steps)
    out["steps_alone_rollouts"] = solo_n
    out["steps_alone_mean"] = float(solo_steps.mean())
    out["steps_alone_max"] = int(solo_steps.max())
    if "jaxsnake" in results:
        out["steps_in_sweep"] = {
            k: (v["steps_mean"], v["steps_max"]) for k, v in results["jaxsnake"]["engines"].items()
        }
    log(f"  steps of {solo_n} rollouts alone: mean {solo_steps.mean():.0f}, max {solo_steps.max()}")

    # The vector field, the engine and its gradient in a new process.
    log(f"  engine on W in a new process, B = {batch}")
    worker = _subprocess_json(["--profile-worker", str(batch), str(cfg["profile_grad_batch"])])
    out["fresh_process"] = worker
    if "failed" in worker:
        log("    failed: " + worker["failed"][-300:])
    else:
        log(
            f"    vector field {worker['vector_field_ns_per_rollout_eval_cpu']:.0f} ns CPU per "
            f"rollout per evaluation (XLA sin/cos ops in it: "
            f"{worker['trig_in_compiled_vector_field']}); engine "
            f"{worker['engine']['wall_ms']:.3f} ms/rollout wall, "
            f"{worker['engine']['cpu_ms']:.3f} ms CPU, steps {worker['engine']['steps']}"
            + (
                f"; sweep (default engine) {worker['sweep_default_engine']['cpu_ms']:.3f} ms CPU"
                if "sweep_default_engine" in worker
                else ""
            )
            + (
                f"; gradient/forward {worker['gradient']['ratio_cpu']:.2f} (CPU)"
                if "gradient" in worker
                else ""
            )
        )

    if cfg["devices_check"]:
        for devices in (1, 2):
            log(f"  sweep in a new process with {devices} host device(s), B = {batch}")
            worker = _subprocess_json(
                ["--device-worker", str(batch)],
                f"--xla_force_host_platform_device_count={devices}",
            )
            out[f"sweep_{devices}_devices"] = worker
            if "failed" not in worker:
                log(f"    {worker['wall_ms']:.3f} ms/rollout wall, {worker['cpu_ms']:.3f} ms CPU")
    results["profile"] = out
