r"""G19C from random starts with a larger budget: does the gradient homotopy reach the
optimum when it is given the evaluations, and does CMA-ES?

`benchmarks/optimisation.py --problems coulomb` runs G19C (19 gait parameters on exact
Coulomb ground, mean net power at most 5 W) from 8 random starts at 80 gradient
evaluations and 2,640 CMA-ES rollouts a start; there no method came within 1 % of the best
known speed and no run's iterates settled. Here, from the same 8 starts (the same draws):

- ``homotopy``: SLSQP on banded ground (1 mm/s stick band, the power limit 0.5 % inside)
  for `BANDED` evaluations, then SLSQP on the exact ground for `EXACT` more from its best
  gait (`optimisation.run_banded`);
- ``cma-es``: CMA-ES with `CMA_GENERATIONS` generations of 12 (three times the budget of
  the shorter run), its mean at the start, step 0.25, the penalty and the batched
  evaluations of `optimisation.run_cma`.

The best known value is the best feasible speed of all these runs and of the shorter
benchmark's; each run's wall time and rollouts to within 1 % of it are reported (only
exact-ground evaluations count), with their median and worst over the starts. Compilation
is done before the timed runs. Writes `benchmarks/results/coulomb-budget.{json,md}`
(``--quick``: two starts, tiny budgets, ``coulomb-budget-quick.*``), atomically.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from benchmarks import optimisation  # noqa: E402
from benchmarks._util import (  # noqa: E402
    atomic_write_json,
    atomic_write_text,
    log,
    machine_info,
    markdown_table,
)

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
FULL = dict(starts=8, banded=160, exact=40, cma_generations=660)
QUICK = dict(starts=2, banded=3, exact=2, cma_generations=2)
PROBLEM = "G19C"
WITHIN = 0.01


def shorter_run_best() -> float | None:
    """The best known G19C speed of `optimisation.py --problems coulomb`'s last run."""
    path = os.path.join(RESULTS, "optimisation-coulomb.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)["results"][PROBLEM]["best_known"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a smoke-size run")
    args = parser.parse_args(argv)
    settings = QUICK if args.quick else FULL
    info = machine_info()
    log(f"machine: {info['cpu_model']} ({info['cpu_count']} CPUs); JAX {info['jax']}")
    started = time.perf_counter()
    optimisation.run_banded(PROBLEM, (2, 2))  # compile both stages once, untimed
    runs = []
    for k, start in enumerate(optimisation.draw_random_starts(PROBLEM, settings["starts"])):
        homotopy = optimisation.run_banded(
            PROBLEM, (settings["banded"], settings["exact"]), gait=start
        )
        cma = optimisation.run_cma(PROBLEM, settings["cma_generations"], k + 1, start=start)
        for run in (homotopy, cma):
            run["start"] = k
            run.pop("best_gait")
            runs.append(run)
            log(f"  start {k} {run['kind']:16s} best {run['best']} ({run['total_wall_s']:.1f} s)")
    values = [r["best"] for r in runs if r["best"] is not None]
    previous = shorter_run_best()
    best_known = max(values + ([previous] if previous is not None else []))
    for run in runs:
        run["rollouts_to_1pct"], run["wall_s_to_1pct"] = optimisation.within(
            run, (1 - WITHIN) * best_known
        )
    elapsed = time.perf_counter() - started

    rows, summary = [], {}
    for run in runs:
        rows.append(
            [
                run["start"],
                optimisation.method_label(run),
                "not reached" if run["wall_s_to_1pct"] is None else run["wall_s_to_1pct"],
                "not reached" if run["rollouts_to_1pct"] is None else run["rollouts_to_1pct"],
                None if run["best"] is None else f"{run['best']:.5f}",
                run["total_wall_s"],
            ]
        )
    for kind in ("gradient-banded", "cma-es"):
        mine = [r for r in runs if r["kind"] == kind]
        wall = [np.inf if r["wall_s_to_1pct"] is None else r["wall_s_to_1pct"] for r in mine]
        summary[kind] = {
            "reached": sum(r["wall_s_to_1pct"] is not None for r in mine),
            "starts": len(mine),
            "median_wall_s_to_1pct": float(np.median(wall)),
            "worst_wall_s_to_1pct": float(np.max(wall)),
            "rollouts_per_start": int(mine[0]["rollouts"][-1]),
        }

    def seconds(v):
        return "not reached" if not np.isfinite(v) else f"{v:.3g} s"

    lines = [
        f"- {optimisation.method_label(next(r for r in runs if r['kind'] == kind))}: "
        f"{s['reached']} of {s['starts']} starts within 1 % ({s['rollouts_per_start']} "
        f"rollouts a start); time to 1 % median {seconds(s['median_wall_s_to_1pct'])}, "
        f"worst {seconds(s['worst_wall_s_to_1pct'])}."
        for kind, s in summary.items()
    ]
    table = markdown_table(
        [
            "start",
            "method",
            "time to 1% (s)",
            "rollouts to 1%",
            "best feasible v (m/s)",
            "wall (s)",
        ],
        rows,
    )
    text = (
        f"# G19C from {settings['starts']} random starts with a larger budget"
        f"{' (quick)' if args.quick else ''}\n\n"
        f"Machine: {info['platform']}, {info['cpu_model']}, {info['cpus_usable']} of "
        f"{info['cpu_count']} CPUs usable, JAX "
        f"{info['jax']}, float64; one run after another in one process.\n\n"
        f"The starts of `optimisation.py --problems coulomb` (seed {optimisation.RANDOM_SEED}). "
        f"The homotopy: SLSQP {settings['banded']} evaluations on banded ground "
        f"(stick band {optimisation.BAND:g} m/s, limit {100 * optimisation.BAND_INSIDE:g} % "
        f"inside), then {settings['exact']} on the exact ground; CMA-ES: "
        f"{settings['cma_generations']} generations. Best known: {best_known:.5f} m/s (this "
        f"run's best and the shorter run's, {previous}). A gradient evaluation counts as one "
        f"rollout; only the exact ground's evaluations count as found.\n\n"
        f"{table}\n\n" + "\n".join(lines) + "\n"
    )
    stem = "coulomb-budget" + ("-quick" if args.quick else "")
    os.makedirs(RESULTS, exist_ok=True)
    atomic_write_text(os.path.join(RESULTS, f"{stem}.md"), text)
    atomic_write_json(
        os.path.join(RESULTS, f"{stem}.json"),
        {
            "machine": info,
            "settings": settings,
            "best_known": best_known,
            "shorter_run_best_known": previous,
            "elapsed_s": elapsed,
            "summary": summary,
            "runs": runs,
        },
    )
    print("\n" + text)
    log(f"wrote {os.path.join(RESULTS, stem)}.{{md,json}} in {elapsed:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
