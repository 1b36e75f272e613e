"""Section `mujoco_contact`: the Coulomb workload WC (W with the anisotropic Coulomb law
(2.17)–(2.19), mu_t = 0.1, mu_n = 1) through `jaxsnake.sweep`, against its MuJoCo peer, the
chain resting on a ground plane with anisotropic contact friction
(`baselines/mujoco_contact.py`), rolled out with `mujoco.rollout` on 2 threads.

MuJoCo's step is the largest whose final CM positions are within 1 % of its own
fine-step (0.5 ms) run on probe rollouts; it is timed there on the batch that jaxsnake
runs, and its motion is compared with jaxsnake's on the same gaits, at that step and at
the fine step. The choices the baseline does not make are timed and compared beside it on
the probe rollouts at the same step: MuJoCo's default pyramidal cone, the CG solver at a
looser tolerance, and capsules as long as the links. The chain's height and the contacts'
normal loads over a rollout say how far they are from the book's constant weight per link.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from benchmarks._util import log, per_rollout
from benchmarks.workload import (
    HALF_LENGTH,
    KD,
    KP,
    MASS,
    N_LINKS,
    controller,
    draw_parameters,
    make_gait,
    make_robot,
    timed_sweep,
    wc_friction,
)

REFERENCE_DT = 0.0005
CANDIDATE_DTS = (0.02, 0.015, 0.01, 0.008, 0.006, 0.005, 0.004, 0.003, 0.0025, 0.002, 0.0015, 0.001)
TOLERANCE = 0.01
TARGET_RATIO = 20.0  # jaxsnake >= 20x faster per rollout (wall)
# The choices the baseline does not make: MuJoCo's default cone; the CG solver at a looser
# tolerance (as accurate here, and faster); capsules as long as the links.
VARIANTS = (
    ("baseline", {}),
    ("pyramidal_cone", {"cone": "pyramidal"}),
    ("cg_solver_tolerance_1e-6", {"solver": "CG", "tolerance": 1e-6}),
    ("link_length_contact_capsules", {"contact_half_length": HALF_LENGTH}),
)


def _jaxsnake(cfg, params, t1, friction):
    """`jaxsnake.sweep` on WC: per-rollout timing and the CM positions at t1/2 and t1."""
    robot = make_robot(friction=friction)
    log(f"  jaxsnake.sweep on WC ({_friction_label(friction)}), B = {len(params)}, t1 = {t1} s")
    timing, trajectory = timed_sweep(
        robot, make_gait(params), controller(), t1,
        ts=np.asarray([t1 / 2, t1]), repeats=cfg["repeats"], max_steps=2**21,
    )  # fmt: skip
    steps = np.asarray(trajectory.num_steps)
    out = {
        "batch": len(params),
        **per_rollout(timing, len(params)),
        "steps_mean": float(steps.mean()),
        "steps_max": int(steps.max()),
        "all_succeeded": bool(np.asarray(trajectory.success).all()),
    }
    log(
        f"    {out['wall_ms']:.2f} ms/rollout wall, {out['cpu_ms']:.2f} ms CPU, compile "
        f"{out['compile_s']:.1f} s, steps mean {out['steps_mean']:.0f} max {out['steps_max']}"
    )
    return out, np.asarray(trajectory.x)[:, :, N_LINKS : N_LINKS + 2]


def _friction_label(friction) -> str:
    smoothing = friction.smoothing
    return "exact" if smoothing is None else f"smoothing {float(smoothing):g} m/s"


def run(cfg, results, cache):
    import mujoco

    from benchmarks.baselines import mujoco_contact
    from benchmarks.baselines._mujoco_snake import compare_motion, search_timestep

    t1 = cfg["mujoco_contact_t1"]
    probe, batch = cfg["mujoco_contact_probe"], cfg["mujoco_contact_batch"]
    if batch < probe:
        raise ValueError(
            f"mujoco_contact_batch ({batch}) must be at least mujoco_contact_probe ({probe}): "
            "the probe rollouts are the batch's first rows"
        )
    params = draw_parameters(batch)
    friction = wc_friction()
    jx, jax_positions = _jaxsnake(cfg, params, t1, friction)

    base = mujoco_contact.ContactSpec(
        n_links=N_LINKS, half_length=HALF_LENGTH, mass=MASS, mu_t=float(friction.mu_t),
        mu_n=float(friction.mu_n), g=float(friction.g), error_gains=(KP, KD),
    )  # fmt: skip
    pp = params[:probe]
    times = (t1 / 2, t1)

    def run_mujoco(dt, rows, nthread=2, **changes):
        spec = dataclasses.replace(base, timestep=dt, **changes)
        return mujoco_contact.run(spec, *rows.T, t1, times=times, nthread=nthread)

    log(
        f"  MuJoCo {mujoco.__version__} on a plane ({base.cone} cone): reference dt = "
        f"{REFERENCE_DT} s on {probe} probe rollouts, t1 = {t1} s"
    )
    ref = run_mujoco(REFERENCE_DT, pp)
    table, dt_stable, dt_accurate = search_timestep(
        lambda dt: run_mujoco(dt, pp), CANDIDATE_DTS, ref, tolerance=TOLERANCE, log=log
    )
    dt = REFERENCE_DT if dt_accurate is None else dt_accurate

    rows = params[:batch]
    log(f"  timing MuJoCo at dt = {dt} s (largest within 1 %), B = {batch}, nthread = 2")
    run_mujoco(dt, rows[: min(8, batch)])  # warm-up
    walls, cpus, last = [], [], None
    for _ in range(cfg["repeats"]):
        w0, c0 = time.perf_counter(), time.process_time()
        last = run_mujoco(dt, rows)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    unstable = int(np.sum(~last["finite"] | (last["max_speed"] > 3 * np.max(ref["max_speed"]))))
    timing = {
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
        "height_min_m": float(np.min(last["height_min"])),
        "height_max_m": float(np.max(last["height_max"])),
    }
    timing["jaxsnake_speedup_wall"] = timing["wall_ms"] / jx["wall_ms"]
    timing["jaxsnake_speedup_cpu"] = timing["cpu_ms"] / jx["cpu_ms"]
    timing["target_met"] = bool(timing["jaxsnake_speedup_wall"] >= TARGET_RATIO)
    log(
        f"    {timing['wall_ms']:.2f} ms/rollout wall, {timing['cpu_ms']:.2f} ms CPU "
        f"({timing['us_per_step_cpu']:.1f} µs CPU/step); jaxsnake faster by "
        f"{timing['jaxsnake_speedup_wall']:.2f}x wall, {timing['jaxsnake_speedup_cpu']:.2f}x CPU; "
        f"height in [{timing['height_min_m']:.1e}, {timing['height_max_m']:.1e}] m"
    )

    # The probe rollouts are the batch's first rows.
    at_dt = {"positions": last["positions"][:probe]}
    comparison = {
        label: compare_motion(jax_positions[:probe], out["positions"], t1)
        for label, out in (("reference_dt", ref), ("one_percent_dt", at_dt))
    }
    # The choices the baseline does not make, each timed on the probe rollouts at the same
    # step beside the baseline itself.
    log(f"  variants on the {probe} probe rollouts at dt = {dt} s")
    variants = {}
    for label, changes in VARIANTS:
        w0, c0 = time.perf_counter(), time.process_time()
        out = run_mujoco(dt, pp, **changes)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        moved = np.linalg.norm(out["positions"][:, -1] - at_dt["positions"][:, -1], axis=1)
        variants[label] = {
            "changes": changes,
            "wall_ms": 1e3 * wall / probe,
            "cpu_ms": 1e3 * cpu / probe,
            "unstable_rollouts": int(np.sum(~out["finite"])),
            "max_final_position_change_m": float(moved.max()),
        }
        if label != "baseline":
            comparison[label] = compare_motion(jax_positions[:probe], out["positions"], t1)
    for label, v in variants.items():
        base_probe = variants["baseline"]
        v["cost_over_baseline_cpu"] = v["cpu_ms"] / base_probe["cpu_ms"]
        v["cost_over_baseline_wall"] = v["wall_ms"] / base_probe["wall_ms"]
        # Per rollout on the batch and against jaxsnake, scaled from the baseline's figures.
        v["scaled_wall_ms"] = timing["wall_ms"] * v["cost_over_baseline_wall"]
        v["scaled_cpu_ms"] = timing["cpu_ms"] * v["cost_over_baseline_cpu"]
        v["jaxsnake_speedup_wall"] = v["scaled_wall_ms"] / jx["wall_ms"]
        v["jaxsnake_speedup_cpu"] = v["scaled_cpu_ms"] / jx["cpu_ms"]
        if label != "baseline":
            log(
                f"    {label}: {v['cost_over_baseline_cpu']:.2f}x the baseline's CPU time, "
                f"forward speed ratio to jaxsnake median "
                f"{comparison[label]['speed_ratio_median']:.2f}, final positions moved up to "
                f"{v['max_final_position_change_m']:.3f} m"
            )
    v_jax = (jax_positions[:probe, 1, 0] - jax_positions[:probe, 0, 0]) / (t1 / 2)
    comparison["jaxsnake_mean_forward_speed_m_s"] = float(np.mean(v_jax))
    v_mj = (at_dt["positions"][:, 1, 0] - at_dt["positions"][:, 0, 0]) / (t1 / 2)
    comparison["mujoco_mean_forward_speed_m_s"] = float(np.mean(v_mj))
    c = comparison["one_percent_dt"]
    log(
        f"  motion against jaxsnake (probe rollouts, dt = {dt} s): forward speed ratio median "
        f"{c['speed_ratio_median']:.2f} [{c['speed_ratio_min']:.2f}, {c['speed_ratio_max']:.2f}], "
        f"same direction {c['same_direction_all']}, "
        f"min cos {c['min_cos_angle_between_displacements']:.3f}"
    )

    loads = mujoco_contact.load_statistics(dataclasses.replace(base, timestep=dt), pp[0], t1)
    log(
        f"  loads over a rollout: total / N m g in [{loads['total_over_weight_min']:.2f}, "
        f"{loads['total_over_weight_max']:.2f}] (mean {loads['total_over_weight_mean']:.3f}), "
        f"per link / m g up to {loads['link_over_weight_max']:.2f}"
    )
    results["mujoco_contact"] = {
        "mujoco_version": mujoco.__version__,
        "t1": t1,
        "friction": {
            "mu_t": float(friction.mu_t),
            "mu_n": float(friction.mu_n),
            "g": float(friction.g),
            "jaxsnake_smoothing_m_s": (
                None if friction.smoothing is None else float(friction.smoothing)
            ),
        },
        "jaxsnake": jx,
        "model": {
            "n_links": N_LINKS,
            "cone": base.cone,
            "solver": f"{base.solver} (default), tolerance {base.tolerance:g} (default)",
            "impratio": base.impratio,
            "solref": "0.02 1 (default)",
            "integrator": base.integrator,
            "kp_N_m_per_rad": base.kp,
            "kv_N_m_s_per_rad": base.kv,
            "commanded_motion_gains": list(base.error_gains),
            "contact_half_length_m": base.contact_half_length,
            "capsule_radius_m": base.capsule_radius,
            "nthread": 2,
            "nq": int(ref["qpos"].shape[1]),
        },
        "reference_dt": REFERENCE_DT,
        "tolerance": TOLERANCE,
        "dt_search": table,
        "largest_stable_dt": dt_stable,
        "largest_one_percent_dt": dt_accurate,
        "timing": timing,
        "target_ratio": TARGET_RATIO,
        "variants": variants,
        "comparison_with_jaxsnake": comparison,
        "loads": loads,
    }
