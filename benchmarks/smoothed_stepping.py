r"""Smoothed Coulomb friction in the implicit step: what `MoreauTimeStepping` costs on the
tanh-smoothed law, and how accurate it is, side by side with W and with the ODE route.

On W's drawn gaits (B rollouts, t1 s, the average forward velocity over [t1/2, t1]):

- **W** (viscous, `LinearisingPD(20, 5)`, its default solver), for scale;
- **WS**: W's robot on `CoulombFriction(0.1, 1.0, smoothing=1e-3)` under W's controller,
  by its default solver, by `ClosedLoopRosenbrock` (the other adaptive solver the solver
  table allows, measured there at B = 4 only) and by the scheme at several constant steps,
  whose step takes the log-cosh dissipation by an outer Newton loop
  (`jaxsnake._solvers.smooth_impulse`);
- **WRS**: the same smoothed law under `TorquePD(50, 5, max_torque=3)` (WR's
  controller), by its default solver and by the scheme.

Each is judged against its own reference, the same smoothed law at rtol 1e-10 on the
first rollouts (`diffrax.Tsit5` for WS, `ClosedLoopRosenbrock` for WRS): the same
equations, so the error is the scheme's alone.

Writes `benchmarks/results/smoothed-stepping.{json,md}` (``--quick``: small batches and
short horizons, ``*-quick.*``), atomically.
"""

from __future__ import annotations

import argparse
import json
import os

import jax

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
    per_rollout,
)
from benchmarks.torque_stepping import speed, wr_controller  # noqa: E402
from benchmarks.workload import (  # noqa: E402
    controller,
    draw_parameters,
    make_gait,
    make_robot,
    timed_sweep,
)

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
FULL = dict(
    batch=256, torque_batch=64, reference=8, t1=10.0, steps_ms=(0.5, 1.0, 2.0), repeats=1,
    scan_batch=64, scan_smoothing=(1e-2, 3e-3, 1e-3, 3e-4), scan_steps_ms=(0.5, 1.0),
)  # fmt: skip
QUICK = dict(
    batch=8, torque_batch=8, reference=2, t1=2.0, steps_ms=(1.0, 2.0), repeats=1,
    scan_batch=8, scan_smoothing=(1e-2, 1e-3), scan_steps_ms=(1.0,),
)  # fmt: skip
SMOOTHING = 1e-3  # m/s
ACCURACY = 3e-3  # relative, on the average forward velocity
TARGET = 20.0  # WS at most 20x W (CPU)


def smoothed_friction():
    return jaxsnake.CoulombFriction(0.1, 1.0, smoothing=SMOOTHING)


def run(cfg):
    batch, t1, refs = cfg["batch"], cfg["t1"], cfg["reference"]
    params = draw_parameters(batch)
    ts = jnp.asarray([t1 / 2, t1])
    out = {"batch": batch, "t1": t1, "smoothing": SMOOTHING}

    def timed(name, robot, ctrl, size=batch, **kwargs):
        timing, trajectory = timed_sweep(
            robot, make_gait(params[:size]), ctrl, t1, ts=ts, repeats=cfg["repeats"], **kwargs
        )
        entry = {
            **per_rollout(timing, size),
            "batch": size,
            "steps_max": int(np.max(np.asarray(trajectory.num_steps))),
            "all_succeeded": bool(np.asarray(trajectory.success).all()),
        }
        log(f"  {name}: {entry['cpu_ms']:.3g} ms CPU / rollout, {entry['steps_max']} steps")
        return entry, trajectory

    out["W"], _ = timed("W", make_robot(), controller())
    robot = make_robot(friction=smoothed_friction())
    cases = {
        "WS": (controller(), diffrax.Tsit5(), batch),
        "WRS": (wr_controller(), jaxsnake.ClosedLoopRosenbrock(), cfg["torque_batch"]),
    }
    for name, (ctrl, reference_solver, size) in cases.items():
        log(f"  {name} reference: {type(reference_solver).__name__}, rtol 1e-10, {refs} rollouts")
        reference = jaxsnake.sweep(
            robot, make_gait(params[:refs]), ctrl, t1, ts=ts, solver=reference_solver,
            rtol=1e-10, atol=1e-12, max_steps=2**22,
        )  # fmt: skip
        limit = speed(reference, t1 / 2)
        default = jaxsnake.default_solver(robot, ctrl)
        # The other adaptive solver beside the default, at the default tolerances: the
        # solver table measures both at B = 4; here they meet at the batch of a sweep.
        other = jaxsnake.ClosedLoopRosenbrock() if name == "WS" else None
        rows = [("default", {}, None)]
        if other is not None and type(other) is not type(default):
            rows.append((type(other).__name__, dict(solver=other), None))
        rows += [
            (f"{h} ms", dict(solver=jaxsnake.MoreauTimeStepping(), dt0=jnp.asarray(h * 1e-3)), h)
            for h in cfg["steps_ms"]
        ]
        out[name] = {"reference_speeds": limit.tolist(), "rows": []}
        for label, kwargs, step_ms in rows:
            entry, trajectory = timed(f"{name}, {label}", robot, ctrl, size, **kwargs)
            velocity = speed(trajectory, t1 / 2)[:refs]
            solver = kwargs.get("solver") or default
            entry.update(
                solver=type(solver).__name__,
                default=label == "default",
                step_ms=step_ms,
                max_relative_error=float(np.max(np.abs(velocity - limit) / np.abs(limit))),
                cost_ratio_to_W_cpu=entry["cpu_ms"] / out["W"]["cpu_ms"],
            )
            out[name]["rows"].append(entry)
    return out


