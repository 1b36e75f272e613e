"""Section `numpy`: baseline 1, the closed loop in NumPy (`baselines/numpy_scipy.py`)
integrated by `scipy.integrate.solve_ivp` (RK45, W's tolerances), one rollout at a time, on
a subset of W; its agreement with jaxsnake's final positions."""

from __future__ import annotations

import time

import numpy as np

from benchmarks._util import log
from benchmarks.workload import (
    ATOL,
    CN,
    CT,
    HALF_LENGTH,
    KD,
    KP,
    MASS,
    N_LINKS,
    RTOL,
    T1,
    draw_parameters,
)


def run(cfg, results, cache):
    from benchmarks.baselines import numpy_scipy

    subset = cfg["numpy_subset"]
    params = draw_parameters(subset)
    rollouts = [
        numpy_scipy.Rollout(N_LINKS, HALF_LENGTH, MASS, *row, kp=KP, kd=KD, ct=CT, cn=CN)
        for row in params
    ]
    log(f"  NumPy + solve_ivp(RK45), {subset} rollouts one after another")
    numpy_scipy.simulate(rollouts[0], 0.1)  # warm-up: imports, caches
    wall, cpu, finals, nfev = [], [], [], []
    for r in rollouts:
        w0, c0 = time.perf_counter(), time.process_time()
        result = numpy_scipy.simulate(r, T1, rtol=RTOL, atol=ATOL)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
        finals.append(result.y[N_LINKS : N_LINKS + 2, -1])
        nfev.append(result.nfev)
    finals = np.asarray(finals)
    out = {
        "subset": subset,
        "wall_ms": 1e3 * float(np.mean(wall)),
        "cpu_ms": 1e3 * float(np.mean(cpu)),
        "wall_s": wall,
        "cpu_s": cpu,
        "mean_rhs_evaluations": float(np.mean(nfev)),
        "us_per_rhs_evaluation": 1e6 * float(np.sum(cpu) / np.sum(nfev)),
    }
    jax_positions = cache.get("jaxsnake_positions")
    if jax_positions is not None and jax_positions.shape[0] >= subset:
        diff = np.linalg.norm(finals - jax_positions[:subset, -1], axis=1)
        out["max_difference_from_jaxsnake_m"] = float(diff.max())
    ref = cache.get("reference_positions")
    if ref is not None:
        k = min(subset, ref.shape[0])
        out["max_error_vs_reference_m"] = float(np.linalg.norm(finals[:k] - ref[:k], axis=1).max())
    log(
        f"    {out['wall_ms']:.1f} ms/rollout wall, {out['cpu_ms']:.1f} ms CPU, "
        f"{out['mean_rhs_evaluations']:.0f} RHS evaluations, "
        f"max |p - p_jaxsnake| = {out.get('max_difference_from_jaxsnake_m', float('nan')):.2e} m"
    )
    results["numpy"] = out
