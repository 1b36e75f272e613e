"""Which integration scheme for which case: friction law x controller x gains, measured.

For every friction law (viscous, smoothed Coulomb, exact Coulomb; exact directional
Coulomb takes the same scheme as exact Coulomb), controller (`LinearisingPD`, `TorquePD`) and proportional gain kp in
{1, 5, 50, 500}, every candidate scheme that applies is run on the same rollouts of W's
gaits through `jaxsnake.sweep`, and its CPU time per rollout and its error against a
tight reference of the same case are recorded. The table says which candidate is the
cheapest within the accuracy target, and whether `jaxsnake.default_solver` picks it.

```bash
python -m benchmarks.solver_table            # B = 4, t1 = 3 s
python -m benchmarks.solver_table --quick    # B = 4, t1 = 1 s, kp in {5, 500}
```

The accuracy target is the final CM position within 1e-5 m of the reference for the
smooth laws (the tolerance of W); the exact laws are first order in their step, and for
them it is the average forward velocity over the second half within 0.3 % of the
reference. The references: the same law with Tsit5 at rtol 1e-10, and for the exact laws
`MoreauTimeStepping` at a tenth of its default step.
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
from benchmarks._util import atomic_write_json, atomic_write_text, log, machine_info  # noqa: E402
from benchmarks.sections.exact_friction import average_forward_velocity  # noqa: E402
from benchmarks.workload import draw_parameters, make_gait, make_robot  # noqa: E402

try:  # the structure-exploiting scheme for torque control, where this version has it
    from jaxsnake._torque_scheme import ClosedLoopRosenbrock  # noqa: E402
except ImportError:  # pragma: no cover
    ClosedLoopRosenbrock = None

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
POSITION_TARGET = 1e-5  # m
VELOCITY_TARGET = 3e-3  # relative
FRICTIONS = {
    "viscous": lambda: jaxsnake.ViscousFriction(1.0, 10.0),
    "coulomb_smoothed": lambda: jaxsnake.CoulombFriction(0.1, 1.0, smoothing=1e-3),
    "coulomb_exact": lambda: jaxsnake.CoulombFriction(0.1, 1.0),
}


def controllers(gains):
    """LinearisingPD and TorquePD at each kp; kd critically damps the tracking error of
    (2.45) for the first and is a tenth of kp for the second."""
    for kp in gains:
        yield "LinearisingPD", kp, jaxsnake.LinearisingPD(kp, 2.0 * np.sqrt(kp))
        yield "TorquePD", kp, jaxsnake.TorquePD(kp, 0.1 * kp)
        yield "TorquePD, max_torque 0.5", kp, jaxsnake.TorquePD(kp, 0.1 * kp, max_torque=0.5)


def candidates(robot, controller):
    """The schemes that apply to this case: name -> solver."""
    exact = robot.friction.sliding_force_bounds(robot.mass) is not None
    linearising = isinstance(controller, jaxsnake.AbstractLinearisingController)
    out = {}
    takes_torques = isinstance(controller, jaxsnake.AbstractTorqueController)
    if exact:
        if linearising or takes_torques:
            out["MoreauTimeStepping"] = jaxsnake.MoreauTimeStepping()
        return out
    if robot.friction.viscous_coefficients() is not None:
        # Viscous ground is one quadratic term of the implicit step: first order, so it
        # meets a 1e-5 m target only at small steps; listed for its cost.
        out["MoreauTimeStepping"] = jaxsnake.MoreauTimeStepping()
    out["Dopri8"] = diffrax.Dopri8()
    out["Tsit5"] = diffrax.Tsit5()
    out["Kvaerno5"] = diffrax.Kvaerno5()
    if ClosedLoopRosenbrock is not None and isinstance(controller, jaxsnake.TorquePD):
        out["ClosedLoopRosenbrock"] = ClosedLoopRosenbrock()
    return out


def run_case(robot, gaits, controller, solver, t1, ts, **kwargs):
    started, cpu = time.perf_counter(), time.process_time()
    trajectory = jaxsnake.sweep(
        robot, gaits, controller, t1, ts=ts, solver=solver, progress=False, **kwargs
    )
    jax.block_until_ready(trajectory.x)
    return trajectory, time.perf_counter() - started, time.process_time() - cpu


def reference(robot, gaits, controller, t1, ts):
    if robot.friction.sliding_force_bounds(robot.mass) is not None:
        trajectory, *_ = run_case(
            robot, gaits, controller, jaxsnake.MoreauTimeStepping(), t1, ts, dt0=1e-4
        )
        return trajectory
    # Tsit5 at a tight tolerance: a stiff case is bounded by stability, not accuracy, so it
    # costs about what it costs at the default tolerance, and it shares no code with the
    # implicit candidates.
    trajectory, *_ = run_case(
        robot, gaits, controller, diffrax.Tsit5(), t1, ts, rtol=1e-10, atol=1e-12,
        max_steps=2**22,
    )  # fmt: skip
    return trajectory


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a small smoke run")
    parser.add_argument(
        "--relabel",
        action="store_true",
        help="recompute the default column of the existing results (no simulation)",
    )
    parser.add_argument(
        "--friction",
        action="append",
        choices=tuple(FRICTIONS),
        help="rerun only this law's rows (repeatable), keeping the others from the existing "
        "results",
    )
    args = parser.parse_args()
    if args.relabel:
        return relabel("solver-table-quick" if args.quick else "solver-table")
    batch, t1 = (4, 1.0) if args.quick else (4, 3.0)
    gains = (5.0, 500.0) if args.quick else (1.0, 5.0, 50.0, 500.0)
    ts = jnp.linspace(t1 / 2, t1, 51)
    params = draw_parameters(batch)
    gaits = make_gait(params)
    info = machine_info()
    info["summary"] = (
        f"{info['cpu_model']}, {info['cpu_count']} cores, load {info['load_average']} at start; "
        f"JAX {info['jax']}, float64"
    )
    log(f"solver table: B = {batch}, t1 = {t1} s; {info['summary']}")
    rows = []
    kept = {}
    table = "solver-table-quick" if args.quick else "solver-table"
    if args.friction:
        import json

        with open(os.path.join(RESULTS, f"{table}.json")) as handle:
            previous = json.load(handle)
        kept = {
            (row["friction"], row["controller"], row["kp"]): row
            for row in previous["rows"]
            if row["friction"] not in args.friction
        }
        info["summary"] += f"; the {', '.join(args.friction)} rows rerun then"
        info["previous_summary"] = previous["machine"]["summary"]
    for law, make_friction in FRICTIONS.items():
        if args.friction and law not in args.friction:
            rows.extend(row for key, row in kept.items() if key[0] == law)
            continue
        robot = make_robot(friction=make_friction())
        for kind, kp, controller in controllers(gains):
            case = dict(friction=law, controller=kind, kp=kp)
            try:
                default = type(jaxsnake.default_solver(robot, controller)).__name__
            except ValueError as error:
                default = f"refused: {error}"
            ref = reference(robot, gaits, controller, t1, ts)
            if ref is None:
                rows.append({**case, "default": default, "results": {}, "best": None})
                log(f"  {law:18s} {kind:14s} kp={kp:<5g} no scheme applies ({default[:60]})")
                continue
            exact = robot.friction.sliding_force_bounds(robot.mass) is not None
            results = {}
            for name, solver in candidates(robot, controller).items():
                # An implicit Diffrax solver integrates each rollout alone: time a few.
                rows_used = 1 if name == "Kvaerno5" else batch
                sub = make_gait(params[:rows_used])
                try:
                    # Compile on a 1 ms horizon with the same shapes and options.
                    run_case(
                        robot, sub, controller, solver, 1e-3, ts * (1e-3 / t1), max_steps=2**18
                    )
                    trajectory, wall, cpu = run_case(
                        robot, sub, controller, solver, t1, ts, max_steps=2**18
                    )
                except Exception as error:  # a solver that cannot run this case
                    results[name] = {"error": f"{type(error).__name__}: {error}"[:200]}
                    continue
                ok = np.asarray(trajectory.success)
                if exact:
                    v = average_forward_velocity(trajectory, robot)
                    v_ref = average_forward_velocity(ref, robot)
                    err = float(np.max(np.abs(v - v_ref[:rows_used]) / np.abs(v_ref[:rows_used])))
                    met = err <= VELOCITY_TARGET
                else:
                    p = np.asarray(trajectory.x[:, -1, robot.n_links : robot.n_links + 2])
                    p_ref = np.asarray(ref.x[:rows_used, -1, robot.n_links : robot.n_links + 2])
                    err = float(np.nanmax(np.linalg.norm(p - p_ref, axis=1)))
                    met = err <= POSITION_TARGET
                results[name] = {
                    "rollouts": rows_used,
                    "cpu_ms": 1e3 * cpu / rows_used,
                    "wall_ms": 1e3 * wall / rows_used,
                    "steps_max": int(np.max(np.asarray(trajectory.num_steps))),
                    "all_succeeded": bool(ok.all()),
                    "error": err if np.isfinite(err) else None,
                    "met": bool(met and ok.all()),
                }
            good = {k: v for k, v in results.items() if v.get("met")}
            best = min(good, key=lambda k: good[k]["cpu_ms"]) if good else None
            rows.append({**case, "default": default, "results": results, "best": best})
            summary = ", ".join(
                f"{k} {v['cpu_ms']:.2f} ms{'' if v['met'] else ' (misses)'}"
                if "cpu_ms" in v
                else f"{k} fails"
                for k, v in results.items()
            )
            log(f"  {law:18s} {kind:14s} kp={kp:<5g} default {default}, best {best}: {summary}")
    out = {"machine": info, "batch": batch, "t1": t1, "rows": rows}
    atomic_write_json(os.path.join(RESULTS, f"{table}.json"), out)
    atomic_write_text(os.path.join(RESULTS, f"{table}.md"), markdown(out))
    log(f"wrote benchmarks/results/{table}.json and .md")


def relabel(name: str) -> None:
    """Recompute which scheme `jaxsnake.default_solver` picks in every row of the results
    (the measurements themselves do not depend on it), after a change of the rule."""
    import json

    path = os.path.join(RESULTS, f"{name}.json")
    with open(path) as handle:
        out = json.load(handle)
    gains = {row["kp"] for row in out["rows"]}
    made = {
        (law, kind, kp): (make_robot(friction=make()), controller)
        for law, make in FRICTIONS.items()
        for kind, kp, controller in controllers(sorted(gains))
    }
    for row in out["rows"]:
        robot, controller = made[(row["friction"], row["controller"], row["kp"])]
        try:
            row["default"] = type(jaxsnake.default_solver(robot, controller)).__name__
        except ValueError as error:
            row["default"] = f"refused: {error}"
    atomic_write_json(path, out)
    atomic_write_text(os.path.join(RESULTS, f"{name}.md"), markdown(out))
    log(f"relabelled benchmarks/results/{name}.json and .md")


def markdown(out) -> str:
    lines = [
        f"# Which scheme for which case (B = {out['batch']}, t1 = {out['t1']:g} s)",
        "",
        f"Machine: {out['machine']['summary']}. CPU ms per rollout of `jaxsnake.sweep`; "
        "the error is the final CM position against a tight reference (m) for the smooth "
        "laws, target 1e-5 m, and the relative error of the average forward velocity over "
        "the second half for the exact laws, target 0.3 %. Kvaerno5 integrates each rollout "
        "alone and is timed on 1. 'best' is the cheapest candidate within the target.",
        "",
        "| friction | controller | kp | candidates: CPU ms / rollout (error) | best | default | default is best |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in out["rows"]:
        cells = []
        for name, r in row["results"].items():
            if "cpu_ms" in r:
                err = "–" if r["error"] is None else f"{r['error']:.1e}"
                flag = "" if r["met"] else ", misses"
                cells.append(f"{name} {r['cpu_ms']:.3g} ({err}{flag})")
            else:
                cells.append(f"{name}: fails")
        default = row["default"]
        short = default if not default.startswith("refused") else "refused"
        same = "–" if row["best"] is None else ("yes" if row["best"] == default else "no")
        lines.append(
            f"| {row['friction']} | {row['controller']} | {row['kp']:g} | "
            f"{'; '.join(cells) or 'none applies'} | {row['best'] or '–'} | {short} | {same} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
