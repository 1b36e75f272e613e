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
- ``vmap``: `jax.jit(jax.vmap(jaxsnake.simulate))`.
- ``gradient``: reverse-mode gradient of the batch's mean forward velocity with respect
  to every gait parameter, against the forward evaluation.
- ``coldstart``: `jaxsnake demo` from a new process, compilation included.
- ``coulomb``: smoothed Coulomb friction on W with the default solver and engine, with the
  other engine, and with an implicit solver (Kvaerno5, one rollout at a time).
- ``scaling``: cost per rollout per simulated second over N and B.
- ``profile``: where the time goes (vector-field cost, sin/cos, step counts, devices).

Every time is the median of several runs after a warm-up, with JAX outputs blocked on;
compile time (first call minus a steady run) is reported apart. Wall time and process CPU
time are both recorded: on a shared machine the CPU time is the steadier figure.
Results go to `benchmarks/results/` as JSON, a Markdown table and PNG plots, written
atomically. ``--quick`` runs a small version of everything.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import os
import subprocess
import sys
import tempfile
import time

if __package__ in (None, ""):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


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
# imported; the README recommends the same flags for sweeps on a CPU.
HOST_DEVICES = _host_devices(sys.argv[1:])
_flags = os.environ.get("XLA_FLAGS", "")
if "xla_force_host_platform_device_count" not in _flags:
    _flags += f" --xla_force_host_platform_device_count={HOST_DEVICES}"
if "xla_cpu_multi_thread_eigen" not in _flags and HOST_DEVICES > 1:
    _flags += " --xla_cpu_multi_thread_eigen=false"
os.environ["XLA_FLAGS"] = _flags.strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jaxsnake.simulate import DEFAULT_MAX_STEPS, integrate  # noqa: E402

import jaxsnake  # noqa: E402
from benchmarks._util import (  # noqa: E402
    atomic_savefig,
    atomic_write_json,
    atomic_write_text,
    machine_info,
    markdown_table,
    measure,
    power_law_exponent,
)

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
SECTIONS = (
    "jaxsnake",
    "numpy",
    "mujoco",
    "vmap",
    "gradient",
    "coldstart",
    "coulomb",
    "scaling",
    "profile",
)

# The workload W.
N_LINKS, HALF_LENGTH, MASS = 10, 0.07, 1.0
CT, CN, KP, KD = 1.0, 10.0, 20.0, 5.0
T1, RTOL, ATOL = 10.0, 1e-6, 1e-8
REF_RTOL, REF_ATOL = 1e-10, 1e-12
RANGES = {"amplitude": (0.2, 0.6), "angular_frequency": (1.0, 3.0), "phase_shift": (0.3, 0.9)}
SEED = 20130101
ACCURACY_TARGET = 1e-5  # m, final CM position against the tight reference

FULL = dict(
    batch=2048,
    ref_subset=64,
    numpy_subset=16,
    mujoco_probe=32,
    mujoco_batch=2048,
    mujoco_accurate_batch=256,
    vmap_batch=256,
    grad_batch=256,
    coulomb_batch=32,
    coulomb_ref=8,
    coulomb_implicit=2,
    coulomb_t1=T1,
    scaling_n=(3, 5, 10, 20, 50, 100),
    scaling_b=(1, 64, 1024, 8192),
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
    vmap_batch=32,
    grad_batch=32,
    coulomb_batch=4,
    coulomb_ref=2,
    coulomb_implicit=1,
    coulomb_t1=1.0,
    scaling_n=(3, 10, 30),
    scaling_b=(1, 64),
    scaling_budget_s=0.3,
    profile_batch=256,
    profile_grad_batch=0,
    repeats=2,
    coldstart_repeats=1,
    devices_check=False,
)


def log(message: str) -> None:
    print(message, flush=True)


# ----------------------------------------------------------------------------------------
# The workload
# ----------------------------------------------------------------------------------------


def draw_parameters(batch: int, seed: int = SEED) -> np.ndarray:
    """Gait parameters of W, shape `(B, 3)`: amplitude, angular frequency, phase shift.

    Row b is the same for every B, so a subset is the first rows of the full batch.
    """
    rng = np.random.default_rng(seed)
    low = np.array([r[0] for r in RANGES.values()])
    high = np.array([r[1] for r in RANGES.values()])
    return low + (high - low) * rng.random((batch, 3))


def make_robot(n_links: int = N_LINKS, friction=None) -> jaxsnake.SnakeRobot:
    friction = jaxsnake.ViscousFriction(CT, CN) if friction is None else friction
    return jaxsnake.SnakeRobot(n_links, HALF_LENGTH, MASS, friction)


def make_gait(params: np.ndarray) -> jaxsnake.LateralUndulation:
    p = jnp.asarray(params)
    return jaxsnake.LateralUndulation(p[:, 0], p[:, 1], p[:, 2])


def controller() -> jaxsnake.LinearisingPD:
    return jaxsnake.LinearisingPD(KP, KD)


def coulomb_friction() -> jaxsnake.CoulombFriction:
    return jaxsnake.CoulombFriction(mu_t=0.1, mu_n=1.0, smoothing=1e-3)


def final_positions(trajectory) -> np.ndarray:
    """CM positions at the last save time, shape `(B, 2)`."""
    return np.asarray(trajectory.x[:, -1, N_LINKS : N_LINKS + 2])


