"""Section `scaling`: `jaxsnake.sweep`'s cost per rollout per simulated second and per
step, and the working memory per rollout, over the link count N and the batch size B, with
fitted powers of N; then single rollouts of large robots (N up to 100 000)."""

from __future__ import annotations

import numpy as np

from benchmarks._util import log, power_law_exponent
from benchmarks.workload import (
    DEFAULT_CHUNK_SIZE,
    controller,
    draw_parameters,
    make_gait,
    make_robot,
    rollout_memory_bytes,
    timed_sweep,
)


def _scaling_t1(n: int, batch: int, budget_s: float) -> float:
    """A horizon that keeps a configuration near `budget_s` seconds of run time.

    From a rough cost model (CPU seconds per rollout per simulated second); the horizon is
    one of a few round values.
    """
    cost = (5e-4 if batch == 1 else 3e-4) * max(1.0, n / 10) ** 1.7
    t1 = budget_s / (batch * cost)
    for value in (10.0, 5.0, 2.0, 1.0, 0.5, 0.2, 0.1, 0.05):
        if t1 >= value:
            return value
    return 0.05


def _configurations(cfg):
    """(N, B) of the grid, then the large robots, one rollout each."""
    grid = [(n, batch) for n in cfg["scaling_n"] for batch in cfg["scaling_b"]]
    return grid + [(n, 1) for n in cfg.get("scaling_large_n", ())]


def run(cfg, results, cache):
    rows = []
    ctrl = controller()
    for n, batch in _configurations(cfg):
        t1 = _scaling_t1(n, batch, cfg["scaling_budget_s"])
        params = draw_parameters(batch)
        robot, gait = make_robot(n), make_gait(params)
        timing, trajectory = timed_sweep(robot, gait, ctrl, t1, repeats=2 if t1 * batch < 50 else 1)
        all_steps = np.asarray(trajectory.num_steps)
        # A chunk loops until its slowest rollout is done (per-rollout engine) or takes
        # the union of its rollouts' steps (shared engine): either way the cost per
        # step is per iteration of that loop, the largest step count.
        steps = int(all_steps.max())
        # Per rollout of one chunk of the sweep, as the engine integrates it.
        chunk = min(batch, DEFAULT_CHUNK_SIZE)
        memory = rollout_memory_bytes(robot, make_gait(params[:chunk]), ctrl, t1)
        row = {
            "n_links": n,
            "batch": batch,
            "t1": t1,
            "steps": steps,
            "steps_mean": float(all_steps.mean()),
            "compile_s": timing.compile_estimate,
            "wall_s": timing.wall_median,
            "cpu_s": timing.cpu_median,
            "wall_us_per_rollout_per_sim_s": 1e6 * timing.wall_median / (batch * t1),
            "cpu_us_per_rollout_per_sim_s": 1e6 * timing.cpu_median / (batch * t1),
            "cpu_us_per_rollout_step": 1e6 * timing.cpu_median / (batch * steps),
            "memory_mib_per_rollout": None if memory is None else memory / 2**20,
        }
        rows.append(row)
        log(
            f"    N={n:<4d} B={batch:<5d} t1={t1:<5g} steps {steps:<5d} "
            f"{row['cpu_us_per_rollout_per_sim_s']:10.1f} us CPU per rollout per sim s "
            f"(compile {row['compile_s']:.1f} s)"
            + ("" if memory is None else f", {memory / 2**20:.3g} MiB per rollout")
        )
    exponents = {}
    for batch in cfg["scaling_b"]:
        sel = [r for r in rows if r["batch"] == batch and r["n_links"] >= 10]
        if len(sel) >= 2:
            exponents[str(batch)] = {
                "per_sim_second": power_law_exponent(
                    [r["n_links"] for r in sel], [r["cpu_us_per_rollout_per_sim_s"] for r in sel]
                ),
                "per_step": power_law_exponent(
                    [r["n_links"] for r in sel], [r["cpu_us_per_rollout_step"] for r in sel]
                ),
            }
            with_memory = [r for r in sel if r["memory_mib_per_rollout"]]
            if len(with_memory) >= 2:
                exponents[str(batch)]["memory"] = power_law_exponent(
                    [r["n_links"] for r in with_memory],
                    [r["memory_mib_per_rollout"] for r in with_memory],
                )
    results["scaling"] = {
        "rows": rows,
        "exponent_in_N_for_N_ge_10": exponents,
        "note": "jaxsnake.sweep with its default chunk size; t1 is shortened for the large "
        "configurations (see t1); per simulated second, short horizons weigh the start-up "
        "transient (small steps from rest) more, so the cost per rollout per step is the "
        "cleaner measure of growth in N and B; the memory per rollout is the working memory "
        "(temporary buffers) of the compiled batch integration of one chunk of the sweep "
        "(at most the default chunk size of rollouts), from XLA's memory_analysis(), "
        "divided by the rollouts in it",
    }
