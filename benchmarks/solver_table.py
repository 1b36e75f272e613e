"""Which integration scheme for which case: ground x friction law x controller x gain, measured.

For every ground (open, a slope, W's field of pegs), friction law (viscous, smoothed
Coulomb, exact Coulomb, exact directional Coulomb), controller (`LinearisingPD`,
`TorquePD`, `TorquePD` with `max_torque`) and proportional gain kp in {1, 5, 20, 50, 500} (and any
other gain whose rows `--kp` added), every solver that jaxsnake's solver rules allow for the case
(`jaxsnake._solver_rules.check_solver`, over `POOL`) is run on the same rollouts of W's
gaits through `jaxsnake.sweep`, and its CPU time per rollout and its error against a
tight reference of the same case are recorded. The table says which allowed solver is the
cheapest within the accuracy target, and whether `jaxsnake.default_solver` picks it. So
both the candidates and the default column come from the rules, and a change of the rules
shows in the next run (or at once, with `--relabel`, in the default column).

```bash
python -m benchmarks.solver_table            # B = 4, t1 = 3 s
python -m benchmarks.solver_table --quick    # B = 4, t1 = 1 s, kp in {5, 500}
python -m benchmarks.solver_table --ground pegs   # rerun one ground's rows, keep the rest
python -m benchmarks.solver_table --friction coulomb_smoothed --kp 20   # add a gain's rows
```

The accuracy target is the final CM position within 1e-5 m of the reference for the
smooth laws on open ground and on the slope (the tolerance of W), against Tsit5 at rtol
1e-10. Where the case is integrated only to first order (exact laws, and every law among
pegs, where only `MoreauTimeStepping` applies) the target is the average forward velocity
over the second half within 0.3 % of the reference, `MoreauTimeStepping` at a tenth of
the case's default step.
"""

from __future__ import annotations

import argparse
import json
import os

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
    measure,
)
from benchmarks.sections.exact_friction import average_forward_velocity  # noqa: E402
from benchmarks.torque_stepping import peg_environment  # noqa: E402
from benchmarks.workload import (  # noqa: E402
    CN,
    CT,
    HALF_LENGTH,
    MASS,
    N_LINKS,
    draw_parameters,
    make_gait,
)
from jaxsnake._solver_rules import SolverRefusal, check_solver, default_step  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
POSITION_TARGET = 1e-5  # m
VELOCITY_TARGET = 3e-3  # relative
MAX_STEPS = 2**18
GROUNDS = {
    "open": lambda: None,
    "slope": lambda: jaxsnake.Environment(slope=0.1),
    "pegs": peg_environment,
}
FRICTIONS = {
    "viscous": lambda: jaxsnake.ViscousFriction(CT, CN),
    "coulomb_smoothed": lambda: jaxsnake.CoulombFriction(0.1, 1.0, smoothing=1e-3),
    "coulomb_exact": lambda: jaxsnake.CoulombFriction(0.1, 1.0),
    "directional_exact": lambda: jaxsnake.DirectionalCoulombFriction(0.1, 0.5, 1.0),
}
# Every solver that jaxsnake ships or routes to; the rules decide which apply to a case.
POOL = {
    "MoreauTimeStepping": jaxsnake.MoreauTimeStepping,
    "Dopri8": diffrax.Dopri8,
    "Tsit5": diffrax.Tsit5,
    "Kvaerno5": diffrax.Kvaerno5,
    "ClosedLoopRosenbrock": jaxsnake.ClosedLoopRosenbrock,
}


def make_robot(ground: str, friction: str) -> jaxsnake.SnakeRobot:
    """W's robot on this ground with this friction law."""
    return jaxsnake.SnakeRobot(
        N_LINKS, HALF_LENGTH, MASS, FRICTIONS[friction](), environment=GROUNDS[ground]()
    )


def controllers(gains):
    """LinearisingPD and TorquePD at each kp; kd critically damps the tracking error of
    (2.45) for the first and is a tenth of kp for the second."""
    for kp in gains:
        yield "LinearisingPD", kp, jaxsnake.LinearisingPD(kp, 2.0 * np.sqrt(kp))
        yield "TorquePD", kp, jaxsnake.TorquePD(kp, 0.1 * kp)
        yield "TorquePD, max_torque 0.5", kp, jaxsnake.TorquePD(kp, 0.1 * kp, max_torque=0.5)


