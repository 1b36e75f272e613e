"""Where does a `MoreauTimeStepping` step under a torque controller spend its time?

For WR (W's robot on exact `CoulombFriction(0.1, 1.0)` under `TorquePD(50, 5,
max_torque=3)`, h = 0.5 ms) and WT (viscous, `TorquePD(5, 0.5)`), the step alone, outside
Diffrax's loop: a `lax.scan` of steps from a state the gaits have moved for 0.4 s, timed in
CPU time per step per rollout (the least of five scans: the machine is shared), and split
into

- **the whole step** at batch sizes B = 1, 8, 32 and 256 (the engine integrates a batch as
  one system; `sweep`'s chunks of a `MoreauTimeStepping` batch hold 32);
- **its set-up alone** (the mass matrix, the Jacobian, the pieces, the controller's
  torque), with the walk replaced by its warm start;
- **one Newton step of the walk** on a problem of the same size (N + 2 unknowns, 2N
  ground and N - 1 joint components): the Hessian, its Cholesky factorisation and the
  gradient;
- **the walk's iterations per step**, counted in a run of their own (the count is a host
  callback, which slows the run it is in) with the batch walked at once: that walk runs
  until its slowest rollout has ended, so a batch pays its largest count;
- **the step with the batch walked at once** at B = 32 and 256, beside the library's walk,
  which from `piecewise.COMPACTING_MIN_BATCH` rollouts on walks those still walking after
  the first iteration in compacted groups, the two programs' scans interleaved; and the
  seconds each program takes to trace and compile.

```bash
python -m benchmarks.step_anatomy
```

Writes `results/step-anatomy.*`. The instrumentation patches the walk's loop, and the walk
at once sets `COMPACTING_MIN_BATCH` out of reach, in this process only; the figures are
those of the library's own step otherwise.
"""

from __future__ import annotations

import inspect
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxsnake  # noqa: E402
import jaxsnake._solvers.piecewise as piecewise  # noqa: E402
import jaxsnake._solvers.step_terms as step_terms  # noqa: E402
from benchmarks._util import (  # noqa: E402
    atomic_write_json,
    atomic_write_text,
    log,
    machine_info,
    markdown_table,
)
from benchmarks.workload import draw_parameters, make_gait, make_robot  # noqa: E402
from jaxsnake._parameters import batched_parameters  # noqa: E402
from jaxsnake._simulate import _broadcast_unbatched  # noqa: E402
from jaxsnake._solvers.moreau_time_stepping import _one_step  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
STEP = 5e-4  # s, WR's default
SETTLE, TIMED, REPEATS = 800, 400, 5  # steps before the timed scans, per scan, scans
BATCHES = (1, 8, 32, 256)
COMPACTED = (32, 256)  # batches timed walked at once too
CASES = {
    "WR": lambda: (
        make_robot(friction=jaxsnake.CoulombFriction(0.1, 1.0)),
        jaxsnake.TorquePD(50.0, 5.0, max_torque=3.0),
    ),
    "WT": lambda: (make_robot(), jaxsnake.TorquePD(5.0, 0.5)),
}


def batched_term(case, batch):
    """The closed loop of `batch` rollouts, every array leaf leading with the batch, as
    `jaxsnake.simulate` broadcasts them."""
    robot, controller = CASES[case]()
    trees = (robot, make_gait(draw_parameters(batch)), controller)
    state = jax.ShapeDtypeStruct((robot.state_size,), jnp.float64)
    _, batched = batched_parameters(trees, state, robot.state_size)
    return jaxsnake.ClosedLoopTerm(
        *_broadcast_unbatched(trees, batched, batch), carries_torques=True
    )


