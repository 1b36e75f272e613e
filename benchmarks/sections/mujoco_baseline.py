"""Section `mujoco`: baseline 2, the chain in MuJoCo (`baselines/mujoco_chain.py`) with
`mujoco.rollout` on 2 threads: the largest stable time step, the largest within 1 % of a
fine-step run, throughput at both, and qualitative agreement of the motion with jaxsnake."""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxsnake
from benchmarks._util import log
from benchmarks.workload import (
    CN,
    CT,
    HALF_LENGTH,
    MASS,
    N_LINKS,
    T1,
    controller,
    draw_parameters,
    make_robot,
)


def _normal_speed() -> float:
    """RMS link-frame normal speed of a mid-range W rollout over its second half (m/s)."""
    robot = make_robot()
    gait = jaxsnake.LateralUndulation(0.4, 2.0, 0.6)
    ts = jnp.linspace(T1 / 2, T1, 501)
    trajectory = jaxsnake.simulate(robot, gait, controller(), T1, ts=ts)
    x_dot, y_dot = jax.vmap(lambda x: jaxsnake.link_velocities(robot, x))(trajectory.x)
    theta = trajectory.x[:, :N_LINKS]
    v_n = -jnp.sin(theta) * x_dot + jnp.cos(theta) * y_dot
    return float(jnp.sqrt(jnp.mean(v_n**2)))


def run(cfg, results, cache):
    import mujoco

    from benchmarks.baselines import mujoco_chain
    from benchmarks.baselines._mujoco_snake import compare_motion, search_timestep

    v_star = _normal_speed()
    base = mujoco_chain.ChainSpec(
        n_links=N_LINKS, half_length=HALF_LENGTH, mass=MASS, ct=CT, cn=CN, normal_speed=v_star
    )
    probe = cfg["mujoco_probe"]
    params = draw_parameters(max(probe, cfg["mujoco_batch"], cfg["mujoco_accurate_batch"]))
    pp = params[:probe]
    times = (T1 / 2, T1)

    def run(dt, rows, nthread=2):
        spec = dataclasses.replace(base, timestep=dt)
        return mujoco_chain.run(spec, *rows.T, T1, times=times, nthread=nthread)

    dt_ref = 0.001
    log(f"  MuJoCo {mujoco.__version__}: reference dt = {dt_ref} s on {probe} probe rollouts")
    ref = run(dt_ref, pp)
    candidates = (0.05, 0.04, 0.03, 0.025, 0.02, 0.015, 0.01, 0.005, 0.0025)
    table, dt_stable, dt_accurate = search_timestep(
        lambda dt: run(dt, pp), candidates, ref, log=log
    )
    dt_stable = min(candidates) if dt_stable is None else dt_stable
    dt_accurate = dt_ref if dt_accurate is None else dt_accurate

    model = mujoco_chain.build_model(dataclasses.replace(base, timestep=dt_stable))
    timings = {}
    for label, dt, batch in (
        ("largest_stable_dt", dt_stable, cfg["mujoco_batch"]),
        ("one_percent_dt", dt_accurate, cfg["mujoco_accurate_batch"]),
    ):
        rows = params[:batch]
        log(f"  timing {label}: dt = {dt} s, B = {batch}, nthread = 2")
        repeats = cfg["repeats"] if batch * T1 / dt <= 2e6 else 1
        walls, cpus, last = [], [], None
        run(dt, rows[: min(8, batch)])  # warm-up
        for _ in range(repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            last = run(dt, rows)
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
        unstable = int(np.sum(~last["finite"] | (last["max_speed"] > 3 * np.max(ref["max_speed"]))))
        timings[label] = {
            "dt": dt,
            "batch": batch,
            "nstep": last["nstep"],
            "wall_ms": 1e3 * float(np.median(walls)) / batch,
            "cpu_ms": 1e3 * float(np.median(cpus)) / batch,
            "rollout_only_wall_ms": 1e3 * last["rollout_s"] / batch,
            "control_build_wall_ms": 1e3 * last["control_s"] / batch,
            "wall_s": walls,
            "cpu_s": cpus,
            "unstable_rollouts": unstable,
            "us_per_step_cpu": 1e6 * float(np.median(cpus)) / batch / last["nstep"],
        }
        log(
            f"    {timings[label]['wall_ms']:.3f} ms/rollout wall, "
            f"{timings[label]['cpu_ms']:.3f} ms CPU, unstable rollouts: {unstable}"
        )
        if label == "largest_stable_dt":
            stable_run = last
            # The same on one thread: how much the second thread buys.
            rows1 = rows[: min(batch, 256)]
            w0, c0 = time.perf_counter(), time.process_time()
            run(dt, rows1, nthread=1)
            timings[label]["one_thread_wall_ms"] = 1e3 * (time.perf_counter() - w0) / len(rows1)
            timings[label]["one_thread_cpu_ms"] = 1e3 * (time.process_time() - c0) / len(rows1)

    # Qualitative comparison with jaxsnake: forward speed over the second half.
    jax_positions = cache.get("jaxsnake_positions")
    comparison = None
    if jax_positions is not None and jax_positions.shape[0] >= probe:
        comparison = {
            label: compare_motion(jax_positions[:probe], out["positions"][:probe], T1)
            for label, out in (("reference_dt", ref), ("largest_stable_dt", stable_run))
        }
        v_jax = (jax_positions[:probe, 1, 0] - jax_positions[:probe, 0, 0]) / (T1 / 2)
        comparison["jaxsnake_mean_forward_speed_m_s"] = float(np.mean(v_jax))
    results["mujoco"] = {
        "mujoco_version": mujoco.__version__,
        "model": {
            "n_links": N_LINKS,
            "integrator": base.integrator,
            "kp_N_m_per_rad": base.kp,
            "kv_N_m_s_per_rad": base.kv,
            "normal_speed_v_star_m_s": v_star,
            "density": base.fluid_parameters()[0],
            "viscosity": base.fluid_parameters()[1],
            "nthread": 2,
        },
        "reference_dt": dt_ref,
        "dt_search": table,
        "largest_stable_dt": dt_stable,
        "largest_one_percent_dt": dt_accurate,
        "timings": timings,
        "comparison_with_jaxsnake": comparison,
        "model_nq": int(model.nq),
    }