def candidates(robot, controller) -> dict:
    """The solvers of `POOL` that the rules allow for this case: name -> solver."""
    allowed = {}
    for name, make in POOL.items():
        solver = make()
        try:
            check_solver(robot, controller, solver)
        except SolverRefusal:
            continue
        allowed[name] = solver
    return allowed


def first_order(robot) -> bool:
    """Whether the case is measured by its speed against a fine `MoreauTimeStepping` run:
    exact friction, or obstacles (where no other solver applies)."""
    exact = robot.friction.sliding_force_bounds(robot.mass) is not None
    return exact or robot.has_obstacles


def default_name(robot, controller) -> str:
    try:
        return type(jaxsnake.default_solver(robot, controller)).__name__
    except SolverRefusal as error:
        return f"refused: {error}"


def run_case(robot, gaits, controller, solver, t1, ts, max_steps=MAX_STEPS, **kwargs):
    """One timed `sweep` (compiled first on a 1 ms horizon with the same shapes)."""

    def run(horizon):
        return jaxsnake.sweep(
            robot, gaits, controller, horizon, ts=ts * (horizon / t1), solver=solver,
            progress=False, max_steps=max_steps, **kwargs,
        )  # fmt: skip

    timing, trajectory = measure(lambda: run(t1), repeats=1, warmup_fn=lambda: run(1e-3))
    return trajectory, timing


def reference(robot, gaits, controller, t1, ts):
    if first_order(robot):
        step = default_step(robot, controller, jaxsnake.MoreauTimeStepping())
        trajectory, _ = run_case(
            robot, gaits, controller, jaxsnake.MoreauTimeStepping(), t1, ts, dt0=step / 10
        )
        return trajectory
    # Tsit5 at a tight tolerance: a stiff case is bounded by stability, not accuracy, so it
    # costs about what it costs at the default tolerance, and it shares no code with the
    # implicit candidates.
    trajectory, _ = run_case(
        robot, gaits, controller, diffrax.Tsit5(), t1, ts, rtol=1e-10, atol=1e-12
    )
    return trajectory


def error_against(robot, trajectory, ref, rollouts):
    """(error, met): the speed's relative error for a first-order case, else the final CM
    position's (m)."""
    if first_order(robot):
        v = average_forward_velocity(trajectory, robot)
        v_ref = average_forward_velocity(ref, robot)[:rollouts]
        error = float(np.max(np.abs(v - v_ref) / np.abs(v_ref)))
        return error, error <= VELOCITY_TARGET
    n = robot.n_links
    p = np.asarray(trajectory.x[:, -1, n : n + 2])
    p_ref = np.asarray(ref.x[:rollouts, -1, n : n + 2])
    error = float(np.nanmax(np.linalg.norm(p - p_ref, axis=1)))
    return error, error <= POSITION_TARGET


def measure_row(robot, params, controller, t1, ts) -> dict:
    """Every allowed solver of the case against its reference."""
    batch = len(params)
    gaits = make_gait(params)
    ref = reference(robot, gaits, controller, t1, ts)
    results = {}
    for name, solver in candidates(robot, controller).items():
        # An implicit Diffrax solver integrates each rollout alone: time one.
        rollouts = 1 if name == "Kvaerno5" else batch
        try:
            trajectory, timing = run_case(
                robot, make_gait(params[:rollouts]), controller, solver, t1, ts
            )
        except Exception as error:  # a solver that cannot run this case
            results[name] = {"error": f"{type(error).__name__}: {error}"[:200]}
            continue
        succeeded = bool(np.asarray(trajectory.success).all())
        error, met = error_against(robot, trajectory, ref, rollouts)
        results[name] = {
            "rollouts": rollouts,
            "cpu_ms": 1e3 * timing.cpu_median / rollouts,
            "wall_ms": 1e3 * timing.wall_median / rollouts,
            "compile_s": timing.first,
            "steps_max": int(np.max(np.asarray(trajectory.num_steps))),
            "max_steps": MAX_STEPS,
            "all_succeeded": succeeded,
            "error": error if np.isfinite(error) else None,
            "met": bool(met and succeeded),
        }
    good = {k: v for k, v in results.items() if v.get("met")}
    best = min(good, key=lambda k: good[k]["cpu_ms"]) if good else None
    return {"results": results, "best": best}