def broadcast_leaves(tree, batch: int):
    """Give every scalar array leaf a leading batch axis of size B (as `integrate` needs).

    Leaves that already have one (the per-rollout gait parameters) are kept.
    """
    return jax.tree_util.tree_map(
        lambda a: jnp.broadcast_to(a, (batch,)) if eqx.is_array(a) and jnp.ndim(a) == 0 else a,
        tree,
    )


def per_rollout(timing, batch: int) -> dict:
    return {
        "wall_ms": 1e3 * timing.wall_median / batch,
        "cpu_ms": 1e3 * timing.cpu_median / batch,
        "compile_s": timing.compile_estimate,
        **{k: v for k, v in timing.as_dict().items() if k != "compile_s"},
    }


def ratio(a, b):
    if a is None or b is None or not b:
        return None
    return a / b


# ----------------------------------------------------------------------------------------
# Sections
# ----------------------------------------------------------------------------------------


def sweep_engines() -> tuple[str | None, ...]:
    """The `engine` choices of `jaxsnake.sweep`, its default first (None: it has only one)."""
    parameter = inspect.signature(jaxsnake.sweep).parameters.get("engine")
    if parameter is None:
        return (None,)
    return tuple(sorted(("per_rollout", "shared"), key=lambda e: e != parameter.default))


def default_solver_name() -> str:
    """The name of the solver `jaxsnake.sweep` picks for W."""
    return type(jaxsnake.default_solver(make_robot(), controller())).__name__


def timed_sweep(robot, gait, ctrl, t1, *, repeats, ts=None, **kwargs):
    """Time `jaxsnake.sweep`; the warm-up runs a very short horizon with the same shapes,
    so that `Timing.first` is the compile time."""
    ts = jnp.asarray([t1]) if ts is None else jnp.asarray(ts)
    short = 1e-3
    return measure(
        lambda: jaxsnake.sweep(robot, gait, ctrl, t1, ts=ts, rtol=RTOL, atol=ATOL, **kwargs),
        warmup_fn=lambda: jaxsnake.sweep(
            robot, gait, ctrl, short, ts=ts * (short / t1), rtol=RTOL, atol=ATOL, **kwargs
        ),
        repeats=repeats,
    )


def section_jaxsnake(cfg, results, cache):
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
        "chunk_size": min(importlib.import_module("jaxsnake.sweep").DEFAULT_CHUNK_SIZE, batch),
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


def section_numpy(cfg, results, cache):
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


def section_mujoco(cfg, results, cache):
    import dataclasses

    import mujoco

    from benchmarks.baselines import mujoco_chain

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
    ref_disp = np.linalg.norm(ref["position"], axis=1)
    candidates = (0.05, 0.04, 0.03, 0.025, 0.02, 0.015, 0.01, 0.005, 0.0025)
    table = []
    for dt in candidates:
        out = run(dt, pp)
        err = np.linalg.norm(out["position"] - ref["position"], axis=1)
        stable = bool(
            out["finite"].all()
            and np.all(out["max_speed"] <= 3 * ref["max_speed"])
            and np.all(err <= 0.5 * ref_disp)
        )
        rel = float(np.max(err / ref_disp)) if out["finite"].all() else float("inf")
        table.append({"dt": dt, "stable": stable, "max_relative_error": rel})
        log(f"    dt {dt:<7g} stable {stable!s:5}  max |p - p_ref| / |p_ref| = {rel:.3g}")
    stable_dts = [row["dt"] for row in table if row["stable"]]
    accurate_dts = [
        row["dt"] for row in table if row["stable"] and row["max_relative_error"] <= 0.01
    ]
    dt_stable = max(stable_dts) if stable_dts else min(candidates)
    dt_accurate = max(accurate_dts) if accurate_dts else dt_ref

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
        speed = lambda p: (p[:, 1, 0] - p[:, 0, 0]) / (T1 / 2)
        v_jax = speed(jax_positions[:probe])
        comparison = {}
        for label, out in (("reference_dt", ref), ("largest_stable_dt", stable_run)):
            v_mj = speed(out["positions"][:probe])
            r = v_mj / v_jax
            d_jax = jax_positions[:probe, -1]
            d_mj = out["position"][:probe]
            cos = np.sum(d_jax * d_mj, axis=1) / (
                np.linalg.norm(d_jax, axis=1) * np.linalg.norm(d_mj, axis=1)
            )
            comparison[label] = {
                "speed_ratio_median": float(np.median(r)),
                "speed_ratio_min": float(np.min(r)),
                "speed_ratio_max": float(np.max(r)),
                "same_direction_all": bool(np.all(np.sign(v_mj) == np.sign(v_jax))),
                "min_cos_angle_between_displacements": float(np.min(cos)),
                "within_factor_2_all": bool(np.all((r > 0.5) & (r < 2.0))),
            }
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


def section_vmap(cfg, results, cache):
    batch = cfg["vmap_batch"]
    params = jnp.asarray(draw_parameters(batch))
    robot, ctrl = make_robot(), controller()

    def one(a, w, d):
        trajectory = jaxsnake.simulate(
            robot, jaxsnake.LateralUndulation(a, w, d), ctrl, T1, rtol=RTOL, atol=ATOL
        )
        return trajectory.x[-1, N_LINKS : N_LINKS + 2], trajectory.num_steps

    fn = jax.jit(jax.vmap(one))
    log(f"  jax.jit(jax.vmap(jaxsnake.simulate)), B = {batch}")
    timing, (positions, steps) = measure(
        lambda: fn(params[:, 0], params[:, 1], params[:, 2]), repeats=cfg["repeats"]
    )
    out = {
        "batch": batch,
        **per_rollout(timing, batch),
        "steps_max": int(np.max(steps)),
        "steps_mean": float(np.mean(steps)),
    }
    jax_positions = cache.get("jaxsnake_positions")
    if jax_positions is not None and jax_positions.shape[0] >= batch:
        out["max_difference_from_sweep_m"] = float(
            np.linalg.norm(np.asarray(positions) - jax_positions[:batch, -1], axis=1).max()
        )
    log(
        f"    {out['wall_ms']:.3f} ms/rollout wall, {out['cpu_ms']:.3f} ms CPU, "
        f"compile {out['compile_s']:.1f} s, steps max {out['steps_max']} mean {out['steps_mean']:.0f}"
    )
    results["vmap"] = out


