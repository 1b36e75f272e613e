r"""TorquePD: what does a rollout cost, with which solver, against W?

W is the throughput workload (`workload.py`: N = 10, viscous friction, `LinearisingPD(20,
5)`, drawn lateral-undulation gaits, t1 = 10 s, rtol 1e-6, atol 1e-8, float64) with its
default solver (Dopri8). WT is W with `TorquePD(kp=5, kd=0.5)` in place of the
linearising controller, whose gains act on the small link inertia J = ml²/3 and make the
closed loop stiff; WT-sat adds `max_torque = 0.5` N m.

Three sections, all in one process, so that every ratio is measured side by side:

- `main`: `jaxsnake.sweep` per rollout on W and on WT and WT-sat with each candidate
  solver — `ClosedLoopRosenbrock` (jaxsnake/_solvers/closed_loop_rosenbrock.py: Rodas5P with the exact
  Jacobian, on the shared engine and on the per-rollout engine; ROS34PW2 with the exact
  Jacobian and with a W-matrix of the PD torque alone), Tsit5 and Kvaerno5 (the current
  default, which sweeps rollout by rollout; timed on a few rollouts) — with steps, and the
  final CM position against a tight reference (Tsit5, rtol 1e-10, atol 1e-12) on the
  first rollouts. Target: WT and WT-sat at most 10x W per rollout, within 1e-5 m.
- `gains`: TorquePD(kp, 0.1 kp) for kp in {1, 5, 50, 500} on a shorter horizon (t1 =
  2 s, step budget 2^18), each candidate solver: cost per rollout, steps, error against
  the tight reference. This is the table behind a per-kp choice of default solver.
- `floor`: the pieces of one Rosenbrock step per rollout (a vector-field evaluation of W
  and of WT, the forward-mode Jacobian of WT's closed loop, one stage solve), so that
  steps x cost per step can be read beside the measured cost.

Every time is a median after a warm-up that compiles the same shapes on a 1 ms horizon;
wall time and process CPU time (all threads) are both recorded. jaxsnake runs on JAX's
default CPU device. Writes `benchmarks/results/torque-scheme.{json,md}` (`--quick`:
`torque-scheme-quick.*`), atomically.
"""

from __future__ import annotations

import argparse
import os
import time

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import diffrax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxsnake  # noqa: E402
from benchmarks._util import (  # noqa: E402
    atomic_write_json,
    atomic_write_text,
    log,
    machine_info,
    markdown_table,
    measure,
    per_rollout,
)
from benchmarks.workload import (  # noqa: E402
    ACCURACY_TARGET,
    ATOL,
    N_LINKS,
    RTOL,
    T1,
    broadcast_leaves,
    controller,
    draw_parameters,
    make_gait,
    make_robot,
    vector_field,
)

# The solver under test is not exported by jaxsnake (yet): it is passed as `solver=`.
from jaxsnake._solvers.closed_loop_rosenbrock import ClosedLoopRosenbrock, _ClosedLoopJacobian  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
KP, KD, MAX_TORQUE = 5.0, 0.5, 0.5
REF = dict(solver=diffrax.Tsit5(), rtol=1e-10, atol=1e-12, max_steps=2**21)
GAINS_T1, GAINS_MAX_STEPS = 2.0, 2**18

FULL = dict(batch=64, small=16, few=2, reference=8, repeats=3, gains=(1.0, 5.0, 50.0, 500.0))
QUICK = dict(batch=8, small=4, few=1, reference=2, repeats=1, gains=(1.0, 50.0))


def _sweep(robot, gait, ctrl, t1, **kwargs):
    return jaxsnake.sweep(robot, gait, ctrl, t1, ts=jnp.asarray([t1]), **kwargs)


def _final_cm(trajectory) -> np.ndarray:
    return np.asarray(trajectory.x[:, -1, N_LINKS : N_LINKS + 2])


