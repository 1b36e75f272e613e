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

The best known value is the best feasible speed of all these runs and the shorter
benchmark's best known (which counts G3C's best gait as G19C's); each run's wall time and
rollouts to within 1 % of it are reported (only exact-ground evaluations count), with
their median and worst over the starts. Compilation
is done before the timed runs. Writes `benchmarks/results/coulomb-budget.{json,md}`
(``--quick``: two starts, tiny budgets, ``coulomb-budget-quick.*``; ``--report``: the
times to 1 % again from the JSON's histories, against the shorter benchmark's present best
known, and the Markdown), atomically.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

from benchmarks import optimisation  # noqa: E402
from benchmarks._util import atomic_write_json, atomic_write_text, log, machine_info  # noqa: E402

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


def score(runs) -> tuple[float, float | None]:
    """The best known value, over `runs` and the shorter run's best known, and each run's
    rollouts and wall time to within `WITHIN` of it (from its history) and settling test,
    set in place. **Returns:** `(best_known, the shorter run's best known or None)`."""
    values = [r["best"] for r in runs if r["best"] is not None]
    previous = shorter_run_best()
    best_known = max(values + ([previous] if previous is not None else []))
    for run in runs:
        run["rollouts_to_1pct"], run["wall_s_to_1pct"] = optimisation.within(
            run, (1 - WITHIN) * best_known
        )
        run.update(optimisation.settling(run))
    return best_known, previous


def report(data: dict, quick: bool) -> str:
    """The Markdown of a run (`data` as written to the JSON): the random-start section of
    `optimisation.py`, with its summary and settling test, over these runs."""
    settings, info = data["settings"], data["machine"]
    section = optimisation.random_starts_section(
        PROBLEM,
        {
            "random_starts": {
                "count": settings["starts"],
                "seed": optimisation.RANDOM_SEED,
                "banded_steps": (settings["banded"], settings["exact"]),
                "cma_generations": settings["cma_generations"],
                "cma_sigma": optimisation.CMA_SIGMA,
                "settle_fraction": optimisation.SETTLE_FRACTION,
                "settle_tolerance": optimisation.SETTLE_TOLERANCE,
                "summary": data["summary"],
                "runs": data["runs"],
            }
        },
        budgets="this file's budgets",
    )
    return (
        f"# G19C from {settings['starts']} random starts with a larger budget"
        f"{' (quick)' if quick else ''}\n\n"
        f"Machine: {info['platform']}, {info['cpu_model']}, {info['cpus_usable']} of "
        f"{info['cpu_count']} CPUs usable, JAX {info['jax']}, float64; one run after another "
        "in one process.\n\n"
        f"The homotopy: SLSQP on banded ground (stick band {optimisation.BAND:g} m/s, the "
        f"limit {100 * optimisation.BAND_INSIDE:g} % inside), then on the exact ground. Best "
        f"known: {data['best_known']:.5f} m/s, the best of this run and of the shorter run "
        f"({data['shorter_run_best_known']}). A gradient evaluation counts as one rollout; "
        "only the exact ground's evaluations count as found.\n\n"
        + section.split("\n", 2)[2]  # the section without its heading
        + "\n"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a smoke-size run")
    parser.add_argument(
        "--report",
        action="store_true",
        help="the times to 1 %% and the Markdown again from the JSON of the last run",
    )
    args = parser.parse_args(argv)
    stem = "coulomb-budget" + ("-quick" if args.quick else "")
    if args.report:
        with open(os.path.join(RESULTS, f"{stem}.json")) as file:
            data = json.load(file)
        # Against the shorter run's present best known (which counts G3C's best gait).
        data["best_known"], data["shorter_run_best_known"] = score(data["runs"])
        data["summary"] = optimisation.summarise_random_starts(data["runs"])
        atomic_write_json(os.path.join(RESULTS, f"{stem}.json"), data)
        atomic_write_text(os.path.join(RESULTS, f"{stem}.md"), report(data, args.quick))
        return 0
    settings = QUICK if args.quick else FULL
    info = machine_info()
    log(f"machine: {info['cpu_model']} ({info['cpus_usable']} CPUs usable); JAX {info['jax']}")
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
    best_known, previous = score(runs)
    data = {
        "machine": info,
        "settings": settings,
        "best_known": best_known,
        "shorter_run_best_known": previous,
        "elapsed_s": time.perf_counter() - started,
        "summary": optimisation.summarise_random_starts(runs),
        "runs": runs,
    }
    os.makedirs(RESULTS, exist_ok=True)
    atomic_write_json(os.path.join(RESULTS, f"{stem}.json"), data)
    text = report(data, args.quick)
    atomic_write_text(os.path.join(RESULTS, f"{stem}.md"), text)
    print("\n" + text)
    log(f"wrote {os.path.join(RESULTS, stem)}.{{md,json}} in {data['elapsed_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
