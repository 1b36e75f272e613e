"""Does walking the rollouts still walking in compacted groups pay for a whole sweep, its
compilation included, and which chunk size should `MoreauTimeStepping` default to?

`piecewise.active_set_walk` walks a batch of at least `COMPACTING_MIN_BATCH` rollouts in
one loop for the first iteration, then in compacted groups of those still walking; a batch
walked at once pays every iteration for all its rollouts until the slowest one's walk ends
(`step_anatomy.py` counts them). Compaction makes the step's program larger (a second copy
of the walk), so it costs compilation once per chunk size. For

- **WR**: W's robot on exact `CoulombFriction(0.1, 1.0)` under
  `TorquePD(50, 5, max_torque=3)` (the step over all N + 2 velocities, h = 0.5 ms), and
- **WC**: the same ground under W's `LinearisingPD(20, 5)` (the three-unknown step),

B = 256 of W's drawn gaits over 10 s go through `jaxsnake.sweep` with chunks of 32 (the
default), 64, 128 and 256 rollouts, walked in compacted groups and at once, side by side in
one run: the CPU time per rollout once compiled, the compilation (the first call on a short
horizon of the same shapes), and the sweep's whole cost with one compilation. Each result
is compared with that of chunks of 32 walked at once: the largest difference of the final
states, and of the average forward velocity over [5, 10] s.

```bash
python -m benchmarks.walk_compaction            # about 15 minutes on one core
python -m benchmarks.walk_compaction --quick    # B = 64 over 2 s
```

Writes `results/walk-compaction.{json,md}` (``--quick``: ``*-quick.*``), atomically. The
walk at once sets `COMPACTING_MIN_BATCH` out of reach in this process only.
"""

from __future__ import annotations

import argparse
import os
from contextlib import nullcontext

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks._util import (  # noqa: E402
    atomic_write_json,
    atomic_write_text,
    log,
    machine_info,
    markdown_table,
    per_rollout,
)
from benchmarks.step_anatomy import walked_at_once  # noqa: E402
from benchmarks.torque_stepping import speed, wr_controller  # noqa: E402
from benchmarks.workload import (  # noqa: E402
    controller,
    draw_parameters,
    make_gait,
    make_robot,
    timed_sweep,
    wc_friction,
)

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
FULL = dict(batch=256, t1=10.0, chunks=(32, 64, 128, 256), repeats=1)
QUICK = dict(batch=64, t1=2.0, chunks=(32, 64), repeats=1)
CASES = {
    "WR": lambda: (make_robot(friction=wc_friction()), wr_controller()),
    "WC": lambda: (make_robot(friction=wc_friction()), controller()),
}


def run(cfg) -> dict:
    params = draw_parameters(cfg["batch"])
    t1 = cfg["t1"]
    ts = jnp.asarray([t1 / 2, t1])
    out = {"batch": cfg["batch"], "t1": t1, "cases": {}}
    for case, make in CASES.items():
        robot, ctrl = make()
        rows, reference = [], None
        for chunk in cfg["chunks"]:
            # The library's own walk runs right after `walked_at_once`, whose exit has
            # dropped the compiled programs, so each run compiles its own.
            for walk, context in (("at once", walked_at_once), ("compacted", nullcontext)):
                with context():
                    timing, trajectory = timed_sweep(
                        robot, make_gait(params), ctrl, t1, ts=ts, repeats=cfg["repeats"],
                        chunk_size=chunk,
                    )  # fmt: skip
                if not bool(np.asarray(trajectory.success).all()):
                    raise RuntimeError(f"{case}, chunk {chunk}, {walk}: a rollout failed")
                state = np.asarray(trajectory.x[:, -1])
                velocity = speed(trajectory, t1 / 2)
                if reference is None:
                    reference = state, velocity
                entry = {
                    "chunk": chunk,
                    "walk": walk,
                    **per_rollout(timing, cfg["batch"]),
                    "whole_sweep_s": timing.compile_estimate + timing.cpu_median,
                    "state_difference": float(np.max(np.abs(state - reference[0]))),
                    "velocity_difference": float(
                        np.max(np.abs(velocity - reference[1]) / np.abs(reference[1]))
                    ),
                }
                rows.append(entry)
                log(
                    f"{case}, chunk {chunk}, {walk}: {entry['cpu_ms']:.1f} ms CPU / rollout, "
                    f"compiled in {entry['compile_s']:.1f} s, whole sweep "
                    f"{entry['whole_sweep_s']:.1f} s; states within "
                    f"{entry['state_difference']:.1e}"
                )
        out["cases"][case] = rows
    return out


def report(out, quick) -> str:
    m = out["machine"]
    lines = [
        "# Walking a batch in compacted groups" + (" (quick)" if quick else ""),
        "",
        f"Machine: {m['cpu_model']}, {m['cpus_usable']} of {m['cpu_count']} cores usable, "
        f"JAX {m['jax']}, float64. Written by `benchmarks/walk_compaction.py`.",
        "",
        f"B = {out['batch']} of W's drawn gaits over {out['t1']:g} s through "
        "`jaxsnake.sweep` at `MoreauTimeStepping`'s default step, by chunk size, with the "
        "batch walked at once and in compacted groups. CPU ms per rollout once compiled "
        "(the process's CPU time); the compilation is the first call's wall time on a "
        "short horizon of the same shapes; the whole sweep is one compilation plus the "
        "CPU time of the sweep. The differences are against chunks of 32 walked at once: "
        "the largest of the final states, and the largest relative one of the average "
        "forward velocity over the second half.",
        "",
    ]
    headers = ["case", "chunk", "walk", "CPU ms / rollout", "compile s", "whole sweep s"]
    headers += ["final state vs 32 at once", "velocity vs 32 at once"]
    rows = [
        [
            case,
            r["chunk"],
            r["walk"],
            f"{r['cpu_ms']:.2f}",
            f"{r['compile_s']:.1f}",
            f"{r['whole_sweep_s']:.1f}",
            f"{r['state_difference']:.1e}",
            f"{r['velocity_difference']:.1e}",
        ]
        for case, entries in out["cases"].items()
        for r in entries
    ]
    lines.append(markdown_table(headers, rows))
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.walk_compaction")
    parser.add_argument("--quick", action="store_true", help="B = 64 over 2 s")
    args = parser.parse_args(argv)
    out = {"machine": machine_info(), **run(QUICK if args.quick else FULL)}
    name = "walk-compaction" + ("-quick" if args.quick else "")
    atomic_write_json(os.path.join(RESULTS, name + ".json"), out)
    text = report(out, args.quick)
    atomic_write_text(os.path.join(RESULTS, name + ".md"), text)
    log(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