def row_key(row) -> tuple:
    return (row.get("ground", "open"), row["friction"], row["controller"], row["kp"])


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a small smoke run")
    parser.add_argument(
        "--relabel",
        action="store_true",
        help="recompute the default column of the existing results (no simulation)",
    )
    for option, choices in (("--ground", GROUNDS), ("--friction", FRICTIONS)):
        parser.add_argument(
            option,
            action="append",
            choices=tuple(choices),
            help=f"rerun only the rows of this {option[2:]} (repeatable), keeping the others "
            "from the existing results",
        )
    parser.add_argument(
        "--kp",
        action="append",
        type=float,
        help="rerun (or add) only the rows of this gain (repeatable), keeping the others from "
        "the existing results; a gain outside the table's adds its rows",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep the rows of the existing results and measure only the missing ones (after a "
        "run that stopped part way)",
    )
    args = parser.parse_args()
    table = "solver-table-quick" if args.quick else "solver-table"
    if args.relabel:
        return relabel(table)
    batch, t1 = (4, 1.0) if args.quick else (4, 3.0)
    gains = (5.0, 500.0) if args.quick else (1.0, 5.0, 20.0, 50.0, 500.0)
    ts = jnp.linspace(t1 / 2, t1, 51)
    params = draw_parameters(batch)
    info = machine_info()
    info["summary"] = (
        f"{info['cpu_model']}, {info['cpu_count']} cores, load {info['load_average']} at start; "
        f"JAX {info['jax']}, float64"
    )
    log(f"solver table: B = {batch}, t1 = {t1} s; {info['summary']}")
    selected = lambda ground, friction, kp: (
        (not args.ground or ground in args.ground)
        and (not args.friction or friction in args.friction)
        and (not args.kp or kp in args.kp)
    )
    kept = {}
    if args.resume:
        with open(os.path.join(RESULTS, f"{table}.json")) as handle:
            previous = json.load(handle)
        kept = {row_key(row): row for row in previous["rows"]}
        info["summary"] = (
            f"{previous['machine']['summary']}; resumed part way, on the same machine "
            f"(load {info['load_average']} then)"
        )
    elif args.ground or args.friction or args.kp:
        with open(os.path.join(RESULTS, f"{table}.json")) as handle:
            previous = json.load(handle)
        kept = {row_key(row): row for row in previous["rows"]}
        rerun = ", ".join(
            (args.ground or []) + (args.friction or []) + [f"kp {kp:g}" for kp in args.kp or []]
        )
        # The kept rows' machine first, so that every rerun stays on record.
        info["summary"] = (
            f"{previous['machine']['summary']}; the {rerun} rows rerun later (load "
            f"{info['load_average']} then)"
        )
        info["previous_summary"] = previous["machine"]["summary"]
    # The table's gains, those of the kept rows and those asked for, in order; a gain
    # outside the table's is measured only in the rows asked for.
    gains = sorted(set(gains) | {key[3] for key in kept} | set(args.kp or []))
    rows = []
    for ground in GROUNDS:
        for friction in FRICTIONS:
            robot = make_robot(ground, friction)
            for kind, kp, controller in controllers(gains):
                key = (ground, friction, kind, kp)
                if not selected(ground, friction, kp) or (args.resume and key in kept):
                    if key in kept:
                        rows.append(kept[key])
                    continue
                row = dict(ground=ground, friction=friction, controller=kind, kp=kp)
                row["default"] = default_name(robot, controller)
                row.update(measure_row(robot, params, controller, t1, ts))
                refused = refused_measurements(kept.get(key), row["results"])
                if refused:
                    row["refused"] = refused
                rows.append(row)
                summary = ", ".join(
                    f"{k} {v['cpu_ms']:.2f} ms{'' if v['met'] else ' (misses)'}"
                    if "cpu_ms" in v
                    else f"{k} fails"
                    for k, v in row["results"].items()
                )
                log(
                    f"  {ground:5s} {friction:17s} {kind:24s} kp={kp:<5g} default "
                    f"{row['default'][:40]}, best {row['best']}: {summary}"
                )
                # Written as it goes: a long run keeps what it finished.
                write(table, {"machine": info, "batch": batch, "t1": t1, "rows": rows})
    write(table, {"machine": info, "batch": batch, "t1": t1, "rows": rows})
    log(f"wrote benchmarks/results/{table}.json and .md")


def refused_measurements(previous: dict | None, results: dict) -> dict:
    """What an earlier run of the row measured for solvers the rules no longer allow (kept
    as the evidence for the refusal): `{name: result}`."""
    if previous is None:
        return {}
    earlier = {**previous.get("refused", {}), **previous["results"]}
    return {name: result for name, result in earlier.items() if name not in results}


def refused_section(rows) -> list[str]:
    """The measurements behind the rules' refusals, per solver: in how many rows it ran,
    how many reached t1, and the most steps it took."""
    runs: dict[str, list] = {}
    for row in rows:
        for name, result in row.get("refused", {}).items():
            runs.setdefault(name, []).append((row, result))
    if not runs:
        return []
    lines = [
        "",
        "## Solvers the rules now refuse, as measured before the refusal",
        "",
        "| solver | rows (ground, friction) | runs that reached t1 | most steps (budget) |",
        "|---|---|---|---|",
    ]
    for name, entries in runs.items():
        cases = sorted({(row["ground"], row["friction"]) for row, _ in entries})
        reached = sum(bool(result.get("all_succeeded")) for _, result in entries)
        steps = max(result.get("steps_max", 0) for _, result in entries)
        budget = max(result.get("max_steps", 0) for _, result in entries)
        where = "; ".join(f"{ground} {friction}" for ground, friction in cases)
        lines.append(f"| {name} | {len(entries)} ({where}) | {reached} | {steps} ({budget}) |")
    return lines


def write(table: str, out: dict) -> None:
    atomic_write_json(os.path.join(RESULTS, f"{table}.json"), out)
    atomic_write_text(os.path.join(RESULTS, f"{table}.md"), markdown(out))


def relabel(table: str) -> None:
    """Recompute which solver `jaxsnake.default_solver` picks in every row of the results
    (the measurements themselves do not depend on it), after a change of the rules."""
    with open(os.path.join(RESULTS, f"{table}.json")) as handle:
        out = json.load(handle)
    gains = sorted({row["kp"] for row in out["rows"]})
    made = {kind_and_kp[:2]: kind_and_kp[2] for kind_and_kp in controllers(gains)}
    for row in out["rows"]:
        ground, friction, kind, kp = row_key(row)
        row["default"] = default_name(make_robot(ground, friction), made[(kind, kp)])
    write(table, out)
    log(f"relabelled benchmarks/results/{table}.json and .md")


def markdown(out) -> str:
    rows = out["rows"]
    measured = [row for row in rows if row["best"] is not None]
    agree = sum(row["best"] == row["default"] for row in measured)
    lines = [
        f"# Which solver for which case (B = {out['batch']}, t1 = {out['t1']:g} s)",
        "",
        f"Machine: {out['machine']['summary']}. The candidates of each row are the solvers "
        "that jaxsnake's solver rules allow for its case, and the default is "
        "`jaxsnake.default_solver`'s. CPU ms per rollout of `jaxsnake.sweep`, with the "
        "error against a tight reference of the same case: for the smooth laws on open "
        "ground and on the slope, the final CM position (m), target 1e-5 m; for the exact "
        "laws and among pegs, the relative error of the average forward velocity over the "
        "second half, target 0.3 %. Kvaerno5 integrates each rollout alone and is timed on "
        f"1. Every run is given {MAX_STEPS} steps; 'failed' marks a run in which a rollout "
        "did not reach t1. 'best' is the cheapest candidate within the target.",
        "",
        f"**The default is the best in {agree} of the {len(measured)} rows in which a "
        f"candidate meets the target** ({len(rows) - len(measured)} rows have none that "
        "does).",
        "",
        "| ground | friction | controller | kp | candidates: CPU ms / rollout (error) | best "
        "| default | default is best |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        cells = []
        for name, r in row["results"].items():
            if "cpu_ms" in r:
                error = "–" if r["error"] is None else f"{r['error']:.1e}"
                flag = "" if r["met"] else ", misses"
                failed = "" if r["all_succeeded"] else ", failed"
                cells.append(f"{name} {r['cpu_ms']:.3g} ({error}{flag}{failed})")
            else:
                cells.append(f"{name}: fails")
        default = row["default"]
        short = default if not default.startswith("refused") else "refused"
        same = "–" if row["best"] is None else ("yes" if row["best"] == default else "no")
        lines.append(
            f"| {row.get('ground', 'open')} | {row['friction']} | {row['controller']} | "
            f"{row['kp']:g} | {'; '.join(cells) or 'none applies'} | {row['best'] or '–'} | "
            f"{short} | {same} |"
        )
    lines += refused_section(rows)
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
