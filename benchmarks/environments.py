r"""Beyond the open flat floor: the slope at which uphill motion reverses, and what obstacles
cost.

- `slope`: the book's robot (N = 10, l = 0.07 m, m = 1 kg) under exact
  `DirectionalCoulombFriction(0.11, 0.14, 0.20)` (Hu et al.'s snake-on-cloth values) and
  `LinearisingPD(20, 5)`, heading uphill, for lateral-undulation gaits of amplitude 0.3,
  0.5 and 0.7 rad (angular frequency 2 rad/s, phase shift 0.6 rad): the average forward
  velocity over the last two gait periods of 12 s against the slope, in one batch of
  rollouts per gait, and the slope at which it changes sign, located by linear
  interpolation between the two bracketing slopes of the grid and refined by bisection
  (each bisection step one rollout).
- `obstacles`: CPU time per rollout of `MoreauTimeStepping` on the same robot with
  isotropic viscous friction, on open ground and among two staggered rows of 12 pegs
  each, frictionless (the default: a contact's normal component alone), with each link's
  3 nearest contacts resolved per step (the default, "auto": 30 contact components), with
  6 (60) and with all 24 (240), B = 32, t1 = 10 s.

Writes `benchmarks/results/environments.{json,md}` atomically (`--quick`:
`environments-quick.*`); `--part slope` or `--part obstacles` reruns one part and keeps
the other's results from the file.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxsnake  # noqa: E402
from benchmarks._util import atomic_write_json, atomic_write_text, log, machine_info  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
CONTROLLER = jaxsnake.LinearisingPD(20.0, 5.0)
HU = (0.11, 0.14, 0.20)
FREQUENCY, PHASE_SHIFT = 2.0, 0.6


def uphill_speeds(amplitude, slopes, t1):
    """Average forward velocity over the last two periods, heading +x with downhill -x."""
    slopes = jnp.asarray(slopes)
    robot = jaxsnake.SnakeRobot(
        10,
        0.07,
        1.0,
        jaxsnake.DirectionalCoulombFriction(*HU),
        environment=jaxsnake.Environment(slope=slopes, downhill=np.pi),
    )
    gait = jaxsnake.LateralUndulation(amplitude, FREQUENCY, PHASE_SHIFT)
    x0 = jnp.zeros((slopes.shape[0], 24))
    ts = jnp.linspace(0.0, t1, 241)
    trajectory = jaxsnake.simulate(robot, gait, CONTROLLER, t1, x0=x0, ts=ts)
    return np.asarray(trajectory.average_forward_velocity(periods=2))


def reversal(amplitude, grid, t1, bisections):
    speeds = uphill_speeds(amplitude, grid, t1)
    crossing = np.nonzero((speeds[:-1] > 0) & (speeds[1:] <= 0))[0]
    row = dict(amplitude=amplitude, slopes=list(map(float, grid)), speeds=list(map(float, speeds)))
    if crossing.size == 0:
        row["reversal"] = None
        return row
    i = int(crossing[0])
    lo, hi = float(grid[i]), float(grid[i + 1])
    interpolated = lo + (hi - lo) * speeds[i] / (speeds[i] - speeds[i + 1])
    for _ in range(bisections):
        middle = 0.5 * (lo + hi)
        if uphill_speeds(amplitude, [middle], t1)[0] > 0:
            lo = middle
        else:
            hi = middle
    row.update(interpolated=float(interpolated), reversal=0.5 * (lo + hi), bracket=[lo, hi])
    return row


def obstacle_cost(batch, t1):
    xs = np.arange(-1.5, 1.5, 0.25)
    pegs = np.concatenate(
        [
            np.column_stack([xs, np.full_like(xs, 0.11), np.full_like(xs, 0.03)]),
            np.column_stack([xs + 0.125, np.full_like(xs, -0.11), np.full_like(xs, 0.03)]),
        ]
    )
    friction = jaxsnake.ViscousFriction(3.0, 3.0)
    gait = jaxsnake.LateralUndulation(jnp.linspace(0.3, 0.6, batch), FREQUENCY, PHASE_SHIFT)
    x0 = jnp.zeros((batch, 24)).at[:, :10].set(np.pi)
    rows = {}
    cases = (
        ("open ground", None, "auto"),
        ("24 pegs, each link's 3 nearest contacts resolved (the default, \"auto\")", pegs, "auto"),
        ("24 pegs, each link's 6 nearest contacts resolved", pegs, 6),
        ("24 pegs, every contact resolved", pegs, None),
    )
    for name, layout, per_link in cases:
        environment = None if layout is None else jaxsnake.Environment(pegs=layout)
        robot = jaxsnake.SnakeRobot(10, 0.07, 1.0, friction, environment=environment)
        solver = jaxsnake.MoreauTimeStepping(contacts_per_link=per_link)

        def run(robot=robot, solver=solver):
            return jaxsnake.simulate(
                robot, gait, CONTROLLER, t1, x0=x0, solver=solver
            ).x.block_until_ready()

        run()
        best = np.inf
        for _ in range(3):
            start = time.process_time()
            run()
            best = min(best, time.process_time() - start)
        rows[name] = 1e3 * best / batch
        log(f"  {name}: {rows[name]:.2f} CPU ms per rollout")
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a coarse grid and fewer steps")
    parser.add_argument(
        "--part",
        choices=("slope", "obstacles", "all"),
        default="all",
        help="rerun one part, keeping the other's results from the existing file",
    )
    args = parser.parse_args(argv)
    suffix = "-quick" if args.quick else ""
    path = os.path.join(RESULTS, f"environments{suffix}.json")
    data = dict(machine=machine_info())
    if args.part != "all":
        with open(path) as file:
            data = {**json.load(file), **data}
    if args.part in ("slope", "all"):
        grid = np.linspace(0.0, 0.08, 9 if args.quick else 17)
        data["t1"] = 8.0 if args.quick else 12.0
        bisections = 2 if args.quick else 8
        data["slope"] = []
        for amplitude in (0.3, 0.5, 0.7):
            log(f"slope: amplitude {amplitude}")
            data["slope"].append(reversal(amplitude, grid, data["t1"], bisections))
            log(f"  reversal at {data['slope'][-1].get('reversal')}")
    if args.part in ("obstacles", "all"):
        log("obstacles")
        data["obstacles"] = obstacle_cost(8 if args.quick else 32, 4.0 if args.quick else 10.0)
    t1, slope_rows, cost = data["t1"], data["slope"], data["obstacles"]
    atomic_write_json(path, data)
    lines = [
        "# Environments: uphill reversal and the cost of obstacles",
        "",
        f"Machine: {data['machine']['cpu_model']}. Written by "
        f"`benchmarks/environments.py{' --quick' if args.quick else ''}`.",
        "",
        "## The slope at which uphill motion reverses",
        "",
        f"N = 10, exact DirectionalCoulombFriction{HU}, LinearisingPD(20, 5), "
        f"LateralUndulation(amplitude, {FREQUENCY}, {PHASE_SHIFT}), heading uphill; average "
        f"forward velocity over the last two periods of {t1:g} s.",
        "",
        "| amplitude (rad) | speed on the level (m/s) | reverses at (rad) | (degrees) |",
        "| --- | --- | --- | --- |",
    ]
    for row in slope_rows:
        at = row.get("reversal")
        lines.append(
            f"| {row['amplitude']} | {row['speeds'][0]:.4f} | "
            + (
                f"{at:.4f} | {np.degrees(at):.2f} |"
                if at is not None
                else (
                    "backwards already on the level | |"
                    if row["speeds"][0] <= 0
                    else "beyond the grid | |"
                )
            )
        )
    lines += [
        "",
        "Speed against slope (m/s):",
        "",
        "| slope (rad) | "
        + " | ".join(f"amplitude {row['amplitude']}" for row in slope_rows)
        + " |",
        "| --- |" + " --- |" * len(slope_rows),
    ]
    for j, slope in enumerate(slope_rows[0]["slopes"]):
        lines.append(
            f"| {slope:.3f} | "
            + " | ".join(f"{row['speeds'][j]:+.4f}" for row in slope_rows)
            + " |"
        )
    lines += [
        "",
        "## What obstacles cost",
        "",
        "MoreauTimeStepping, 1 ms, isotropic ViscousFriction(3, 3), two staggered rows of 12 "
        "frictionless pegs (the default), CPU ms per rollout (best of three):",
        "",
        "| ground | CPU ms per rollout |",
        "| --- | --- |",
    ] + [f"| {name} | {value:.2f} |" for name, value in cost.items()]
    atomic_write_text(os.path.join(RESULTS, f"environments{suffix}.md"), "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