def section_gradient(cfg, results, cache):
    batch = cfg["grad_batch"]
    params = jnp.asarray(draw_parameters(batch))
    robot = broadcast_leaves(make_robot(), batch)
    ctrl = broadcast_leaves(controller(), batch)
    x0 = jnp.zeros((batch, 2 * N_LINKS + 4))
    ts = jnp.linspace(T1 / 2, T1, 51)

    def objective(amplitude, angular_frequency, phase_shift):
        gait = jaxsnake.LateralUndulation(
            amplitude, angular_frequency, phase_shift, jnp.zeros_like(amplitude)
        )
        trajectory = integrate(
            robot, gait, ctrl, x0, 0.0, T1, ts,
            solver=jaxsnake.default_solver(robot, ctrl), rtol=RTOL, atol=ATOL,
            max_steps=DEFAULT_MAX_STEPS,
            adjoint=diffrax.RecursiveCheckpointAdjoint(), throw=False,
        )  # fmt: skip
        # The batch's mean forward velocity (2.5) over the second half of the rollout.
        return jnp.mean(trajectory.forward_velocity())

    args = (params[:, 0], params[:, 1], params[:, 2])
    forward = jax.jit(objective)
    value_and_grad = jax.jit(jax.value_and_grad(objective, argnums=(0, 1, 2)))
    log(f"  forward and reverse-mode gradient, B = {batch}, 3 x {batch} parameters")
    t_fwd, value = measure(lambda: forward(*args), repeats=cfg["repeats"])
    t_grad, (value2, grads) = measure(lambda: value_and_grad(*args), repeats=cfg["repeats"])
    # A directional finite-difference check that the gradient is the gradient.
    rng = np.random.default_rng(1)
    direction = [jnp.asarray(rng.normal(size=batch)) for _ in range(3)]
    h = 1e-4
    plus = forward(*(a + h * d for a, d in zip(args, direction, strict=True)))
    minus = forward(*(a - h * d for a, d in zip(args, direction, strict=True)))
    fd = float((plus - minus) / (2 * h))
    ad = float(sum(jnp.sum(g * d) for g, d in zip(grads, direction, strict=True)))
    out = {
        "batch": batch,
        "parameters": 3 * batch,
        "objective": float(value),
        "forward": per_rollout(t_fwd, batch),
        "value_and_grad": per_rollout(t_grad, batch),
        "ratio_wall": t_grad.wall_median / t_fwd.wall_median,
        "ratio_cpu": t_grad.cpu_median / t_fwd.cpu_median,
        "target_ratio": 3.0,
        "directional_derivative_ad": ad,
        "directional_derivative_fd": fd,
        "relative_difference_fd": abs(ad - fd) / max(abs(fd), 1e-300),
    }
    out["met"] = bool(out["ratio_cpu"] <= 3.0)
    log(
        f"    forward {t_fwd.wall_median:.2f} s, value_and_grad {t_grad.wall_median:.2f} s wall "
        f"(ratio {out['ratio_wall']:.2f} wall, {out['ratio_cpu']:.2f} CPU); compile forward "
        f"{t_fwd.compile_estimate:.1f} s, gradient {t_grad.compile_estimate:.1f} s; "
        f"AD vs FD {out['relative_difference_fd']:.1e}"
    )
    results["gradient"] = out


def section_coldstart(cfg, results, cache):
    import importlib.util

    if importlib.util.find_spec("jaxsnake.commands.demo") is None:
        results["coldstart"] = {"skipped": "jaxsnake.commands.demo does not exist"}
        log("    skipped: no `jaxsnake demo` command")
        return
    runs = []
    for _ in range(cfg["coldstart_repeats"]):
        with tempfile.TemporaryDirectory() as directory:
            command = [sys.executable, "-m", "jaxsnake.cli", "demo", "--out", directory]
            t = time.perf_counter()
            proc = subprocess.run(command, capture_output=True, text=True, timeout=600)
            elapsed = time.perf_counter() - t
            written = sorted(os.listdir(directory))
        if proc.returncode != 0:
            results["coldstart"] = {
                "failed": f"exit code {proc.returncode}",
                "stderr_tail": proc.stderr[-2000:],
            }
            log(f"    `jaxsnake demo` failed with exit code {proc.returncode}")
            return
        runs.append(elapsed)
    out = {
        "command": "python -m jaxsnake.cli demo --out TMPDIR",
        "wall_s": runs,
        "wall_median_s": float(np.median(runs)),
        "target_s": 20.0,
        "met": bool(np.median(runs) < 20.0),
        "files_written": written,
    }
    log(f"    `jaxsnake demo`: {out['wall_median_s']:.1f} s (new process, compile included)")
    results["coldstart"] = out


def section_coulomb(cfg, results, cache):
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