def _timed(robot, gait, ctrl, t1, repeats, **kwargs):
    """`(per-rollout figures, trajectory)` of `sweep`, compiled on a 1 ms horizon first."""
    timing, trajectory = measure(
        lambda: _sweep(robot, gait, ctrl, t1, rtol=RTOL, atol=ATOL, **kwargs),
        warmup_fn=lambda: _sweep(robot, gait, ctrl, 1e-3, rtol=RTOL, atol=ATOL, **kwargs),
        repeats=repeats,
    )
    batch = trajectory.x.shape[0]
    steps = np.asarray(trajectory.num_steps)
    return (
        dict(
            per_rollout(timing, batch),
            batch=batch,
            steps_max=int(steps.max()),
            steps_mean=float(steps.mean()),
            success=bool(np.all(np.asarray(trajectory.success))),
        ),
        trajectory,
    )


def _case(name, robot, params, ctrl, t1, reference_cm, repeats, **kwargs):
    """One row: the sweep of the first `len(params)` rollouts, its error on the first
    rollouts that have a reference."""
    gait = make_gait(params)
    start = time.perf_counter()
    row, trajectory = _timed(robot, gait, ctrl, t1, repeats, **kwargs)
    compared = min(len(reference_cm), row["batch"])
    error = np.abs(_final_cm(trajectory)[:compared] - reference_cm[:compared]).max(axis=1)
    row.update(
        name=name,
        t1=t1,
        max_error_m=float(np.max(error)),
        compared=compared,
        ms_per_step_cpu=row["cpu_ms"] / max(row["steps_mean"], 1),
        seconds_taken=time.perf_counter() - start,
    )
    log(
        f"  {name}: {row['cpu_ms']:.4g} ms CPU / rollout ({row['wall_ms']:.4g} wall), "
        f"steps max {row['steps_max']}, error {row['max_error_m']:.2g} m, B={row['batch']}"
    )
    return row


def _reference_cm(robot, params, ctrl, t1, **options):
    trajectory = _sweep(robot, make_gait(params), ctrl, t1, **{**REF, **options})
    assert bool(np.all(np.asarray(trajectory.success))), "the reference failed"
    return _final_cm(trajectory)


def run_main(cfg) -> dict:
    robot = make_robot()
    params = draw_parameters(cfg["batch"])
    first = lambda k: params[:k]  # noqa: E731 -- row b is the same whatever B
    b, small, few = cfg["batch"], cfg["small"], cfg["few"]
    log("main: references")
    ref_w = _reference_cm(robot, first(cfg["reference"]), controller(), T1, solver=diffrax.Dopri8())
    rows = [_case("W, LinearisingPD(20, 5), Dopri8", robot, first(b), controller(), T1, ref_w,
                  cfg["repeats"])]  # fmt: skip
    for label, max_torque in (("WT", None), ("WT-sat", MAX_TORQUE)):
        ctrl = jaxsnake.TorquePD(KP, KD, max_torque=max_torque)
        log(f"main: {label} reference")
        ref = _reference_cm(robot, first(cfg["reference"]), ctrl, T1)
        sat_batch = small if max_torque is not None else b
        cases = [
            ("ClosedLoopRosenbrock (Rodas5P), shared", sat_batch, dict(solver=ClosedLoopRosenbrock())),
            ("ClosedLoopRosenbrock (Rodas5P), per_rollout", small,
             dict(solver=ClosedLoopRosenbrock(), engine="per_rollout")),
            ("ClosedLoopRosenbrock (ROS34PW2), shared", small,
             dict(solver=ClosedLoopRosenbrock(method="ros34pw2"))),
            ("ClosedLoopRosenbrock (ROS34PW2, W = PD torque only), shared", small,
             dict(solver=ClosedLoopRosenbrock(method="ros34pw2", jacobian="pd_torque"))),
            ("Tsit5, shared", sat_batch, dict(solver=diffrax.Tsit5())),
            ("Kvaerno5 (Diffrax's implicit solver; each rollout alone)", few, dict(solver=diffrax.Kvaerno5())),
        ]  # fmt: skip
        for name, batch, kwargs in cases:
            repeats = 1 if batch <= few or "Kvaerno5" in name else cfg["repeats"]
            rows.append(
                _case(f"{label}, {name}", robot, first(batch), ctrl, T1, ref, repeats, **kwargs)
            )
    w = rows[0]
    for row in rows:
        row["cpu_ratio_to_W"] = row["cpu_ms"] / w["cpu_ms"]
        row["wall_ratio_to_W"] = row["wall_ms"] / w["wall_ms"]
    return dict(rows=rows)


