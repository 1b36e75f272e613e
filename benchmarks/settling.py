r"""A steady gait found directly against a plain rollout that waits for it to settle.

For three gaits of the book's robot (W's: N = 10, viscous $c_t = 1$, $c_n = 10$,
`LinearisingPD(20, 5)`), each started at rest, straight, 0.5 m off the x axis:

- **slow**: `PathFollowing(LateralUndulation(0.5, 2, 0.5))` along the x axis with
  look-ahead 2 m, gain 0.05 and `max_offset` 0.3: the cross-track offset rings onto the
  path for many periods;
- **moderate**: the same with look-ahead 1 m and gain 0.2;
- **quick**: G3's optimal gait (the best feasible gait of `results/optimisation.json`),
  open loop, which settles in a few periods.

For each: `jaxsnake.periodic_orbit` from that start, three ways (Newton with chord steps,
the default; Anderson acceleration, `method="anderson"`; and Anderson without the
multipliers' Jacobian, `multipliers=False`, which finds the steady motion alone), and a
plain `jaxsnake.simulate` of K periods saved at every period's start. The rollout's
per-period speed (the CM's advance along x over the period) and its cross-track offset at
each period's start are compared with the orbit's; the rollout *reaches* 1e-6 at the first
period after which both stay within 1e-6 (m/s, m). That rollout, just that long, is then
timed beside the orbit solves (each to `ORBIT_TOLERANCE` in the reduced state, which gives
the speed and offset to 1e-6, checked), all at rtol 1e-10, atol 1e-12, compilation excluded
(each the median of `REPEATS` calls after one that compiles). Each orbit's speed and offset
are checked against a reference orbit (Newton at 1e-9) to 1e-6. The orbit's own prediction
of that length is
`PeriodicOrbit.settling_periods(1e-6)` = ⌈log 1e-6 / log ρ⌉, ρ its largest multiplier.

The crossover: the orbit solve costs as much as a rollout of P periods (its time over a
rollout period's), so a plain rollout is the quicker wherever it settles in fewer than P
periods, i.e. for ρ < 1e-6^(1/P).

Writes `benchmarks/results/settling.{json,md}` atomically.
"""

from __future__ import annotations

import argparse
import json
import math
import os

import jax

jax.config.update("jax_enable_x64", True)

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
)
from benchmarks.workload import controller, make_robot  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
TOLERANCE = 1e-6  # m/s and m
RTOL, ATOL = 1e-10, 1e-12
# The timed orbit solves' tolerance on the reduced state (their rtol and atol): enough for
# the steady speed and offset to 1e-6, as the rollout is timed to (each solve's error is
# checked against a reference orbit at periodic_orbit's default 1e-9, untimed).
ORBIT_TOLERANCE = 1e-7
OFFSET = 0.5  # m, the start's distance from the path
TARGET = 5.0  # the slow case: the orbit at least 5x faster
REPEATS = 5
# The orbit solves timed: label -> periodic_orbit's keywords.
METHODS = {
    "newton": dict(),
    "anderson": dict(method="anderson"),
    "anderson, speed only": dict(method="anderson", multipliers=False),
}
PATH = [[-1.0, 0.0], [1000.0, 0.0]]


def g3_optimum() -> dict:
    with open(os.path.join(RESULTS, "optimisation.json")) as file:
        g3 = json.load(file)["results"]["G3"]
    best = max(g3["runs"], key=lambda run: run["best"])
    return best["best_gait_parameters"]


def cases():
    lateral = jaxsnake.LateralUndulation(0.5, 2.0, 0.5)
    optimum = g3_optimum()
    return {
        "slow": dict(
            gait=jaxsnake.PathFollowing(
                lateral, jnp.asarray(PATH), look_ahead=2.0, gain=0.05, max_offset=0.3
            ),
            periods=150,
            description="PathFollowing(LateralUndulation(0.5, 2, 0.5)), look-ahead 2 m, "
            "gain 0.05, max_offset 0.3",
        ),
        "moderate": dict(
            gait=jaxsnake.PathFollowing(
                lateral, jnp.asarray(PATH), look_ahead=1.0, gain=0.2, max_offset=0.3
            ),
            periods=60,
            description="the same, look-ahead 1 m, gain 0.2",
        ),
        "quick": dict(
            gait=jaxsnake.LateralUndulation(
                optimum["amplitude"], optimum["angular_frequency"], optimum["phase_shift"]
            ),
            periods=20,
            description=(
                "G3's optimum, LateralUndulation("
                f"{optimum['amplitude']:.4g}, {optimum['angular_frequency']:.4g}, "
                f"{optimum['phase_shift']:.4g}), open loop"
            ),
        ),
    }