def section_scaling(cfg, results, cache):
    rows = []
    ctrl = controller()
    for n in cfg["scaling_n"]:
        for batch in cfg["scaling_b"]:
            t1 = _scaling_t1(n, batch, cfg["scaling_budget_s"])
            params = draw_parameters(batch)
            robot, gait = make_robot(n), make_gait(params)
            timing, trajectory = timed_sweep(
                robot, gait, ctrl, t1, repeats=2 if t1 * batch < 50 else 1
            )
            all_steps = np.asarray(trajectory.num_steps)
            # A chunk loops until its slowest rollout is done (per-rollout engine) or takes
            # the union of its rollouts' steps (shared engine): either way the cost per
            # step is per iteration of that loop, the largest step count.
            steps = int(all_steps.max())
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
            }
            rows.append(row)
            log(
                f"    N={n:<4d} B={batch:<5d} t1={t1:<5g} steps {steps:<5d} "
                f"{row['cpu_us_per_rollout_per_sim_s']:10.1f} us CPU per rollout per sim s "
                f"(compile {row['compile_s']:.1f} s)"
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
    results["scaling"] = {
        "rows": rows,
        "exponent_in_N_for_N_ge_10": exponents,
        "note": "jaxsnake.sweep with its default chunk size; t1 is shortened for the large "
        "configurations (see t1); per simulated second, short horizons weigh the start-up "
        "transient (small steps from rest) more, so the cost per rollout per step is the "
        "cleaner measure of growth in N and B",
    }


# ----------------------------------------------------------------------------------------
# Profile
# ----------------------------------------------------------------------------------------


def polynomial_sincos(x):
    """sin and cos from multiplies and adds only: the vectorisable kernels jaxsnake uses."""
    from jaxsnake._trig import sincos

    return sincos(x)


def _vector_field_loop(batch: int, evaluations: int):
    """A fresh loop of `evaluations` evaluations of the engine's vector field on W, on a
    batch-minor state `(2N+6, B)` as the engine integrates it.

    **Returns:** `(loop, args, field)`; `jax.jit(loop)(*args)` runs it.
    """
    from jaxsnake.simulate import _vector_field

    params = draw_parameters(batch)
    robot = broadcast_leaves(make_robot(), batch)
    gait = broadcast_leaves(make_gait(params), batch)
    ctrl = broadcast_leaves(controller(), batch)
    y = jnp.asarray(np.random.default_rng(0).normal(size=(2 * N_LINKS + 6, batch)) * 0.3)
    field = lambda r, g, c, t, y: _vector_field(t, y, (r, g, c))

    def loop(robot, gait, ctrl, y):
        body = lambda i, y: y + 1e-9 * field(robot, gait, ctrl, 0.01 * i, y)
        return jax.lax.fori_loop(0, evaluations, body, y)

    return loop, (robot, gait, ctrl, y), field


def _count_trig(field, args) -> dict:
    robot, gait, ctrl, x = args
    compiled = jax.jit(lambda r, g, c, x: field(r, g, c, 0.3, x)).lower(robot, gait, ctrl, x)
    text = compiled.compile().as_text()
    return {"sine": text.count(" sine("), "cosine": text.count(" cosine(")}


def _trig_micro(batch: int) -> dict:
    x = jnp.asarray(np.random.default_rng(0).uniform(-3, 3, (batch, N_LINKS)))
    reps = 50
    out = {}
    for label, fn in (
        ("xla_sin_plus_cos", lambda v: jnp.sin(v) + jnp.cos(v)),
        ("polynomial_sin_plus_cos", lambda v: sum(polynomial_sincos(v))),
    ):
        loop = jax.jit(lambda v, fn=fn: jax.lax.fori_loop(0, reps, lambda i, v: fn(v) * 0.5, v))
        timing, _ = measure(lambda loop=loop: loop(x), repeats=5)
        out[label + "_ns_per_element_cpu"] = 1e9 * timing.cpu_median / (reps * x.size)
    xn = np.asarray(x)
    c0 = time.process_time()
    for _ in range(reps):
        np.sin(xn) + np.cos(xn)
    out["numpy_sin_plus_cos_ns_per_element_cpu"] = (
        1e9 * (time.process_time() - c0) / (reps * xn.size)
    )
    xs = np.linspace(-60, 60, 400001)
    s, c = polynomial_sincos(jnp.asarray(xs))
    out["polynomial_max_abs_error"] = float(
        max(np.max(np.abs(np.asarray(s) - np.sin(xs))), np.max(np.abs(np.asarray(c) - np.cos(xs))))
    )
    return out


def _engine_objective(batch: int, ts):
    """W through `integrate` (one system): final CM positions, steps, forward velocity."""
    params = jnp.asarray(draw_parameters(batch))
    robot = broadcast_leaves(make_robot(), batch)
    ctrl = broadcast_leaves(controller(), batch)
    x0 = jnp.zeros((batch, 2 * N_LINKS + 4))

    def solve(amplitude, angular_frequency, phase_shift):
        gait = jaxsnake.LateralUndulation(
            amplitude, angular_frequency, phase_shift, jnp.zeros_like(amplitude)
        )
        return integrate(
            robot, gait, ctrl, x0, 0.0, T1, ts,
            solver=jaxsnake.default_solver(robot, ctrl), rtol=RTOL, atol=ATOL,
            max_steps=DEFAULT_MAX_STEPS,
            adjoint=diffrax.RecursiveCheckpointAdjoint(), throw=False,
        )  # fmt: skip

    return solve, (params[:, 0], params[:, 1], params[:, 2])


def _profile_worker(batch: int, grad_batch: int) -> None:
    """The vector field, the engine and its gradient on W; print JSON (a subprocess, so
    that nothing traced before can be reused)."""
    out = {"batch": batch}
    evaluations = 20
    loop, args, field = _vector_field_loop(batch, evaluations)
    fn = jax.jit(loop).lower(*args).compile()
    timing, _ = measure(lambda: fn(*args), repeats=5)
    out["vector_field_ns_per_rollout_eval_cpu"] = 1e9 * timing.cpu_median / (evaluations * batch)
    out["vector_field_ns_per_rollout_eval_wall"] = 1e9 * timing.wall_median / (evaluations * batch)
    out["trig_in_compiled_vector_field"] = _count_trig(field, args)

    solve, args = _engine_objective(batch, jnp.asarray([T1]))

    def final_state(*a):
        trajectory = solve(*a)
        return trajectory.x[:, -1, N_LINKS : N_LINKS + 2], trajectory.num_steps

    final = jax.jit(final_state)
    timing, (_, steps) = measure(lambda: final(*args), repeats=2)
    out["engine"] = {**per_rollout(timing, batch), "steps": int(np.max(steps))}
    if sweep_engines() != (None,):
        # The sweep's default engine, traced here for the first time.
        params = draw_parameters(batch)
        timing, trajectory = timed_sweep(
            make_robot(), make_gait(params), controller(), T1, repeats=2
        )
        out["sweep_default_engine"] = {
            **per_rollout(timing, batch),
            "steps_max": int(np.max(np.asarray(trajectory.num_steps))),
        }

    if grad_batch:
        solve, args = _engine_objective(grad_batch, jnp.linspace(T1 / 2, T1, 51))
        objective = lambda *a: jnp.mean(solve(*a).forward_velocity())
        forward = jax.jit(objective)
        value_and_grad = jax.jit(jax.value_and_grad(objective, argnums=(0, 1, 2)))
        t_fwd, _ = measure(lambda: forward(*args), repeats=2)
        t_grad, _ = measure(lambda: value_and_grad(*args), repeats=2)
        out["gradient"] = {
            "batch": grad_batch,
            "forward": per_rollout(t_fwd, grad_batch),
            "value_and_grad": per_rollout(t_grad, grad_batch),
            "ratio_cpu": t_grad.cpu_median / t_fwd.cpu_median,
            "ratio_wall": t_grad.wall_median / t_fwd.wall_median,
        }
    print(json.dumps(out))


def _device_worker(batch: int) -> None:
    """W through `jaxsnake.sweep`, one chunk sharded over every device; print JSON."""
    params = draw_parameters(batch)
    robot, gait, ctrl = make_robot(), make_gait(params), controller()
    timing, trajectory = measure(
        lambda: jaxsnake.sweep(robot, gait, ctrl, T1, rtol=RTOL, atol=ATOL, chunk_size=batch),
        repeats=2,
    )
    steps = sorted(set(int(s) for s in np.asarray(trajectory.num_steps)))
    result = {"devices": len(jax.devices()), "batch": batch, **per_rollout(timing, batch)}
    print(json.dumps({**result, "steps": steps}))


def _subprocess_json(arguments: list[str], env_flags: str = "") -> dict:
    env = dict(os.environ)
    if env_flags:
        # The worker's own flags replace this process's device count.
        inherited = " ".join(
            flag
            for flag in env.get("XLA_FLAGS", "").split()
            if not flag.startswith("--xla_force_host_platform_device_count")
        )
        env["XLA_FLAGS"] = (inherited + " " + env_flags).strip()
    proc = subprocess.run(
        [sys.executable, os.path.abspath(__file__), *arguments],
        capture_output=True, text=True, env=env, timeout=1200,
    )  # fmt: skip
    if proc.returncode != 0:
        return {"failed": proc.stderr[-2000:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def section_profile(cfg, results, cache):
    batch = cfg["profile_batch"]
    out = {"batch": batch}
    out["trig_micro"] = _trig_micro(batch)
    log(f"  sin + cos per element: {out['trig_micro']}")

    # Steps: each rollout alone against the batch that shares one step.
    solo_n = min(64, batch)
    params = draw_parameters(solo_n)
    solo = jaxsnake.sweep(make_robot(), make_gait(params), controller(), T1, chunk_size=1)
    solo_steps = np.asarray(solo.num_steps)
    out["steps_alone_rollouts"] = solo_n
    out["steps_alone_mean"] = float(solo_steps.mean())
    out["steps_alone_max"] = int(solo_steps.max())
    if "jaxsnake" in results:
        out["steps_in_sweep"] = {
            k: (v["steps_mean"], v["steps_max"]) for k, v in results["jaxsnake"]["engines"].items()
        }
    log(f"  steps of {solo_n} rollouts alone: mean {solo_steps.mean():.0f}, max {solo_steps.max()}")

    # The vector field, the engine and its gradient in a new process.
    log(f"  engine on W in a new process, B = {batch}")
    worker = _subprocess_json(["--profile-worker", str(batch), str(cfg["profile_grad_batch"])])
    out["fresh_process"] = worker
    if "failed" in worker:
        log("    failed: " + worker["failed"][-300:])
    else:
        log(
            f"    vector field {worker['vector_field_ns_per_rollout_eval_cpu']:.0f} ns CPU per "
            f"rollout per evaluation (XLA sin/cos ops in it: "
            f"{worker['trig_in_compiled_vector_field']}); engine "
            f"{worker['engine']['wall_ms']:.3f} ms/rollout wall, "
            f"{worker['engine']['cpu_ms']:.3f} ms CPU, steps {worker['engine']['steps']}"
            + (
                f"; sweep (default engine) {worker['sweep_default_engine']['cpu_ms']:.3f} ms CPU"
                if "sweep_default_engine" in worker
                else ""
            )
            + (
                f"; gradient/forward {worker['gradient']['ratio_cpu']:.2f} (CPU)"
                if "gradient" in worker
                else ""
            )
        )

    if cfg["devices_check"]:
        for devices in (1, 2):
            log(f"  sweep in a new process with {devices} host device(s), B = {batch}")
            worker = _subprocess_json(
                ["--device-worker", str(batch)],
                f"--xla_force_host_platform_device_count={devices}",
            )
            out[f"sweep_{devices}_devices"] = worker
            if "failed" not in worker:
                log(f"    {worker['wall_ms']:.3f} ms/rollout wall, {worker['cpu_ms']:.3f} ms CPU")
    results["profile"] = out


# ----------------------------------------------------------------------------------------
# Report
# ----------------------------------------------------------------------------------------


def summary_rows(results: dict) -> list[list]:
    rows = []
    jx = results.get("jaxsnake")
    base_wall = jx["wall_ms"] if jx else None
    base_cpu = jx["cpu_ms"] if jx else None
    if jx:
        rows.append(
            [
                f"jaxsnake.sweep, W (B={jx['batch']}, engine {jx.get('engine')})",
                jx["wall_ms"], jx["cpu_ms"], jx["compile_s"], 1.0, 1.0, "–",
                f"max error {jx['accuracy']['max_error_m']:.1e} m "
                f"({'meets' if jx['accuracy']['met'] else 'misses'} 1e-5 m); "
                f"steps mean {jx.get('steps_mean', 0):.0f}, max {jx.get('steps_max')}",
            ]
        )  # fmt: skip
        for engine, v in jx.get("engines", {}).items():
            if engine == str(jx.get("engine")):
                continue
            rows.append(
                [
                    f"jaxsnake.sweep, W (B={jx['batch']}, engine {engine})",
                    v["wall_ms"], v["cpu_ms"], v["compile_s"],
                    ratio(v["wall_ms"], base_wall), ratio(v["cpu_ms"], base_cpu), "–",
                    f"steps mean {v['steps_mean']:.0f}, max {v['steps_max']}",
                ]
            )  # fmt: skip
    np_ = results.get("numpy")
    if np_:
        r_w, r_c = ratio(np_["wall_ms"], base_wall), ratio(np_["cpu_ms"], base_cpu)
        rows.append(
            [
                f"NumPy + solve_ivp RK45 ({np_['subset']} rollouts)",
                np_["wall_ms"], np_["cpu_ms"], None, r_w, r_c,
                "≥ 100x (wall): " + ("met" if r_w and r_w >= 100 else "not met"),
                f"max diff from jaxsnake {np_.get('max_difference_from_jaxsnake_m', float('nan')):.1e} m",
            ]
        )  # fmt: skip
    mj = results.get("mujoco")
    if mj:
        for label, name in (
            ("largest_stable_dt", "largest stable dt"),
            ("one_percent_dt", "dt within 1 %"),
        ):
            t = mj["timings"][label]
            r_w, r_c = ratio(t["wall_ms"], base_wall), ratio(t["cpu_ms"], base_cpu)
            rows.append(
                [
                    f"MuJoCo rollout, {name} = {t['dt']:g} s (B={t['batch']}, 2 threads)",
                    t["wall_ms"], t["cpu_ms"], None, r_w, r_c,
                    "≥ 20x (wall): " + ("met" if r_w and r_w >= 20 else "not met"),
                    f"{t['nstep']} steps, {t['unstable_rollouts']} unstable",
                ]
            )  # fmt: skip
    vm = results.get("vmap")
    if vm:
        rows.append(
            [
                f"jit(vmap(simulate)) (B={vm['batch']})",
                vm["wall_ms"], vm["cpu_ms"], vm["compile_s"],
                ratio(vm["wall_ms"], base_wall), ratio(vm["cpu_ms"], base_cpu), "–",
                f"steps max {vm['steps_max']}, mean {vm['steps_mean']:.0f}",
            ]
        )  # fmt: skip
    gr = results.get("gradient")
    if gr:
        rows.append(
            [
                f"value_and_grad, mean forward velocity (B={gr['batch']}, {gr['parameters']} params)",
                gr["value_and_grad"]["wall_ms"], gr["value_and_grad"]["cpu_ms"],
                gr["value_and_grad"]["compile_s"], None, None,
                f"≤ 3x forward: {'met' if gr['met'] else 'not met'}",
                f"grad/forward = {gr['ratio_wall']:.2f} wall, {gr['ratio_cpu']:.2f} CPU",
            ]
        )  # fmt: skip
    cs = results.get("coldstart")
    if cs:
        if "wall_median_s" in cs:
            rows.append(
                [
                    "`jaxsnake demo`, new process", 1e3 * cs["wall_median_s"], None, None,
                    None, None, f"< 20 s: {'met' if cs['met'] else 'not met'}",
                    f"{cs['wall_median_s']:.1f} s",
                ]
            )  # fmt: skip
        else:
            rows.append(["`jaxsnake demo`", None, None, None, None, None, "–",
                         cs.get("skipped") or cs.get("failed")])  # fmt: skip
    co = results.get("coulomb")
    if co:
        for label in ("default_solver", "implicit", "other_engine"):
            e = co.get(label)
            if e:
                rows.append(
                    [
                        f"Coulomb (smoothing 1e-3), {e['solver']}, engine {e.get('engine')} "
                        f"(B={e['batch']}, t1={co['t1']:g} s)",
                        e["wall_ms"], e["cpu_ms"], e["compile_s"], None, None,
                        f"≤ 10x viscous: {'met' if e['met'] else 'not met'}",
                        f"{e['cost_ratio_to_viscous_cpu']:.1f}x viscous (CPU), "
                        f"max error {e['max_error_vs_reference_m']:.1e} m",
                    ]
                )  # fmt: skip
    return rows


HEADERS = [
    "what",
    "wall ms / rollout",
    "CPU ms / rollout",
    "compile s",
    "÷ jaxsnake (wall)",
    "÷ jaxsnake (CPU)",
    "target",
    "notes",
]


def scaling_table(results) -> str:
    sc = results.get("scaling")
    if not sc:
        return ""
    rows = [
        [
            r["n_links"], r["batch"], r["t1"], r["steps"], r["compile_s"],
            r["wall_us_per_rollout_per_sim_s"], r["cpu_us_per_rollout_per_sim_s"],
            r["cpu_us_per_rollout_step"],
        ]
        for r in sc["rows"]
    ]  # fmt: skip
    table = markdown_table(
        ["N", "B", "t1 (s)", "steps", "compile s", "wall µs / rollout / sim s",
         "CPU µs / rollout / sim s", "CPU µs / rollout / step"],
        rows,
    )  # fmt: skip
    exps = ", ".join(
        f"B={b}: N^{e['per_sim_second']:.2f} per sim s (N^{e['per_step']:.2f} per step)"
        for b, e in sc["exponent_in_N_for_N_ge_10"].items()
    )
    return table + f"\n\nFitted growth in N (N ≥ 10): {exps}.\n\n{sc['note']}.\n"


def profile_table(profile: dict) -> str:
    """The profile section's figures as a Markdown table (every one is in the JSON too)."""
    rows = []
    trig = profile.get("trig_micro", {})
    for name, key in (
        ("XLA", "xla_sin_plus_cos_ns_per_element_cpu"),
        ("jaxsnake's polynomial", "polynomial_sin_plus_cos_ns_per_element_cpu"),
        ("NumPy", "numpy_sin_plus_cos_ns_per_element_cpu"),
    ):
        if key in trig:
            rows.append([f"float64 sin + cos, {name}", f"{trig[key]:.2f} ns CPU per element"])
    if "polynomial_max_abs_error" in trig:
        rows.append(
            ["polynomial sin/cos, max error vs NumPy", f"{trig['polynomial_max_abs_error']:.1e}"]
        )
    if "steps_alone_mean" in profile:
        rows.append(
            [f"steps of W's rollouts alone ({profile.get('steps_alone_rollouts', 64)})",
             f"mean {profile['steps_alone_mean']:.0f}, max {profile['steps_alone_max']}"]
        )  # fmt: skip
    for engine, (mean, largest) in profile.get("steps_in_sweep", {}).items():
        rows.append([f"steps in `sweep`, engine {engine}", f"mean {mean:.0f}, max {largest}"])
    fresh = profile.get("fresh_process", {})
    if "failed" in fresh:
        rows.append(["new process", "failed: " + fresh["failed"].splitlines()[-1][:120]])
    elif fresh:
        b = fresh["batch"]
        ops = fresh["trig_in_compiled_vector_field"]
        rows += [
            [f"vector field, batch-minor (B = {b})",
             f"{fresh['vector_field_ns_per_rollout_eval_cpu']:.0f} ns CPU per rollout per "
             f"evaluation; XLA sine / cosine ops in it: {ops['sine']} / {ops['cosine']}"],
            [f"W as one system (B = {b}, one device)",
             f"{fresh['engine']['cpu_ms']:.3f} ms CPU per rollout, {fresh['engine']['steps']} steps"],
        ]  # fmt: skip
        if "sweep_default_engine" in fresh:
            sw = fresh["sweep_default_engine"]
            rows.append(
                [f"W through `sweep` (B = {b})",
                 f"{sw['wall_ms']:.3f} ms wall, {sw['cpu_ms']:.3f} ms CPU per rollout"]
            )  # fmt: skip
        if "gradient" in fresh:
            g = fresh["gradient"]
            rows.append(
                [f"gradient / forward (B = {g['batch']})",
                 f"{g['ratio_cpu']:.2f} CPU, {g['ratio_wall']:.2f} wall"]
            )  # fmt: skip
    for devices in (1, 2):
        worker = profile.get(f"sweep_{devices}_devices")
        if worker and "failed" not in worker:
            rows.append(
                [f"W through `sweep` on {devices} host device(s) (B = {worker['batch']})",
                 f"{worker['wall_ms']:.3f} ms wall, {worker['cpu_ms']:.3f} ms CPU per rollout"]
            )  # fmt: skip
    return markdown_table(["what", "measured"], rows)


def write_report(results: dict, stem: str) -> None:
    os.makedirs(RESULTS, exist_ok=True)
    atomic_write_json(os.path.join(RESULTS, stem + ".json"), results)
    m = results["machine"]
    lines = [
        f"# jaxsnake throughput ({results['mode']} run)",
        "",
        f"Machine: {m['cpu_model']}, {m['cpu_count']} cores ({m['platform']}), load average "
        f"{', '.join(f'{v:.1f}' for v in m['load_average'] or [])} at start; "
        f"JAX {m['jax']} ({m['jax_backend']}, {len(m['jax_devices'])} devices), float64. "
        "Per-rollout time is wall-clock time with every core in use (jaxsnake sharded over "
        "one XLA host device per core, MuJoCo on one thread per core; the NumPy baseline, "
        "as written, uses one); the speed targets are judged on it. CPU time (all threads "
        "of the process) is given too: on a shared machine it is the steadier figure.",
        "",
        markdown_table(HEADERS, summary_rows(results)),
        "",
    ]
    if "scaling" in results:
        lines += ["## Scaling", "", scaling_table(results)]
    if "profile" in results:
        lines += ["## Profile", "", profile_table(results["profile"]), ""]
    atomic_write_text(os.path.join(RESULTS, stem + ".md"), "\n".join(lines))
    plot(results, stem)


def plot(results: dict, stem: str) -> None:
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = results.get("scaling")
    if sc:
        fig, axes = plt.subplots(2, 2, figsize=(10, 8))
        ns = sorted({r["n_links"] for r in sc["rows"]})
        bs = sorted({r["batch"] for r in sc["rows"]})
        for row, (key, label) in enumerate(
            (
                ("cpu_us_per_rollout_per_sim_s", "CPU µs per rollout per simulated s"),
                ("cpu_us_per_rollout_step", "CPU µs per rollout per step"),
            )
        ):
            for b in bs:
                sel = sorted((r for r in sc["rows"] if r["batch"] == b), key=lambda r: r["n_links"])
                axes[row, 0].loglog(
                    [r["n_links"] for r in sel], [r[key] for r in sel], "o-", label=f"B = {b}"
                )
            for n in ns:
                sel = sorted((r for r in sc["rows"] if r["n_links"] == n), key=lambda r: r["batch"])
                axes[row, 1].loglog(
                    [r["batch"] for r in sel], [r[key] for r in sel], "o-", label=f"N = {n}"
                )
            axes[row, 0].set_xlabel("links N")
            axes[row, 1].set_xlabel("batch B")
            for ax, ticks in ((axes[row, 0], ns), (axes[row, 1], bs)):
                ax.set_xticks(ticks, [str(t) for t in ticks])
                ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            for ax in axes[row]:
                ax.set_ylabel(label)
                ax.grid(True, which="both", alpha=0.3)
                ax.legend(fontsize=8)
        fig.suptitle(
            f"jaxsnake.sweep cost per rollout (default engine, chunk and solver "
            f"{default_solver_name()}, rtol 1e-6)"
        )
        fig.tight_layout()
        atomic_savefig(fig, os.path.join(RESULTS, stem + "-scaling.png"), dpi=120)
        plt.close(fig)

    rows = [r for r in summary_rows(results) if r[2] is not None and "demo" not in r[0]]
    if rows:
        fig, ax = plt.subplots(figsize=(9, 0.5 * len(rows) + 1.5))
        labels = [r[0] for r in rows]
        ax.barh(range(len(rows)), [r[2] for r in rows])
        ax.set_yticks(range(len(rows)), labels, fontsize=8)
        ax.set_xscale("log")
        ax.invert_yaxis()
        ax.set_xlabel("CPU ms per rollout (log scale)")
        ax.set_title("Per-rollout cost, N = 10, t1 = 10 s")
        ax.grid(True, axis="x", which="both", alpha=0.3)
        fig.tight_layout()
        atomic_savefig(fig, os.path.join(RESULTS, stem + "-per-rollout.png"), dpi=120)
        plt.close(fig)


def print_summary(results: dict) -> None:
    m = results["machine"]
    log("")
    log(
        f"Machine: {m['platform']}; CPU {m['cpu_model']}, {m['cpu_count']} cores; "
        f"JAX {m['jax']} ({m['jax_backend']}); load average at start {m['load_average']}"
    )
    rows = summary_rows(results)
    widths = [62, 10, 10, 8, 9, 9, 20]
    head = HEADERS[:7]
    log("  ".join(h[:w].ljust(w) for h, w in zip(head, widths, strict=True)) + "  notes")
    for row in rows:
        cells = []
        for value, w in zip(row[:7], widths, strict=True):
            if isinstance(value, float):
                text = f"{value:.4g}"
            else:
                text = "–" if value is None else str(value)
            cells.append(text[:w].ljust(w))
        log("  ".join(cells) + "  " + str(row[7]))
    if "scaling" in results:
        log("")
        log(scaling_table(results))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a small smoke run (minutes)")
    parser.add_argument(
        "--devices",
        type=int,
        default=HOST_DEVICES,
        help="XLA host devices for jaxsnake.sweep to shard over (default: one per core)",
    )
    parser.add_argument("--only", choices=SECTIONS, action="append", help="run only SECTION")
    parser.add_argument("--device-worker", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--profile-worker", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.device_worker:
        _device_worker(args.device_worker)
        return 0
    if args.profile_worker:
        batch, grad_batch = args.profile_worker
        _profile_worker(int(batch), int(grad_batch))
        return 0
    cfg = QUICK if args.quick else FULL
    stem = "throughput-quick" if args.quick else "throughput"
    path = os.path.join(RESULTS, stem + ".json")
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
    for name in SECTIONS:
        if name not in sections:
            continue
        log(f"[{name}]")
        t = time.perf_counter()
        globals()[f"section_{name}"](cfg, results, cache)
        results.setdefault("section_seconds", {})[name] = time.perf_counter() - t
        write_report(results, stem)
    results["total_seconds"] = time.perf_counter() - start
    write_report(results, stem)
    print_summary(results)
    log(f"\nResults: {os.path.relpath(path)} (.md, -scaling.png, -per-rollout.png)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