def run_gains(cfg) -> dict:
    robot = make_robot()
    params = draw_parameters(cfg["batch"])
    b, few = cfg["batch"], cfg["few"]
    rows = []
    for kp in cfg["gains"]:
        ctrl = jaxsnake.TorquePD(kp, 0.1 * kp)
        log(f"gains: kp = {kp:g} reference")
        ref = _reference_cm(robot, params[: cfg["reference"]], ctrl, GAINS_T1)
        explicit_batch = b if kp <= 5 else cfg["small"] // 2 or 1
        cases = [
            ("ClosedLoopRosenbrock (Rodas5P)", b, dict(solver=ClosedLoopRosenbrock())),
            ("Tsit5", explicit_batch, dict(solver=diffrax.Tsit5())),
            ("Dopri8", explicit_batch, dict(solver=diffrax.Dopri8())),
            ("Kvaerno5", few, dict(solver=diffrax.Kvaerno5())),
        ]
        for name, batch, kwargs in cases:
            row = _case(
                f"kp={kp:g}, {name}", robot, params[:batch], ctrl, GAINS_T1, ref, 1,
                max_steps=GAINS_MAX_STEPS, **kwargs,
            )  # fmt: skip
            row.update(kp=kp, kd=0.1 * kp, solver=name)
            rows.append(row)
    return dict(rows=rows, t1=GAINS_T1, max_steps=GAINS_MAX_STEPS)


def _per_call_us(fn, args, batch, calls=50) -> float:
    """Least process CPU time per call over three runs of `calls`, in µs per rollout."""
    fn = jax.jit(fn)
    jax.block_until_ready(fn(*args))
    best = np.inf
    for _ in range(3):
        start = time.process_time()
        for _ in range(calls):
            out = fn(*args)
        jax.block_until_ready(out)
        best = min(best, (time.process_time() - start) / calls)
    return 1e6 * best / batch


def run_floor(cfg) -> dict:
    batch = cfg["batch"]
    robot = broadcast_leaves(make_robot(), batch)
    gait = broadcast_leaves(make_gait(draw_parameters(batch)), batch)
    rng = np.random.default_rng(0)
    y = jnp.asarray(rng.normal(scale=0.3, size=(2 * N_LINKS + 6, batch)))
    pieces = {}
    for label, ctrl in (("W", controller()), ("WT", jaxsnake.TorquePD(KP, KD))):
        ctrl = broadcast_leaves(ctrl, batch)
        pieces[f"vector field, {label}"] = _per_call_us(
            lambda y, c: vector_field(robot, gait, c, 0.3, y), (y, ctrl), batch
        )
    ctrl = broadcast_leaves(jaxsnake.TorquePD(KP, KD), batch)
    term = jaxsnake.ClosedLoopTerm(robot, gait, ctrl)

    def linearise(y, term):
        return _ClosedLoopJacobian.linearise(term, 0.3, y, 0.004)

    pieces["Jacobian of WT (forward mode, 2N+5 products) and its factorisation"] = _per_call_us(
        linearise, (y, term), batch
    )
    _, matrix = jax.jit(linearise)(y, term)
    pieces["one stage solve"] = _per_call_us(lambda m, r: m.solve(r, 0.01), (matrix, y), batch)
    stages = 8
    per_step = (
        stages * pieces["vector field, WT"]
        + pieces["Jacobian of WT (forward mode, 2N+5 products) and its factorisation"]
        + stages * pieces["one stage solve"]
    )
    for name, value in pieces.items():
        log(f"  {name}: {value:.3g} µs CPU / rollout")
    log(f"  model of one Rodas5P step: {per_step:.3g} µs CPU / rollout")
    return dict(batch=batch, us_per_rollout=pieces, rodas5p_step_model_us=per_step)


