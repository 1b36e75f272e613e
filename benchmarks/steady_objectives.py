r"""Steady objectives against fixed horizons: G3 and G19 tuned on the periodic orbit.

The problems are `jaxsnake.benchmark_problem("G3")` and `("G19")`: maximise the average
speed over [10, 20] s of a 20-s rollout from rest, with the mean absolute actuator power
over that window at most 1 W. Each is solved by `optimise_gait` (Adam under the augmented
Lagrangian, the budgets of `optimisation.py`: 150 gradient evaluations for G3, 200 for
G19) from the problem's initial gait with three formulations of the same goal:

- ``20 s``: the problem as it is;
- ``steady``: `SteadyVelocity()` with `SteadyPowerLimit(1.0)`, read on the gait's
  periodic orbit and differentiated through its fixed point
  (`jaxsnake._optimise.steady`);
- ``window h``: the windowed objective on shorter rollouts, `AverageSpeed(h/2, h)` with
  the power over [h/2, h], for each h of `HORIZONS`.

Every optimum found is then measured the same way, on its periodic orbit
(`jaxsnake.periodic_orbit`): its steady forward velocity and mean power. The table gives
each formulation's optimum, its distance from the steady optimum, its evaluations and its
wall time (compilation included: each is the first call of its own shapes), and marks
the shortest window whose optimum lies within 0.1 % of the 20-s one.

Writes `benchmarks/results/steady-objectives.{json,md}` (``--quick``: G3 only, two
windows and four evaluations, ``*-quick.*``), atomically.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import diffrax
import jax

jax.config.update("jax_enable_x64", True)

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
FULL = dict(
    problems=("G3", "G19", "G3C"),
    horizons=(6.0, 8.0, 10.0, 14.0),
    steps={"G3": 150, "G19": 200, "G3C": 40},
)
QUICK = dict(problems=("G3",), horizons=(6.0, 10.0), steps={"G3": 4, "G19": 4, "G3C": 3})
# Adam on viscous ground; SLSQP on exact Coulomb ground, where Adam overshoots the power
# boundary (`coulomb_tuning.py`). The shorter windows are run on viscous ground only.
METHODS = {"G3": "adam", "G19": "adam", "G3C": "slsqp"}
WINDOWS_ON = ("G3", "G19")
WITHIN = 1e-3


def formulations(name, horizons):
    """(label, objective, constraints, horizon) of every formulation of problem `name`."""
    _, _, _, objective, (power,), _ = jaxsnake.benchmark_problem(name)
    limit, absolute = float(power.max_power), power.absolute
    out = [("20 s", objective, (power,), 20.0)]
    out.append(
        (
            "steady",
            jaxsnake.SteadyVelocity(),
            (jaxsnake.SteadyPowerLimit(limit, absolute=absolute),),
            None,
        )
    )
    for h in horizons if name in WINDOWS_ON else ():
        window = (h / 2, h)
        out.append((
            f"window {h:g} s",
            jaxsnake.AverageSpeed(*window),
            (jaxsnake.MeanPowerLimit(limit, *window, absolute=absolute),),
            h,
        ))  # fmt: skip
    return out, (limit, absolute)


def speed_at_limit(robot, gait, controller, limit, absolute):
    """The orbit's speed once the gait's amplitudes are scaled until its steady power is
    exactly `limit`: the optimum's speed on the power boundary, whichever objective found
    it (a windowed objective's optimum may lie off the boundary on the orbit)."""
    import equinox as eqx
    import scipy.optimize

    name = "amplitude" if isinstance(gait, jaxsnake.LateralUndulation) else "amplitudes"
    base = np.asarray(getattr(gait, name))

    def scaled(factor):
        return eqx.tree_at(lambda g: getattr(g, name), gait, base * factor)

    def excess(factor):
        orbit = jaxsnake.periodic_orbit(robot, scaled(factor), controller)
        power = orbit.mean_power if absolute else orbit.mean_net_power
        return float(power) - limit

    try:
        factor = scipy.optimize.brentq(excess, 0.8, 1.2, xtol=1e-10)
        return float(jaxsnake.periodic_orbit(robot, scaled(factor), controller).forward_velocity)
    except ValueError:  # the power does not cross the limit within +-20 % of the amplitude
        return None
    except RuntimeError as error:  # Newton finds no orbit at a scaled gait (exact ground)
        log(f"  no speed at the limit: {error}")
        return None


def run(name, label, objective, constraints, steps, limit, absolute):
    """One optimisation by the problem's method, its optimum measured on its orbit."""
    robot, gait, controller, _, _, bounds = jaxsnake.benchmark_problem(name)
    start = time.perf_counter()
    result = jaxsnake.optimise_gait(
        robot, gait, controller, objective, constraints=constraints, bounds=bounds,
        steps=steps, method=METHODS[name],
        # Reverse mode, named: the committed results were measured so (SLSQP's default for
        # at most eight variables is now forward mode).
        adjoint=diffrax.RecursiveCheckpointAdjoint(),
    )  # fmt: skip
    wall = time.perf_counter() - start
    return dict(
        problem=name,
        formulation=label,
        evaluations=int(result.history.steps),
        # Whether the run ended at a failed evaluation (SLSQP stops there) or otherwise
        # (its budget, or its own convergence test).
        failed_evaluations=int(np.sum(~np.asarray(result.history.success))),
        ended_at_a_failure=not bool(np.asarray(result.history.success)[-1].all()),
        wall_s=wall,
        reported=result.objective,
        feasible=bool(result.feasible),
        gait={k: np.asarray(v).tolist() for k, v in vars(result.gait).items()},
        limit=limit,
        **measure_on_orbit(name, result.gait, limit, absolute),
    )


def measure_on_orbit(name, gait, limit, absolute):
    """The orbit's speed and the power the problem limits (absolute or net), its spectral
    radius, and its speed on the power boundary."""
    robot, _, controller, _, _, _ = jaxsnake.benchmark_problem(name)
    orbit = jaxsnake.periodic_orbit(robot, gait, controller)
    return dict(
        steady_speed=float(orbit.forward_velocity),
        steady_power=float(orbit.mean_power if absolute else orbit.mean_net_power),
        spectral_radius=float(orbit.spectral_radius),
        speed_at_limit=speed_at_limit(robot, gait, controller, limit, absolute),
    )


def _gap(row, steady):
    """`row`'s speed on the power boundary relative to the steady optimum's (%), or None."""
    if row["speed_at_limit"] is None or steady["speed_at_limit"] is None:
        return None
    return 100 * (row["speed_at_limit"] - steady["speed_at_limit"]) / steady["speed_at_limit"]


def _cell(value, spec):
    return "–" if value is None else format(value, spec)


def report(rows, settings, machine) -> str:
    lines = [
        "# Steady objectives against fixed horizons (G3, G19, G3C)",
        "",
        f"Machine: {machine['cpu_model']}, {machine['cpus_usable']} CPUs usable, JAX "
        f"{machine['jax']}, float64. From each problem's initial gait: Adam on viscous ground "
        "(150 steps for G3, 200 for G19), SLSQP on exact Coulomb ground (G3C, 40 evaluations, "
        "net power at most 5 W). Every optimum is measured on its periodic orbit: its steady "
        "speed and the power its problem limits (absolute for G3 and G19, net for G3C), and its speed on the power boundary (its amplitudes scaled until "
        "the orbit's power is the limit; – where the power does not reach it within 20 % of "
        "the amplitude, or where Newton's method finds no orbit at a scaled gait). Wall time is the optimisation's, compilation included.",
        "",
    ]
    problems = [p for p in settings["problems"] if any(r["problem"] == p for r in rows)]
    for name in problems:
        mine = [r for r in rows if r["problem"] == name]
        steady = next(r for r in mine if r["formulation"] == "steady")
        table = []
        for r in mine:
            table.append([
                r["formulation"], f"{r['reported']:.6f}", f"{r['steady_speed']:.6f}",
                f"{r['steady_power']:.4f}", _cell(r["speed_at_limit"], ".6f"),
                _cell(_gap(r, steady), "+.3f") + ("" if _gap(r, steady) is None else " %"),
                str(r["evaluations"]), f"{r['wall_s']:.1f}",
            ])  # fmt: skip
        lines += [f"## {name}", ""]
        lines.append(markdown_table(
            ["formulation", "its objective at its optimum (m/s)", "orbit: speed (m/s)",
             "orbit: limited power (W)", "orbit: speed at the power limit (m/s)",
             "vs the steady optimum", "evaluations", "wall (s)"],
            table,
        ))  # fmt: skip
        lines.append("")
        windowed = [r for r in mine if r["formulation"] != "steady"]
        powers = [r["steady_power"] for r in windowed]
        gaps = [g for g in (_gap(r, steady) for r in windowed) if g is not None]
        twenty = next(r for r in mine if r["formulation"] == "20 s")
        drawn = f"On their orbits the windowed optima draw {min(powers):.4f}–{max(powers):.4f} W"
        if max(powers) > steady["limit"]:
            lines.append(
                f"- {drawn} against the limit of {steady['limit']:g} W. A window that is not a "
                "whole number of periods weighs the phases of the gait unequally (and a short "
                "one starts before the transient has died out), and the optimiser exploits that."
            )
        else:
            lines.append(f"- {drawn}: within the limit of {steady['limit']:g} W.")
        if steady["evaluations"] < settings["steps"][name]:
            if "ended_at_a_failure" not in steady:
                why = "."
            elif steady["ended_at_a_failure"]:
                why = (
                    ": SLSQP stops at a failed evaluation, and the last gait's orbit was found "
                    "neither by Newton's method nor by Anderson acceleration."
                )
            else:
                why = (
                    f"; its last evaluation succeeded ({steady['failed_evaluations']} of them "
                    "failed): SLSQP's own convergence test ended it."
                )
            lines.append(
                f"- The steady run stopped after {steady['evaluations']} of its "
                f"{settings['steps'][name]} evaluations{why}"
            )
        if gaps:
            lines.append(
                f"- Brought onto the power boundary, they run {-max(gaps):.2f}–{-min(gaps):.2f} % "
                "slower than the steady optimum."
            )
        lines += [
            f"- The steady objective's run took {steady['wall_s'] / twenty['wall_s']:.2f}x the "
            "20-s objective's wall time.",
            "",
        ]
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--problems", nargs="*", default=None)
    parser.add_argument(
        "--report", action="store_true", help="rewrite the Markdown from the JSON of the last run"
    )
    parser.add_argument(
        "--remeasure",
        action="store_true",
        help="measure the last run's optima on their orbits again (the optimisations are kept)",
    )
    args = parser.parse_args(argv)
    if args.remeasure:
        path = os.path.join(RESULTS, f"steady-objectives{'-quick' if args.quick else ''}.json")
        with open(path) as file:
            saved = json.load(file)
        for row in saved["rows"]:
            if args.problems and row["problem"] not in args.problems:
                continue
            _, _, _, _, (power,), _ = jaxsnake.benchmark_problem(row["problem"])
            gait = type(jaxsnake.benchmark_problem(row["problem"])[1])(**row["gait"])
            row.update(measure_on_orbit(row["problem"], gait, row["limit"], power.absolute))
        atomic_write_json(path, saved)
        args.report = True
    if args.report:
        suffix = "-quick" if args.quick else ""
        with open(os.path.join(RESULTS, f"steady-objectives{suffix}.json")) as file:
            saved = json.load(file)
        text = report(saved["rows"], saved["settings"], saved["machine"])
        atomic_write_text(os.path.join(RESULTS, f"steady-objectives{suffix}.md"), text)
        return
    settings = dict(QUICK if args.quick else FULL)
    if args.problems:
        settings["problems"] = tuple(args.problems)
    rows = []
    for name in settings["problems"]:
        terms, (limit, absolute) = formulations(name, settings["horizons"])
        for label, objective, constraints, _ in terms:
            log(f"{name} {label}")
            row = run(name, label, objective, constraints, settings["steps"][name], limit, absolute)
            log(
                f"  -> {row['steady_speed']:.6f} m/s, {row['evaluations']} evaluations, {row['wall_s']:.1f} s"
            )
            rows.append(row)
    machine = machine_info()
    suffix = "-quick" if args.quick else ""
    path = os.path.join(RESULTS, f"steady-objectives{suffix}.json")
    if args.problems and os.path.exists(path):
        # A run of some problems keeps the last run's rows of the others.
        with open(path) as file:
            kept = [r for r in json.load(file)["rows"] if r["problem"] not in settings["problems"]]
        rows = kept + rows
        settings["problems"] = tuple(
            dict.fromkeys([*(FULL["problems"]), *(r["problem"] for r in rows)])
        )
    atomic_write_json(
        os.path.join(RESULTS, f"steady-objectives{suffix}.json"),
        dict(
            machine=machine,
            settings={k: (list(v) if isinstance(v, tuple) else v) for k, v in settings.items()},
            rows=rows,
        ),
    )
    atomic_write_text(
        os.path.join(RESULTS, f"steady-objectives{suffix}.md"), report(rows, settings, machine)
    )


if __name__ == "__main__":
    main()
