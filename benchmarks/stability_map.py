r"""The stability of lateral undulation over amplitude and phase shift, as one batch.

G3's ten-link robot under `LinearisingPD(20, 5)`, lateral undulation at G3's angular
frequency (1.5 rad/s) over a grid of amplitudes and phase shifts, on G3's viscous ground
and on G3C's exact Coulomb ground (`MoreauTimeStepping`, 1 ms). One call of
`jaxsnake.periodic_orbits` per ground finds every orbit of the grid in one compiled
program (Newton's method inside it) and gives each orbit's Floquet multipliers; the map
is the largest multiplier's modulus, beside the steady forward velocity.

Writes `benchmarks/results/stability-map.{json,md,png}` (``--quick``: a 3 x 3 grid,
``*-quick.*``), atomically. The wall time includes the compilation (the first call of its
shapes); on viscous ground the run time alone is that of a second call.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import jaxsnake  # noqa: E402
import jaxsnake.plot as jsplot  # noqa: E402
from benchmarks._util import (  # noqa: E402
    atomic_savefig,
    atomic_write_json,
    atomic_write_text,
    log,
    machine_info,
    markdown_table,
)

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
FULL = dict(points=16)
QUICK = dict(points=3)
AMPLITUDES = (0.05, 1.0)  # rad
PHASE_SHIFTS = (0.1, 1.5)  # rad
ANGULAR_FREQUENCY = 1.5  # rad/s, G3's start


def stability_map(problem, points, calls):
    robot, _, controller, _, _, _ = jaxsnake.benchmark_problem(problem)
    amplitudes = np.linspace(*AMPLITUDES, points)
    shifts = np.linspace(*PHASE_SHIFTS, points)
    a, d = (v.ravel() for v in np.meshgrid(amplitudes, shifts, indexing="ij"))
    gaits = jaxsnake.LateralUndulation(a, np.full_like(a, ANGULAR_FREQUENCY), d, np.zeros_like(a))
    timings = []
    for _ in range(calls):  # the first call compiles
        start = time.perf_counter()
        orbits = jaxsnake.periodic_orbits(robot, gaits, controller)
        radius = np.asarray(orbits.spectral_radius)
        timings.append(time.perf_counter() - start)
    shape = (points, points)
    return dict(
        problem=problem,
        amplitudes=amplitudes.tolist(),
        phase_shifts=shifts.tolist(),
        spectral_radius=radius.reshape(shape).tolist(),
        forward_velocity=np.asarray(orbits.forward_velocity).reshape(shape).tolist(),
        converged=np.asarray(orbits.converged).reshape(shape).tolist(),
        newton_steps=np.asarray(orbits.newton_steps).reshape(shape).tolist(),
        # The Jacobians each gait's Newton steps used (chord steps keep one), the
        # multipliers' at the orbit not counted.
        jacobians=np.asarray(orbits.jacobians).reshape(shape).tolist(),
        wall_first_s=timings[0],
        wall_s=timings[1] if calls > 1 else None,
    )


def picture(maps):
    figure = jsplot.new_figure(figsize=(11.0, 4.2 * len(maps)))
    axes = figure.subplots(len(maps), 2, squeeze=False)
    for row, entry in zip(axes, maps, strict=True):
        extent = (*PHASE_SHIFTS, *AMPLITUDES)
        for ax, key, label in (
            (row[0], "forward_velocity", "steady forward velocity (m/s)"),
            (row[1], "spectral_radius", "spectral radius (largest multiplier's modulus)"),
        ):
            image = ax.imshow(np.asarray(entry[key]), origin="lower", aspect="auto", extent=extent)
            figure.colorbar(image, ax=ax, label=label)
            ax.set(
                xlabel="phase shift (rad)",
                ylabel="amplitude (rad)",
                title=f"{entry['problem']}: {label}",
            )
    return figure


def report(maps, machine) -> str:
    lines = [
        "# Stability map: the largest Floquet multiplier over amplitude and phase shift",
        "",
        f"Machine: {machine['cpu_model']}, {machine['cpus_usable']} CPUs usable, JAX "
        f"{machine['jax']}, float64. G3's robot and controller, lateral undulation at "
        f"{ANGULAR_FREQUENCY} rad/s; one `jaxsnake.periodic_orbits` call per ground.",
        "",
    ]
    rows = []
    for entry in maps:
        radius = np.asarray(entry["spectral_radius"])
        converged = np.asarray(entry["converged"])
        finite = radius[converged]
        rows.append([
            entry["problem"], f"{len(entry['amplitudes'])} x {len(entry['phase_shifts'])}",
            f"{int(converged.sum())} / {converged.size}",
            f"{finite.min():.3g}" if finite.size else "–", f"{finite.max():.4g}" if finite.size else "–",
            str(int(np.sum(finite >= 1.0))),
            f"{np.max(np.asarray(entry['newton_steps']))} / "
            + ("–" if "jacobians" not in entry else f"{np.max(np.asarray(entry['jacobians']))}"),
            f"{entry['wall_first_s']:.1f}",
            "–" if entry["wall_s"] is None else f"{entry['wall_s']:.1f}",
        ])  # fmt: skip
    lines.append(markdown_table(
        ["ground", "grid", "orbits found", "smallest spectral radius", "largest spectral radius",
         "not stable (spectral radius ≥ 1)", "most Newton steps / their Jacobians",
         "wall, first call (s)",
         "wall, second call (s)"],
        rows,
    ))  # fmt: skip
    lines += [
        "",
        "Newton's steps inside the batch are chord steps, batch-wide: a step integrates the "
        "batch's plain period, and the batch's forward-mode Jacobian as well only where some "
        "gait's residual contracted less than fourfold; the multipliers take one more "
        "Jacobian at the orbits.",
        "",
        "The maps are in `stability-map.png` beside this file.",
        "",
    ]
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument(
        "--report",
        action="store_true",
        help="rewrite the Markdown and picture from the last run's JSON",
    )
    args = parser.parse_args(argv)
    suffix = "-quick" if args.quick else ""
    if args.report:
        with open(os.path.join(RESULTS, f"stability-map{suffix}.json")) as file:
            saved = json.load(file)
        atomic_savefig(picture(saved["maps"]), os.path.join(RESULTS, f"stability-map{suffix}.png"))
        text = report(saved["maps"], saved["machine"])
        atomic_write_text(os.path.join(RESULTS, f"stability-map{suffix}.md"), text)
        return
    settings = QUICK if args.quick else FULL
    maps = []
    for problem in ("G3", "G3C"):
        log(f"{problem}: {settings['points']} x {settings['points']} orbits")
        # The exact ground's batch takes minutes to run: called once, its compilation included.
        entry = stability_map(problem, settings["points"], calls=2 if problem == "G3" else 1)
        log(f"  {entry['wall_first_s']:.1f} s first call")
        maps.append(entry)
    machine = machine_info()
    atomic_write_json(
        os.path.join(RESULTS, f"stability-map{suffix}.json"), dict(machine=machine, maps=maps)
    )
    atomic_savefig(picture(maps), os.path.join(RESULTS, f"stability-map{suffix}.png"))
    atomic_write_text(os.path.join(RESULTS, f"stability-map{suffix}.md"), report(maps, machine))


if __name__ == "__main__":
    main()