def timed(fn):
    """The median wall time of `REPEATS` calls of `fn()` after one untimed call with the
    same shapes (which compiles), and its result: the shared harness,
    `benchmarks._util.measure`."""
    timing, result = measure(fn, repeats=REPEATS)
    return timing.wall_median, result


def run_case(robot, ctrl, gait, periods):
    n = robot.n_links
    steered = isinstance(gait, jaxsnake.PathFollowing)
    period = 2 * math.pi / float((gait.gait if steered else gait).angular_frequency)
    x0 = jnp.zeros(2 * n + 4).at[n + 1].set(OFFSET)

    def solver(keywords, tolerance=ORBIT_TOLERANCE):
        return lambda: jaxsnake.periodic_orbit(
            robot, gait, ctrl, x0=x0, rtol=tolerance, atol=tolerance,
            solve_rtol=RTOL, solve_atol=ATOL, **keywords,
        )  # fmt: skip

    def speed_and_offset(orbit):
        """The CM's advance per period (frame-free), and on a path the cross-track offset
        at the period's start."""
        speed = float(jnp.linalg.norm(orbit.displacement[:2])) / period
        return speed, (float(orbit.reduced[n]) if steered else None)

    solves = {}
    for label, keywords in METHODS.items():
        wall_s, orbit = timed(solver(keywords))
        speed, offset = speed_and_offset(orbit)
        solves[label] = dict(
            wall_s=wall_s,
            steps=int(orbit.newton_steps),
            jacobians=int(orbit.jacobians) + (0 if keywords.get("multipliers") is False else 1),
            speed=speed,
            offset=offset,
            orbit=orbit,
        )
        log(
            f"  {label}: {wall_s:.3g} s, speed {speed:.9f}, offset {offset}, "
            f"{int(orbit.newton_steps)} steps, {solves[label]['jacobians']} Jacobians"
        )
    orbit_s = solves["newton"]["wall_s"]
    jacobians, plain = evaluations(solver({}))
    # The reference: Newton at periodic_orbit's default tolerance, untimed.
    orbit = solver({}, tolerance=1e-9)()
    speed_orbit, offset_orbit = speed_and_offset(orbit)
    for entry in solves.values():  # each solve's steady motion within the tolerance
        entry.pop("orbit")
        entry["speed_error"] = abs(entry["speed"] - speed_orbit)
        entry["offset_error"] = abs(entry["offset"] - offset_orbit) if steered else None
        worst = max(entry["speed_error"], entry["offset_error"] or 0.0)
        if worst > TOLERANCE:
            raise RuntimeError(f"an orbit solve is {worst:.2g} from the reference orbit")

    # The long rollout, saved at every period's start.
    ts = jnp.asarray(period * np.arange(periods + 1))
    trajectory = jaxsnake.simulate(
        robot, gait, ctrl, float(ts[-1]), x0=x0, ts=ts, rtol=RTOL, atol=ATOL, max_steps=2**22
    )
    position = np.asarray(trajectory.position)
    speeds = np.linalg.norm(np.diff(position, axis=0), axis=1) / period
    # Along the path (the x axis), the offset at each period's start after the first.
    offsets = position[1:, 1] if steered else None
    error = np.abs(speeds - speed_orbit)
    if steered:
        error = np.maximum(error, np.abs(offsets - offset_orbit))
    within = error <= TOLERANCE
    # The first period after which every later one is within the tolerance.
    outside = np.nonzero(~within)[0]
    reached = int(outside[-1] + 2) if outside.size else 1
    if reached > periods:
        raise RuntimeError(f"the rollout did not settle to {TOLERANCE:g} in {periods} periods")
    t1 = reached * period
    short = jnp.asarray(period * np.arange(reached + 1))
    rollout_s, _ = timed(
        lambda: (
            jaxsnake.simulate(
                robot, gait, ctrl, t1, x0=x0, ts=short, rtol=RTOL, atol=ATOL, max_steps=2**22
            ).position
        )
    )
    one_period_s = rollout_s / reached
    equivalent = orbit_s / one_period_s
    log(f"  rollout to {TOLERANCE:g}: {reached} periods, {rollout_s:.3g} s")
    for entry in solves.values():
        entry["speedup"] = rollout_s / entry["wall_s"]
        entry["in_rollout_periods"] = entry["wall_s"] / one_period_s
        entry["crossover_spectral_radius"] = TOLERANCE ** (1.0 / entry["in_rollout_periods"])
    return {
        "solves": solves,
        "period_s": period,
        "orbit_wall_s": orbit_s,
        "orbit_newton_steps": int(orbit.newton_steps),
        "orbit_jacobians": jacobians,
        "orbit_plain_periods": plain,
        "orbit_speed": speed_orbit,
        "orbit_offset": offset_orbit,
        "spectral_radius": float(orbit.spectral_radius),
        "predicted_settling_periods": float(orbit.settling_periods(TOLERANCE)),
        "rollout_periods_to_tolerance": reached,
        "rollout_wall_s": rollout_s,
        "rollout_speed_error_per_period": (np.abs(speeds - speed_orbit)).tolist(),
        "rollout_offset_error_per_period": (
            np.abs(offsets - offset_orbit).tolist() if steered else None
        ),
        "speedup": rollout_s / orbit_s,
        "orbit_in_rollout_periods": equivalent,
        "crossover_spectral_radius": TOLERANCE ** (1.0 / equivalent),
    }


