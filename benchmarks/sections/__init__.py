"""The sections of the throughput benchmark, one module each, in the order they run.

Every section is `run(cfg, results, cache)`: `cfg` is the run's sizes (`FULL` or `QUICK`
in `throughput.py`), `results` the JSON being written, to which the section adds its entry
under its name, and `cache` what later sections of the same run may read (jaxsnake's
final positions, the accuracy reference's). `benchmarks/README.md` says what each
measures.
"""

from benchmarks.sections import (
    coldstart,
    coulomb,
    exact_friction,
    gradient,
    jaxsnake_sweep,
    mujoco_baseline,
    mujoco_contact_baseline,
    numpy_baseline,
    profiling,
    scaling,
    vmap_baseline,
)

# Section name (as `--only` and the JSON key it) -> its `run`.
SECTIONS = {
    "jaxsnake": jaxsnake_sweep.run,
    "numpy": numpy_baseline.run,
    "mujoco": mujoco_baseline.run,
    "mujoco_contact": mujoco_contact_baseline.run,
    "vmap": vmap_baseline.run,
    "gradient": gradient.run,
    "coldstart": coldstart.run,
    "coulomb": coulomb.run,
    "exact_friction": exact_friction.run,
    "scaling": scaling.run,
    "profile": profiling.run,
}