def run_smoothing_scan(cfg):
    """WS's cost and error by the default solver and by the scheme, across smoothings."""
    batch, t1, refs = cfg["scan_batch"], cfg["t1"], cfg["reference"]
    params = draw_parameters(batch)
    ts = jnp.asarray([t1 / 2, t1])
    out = {"batch": batch, "rows": []}
    timing, _ = timed_sweep(make_robot(), make_gait(params), controller(), t1, ts=ts, repeats=1)
    out["W"] = per_rollout(timing, batch)
    for eps in cfg["scan_smoothing"]:
        robot = make_robot(friction=jaxsnake.CoulombFriction(0.1, 1.0, smoothing=eps))
        reference = jaxsnake.sweep(
            robot, make_gait(params[:refs]), controller(), t1, ts=ts, solver=diffrax.Tsit5(),
            rtol=1e-10, atol=1e-12, max_steps=2**22,
        )  # fmt: skip
        limit = speed(reference, t1 / 2)
        reference_succeeded = bool(np.asarray(reference.success).all())
        rows = [("default", {})] + [
            (f"{h} ms", dict(solver=jaxsnake.MoreauTimeStepping(), dt0=jnp.asarray(h * 1e-3)))
            for h in cfg["scan_steps_ms"]
        ]
        for label, kwargs in rows:
            timing, trajectory = timed_sweep(
                robot, make_gait(params), controller(), t1, ts=ts, repeats=1, **kwargs
            )
            entry = per_rollout(timing, batch)
            velocity = speed(trajectory, t1 / 2)[:refs]
            entry.update(
                smoothing=eps,
                solver=type(
                    kwargs.get("solver") or jaxsnake.default_solver(robot, controller())
                ).__name__,
                step_ms=None if label == "default" else float(label.split()[0]),
                max_relative_error=float(np.max(np.abs(velocity - limit) / np.abs(limit))),
                cost_ratio_to_W_cpu=entry["cpu_ms"] / out["W"]["cpu_ms"],
                all_succeeded=bool(np.asarray(trajectory.success).all()),
                reference_succeeded=reference_succeeded,
                steps_max=int(np.max(np.asarray(trajectory.num_steps))),
            )
            log(f"  eps {eps:g}, {label}: {entry['cpu_ms']:.3g} ms CPU, "
                f"{100 * entry['max_relative_error']:.3f} %")  # fmt: skip
            out["rows"].append(entry)
    return out


def _error_cell(entry) -> str:
    """The speed error, or why there is none."""
    if not entry.get("all_succeeded", True):
        return f"a rollout failed (step budget; {entry.get('steps_max')} steps)"
    if not entry.get("reference_succeeded", True):
        return "no reference (its rollouts failed at rtol 1e-10)"
    return f"{100 * entry['max_relative_error']:.3f} %"


def _step_label(entry) -> str:
    """The row's step: "default", "adaptive" (another solver at the default tolerances) or h."""
    if entry["step_ms"] is not None:
        return f"{entry['step_ms']:g} ms"
    return "default" if entry.get("default", True) else "adaptive"


def adaptive_verdict(rows) -> str | None:
    """Which adaptive solver is the cheaper within the accuracy target, when two ran."""
    adaptive = [e for e in rows if e["step_ms"] is None]
    if len(adaptive) < 2:
        return None
    accurate = [e for e in adaptive if e["max_relative_error"] <= ACCURACY and e["all_succeeded"]]
    if not accurate:
        return "neither adaptive solver is within the accuracy target"
    best = min(accurate, key=lambda e: e["cpu_ms"])
    others = ", ".join(f"{e['solver']} {e['cpu_ms']:.3g} ms" for e in adaptive if e is not best)
    which = "the default" if best.get("default", True) else "not the default"
    return (
        f"the cheaper adaptive solver within {100 * ACCURACY:g} % is {best['solver']} "
        f"({best['cpu_ms']:.3g} ms CPU per rollout, against {others}): {which}"
    )


