"""Section `coulomb`: smoothed Coulomb friction on W with the default solver and engine,
with the other engine, and with an implicit solver (Kvaerno5, one rollout at a time), against
the viscous case, with the error against a tight-tolerance reference."""

from __future__ import annotations

import time

import diffrax
import numpy as np

import jaxsnake
from benchmarks._util import log, measure, per_rollout
from benchmarks.workload import (
    ACCURACY_TARGET,
    ATOL,
    REF_ATOL,
    REF_RTOL,
    RTOL,
    T1,
    controller,
    coulomb_friction,
    draw_parameters,
    final_positions,
    make_gait,
    make_robot,
    sweep_engines,
    timed_sweep,
)


def run(cfg, results, cache):
    batch, n_ref, n_implicit = cfg["coulomb_batch"], cfg["coulomb_ref"], cfg["coulomb_implicit"]
    t1 = cfg["coulomb_t1"]
    params = draw_parameters(batch)
    robot = make_robot(friction=coulomb_friction())
    ctrl = controller()
    default = jaxsnake.default_solver(robot, ctrl)
    out = {
        "batch": batch,
        "t1": t1,
        "friction": "CoulombFriction(mu_t=0.1, mu_n=1, smoothing=1e-3)",
    }

    def sweep(rows, horizon, **kwargs):
        return jaxsnake.sweep(
            robot, make_gait(params[:rows]), ctrl, horizon, rtol=RTOL, atol=ATOL, **kwargs
        )

    log(f"  viscous W on the same {batch} rollouts, t1 = {t1} s (default solver)")
    t_visc, _ = timed_sweep(make_robot(), make_gait(params), ctrl, t1, repeats=cfg["repeats"])
    out["viscous"] = per_rollout(t_visc, batch)

    log(f"  tight reference (Tsit5, rtol {REF_RTOL:g}, atol {REF_ATOL:g}) on {n_ref} rollouts")
    t = time.perf_counter()
    reference = jaxsnake.sweep(
        robot, make_gait(params[:n_ref]), ctrl, t1,
        solver=diffrax.Tsit5(), rtol=REF_RTOL, atol=REF_ATOL, max_steps=2**22,
    )  # fmt: skip
    out["reference_s"] = time.perf_counter() - t
    ref_positions = final_positions(reference)
    out["reference_steps"] = int(np.max(np.asarray(reference.num_steps)))

    other_engine = [e for e in sweep_engines() if e is not None][1:]
    variants = [
        # The default: the solver of `jaxsnake.default_solver` on the default engine.
        ("default_solver", None, batch, 2**21, {}),
        # An implicit solver integrates each rollout alone: time a few of them.
        ("implicit", diffrax.Kvaerno5(), n_implicit, None, {}),
    ]
    if other_engine:
        variants.append(("other_engine", None, batch, 2**21, {"engine": other_engine[0]}))
    for label, solver, rows, max_steps, engine in variants:
        name = type(default if solver is None else solver).__name__
        log(f"  Coulomb, {label} ({name}), B = {rows}, t1 = {t1} s")
        kwargs = dict(solver=solver, max_steps=max_steps, **engine)
        timing, trajectory = measure(
            lambda rows=rows, kwargs=kwargs: sweep(rows, t1, **kwargs),
            # Compile on a short horizon (same shapes), then time the full one.
            warmup_fn=lambda rows=rows, kwargs=kwargs: sweep(rows, 0.05, **kwargs),
            repeats=1 if label == "implicit" else max(1, cfg["repeats"] - 1),
        )
        positions = final_positions(trajectory)
        k = min(n_ref, rows)
        error = np.linalg.norm(positions[:k] - ref_positions[:k], axis=1)
        entry = {
            "solver": name,
            "engine": (
                "per_rollout"
                if label == "implicit"
                else engine.get("engine", sweep_engines()[0] or "default")
            ),
            "batch": rows,
            **per_rollout(timing, rows),
            "steps_max": int(np.max(np.asarray(trajectory.num_steps))),
            "steps_mean": float(np.mean(np.asarray(trajectory.num_steps))),
            "all_succeeded": bool(np.asarray(trajectory.success).all()),
            "max_error_vs_reference_m": float(np.nanmax(error)),
            "error_checked_on": k,
        }
        entry["cost_ratio_to_viscous_cpu"] = entry["cpu_ms"] / out["viscous"]["cpu_ms"]
        entry["cost_ratio_to_viscous_wall"] = entry["wall_ms"] / out["viscous"]["wall_ms"]
        if "jaxsnake" in results and t1 == T1:
            entry["cost_ratio_to_W_cpu"] = entry["cpu_ms"] / results["jaxsnake"]["cpu_ms"]
        entry["met"] = bool(
            entry["cost_ratio_to_viscous_cpu"] <= 10
            and entry["max_error_vs_reference_m"] <= ACCURACY_TARGET
        )
        out[label] = entry
        log(
            f"    {entry['wall_ms']:.2f} ms/rollout wall, {entry['cpu_ms']:.2f} ms CPU "
            f"({entry['cost_ratio_to_viscous_cpu']:.1f}x viscous), steps max {entry['steps_max']}, "
            f"max error {entry['max_error_vs_reference_m']:.1e} m, compile {entry['compile_s']:.1f} s"
        )
    results["coulomb"] = out
