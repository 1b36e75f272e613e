"""Section `jaxsnake`: `jaxsnake.sweep` on W with each of its engines, and the default
engine with its chunks cut in batch order; the final CM positions against a tight-tolerance
reference (Dopri8, rtol 1e-10, atol 1e-12) on a subset.

The other sections compare against the figures this one leaves in `results` and `cache`.
"""

from __future__ import annotations

import inspect
import time

import diffrax
import jax.numpy as jnp
import numpy as np

import jaxsnake
from benchmarks._util import log, per_rollout
from benchmarks.workload import (
    ACCURACY_TARGET,
    DEFAULT_CHUNK_SIZE,
    N_LINKS,
    REF_ATOL,
    REF_RTOL,
    T1,
    controller,
    default_solver_name,
    draw_parameters,
    final_positions,
    make_gait,
    make_robot,
    sweep_engines,
    timed_sweep,
)


def run(cfg, results, cache):
    batch = cfg["batch"]
    params = draw_parameters(batch)
    robot, gait, ctrl = make_robot(), make_gait(params), controller()
    ts = jnp.asarray([T1 / 2, T1])
    runs = [(engine, {} if engine is None else {"engine": engine}) for engine in sweep_engines()]
    if "group_by_timescale" in inspect.signature(jaxsnake.sweep).parameters:
        # The default engine with the chunks cut in batch order instead of by gait rate.
        default, kwargs = runs[0]
        runs.insert(
            1, (f"{default or 'default'}, batch order", {**kwargs, "group_by_timescale": False})
        )
    engines = {}
    for engine, kwargs in runs:
        log(f"  jaxsnake.sweep on W, B={batch}, default chunk size, engine {engine or 'default'}")
        t_engine, tr = timed_sweep(robot, gait, ctrl, T1, ts=ts, repeats=cfg["repeats"], **kwargs)
        engines[engine] = (t_engine, tr)
        steps_e = np.asarray(tr.num_steps)
        log(
            f"    {1e3 * t_engine.wall_median / batch:.3f} ms/rollout wall, "
            f"{1e3 * t_engine.cpu_median / batch:.3f} ms CPU, compile "
            f"{t_engine.compile_estimate:.1f} s, steps mean {steps_e.mean():.0f} max {steps_e.max()}"
        )
    default_engine = next(iter(engines))
    timing, trajectory = engines[default_engine]
    x = np.asarray(trajectory.x)
    positions = x[:, :, N_LINKS : N_LINKS + 2]
    cache["jaxsnake_positions"] = positions  # (B, 2, 2): at t1/2 and t1
    success = np.asarray(trajectory.success)
    steps = np.asarray(trajectory.num_steps)
    variants = {}
    for engine, (t_engine, tr) in engines.items():
        p_engine = np.asarray(tr.x)[:, -1, N_LINKS : N_LINKS + 2]
        variants[str(engine)] = {
            **per_rollout(t_engine, batch),
            "steps_mean": float(np.mean(np.asarray(tr.num_steps))),
            "steps_max": int(np.max(np.asarray(tr.num_steps))),
            "max_difference_from_default_m": float(
                np.linalg.norm(p_engine - positions[:, -1], axis=1).max()
            ),
        }

    subset = min(cfg["ref_subset"], batch)
    log(f"  tight reference (Dopri8, rtol {REF_RTOL:g}, atol {REF_ATOL:g}) on {subset} rollouts")
    t = time.perf_counter()
    reference = jaxsnake.sweep(
        robot,
        make_gait(params[:subset]),
        ctrl,
        T1,
        solver=diffrax.Dopri8(),
        rtol=REF_RTOL,
        atol=REF_ATOL,
        max_steps=2**18,
    )
    reference_s = time.perf_counter() - t
    ref_positions = final_positions(reference)
    error = np.linalg.norm(positions[:subset, -1] - ref_positions, axis=1)
    cache["reference_positions"] = ref_positions
    out = {
        "batch": batch,
        "chunk_size": min(DEFAULT_CHUNK_SIZE, batch),
        "solver": f"{default_solver_name()} (default)",
        "engine": default_engine,
        **per_rollout(timing, batch),
        "steps_mean": float(steps.mean()),
        "steps_max": int(steps.max()),
        "engines": variants,
        "all_succeeded": bool(success.all()),
        "accuracy": {
            "subset": subset,
            "max_error_m": float(error.max()),
            "median_error_m": float(np.median(error)),
            "target_m": ACCURACY_TARGET,
            "met": bool(error.max() <= ACCURACY_TARGET),
            "reference_s": reference_s,
            "reference_steps_max": int(np.max(np.asarray(reference.num_steps))),
        },
        "mean_final_x_m": float(positions[:, -1, 0].mean()),
    }
    log(f"    max error against the reference {out['accuracy']['max_error_m']:.2e} m")
    results["jaxsnake"] = out