def report(results) -> str:
    out = results["smoothed"]
    lines = [
        "# Smoothed Coulomb friction in the implicit step",
        "",
        f"Machine: {results['machine']['cpu_model']}, {results['machine']['cpu_count']} cores, "
        f"load average {', '.join(f'{a:.1f}' for a in results['machine']['load_average'])} at "
        f"start; JAX {results['machine']['jax']}, float64. Written by "
        "`benchmarks/smoothed_stepping.py`.",
        "",
        f"B = {out['batch']} of W's gaits (WRS: the first {out['WRS']['rows'][0]['batch']}), t1 = {out['t1']:g} s, the average forward velocity "
        f"over [{out['t1'] / 2:g}, {out['t1']:g}] s; `CoulombFriction(0.1, 1.0, smoothing="
        f"{out['smoothing']:g})`. Each row's error is against the same law at rtol 1e-10 "
        "(Tsit5 for WS, ClosedLoopRosenbrock for WRS) on the first "
        f"{len(out['WS']['reference_speeds'])} rollouts. W: {out['W']['cpu_ms']:.3g} ms CPU "
        "per rollout. CPU time is the process's, all threads; W's row and every other ran in "
        "the same process, one after the other.",
        "",
    ]
    rows = []
    for name, label in (("WS", "WS, LinearisingPD(20, 5)"), ("WRS", "WRS, TorquePD(50, 5, 3)")):
        for entry in out[name]["rows"]:
            step = _step_label(entry)
            rows.append(
                [
                    label,
                    f"{entry['solver']} ({step})",
                    f"{entry['cpu_ms']:.3g}",
                    f"{entry['wall_ms']:.3g}",
                    f"{entry['cost_ratio_to_W_cpu']:.3g}",
                    f"{100 * entry['max_relative_error']:.3f} %",
                    "yes" if entry["all_succeeded"] else "no",
                ]
            )
    lines.append(
        markdown_table(
            [
                "case",
                "solver",
                "CPU ms / rollout",
                "wall ms / rollout",
                "× W (CPU)",
                "largest speed error",
                "all succeeded",
            ],
            rows,
        )  # fmt: skip
    )
    verdict_ws = adaptive_verdict(out["WS"]["rows"])
    if verdict_ws:
        lines += ["", f"WS at B = {out['batch']}: {verdict_ws}."]
    scheme = [e for e in out["WS"]["rows"] if e["step_ms"] is not None]
    accurate = [e for e in scheme if e["max_relative_error"] <= ACCURACY]
    if accurate:
        best = min(accurate, key=lambda e: e["cpu_ms"])
        verdict = "met" if best["cost_ratio_to_W_cpu"] <= TARGET else "not met"
        lines += [
            "",
            f"Target, WS at most {TARGET:g}x W within {100 * ACCURACY:g} %: {verdict} "
            f"({best['cost_ratio_to_W_cpu']:.3g}x W at {best['step_ms']:g} ms, "
            f"{100 * best['max_relative_error']:.3f} %).",
        ]
    scan = results.get("smoothing_scan")
    if scan:
        lines += [
            "",
            "## Across smoothings",
            "",
            f"WS on B = {scan['batch']} of the same gaits, by its default solver and by the "
            "scheme, each against the same law by Tsit5 at rtol 1e-10 on the first rollouts; "
            f"W in the same run: {scan['W']['cpu_ms']:.3g} ms CPU per rollout.",
            "",
        ]
        scan_rows = [
            [
                f"{entry['smoothing']:g}",
                f"{entry['solver']} ("
                + ("default" if entry["step_ms"] is None else f"{entry['step_ms']:g} ms")
                + ")",
                f"{entry['cpu_ms']:.3g}",
                f"{entry['cost_ratio_to_W_cpu']:.3g}",
                _error_cell(entry),
            ]
            for entry in scan["rows"]
        ]
        lines.append(
            markdown_table(
                [
                    "smoothing (m/s)",
                    "solver",
                    "CPU ms / rollout",
                    "× W (CPU)",
                    "largest speed error",
                ],
                scan_rows,
            )  # fmt: skip
        )
    return "\n".join(lines) + "\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small batches, short horizons")
    parser.add_argument(
        "--part", choices=("all", "cost", "smoothing"), default="all",
        help="cost: WS and WRS at smoothing 1e-3; smoothing: WS across smoothings "
        "(kept beside an earlier cost part's results)",
    )  # fmt: skip
    args = parser.parse_args()
    cfg = QUICK if args.quick else FULL
    stem = "smoothed-stepping-quick" if args.quick else "smoothed-stepping"
    path = os.path.join(RESULTS, f"{stem}.json")
    results = {}
    if args.part != "all" and os.path.exists(path):
        with open(path) as file:
            results = json.load(file)
    results.update(machine=machine_info(), config=cfg)
    if args.part in ("all", "cost"):
        results["smoothed"] = run(cfg)
    if args.part in ("all", "smoothing"):
        results["smoothing_scan"] = run_smoothing_scan(cfg)
    atomic_write_json(path, results)
    atomic_write_text(os.path.join(RESULTS, f"{stem}.md"), report(results))
    log(report(results))


if __name__ == "__main__":
    main()
