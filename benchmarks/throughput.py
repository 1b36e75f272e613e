r"""Throughput of `jaxsnake.sweep` against the programs one would otherwise write.

The workload W: N = 10 links (l = 0.07 m, m = 1 kg), viscous friction c_t = 1, c_n = 10,
`LinearisingPD(kp=20, kd=5)`, lateral undulation with amplitude ~ U(0.2, 0.6),
angular frequency ~ U(1, 3) and phase shift ~ U(0.3, 0.9) drawn per rollout (fixed seed),
from rest, t1 = 10 s, rtol = 1e-6, atol = 1e-8, float64, B = 2048 rollouts.

Sections (``--only NAME``):

- ``jaxsnake``: `jaxsnake.sweep` on W; accuracy of the final CM positions against a
  tight-tolerance reference (Dopri8, rtol 1e-10, atol 1e-12) on a subset.
- ``numpy``: the same closed loop in NumPy + `scipy.integrate.solve_ivp` (RK45), one
  rollout at a time, on a subset; agreement with jaxsnake.
- ``mujoco``: the MuJoCo chain (`benchmarks/baselines/mujoco_chain.py`) with
  `mujoco.rollout` on 2 threads: the largest stable time step, the largest within 1 % of a
  fine-step run, throughput at both, and qualitative agreement of the motion.
- ``mujoco_contact``: W with exact Coulomb friction (WC) through `jaxsnake.sweep`, against
  the MuJoCo chain resting on a ground plane with anisotropic contact friction
  (`benchmarks/baselines/mujoco_contact.py`): the largest step within 1 % of a fine-step
  run, throughput there, and the motion against jaxsnake's.
- ``vmap``: `jax.jit(jax.vmap(jaxsnake.simulate))`.
- ``gradient``: reverse-mode gradient of the batch's mean forward velocity with respect
  to every gait parameter, against the forward evaluation.
- ``coldstart``: `jaxsnake demo` from a new process, compilation included.
- ``exact_friction``: WC and WD (W with exact Coulomb and exact directional Coulomb
  friction) through `jaxsnake.sweep` and its default `MoreauTimeStepping`, against W on
  the same rollouts, with each rollout's average forward velocity against the eps -> 0
  limit of the smoothed law, and WC's gradient against its forward pass.
- ``coulomb``: smoothed Coulomb friction on W with the default solver and engine, with the
  other engine, and with an implicit solver (Kvaerno5, one rollout at a time).
- ``scaling``: cost per rollout per simulated second and memory per rollout over N and B.
- ``profile``: where the time goes (vector-field cost, sin/cos, step counts, devices).

Every time is the median of several runs after a warm-up, with JAX outputs blocked on;
compile time (first call minus a steady run) is reported apart. Wall time and process CPU
time are both recorded: on a shared machine the CPU time is the steadier figure.
Results go to `benchmarks/results/` as JSON, a Markdown table and PNG plots, written
atomically. ``--quick`` runs a small version of everything.

This file is the command line and the run sizes; the workload W is `workload.py`, each
section a module of `sections/`, and the report `throughput_report.py`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def _host_devices(argv) -> int:
    """`--devices N` from the command line (default: one per core), read before JAX starts."""
    for i, arg in enumerate(argv):
        if arg == "--devices" and i + 1 < len(argv):
            return int(argv[i + 1])
        if arg.startswith("--devices="):
            return int(arg.split("=", 1)[1])
    return os.cpu_count() or 1


# jaxsnake.sweep shards its chunks over every JAX device; on a CPU, one XLA host device
# per core is how it uses every core (the MuJoCo baseline likewise runs one thread per
# core). Each device then runs its slice on one thread: Eigen's intra-op threads would
# only contend with the other device for the same cores. This must be set before JAX is
# imported; the sweeps page of the documentation recommends the same flags on a CPU.
HOST_DEVICES = _host_devices(sys.argv[1:])
_flags = os.environ.get("XLA_FLAGS", "")
if "xla_force_host_platform_device_count" not in _flags:
    _flags += f" --xla_force_host_platform_device_count={HOST_DEVICES}"
if "xla_cpu_multi_thread_eigen" not in _flags and HOST_DEVICES > 1:
    _flags += " --xla_cpu_multi_thread_eigen=false"
os.environ["XLA_FLAGS"] = _flags.strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)


from benchmarks import throughput_report as report  # noqa: E402
from benchmarks._util import log, machine_info  # noqa: E402
from benchmarks.sections import SECTIONS  # noqa: E402
from benchmarks.sections.profiling import device_worker, profile_worker  # noqa: E402
from benchmarks.workload import T1  # noqa: E402

# The sizes of a full run and of a quick one (`--quick`).
FULL = dict(
    batch=2048,
    ref_subset=64,
    numpy_subset=16,
    mujoco_probe=32,
    mujoco_batch=2048,
    mujoco_accurate_batch=256,
    mujoco_contact_probe=16,
    mujoco_contact_batch=128,
    mujoco_contact_t1=T1,
    vmap_batch=256,
    grad_batch=512,
    coulomb_batch=32,
    coulomb_ref=8,
    coulomb_implicit=2,
    coulomb_t1=T1,
    exact_batch=256,
    exact_ref=8,
    exact_t1=T1,
    exact_gradient_batch=64,
    scaling_n=(3, 5, 10, 20, 50, 100),
    scaling_b=(1, 64, 1024, 8192),
    scaling_large_n=(1000, 10_000, 100_000),
    scaling_budget_s=1.2,
    profile_batch=1024,
    profile_grad_batch=128,
    repeats=3,
    coldstart_repeats=2,
    devices_check=True,
)
QUICK = dict(
    batch=256,
    ref_subset=8,
    numpy_subset=3,
    mujoco_probe=8,
    mujoco_batch=128,
    mujoco_accurate_batch=16,
    mujoco_contact_probe=4,
    mujoco_contact_batch=16,
    mujoco_contact_t1=2.0,
    vmap_batch=32,
    grad_batch=32,
    coulomb_batch=4,
    coulomb_ref=2,
    coulomb_implicit=1,
    coulomb_t1=1.0,
    exact_batch=16,
    exact_ref=2,
    exact_t1=2.0,
    exact_gradient_batch=8,
    scaling_n=(3, 10, 30),
    scaling_b=(1, 64),
    scaling_large_n=(1000,),
    scaling_budget_s=0.3,
    profile_batch=256,
    profile_grad_batch=0,
    repeats=2,
    coldstart_repeats=1,
    devices_check=False,
)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a small smoke run (minutes)")
    parser.add_argument(
        "--devices",
        type=int,
        default=HOST_DEVICES,
        help="XLA host devices for jaxsnake.sweep to shard over (default: one per core)",
    )
    parser.add_argument("--only", choices=tuple(SECTIONS), action="append", help="run only SECTION")
    parser.add_argument("--device-worker", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--profile-worker", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.device_worker:
        device_worker(args.device_worker)
        return 0
    if args.profile_worker:
        batch, grad_batch = args.profile_worker
        profile_worker(int(batch), int(grad_batch))
        return 0
    cfg = QUICK if args.quick else FULL
    stem = "throughput-quick" if args.quick else "throughput"
    path = os.path.join(report.RESULTS, stem + ".json")
    results = {}
    if args.only and os.path.exists(path):
        with open(path) as file:
            results = json.load(file)
    results["mode"] = "quick" if args.quick else "full"
    results["machine"] = machine_info()
    results["config"] = {k: v for k, v in cfg.items()}
    cache: dict = {}
    sections = args.only or list(SECTIONS)
    # The baselines' agreement checks read jaxsnake's results from this run.
    if any(s in sections for s in ("numpy", "mujoco", "vmap")) and "jaxsnake" not in sections:
        sections = ["jaxsnake"] + sections
    start = time.perf_counter()
    for name, run_section in SECTIONS.items():
        if name not in sections:
            continue
        log(f"[{name}]")
        t = time.perf_counter()
        run_section(cfg, results, cache)
        results.setdefault("section_seconds", {})[name] = time.perf_counter() - t
        report.write_report(results, stem)
    results["total_seconds"] = time.perf_counter() - start
    report.write_report(results, stem)
    report.print_summary(results)
    log(f"\nResults: {os.path.relpath(path)} (.md, -scaling.png, -per-rollout.png)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
