r"""Gait tuning on exact Coulomb ground (G3C): gradients through the scheme against a fine grid.

The problem is `jaxsnake.benchmark_problem("G3C")`: G3's ten-link robot, lateral
undulation (amplitude, angular frequency, phase shift) under `LinearisingPD(20, 5)`, on
the book's exact `CoulombFriction(0.1, 1.0)` integrated by `MoreauTimeStepping` (1 ms);
maximise the average speed over [10, 20] s with the mean net actuator power at most
5 W.

- ``grid n^3``: every point of a regular n x n x n grid over the problem's box
  (amplitude in [0, 1.2] rad, angular frequency in [0.5, 4] rad/s, phase shift in
  [0.1, 1.5] rad), one `jaxsnake.sweep`, at two sizes; the finer grid's best feasible
  point is the reference. Its wall time includes its compilation.
- ``slsqp``: `optimise_gait(..., method="slsqp")` from the problem's initial gait.
- ``adam``: `optimise_gait` with its defaults (Adam, augmented Lagrangian) from the
  same start.

For each optimiser: the best feasible speed, and the wall time (compilation included:
each is the first call of its own shapes) and rollouts until its best feasible speed so
far came within 1 % of the fine grid's best, and of the best known speed (the best of
every run). A rollout with its gradient counts as one.

**Why the net power** (``--part power``, `coulomb-power.*`). At G3C's initial gait: the
mean absolute and net actuator power and the speed under `MoreauTimeStepping` as its
step halves from 2 ms, the lateral slip of the links, and the reverse-mode derivative of
both powers in the angular frequency against central differences of the same scheme.

Writes `benchmarks/results/coulomb-tuning.{json,md}` and `coulomb-power.{json,md}`
(``--quick``: a 3^3 and a 4^3 grid, short runs and three steps, ``*-quick.*``),
atomically.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import diffrax
import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402

import jaxsnake  # noqa: E402
from benchmarks._util import (  # noqa: E402
    atomic_write_json,
    atomic_write_text,
    log,
    machine_info,
    markdown_table,
)

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
FULL = dict(grids=(16, 24), slsqp_steps=40, adam_steps=150, steps_ms=(2.0, 1.0, 0.5, 0.25, 0.125))
QUICK = dict(grids=(3, 4), slsqp_steps=4, adam_steps=4, steps_ms=(2.0, 1.0, 0.5))
DIFFERENCES = (1e-2, 1e-3, 1e-4)  # rad/s, the central differences' steps
WITHIN = 0.01


def run_grid(points):
    robot, gait, controller, objective, (power,), bounds = jaxsnake.benchmark_problem("G3C")
    axes = [
        np.linspace(*bounds[name], points)
        for name in ("amplitude", "angular_frequency", "phase_shift")
    ]
    a, w, d = (v.ravel() for v in np.meshgrid(*axes, indexing="ij"))
    gaits = jaxsnake.LateralUndulation(a, w, d, np.zeros_like(a))
    start = time.perf_counter()
    trajectory = jaxsnake.sweep(
        robot, gaits, controller, objective.t_end, ts=np.asarray(objective.times)
    )
    f = np.asarray(eqx.filter_vmap(objective)(trajectory))
    g = np.asarray(eqx.filter_vmap(power)(trajectory))
    wall = time.perf_counter() - start
    ok = np.asarray(trajectory.success) & (g <= 0)
    best = int(np.argmax(np.where(ok, f, -np.inf)))
    return {
        "method": f"grid {points}^3",
        "rollouts": int(a.size),
        "failed": int(np.sum(~np.asarray(trajectory.success))),
        "wall_s": wall,
        "best": float(f[best]),
        "best_gait": [float(a[best]), float(w[best]), float(d[best])],
        "best_power_w": float(g[best] + power.max_power),
    }


def run_optimiser(method, steps):
    robot, gait, controller, objective, constraints, bounds = jaxsnake.benchmark_problem("G3C")
    start = time.perf_counter()
    result = jaxsnake.optimise_gait(
        robot,
        gait,
        controller,
        objective,
        constraints=constraints,
        bounds=bounds,
        steps=steps,
        method=method,
        # Reverse mode, named: the committed results were measured so (SLSQP's default for
        # at most eight variables is now forward mode).
        adjoint=diffrax.RecursiveCheckpointAdjoint(),
    )
    wall = time.perf_counter() - start
    h = result.history
    feasible_best = np.maximum.accumulate(np.where(h.feasible[:, 0], h.objective[:, 0], -np.inf))
    best_gait = [
        float(np.asarray(getattr(result.gait, k)))
        for k in ("amplitude", "angular_frequency", "phase_shift")
    ]
    return {
        "method": method,
        "rollouts": int(h.steps),
        "wall_s": wall,
        # the first row's time is after the compilation and its first rollout
        "row_wall_s": (np.asarray(h.wall_time) + (wall - float(h.wall_time[-1]))).tolist(),
        "best_so_far": feasible_best.tolist(),
        "best": result.objective if result.feasible else None,
        "best_gait": best_gait,
        "best_power_w": float(result.constraints[0] + constraints[0].max_power),
    }


def reach(run, target):
    """(rollouts, wall s) at which `run`'s best feasible speed first came within 1 % of
    `target`, or None."""
    hits = np.flatnonzero(np.asarray(run["best_so_far"]) >= (1 - WITHIN) * target)
    if hits.size == 0:
        return None, None
    i = int(hits[0])
    return i + 1, run["row_wall_s"][i]


def report(results, settings) -> str:
    grids, runs = results["grids"], results["optimisers"]
    reference = grids[-1]["best"]
    known = max([g["best"] for g in grids] + [r["best"] for r in runs if r["best"] is not None])
    rows = [
        [
            grid["method"],
            f"{grid['best']:.5f}",
            ", ".join(f"{v:.3f}" for v in grid["best_gait"]),
            f"{grid['best_power_w']:.3f}",
            grid["rollouts"],
            "–",
            "–",
            f"{grid['wall_s']:.1f}",
        ]
        for grid in grids
    ]
    for run in runs:
        n, t = reach(run, reference)
        n_known, t_known = reach(run, known)
        rows.append(
            [
                run["method"],
                "–" if run["best"] is None else f"{run['best']:.5f}",
                ", ".join(f"{v:.3f}" for v in run["best_gait"]),
                f"{run['best_power_w']:.3f}",
                run["rollouts"],
                "not reached" if n is None else f"{n} / {t:.1f}",
                "not reached" if n_known is None else f"{n_known} / {t_known:.1f}",
                f"{run['wall_s']:.1f}",
            ]
        )
    table = markdown_table(
        [
            "method",
            "best feasible v (m/s)",
            "at (A, ω, δ)",
            "net power (W)",
            "rollouts",
            "to 1 % of the fine grid: rollouts / s",
            "to 1 % of the best known: rollouts / s",
            "wall (s)",
        ],
        rows,
    )
    m = results["machine"]
    lines = [
        "# Gait tuning on exact Coulomb ground (G3C)",
        "",
        f"Machine: {m['platform']}, {m['cpu_model']}, {m['cpus_usable']} CPUs, JAX {m['jax']}, "
        "float64. One run after another in one process; the machine is shared, so wall "
        "times are noisy.",
        "",
        "G3's robot and gait on exact `CoulombFriction(0.1, 1.0)` (`MoreauTimeStepping`, 1 ms), "
        "maximise the speed over [10, 20] s with the mean net actuator power at most 5 W. "
        "The finer grid's best feasible point is the reference. Wall times include "
        "compilation. A rollout with its gradient counts as one.",
        "",
        table,
        "",
        f"- The fine grid ({grids[-1]['method']}) took {grids[-1]['wall_s']:.1f} s; a quarter "
        f"of it is {grids[-1]['wall_s'] / 4:.1f} s. Best known speed: {known:.5f} m/s.",
    ]
    return "\n".join(lines) + "\n"


def power_study(steps_ms):
    """The start gait's powers and speed as the step shrinks, its lateral slip, and the
    derivative of both powers in the angular frequency (AD against central differences)."""
    import jax.numpy as jnp

    from jaxsnake._optimise.rollout import make_rollout

    robot, gait, controller, objective, _, _ = jaxsnake.benchmark_problem("G3C")
    t0, t1 = objective.t_start, objective.t_end
    rows = []
    for h in steps_ms:
        trajectory = jaxsnake.simulate(
            robot, gait, controller, t1, ts=np.linspace(t0, t1, 1001), dt0=h * 1e-3
        )
        x = np.asarray(trajectory.x)
        n = robot.n_links
        vx, vy = (np.asarray(v) for v in jax.vmap(lambda s: jaxsnake.link_velocities(robot, s))(x))
        theta = x[:, :n]
        lateral = np.abs(-np.sin(theta) * vx + np.cos(theta) * vy)
        rows.append(
            {
                "step_ms": h,
                "absolute_power_w": float(trajectory.mean_power(t0, t1)),
                "net_power_w": float(trajectory.mean_power(t0, t1, absolute=False)),
                "speed": float(trajectory.average_speed(t0, t1)),
                "lateral_slip_median": float(np.median(lateral)),
                "lateral_slip_max": float(lateral.max()),
            }
        )
        log(f"  step {h} ms: {rows[-1]}")
    rollout = make_rollout(
        robot, controller, None, 1, 0.0, t1, np.array([t0, t1]), jaxsnake.SolveOptions(),
        default_tolerances=(1e-6, 1e-8),
    )  # fmt: skip

    def power(omega, absolute):
        batched = jaxsnake.LateralUndulation(
            gait.amplitude[None], omega[None], gait.phase_shift[None], gait.offset[None]
        )
        trajectory = jax.tree_util.tree_map(lambda a: a[0], rollout(batched))
        return trajectory.mean_power(t0, t1, absolute=absolute)

    omega = jnp.asarray(float(gait.angular_frequency))
    gradients = {}
    for absolute in (True, False):
        value = eqx.filter_jit(lambda w, a=absolute: power(w, a))
        derivative = float(eqx.filter_jit(jax.grad(lambda w, a=absolute: power(w, a)))(omega))
        differences = [float((value(omega + e) - value(omega - e)) / (2 * e)) for e in DIFFERENCES]
        gradients["absolute" if absolute else "net"] = {
            "reverse_mode": derivative,
            "central_differences": dict(zip(map(str, DIFFERENCES), differences, strict=True)),
        }
        log(f"  {'absolute' if absolute else 'net'}: AD {derivative:.4g}, FD {differences}")
    return {"steps": rows, "gradients": gradients, "joint_gait": joint_gait_study()}


def joint_gait_study(directions=3, seed=0):
    """At G19C's initial gait: the derivative of the speed and the net power along random
    unit directions in its 19 parameters, by reverse mode and by central differences
    (steps 1e-2 and 1e-3), on the exact ground and with a stick band of 1 mm/s
    (`MoreauTimeStepping(stick_velocity=1e-3)`)."""
    import jax.numpy as jnp

    from jaxsnake._optimise.rollout import evaluate_terms, make_rollout

    robot, gait, controller, objective, constraints, _ = jaxsnake.benchmark_problem("G19C")
    t0, t1 = objective.t_start, objective.t_end
    z0 = jnp.concatenate([gait.amplitudes, gait.phases, jnp.atleast_1d(gait.angular_frequency)])
    n = gait.amplitudes.shape[0]
    rng = np.random.default_rng(seed)
    unit = [d / np.linalg.norm(d) for d in rng.normal(size=(directions, z0.size))]
    out = {}
    for label, band in (("exact", None), ("stick band 1 mm/s", 1e-3)):
        solver = None if band is None else jaxsnake.MoreauTimeStepping(stick_velocity=band)
        rollout = make_rollout(
            robot, controller, None, 1, 0.0, t1, np.array([t0, t1]),
            jaxsnake.SolveOptions(solver=solver), default_tolerances=(1e-6, 1e-8),
        )  # fmt: skip

        def terms(z, rollout=rollout):
            batched = jaxsnake.JointGait(
                z[:n][None], z[n : 2 * n][None], z[2 * n :], gait.offsets[None]
            )
            f, g = evaluate_terms(objective, constraints, rollout(batched))
            return jnp.stack([f[0], g[0, 0]])

        value = eqx.filter_jit(terms)
        jacobian = np.asarray(eqx.filter_jit(jax.jacrev(terms))(z0))
        rows = []
        for d in unit:
            d = jnp.asarray(d)
            row = {"reverse_mode": (jacobian @ np.asarray(d)).tolist()}
            for e in (1e-2, 1e-3):
                row[f"central_{e:g}"] = np.asarray(
                    (value(z0 + e * d) - value(z0 - e * d)) / (2 * e)
                ).tolist()
            rows.append(row)
            log(f"  {label}: {row}")
        out[label] = rows
    return out


def power_report(results) -> str:
    study = results["power"]
    rows = [
        [
            f"{r['step_ms']:g}",
            f"{r['absolute_power_w']:.4f}",
            f"{r['net_power_w']:.4f}",
            f"{r['speed']:.5f}",
            f"{1e3 * r['lateral_slip_median']:.3f} / {1e3 * r['lateral_slip_max']:.3f}",
        ]
        for r in study["steps"]
    ]
    table = markdown_table(
        [
            "step (ms)",
            "absolute power (W)",
            "net power (W)",
            "speed (m/s)",
            "lateral slip, median / max (mm/s)",
        ],
        rows,
    )
    grads = [
        [kind, f"{g['reverse_mode']:.4g}"] + [f"{v:.4g}" for v in g["central_differences"].values()]
        for kind, g in study["gradients"].items()
    ]
    grad_table = markdown_table(
        ["power", "reverse mode (W s/rad)"]
        + [f"central difference, {e:g} rad/s" for e in DIFFERENCES],
        grads,
    )
    joint_rows = []
    for label, rows in study["joint_gait"].items():
        for k, row in enumerate(rows):
            joint_rows.append(
                [label, k]
                + [
                    " / ".join(
                        f"{row[key][i]:.4g}"
                        for key in ("reverse_mode", "central_0.01", "central_0.001")
                    )
                    for i in (0, 1)
                ]
            )
    joint_table = markdown_table(
        [
            "ground",
            "direction",
            "d speed: AD / FD 1e-2 / FD 1e-3 (m/s per unit step)",
            "d net power: AD / FD 1e-2 / FD 1e-3 (W per unit step)",
        ],
        joint_rows,
    )
    m = results["machine"]
    return (
        "## G3C's start gait: the absolute and the net actuator power on exact Coulomb ground\n\n"
        f"Machine: {m['platform']}, {m['cpu_model']}, JAX {m['jax']}, float64.\n\n"
        "`MoreauTimeStepping` at its step, the gait (0.5, 1.5, 0.6) of G3, powers and speed "
        "over [10, 20] s; the lateral slip is each link's velocity along its normal, over "
        "all links and 1001 samples.\n\n"
        f"{table}\n\n"
        "The derivative of each power in the angular frequency at the default 1 ms step, "
        "by reverse mode through the scheme and by central differences of it:\n\n"
        f"{grad_table}\n\n"
        "## G19C's start gait: derivatives along random directions in its 19 parameters\n\n"
        "The speed's and the net power's derivative along three random unit directions "
        "(amplitudes, phases, frequency), by reverse mode and by central differences of "
        "steps 1e-2 and 1e-3, on the exact ground and with a stick band of 1 mm/s "
        "(`MoreauTimeStepping(stick_velocity=1e-3)`: a stuck link creeps at up to 1 mm/s):\n\n"
        f"{joint_table}\n"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a smoke-size run")
    parser.add_argument(
        "--part", choices=("tuning", "power", "all"), default="all", help="what to run"
    )
    args = parser.parse_args(argv)
    settings = QUICK if args.quick else FULL
    suffix = "-quick" if args.quick else ""
    if args.part in ("power", "all"):
        log("the power measures at the start gait")
        results = {"machine": machine_info(), "power": power_study(settings["steps_ms"])}
        atomic_write_json(os.path.join(RESULTS, f"coulomb-power{suffix}.json"), results)
        atomic_write_text(os.path.join(RESULTS, f"coulomb-power{suffix}.md"), power_report(results))
        if args.part == "power":
            return 0
    grids = []
    for points in settings["grids"]:
        log(f"grid {points}^3")
        grids.append(run_grid(points))
        log(f"  best {grids[-1]['best']:.5f} in {grids[-1]['wall_s']:.1f} s")
    runs = []
    for method, steps in (("slsqp", settings["slsqp_steps"]), ("adam", settings["adam_steps"])):
        log(f"{method}, {steps} rollouts")
        runs.append(run_optimiser(method, steps))
        log(f"  best {runs[-1]['best']} in {runs[-1]['wall_s']:.1f} s")
    results = {"machine": machine_info(), "settings": settings, "grids": grids, "optimisers": runs}
    stem = "coulomb-tuning" + suffix
    atomic_write_json(os.path.join(RESULTS, stem + ".json"), results)
    atomic_write_text(os.path.join(RESULTS, stem + ".md"), report(results, settings))
    return 0


if __name__ == "__main__":
    sys.exit(main())