def evaluations(solve) -> tuple[int, int]:
    """How many forward-mode Jacobians of the period map, and how many plain periods
    (chord steps), one call of `solve` evaluates: counted on a further call, untimed."""
    periodic = jaxsnake._periodic
    counts = {"jacobian": 0, "plain": 0}
    originals = periodic._map_jacobian_and_ends, periodic._map_and_success

    def counted(kind, function):
        def call(*args):
            counts[kind] += 1
            return function(*args)

        return call

    periodic._map_jacobian_and_ends = counted("jacobian", originals[0])
    periodic._map_and_success = counted("plain", originals[1])
    try:
        solve()
    finally:
        periodic._map_jacobian_and_ends, periodic._map_and_success = originals
    return counts["jacobian"], counts["plain"]


def jacobian_periods(entry) -> float:
    """The plain-rollout periods one Jacobian evaluation of the orbit solve costs: the
    orbit's time less its settling periods and its chord steps (a period each), over its
    Jacobians."""
    settle = jaxsnake._periodic.DEFAULT_SETTLE_PERIODS
    rest = entry["orbit_in_rollout_periods"] - settle - entry["orbit_plain_periods"]
    return rest / max(entry["orbit_jacobians"], 1)


def report(results) -> str:
    machine = results["machine"]
    lines = [
        "# A steady gait found directly, against a rollout that waits for it",
        "",
        f"Machine: {machine['cpu_model']}, {machine['cpu_count']} cores, load average "
        f"{', '.join(f'{a:.1f}' for a in machine['load_average'])} at start; JAX "
        f"{machine['jax']}, float64. Written by `benchmarks/settling.py`.",
        "",
        "W's robot and controller, from rest 0.5 m off the x axis; every solve at rtol "
        "1e-10, atol 1e-12; wall times the median of "
        f"{REPEATS} calls, compilation excluded. The rollout reaches 1e-6 at the first "
        "period after which its per-period speed (the CM's advance over the period) and, "
        "on a path, its cross-track offset at each period's start stay within 1e-6 of the "
        "orbit's. The orbit solves: Newton with chord steps (the default; its steps and "
        "the Jacobians it evaluates, the multipliers' included), Anderson acceleration "
        '(`method="anderson"`; its map evaluations, one plain period each, and the '
        "multipliers' Jacobian) and Anderson for the steady motion alone "
        f"(`multipliers=False`, no Jacobian), each to {ORBIT_TOLERANCE:g} in the reduced "
        "state (its residual test), enough for the speed and offset to 1e-6: each one's "
        "speed and offset agree with a reference orbit (Newton at `periodic_orbit`'s "
        "default 1e-9, untimed) to within the largest error in brackets.",
        "",
    ]
    rows = []
    for name, entry in results["cases"].items():
        solves = entry["solves"]

        def cell(label, solves=solves):
            solve = solves[label]
            worst = max(solve["speed_error"], solve["offset_error"] or 0.0)
            what = (
                f"{solve['steps']} steps, {solve['jacobians']} Jacobians"
                if label == "newton"
                else f"{solve['steps']} periods, {solve['jacobians']} Jacobians"
            )
            return f"{solve['wall_s']:.3g} ({what}; {worst:.0e}): {solve['speedup']:.3g}x"

        rows.append(
            [
                f"{name}: {entry['description']}",
                f"{entry['orbit_speed']:.7f}",
                "–" if entry["orbit_offset"] is None else f"{entry['orbit_offset']:.2e}",
                f"{entry['spectral_radius']:.4f}",
                f"{entry['rollout_periods_to_tolerance']} "
                f"(predicted {entry['predicted_settling_periods']:.0f})",
                f"{entry['rollout_wall_s']:.3g}",
                *(cell(label) for label in METHODS),
                " / ".join(
                    f"{solves[label]['crossover_spectral_radius']:.3f}" for label in METHODS
                ),
            ]
        )
    lines.append(
        markdown_table(
            [
                "case",
                "orbit speed (m/s)",
                "orbit offset (m)",
                "ρ",
                "rollout periods to 1e-6",
                "rollout (s)",
                *(f"{label} (s): speed-up" for label in METHODS),
                "crossover ρ (" + " / ".join(METHODS) + ")",
            ],
            rows,
        )
    )
    slow = results["cases"]["slow"]["solves"]
    best = max(METHODS, key=lambda label: slow[label]["speedup"])
    verdict = "met" if slow[best]["speedup"] >= TARGET else "not met"
    lines += [
        "",
        f"Target, the slow case's orbit at least {TARGET:g}x faster than the rollout: "
        f"{verdict} ({slow[best]['speedup']:.3g}x, {best}; Newton "
        f"{slow['newton']['speedup']:.3g}x, Anderson with the multipliers "
        f"{slow['anderson']['speedup']:.3g}x).",
        "",
        "Where the time goes. Newton's Jacobian evaluation integrates one period with the "
        "forward-mode Jacobian of the reduced state (2N + 3 tangents on a path, 2N + 2 "
        "without); its steps are chord steps, which keep the last Jacobian while the "
        "residual contracts and cost one plain period each. A Jacobian costs "
        + ", ".join(
            f"{name} {jacobian_periods(entry):.3g}" for name, entry in results["cases"].items()
        )
        + " periods of plain rollout, after "
        f"{jaxsnake._periodic.DEFAULT_SETTLE_PERIODS} settling periods, and the multipliers "
        "need one at the orbit; so a Newton solve costs at least the settling periods and "
        "two Jacobians. Anderson's iteration costs one plain period an evaluation and "
        "needs about as many as the period map has multipliers that matter, plus a few for "
        "the start's nonlinearity, whatever their size (it is GMRES on a linear map); the "
        "multipliers, when asked for, add one Jacobian at the orbit.",
        "",
        "A plain rollout is the quicker where it settles to 1e-6 in fewer periods than an "
        "orbit solve costs, that is for a largest multiplier below that solve's crossover "
        "ρ = 1e-6^(1/P), P its time in rollout periods; `PeriodicOrbit.settling_periods(1e-6)` "
        "says how many periods that is for a given gait.",
    ]
    return "\n".join(lines) + "\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args()
    robot, ctrl = make_robot(), controller()
    results = {"machine": machine_info(), "cases": {}}
    for name, case in cases().items():
        log(f"{name}: {case['description']}")
        entry = run_case(robot, ctrl, case["gait"], case["periods"])
        entry["description"] = case["description"]
        results["cases"][name] = entry
    atomic_write_json(os.path.join(RESULTS, "settling.json"), results)
    atomic_write_text(os.path.join(RESULTS, "settling.md"), report(results))
    log(report(results))


if __name__ == "__main__":
    main()