def _report(results, quick) -> str:
    machine = results["machine"]
    main_rows = results["main"]["rows"]
    w = main_rows[0]
    lines = [
        "# TorquePD: solvers against W" + (" (quick run)" if quick else ""),
        "",
        f"Machine: {machine['cpu_model']}, {machine['cpu_count']} cores shared with other "
        f"users (load average {', '.join(f'{v:.2g}' for v in machine['load_average'])} at "
        f"start); JAX {machine['jax']} on {machine['jax_devices']}, float64. CPU time is the "
        "process's (all threads), the steadier figure on a shared machine; wall time beside "
        "it. Written by `benchmarks/torque_scheme.py`.",
        "",
        f"## W and WT (t1 = {T1:g} s, rtol {RTOL:g}, atol {ATOL:g})",
        "",
        f"WT: TorquePD(kp={KP:g}, kd={KD:g}); WT-sat: the same with max_torque = "
        f"{MAX_TORQUE:g} N m. Error: the largest distance of the final CM from a tight "
        "reference (Tsit5, rtol 1e-10, atol 1e-12; Dopri8 for W) over the first "
        f"rollouts (`compared`). Target: at most 10x W per rollout and within "
        f"{ACCURACY_TARGET:g} m.",
        "",
        markdown_table(
            [
                "case",
                "B",
                "CPU ms / rollout",
                "wall ms / rollout",
                "÷ W (CPU)",
                "÷ W (wall)",
                "steps max",
                "steps mean",
                "CPU µs / step",
                "error m",
                "compared",
                "ok",
            ],
            [
                [
                    r["name"],
                    r["batch"],
                    r["cpu_ms"],
                    r["wall_ms"],
                    r["cpu_ratio_to_W"],
                    r["wall_ratio_to_W"],
                    r["steps_max"],
                    r["steps_mean"],
                    1e3 * r["ms_per_step_cpu"],
                    r["max_error_m"],
                    r["compared"],
                    r["success"],
                ]
                for r in main_rows
            ],
        ),  # fmt: skip
        "",
        f"W itself: {w['cpu_ms']:.3g} ms CPU per rollout, {w['steps_max']} steps.",
        "",
        f"## TorquePD(kp, 0.1 kp) by gain (t1 = {GAINS_T1:g} s, step budget "
        f"{results['gains']['max_steps']})",
        "",
        markdown_table(
            [
                "kp",
                "solver",
                "B",
                "CPU ms / rollout",
                "wall ms / rollout",
                "steps max",
                "error m",
                "ok",
            ],
            [
                [
                    r["kp"],
                    r["solver"],
                    r["batch"],
                    r["cpu_ms"],
                    r["wall_ms"],
                    r["steps_max"],
                    r["max_error_m"],
                    r["success"],
                ]
                for r in results["gains"]["rows"]
            ],
        ),  # fmt: skip
        "",
        f"## The cost of one step (B = {results['floor']['batch']}, least CPU µs per rollout)",
        "",
        markdown_table(
            ["piece", "CPU µs / rollout"],
            list(results["floor"]["us_per_rollout"].items())
            + [
                [
                    "model of one Rodas5P step: 8 fields + Jacobian + 8 solves",
                    results["floor"]["rodas5p_step_model_us"],
                ]
            ],
        ),  # fmt: skip
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a small smoke run")
    parser.add_argument("--only", action="append", choices=("main", "gains", "floor"))
    options = parser.parse_args(argv)
    cfg = QUICK if options.quick else FULL
    stem = "torque-scheme-quick" if options.quick else "torque-scheme"
    results = dict(machine=machine_info(), config=cfg)
    log(f"machine: {results['machine']['cpu_model']}, load {results['machine']['load_average']}")
    sections = options.only or ["main", "gains", "floor"]
    runners = dict(main=run_main, gains=run_gains, floor=run_floor)
    for section in ("main", "gains", "floor"):
        if section in sections:
            log(f"section {section}")
            results[section] = runners[section](cfg)
    missing = [s for s in ("main", "gains", "floor") if s not in results]
    if missing:  # a partial run: keep the other sections of the last full one
        import json

        path = os.path.join(RESULTS, f"{stem}.json")
        if os.path.exists(path):
            with open(path) as file:
                previous = json.load(file)
            for section in missing:
                if section in previous:
                    results[section] = previous[section]
    atomic_write_json(os.path.join(RESULTS, f"{stem}.json"), results)
    if all(s in results for s in ("main", "gains", "floor")):
        atomic_write_text(os.path.join(RESULTS, f"{stem}.md"), _report(results, options.quick))
    log(f"wrote {os.path.join(RESULTS, stem)}.*")


if __name__ == "__main__":
    main()