class SettledScan:
    """A compiled `lax.scan` of `TIMED` steps of one case's batch, and where it stands:
    built (traced and compiled, in `compile_seconds`) and settled over `SETTLE` steps."""

    def __init__(self, case, batch):
        term = batched_term(case, batch)
        solver = jaxsnake.MoreauTimeStepping()
        y = jnp.zeros((term.rows, batch))
        state = solver.init(term, 0.0, 1.0, y, None)

        def run(y, state, t0, steps):
            def body(carry, k):
                y, state = carry
                t = t0 + k * STEP
                y, state, _ = _one_step(solver, term, t, t + STEP, y, state)
                return (y, state), None

            return jax.lax.scan(body, (y, state), steps)[0]

        self.batch, self.steps = batch, jnp.arange(TIMED)
        self.y, self.state, self.t0 = y, state, 0.0
        start = time.perf_counter()
        self.run = jax.jit(run).lower(y, state, self.t0, self.steps).compile()
        self.compile_seconds = time.perf_counter() - start
        for _ in range(SETTLE // TIMED):
            self.scan()

    def scan(self) -> float:
        """Run one scan on from where the last ended: its CPU seconds per step per rollout."""
        start = time.process_time()
        self.y, self.state = jax.block_until_ready(
            self.run(self.y, self.state, self.t0, self.steps)
        )
        self.t0 += TIMED * STEP
        return (time.process_time() - start) / (TIMED * self.batch)


def step_time(case, batch) -> float:
    """CPU seconds per step per rollout of `lax.scan` over the step, after settling: the
    least of `REPEATS` scans."""
    scan = SettledScan(case, batch)
    return min(scan.scan() for _ in range(REPEATS))


def paired_step_times(case, batch):
    """`step_time` of the library's walk and of the walk at once, their scans interleaved
    (the machine's speed drifts), and the seconds each took to compile:
    `((compacted, at once), (compacted compile, at once compile))`."""
    compacted = SettledScan(case, batch)
    with walked_at_once():
        at_once = SettledScan(case, batch)
    times = ([], [])
    for _ in range(REPEATS):
        times[0].append(compacted.scan())
        times[1].append(at_once.scan())
    return (min(times[0]), min(times[1])), (compacted.compile_seconds, at_once.compile_seconds)


def without_walk(
    jac, free, pieces, metric, h, warm_start, stick_velocity, iterations, momentum=None
):
    """The walk's result replaced by its warm start: what the step costs around it."""
    x, modes = warm_start
    velocity = piecewise.StepProblem(jac, free, pieces, metric, momentum, h).velocity(x)
    modes = jnp.where(modes == 2, 0, modes)
    converged = jnp.ones(free.shape[1:], bool)
    return x, piecewise.piece_force(pieces, velocity, modes), modes, converged


def counting_walk(counts):
    """`piecewise._walk` with its loop's count sent to `counts` by a callback."""
    source = inspect.getsource(piecewise._walk)
    line = "_, x, v, mode, ended = jax.lax.while_loop(running, walk, carry)"
    if line not in source:
        raise RuntimeError("the walk's loop has changed: update benchmarks/step_anatomy.py")
    counted = (
        "count, x, v, mode, ended = jax.lax.while_loop(running, walk, carry)\n"
        "    jax.debug.callback(lambda c: COUNTS.append(int(c)), count)"
    )
    namespace = dict(vars(piecewise), COUNTS=counts)
    exec(source.replace(line, counted), namespace)
    return namespace["_walk"]


class walked_at_once:
    """Within it, `active_set_walk` walks every batch at once (no compacted groups); the
    step's compiled programs (and traces) of the runs before are dropped on entry and exit."""

    def __enter__(self):
        self.original = piecewise.COMPACTING_MIN_BATCH
        piecewise.COMPACTING_MIN_BATCH = sys.maxsize
        jax.clear_caches()

    def __exit__(self, *exc):
        piecewise.COMPACTING_MIN_BATCH = self.original
        jax.clear_caches()


def newton_step_time(n_unknowns, components, batch) -> float:
    """CPU seconds per rollout of one Newton step of the walk (`StepProblem.newton_step`),
    its Jacobian moved each step so that XLA cannot hoist the Hessian out of the loop."""
    rng = np.random.default_rng(0)
    shape = (components, batch)
    jac = tuple(jnp.asarray(rng.normal(size=shape)) for _ in range(n_unknowns))
    ones = jnp.ones(shape)
    pieces = piecewise.Pieces(
        lo=-ones, hi=ones, offset=0 * ones, slope=-ones, outer_mean=0 * ones, outer_half=0 * ones
    )
    a = rng.normal(size=(n_unknowns, n_unknowns, batch))
    metric = jnp.asarray(np.einsum("ijb,kjb->ikb", a, a) + np.eye(n_unknowns)[..., None])
    free = jnp.asarray(rng.normal(size=shape))
    mode = jnp.zeros(shape, jnp.int32)

    @jax.jit
    def run(x):
        def body(x, _):
            moved = tuple(j * (1 + 1e-9 * x[0]) for j in jac)
            problem = piecewise.StepProblem(moved, free, pieces, metric, None, STEP)
            return x + 1e-6 * problem.newton_step(x, problem.velocity(x), mode), None

        return jax.lax.scan(body, x, None, length=TIMED)[0]

    x = jax.block_until_ready(run(jnp.zeros((n_unknowns, batch))))
    times = []
    for _ in range(REPEATS):
        start = time.process_time()
        x = jax.block_until_ready(run(x))
        times.append(time.process_time() - start)
    return min(times) / (TIMED * batch)


def main(argv=None) -> None:
    del argv
    out = {"machine": machine_info(), "step": STEP, "cases": {}}
    n = make_robot().n_links
    for case in CASES:
        entry = {"whole_step_us": {}, "at_once_us": {}, "compile_s": {}, "iterations": {}}
        for batch in BATCHES:
            if batch in COMPACTED:
                (step, at_once), compiled = paired_step_times(case, batch)
                entry["at_once_us"][batch] = 1e6 * at_once
                entry["compile_s"][batch] = {"compacted": compiled[0], "at_once": compiled[1]}
            else:
                step = step_time(case, batch)
            entry["whole_step_us"][batch] = 1e6 * step
            log(f"{case}, B = {batch}: {1e6 * step:.2f} us per step per rollout")
            if batch in COMPACTED:
                log(
                    f"{case}, B = {batch}, walked at once: "
                    f"{entry['at_once_us'][batch]:.2f} us; compiled in "
                    f"{compiled[0]:.1f} s (compacted) and {compiled[1]:.1f} s (at once)"
                )
        # Each patched step is traced anew: the step's compiled programs (and traces) of
        # the runs before are dropped first, and again after.
        original = step_terms.piecewise_impulse
        step_terms.piecewise_impulse = without_walk
        jax.clear_caches()
        try:
            entry["set_up_us"] = 1e6 * step_time(case, BATCHES[-1])
        finally:
            step_terms.piecewise_impulse = original
            jax.clear_caches()
        log(f"{case}: set-up alone {entry['set_up_us']:.2f} us")
        for batch in (1, 32, 256):
            counts = []
            original = piecewise._walk
            piecewise._walk = counting_walk(counts)
            try:
                with walked_at_once():
                    step_time(case, batch)
            finally:
                piecewise._walk = original
            if not counts:
                raise RuntimeError("the walk's iterations were not counted")
            timed = np.asarray(counts[-REPEATS * TIMED :])
            entry["iterations"][batch] = {
                "mean": float(timed.mean()),
                "median": float(np.median(timed)),
                "max": int(timed.max()),
                "histogram": np.bincount(timed).tolist(),
            }
            log(f"{case}, B = {batch}: {timed.mean():.2f} walk iterations per step")
        out["cases"][case] = entry
    out["newton_step_us"] = 1e6 * newton_step_time(n + 2, 3 * n - 1, BATCHES[-1])
    log(f"one Newton step: {out['newton_step_us']:.2f} us per rollout")
    atomic_write_json(os.path.join(RESULTS, "step-anatomy.json"), out)
    atomic_write_text(os.path.join(RESULTS, "step-anatomy.md"), report(out))
    log(report(out))


def report(out) -> str:
    m = out["machine"]
    lines = [
        "# Where a step under a torque controller spends its time",
        "",
        f"Machine: {m['cpu_model']}, {m['cpus_usable']} of {m['cpu_count']} cores usable, "
        f"JAX {m['jax']}, float64, XLA's default flags. Written by "
        "`benchmarks/step_anatomy.py`.",
        "",
        f"`MoreauTimeStepping`'s step at h = {1e3 * out['step']:g} ms in a `lax.scan`, "
        "outside Diffrax's loop, from a state the gaits have moved for 0.4 s; CPU "
        "microseconds per step per rollout, the least of five scans of 400 steps. "
        "'Set-up alone' is the step with the walk replaced by its warm start; the walk "
        "costs the rest. 'At once' walks the whole batch in one loop, which runs until "
        "its slowest rollout has ended; the library's walk (the B columns) does so below "
        "`COMPACTING_MIN_BATCH` rollouts and above it walks those still walking after the "
        "first iteration in compacted groups, the scans of the two programs interleaved. "
        "The iterations are those of the walk at once "
        "per step over the timed scans, counted in a run of their own.",
        "",
    ]
    headers = ["case", *(f"B = {b}" for b in BATCHES)]
    headers += [f"B = {b}, at once" for b in COMPACTED]
    headers += ["set-up alone (B = 256)"]
    headers += [f"iterations at once, B = {b} (mean / max)" for b in (1, 32, 256)]
    rows = []
    for case, entry in out["cases"].items():
        steps = entry["whole_step_us"]
        iterations = entry["iterations"]
        rows.append(
            [
                case,
                *(f"{steps[b]:.2f}" for b in BATCHES),
                *(f"{entry['at_once_us'][b]:.2f}" for b in COMPACTED),
                f"{entry['set_up_us']:.2f}",
                *(f"{iterations[b]['mean']:.2f} / {iterations[b]['max']}" for b in (1, 32, 256)),
            ]
        )
    lines.append(markdown_table(headers, rows))
    lines += [
        "",
        "Seconds to compile the scan of steps, walked in compacted groups and at once:",
        "",
        markdown_table(
            ["case", *(f"B = {b}: compacted / at once" for b in COMPACTED)],
            [
                [
                    case,
                    *(
                        "{compacted:.1f} / {at_once:.1f}".format(**entry["compile_s"][b])
                        for b in COMPACTED
                    ),
                ]
                for case, entry in out["cases"].items()
            ],
        ),
    ]
    lines += [
        "",
        f"One Newton step of the walk (Hessian, Cholesky factorisation, gradient) on a "
        f"problem of the same size, B = {BATCHES[-1]}: {out['newton_step_us']:.2f} us per "
        "rollout.",
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main(sys.argv[1:])
