"""Among pegs, does `MoreauTimeStepping`'s speed converge as its step falls, how fast, and
what sets its error at the default step?

The solver table's rows among W's field of pegs (`docs/examples/peg-field.toml`) judge the
average forward velocity over the second half of a 3-s rollout against the same scheme at
a tenth of the case's default step, and many miss 0.3 %. This script takes four of those
cases, on the table's four W gaits, and measures for each rollout:

- the relative error of the speed at the default step h, at h/2 and h/4, against h/10 (the
  table's reference), and the reference's own error against h/20;
- how much the speed moves when the initial state moves by 1e-9 rad (one link angle), at
  h/10: whether the motion itself is sensitive, or only its discretisation;
- the error at h against h/10 with the contacts ten times softer and ten times stiffer.

```bash
python -m benchmarks.peg_convergence            # B = 4, t1 = 3 s, the table's setting
python -m benchmarks.peg_convergence --quick    # t1 = 1 s
```

Writes `results/peg-convergence.*`.
"""

from __future__ import annotations

import argparse
import os

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxsnake  # noqa: E402
from benchmarks._util import (  # noqa: E402
    atomic_write_json,
    atomic_write_text,
    log,
    machine_info,
    markdown_table,
)
from benchmarks.sections.exact_friction import average_forward_velocity  # noqa: E402
from benchmarks.solver_table import make_robot  # noqa: E402
from benchmarks.workload import draw_parameters, make_gait  # noqa: E402
from jaxsnake._solver_rules import default_step  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
TARGET = 3e-3  # the solver table's: the speed within 0.3 %
PERTURBATION = 1e-9  # rad, added to the first link angle of the initial state
# (friction law of `benchmarks.solver_table.FRICTIONS`, label, controller)
CASES = (
    ("viscous", "TorquePD(5, 0.5)", lambda: jaxsnake.TorquePD(5.0, 0.5)),
    ("viscous", "TorquePD(500, 50)", lambda: jaxsnake.TorquePD(500.0, 50.0)),
    ("viscous", "LinearisingPD(20, 8.94)", lambda: jaxsnake.LinearisingPD(20.0, 2 * np.sqrt(20))),
    (
        "coulomb_exact",
        "TorquePD(50, 5, max_torque=3) (WR)",
        lambda: jaxsnake.TorquePD(50.0, 5.0, max_torque=3.0),
    ),
)


def with_stiffness(robot, factor):
    """The robot among the same pegs with contacts `factor` times as stiff."""
    stiffness = robot.environment.contact_stiffness
    return eqx.tree_at(lambda r: r.environment.contact_stiffness, robot, factor * stiffness)


def measure_case(friction, label, controller, batch, t1) -> dict:
    robot = make_robot("pegs", friction)
    gaits = make_gait(draw_parameters(batch))
    ts = jnp.linspace(t1 / 2, t1, 51)  # as the solver table's
    h = float(default_step(robot, controller, jaxsnake.MoreauTimeStepping()))
    n = robot.n_links

    def speed(step, robot=robot, shift=0.0):
        x0 = np.zeros((batch, 2 * n + 4))
        x0[:, 0] = shift
        trajectory = jaxsnake.sweep(
            robot, gaits, controller, t1, ts=ts, x0=jnp.asarray(x0),
            solver=jaxsnake.MoreauTimeStepping(), dt0=step, progress=False, max_steps=2**20,
        )  # fmt: skip
        if not bool(np.asarray(trajectory.success).all()):
            raise RuntimeError(f"{label}: a rollout failed at step {step:g} s")
        return average_forward_velocity(trajectory, robot)

    relative = lambda v, ref: np.abs(v - ref) / np.abs(ref)
    log(f"{friction}, {label}: default step {h:g} s")
    reference = speed(h / 10)
    errors = {f"h/{k}" if k > 1 else "h": relative(speed(h / k), reference) for k in (1, 2, 4)}
    errors["h/10 against h/20"] = relative(reference, speed(h / 20))
    sensitivity = relative(speed(h / 10, shift=PERTURBATION), reference)
    stiffness = {}
    for factor in (0.1, 10.0):
        stiffer = with_stiffness(robot, factor)
        stiffness[f"{factor:g}"] = relative(speed(h, stiffer), speed(h / 10, stiffer))
    return {
        "friction": friction,
        "controller": label,
        "default_step": h,
        "reference_speed": reference,
        "errors": errors,
        "sensitivity": sensitivity,
        "stiffness_errors": stiffness,
    }


def report(out) -> str:
    m = out["machine"]
    lines = [
        "# Among pegs: the scheme's speed as its step falls",
        "",
        f"Machine: {m['cpu_model']}, {m['cpus_usable']} of {m['cpu_count']} cores usable, "
        f"JAX {m['jax']}, float64. Written by `benchmarks/peg_convergence.py`.",
        "",
        f"W's robot among the {out['pegs']} pegs of `docs/examples/peg-field.toml`, the solver "
        f"table's {out['batch']} W gaits, {out['t1']:g}-s rollouts by `MoreauTimeStepping`. "
        "Each figure is the relative error of one rollout's average forward velocity over "
        "the second half, against the same scheme at a tenth of the case's default step h "
        f"(the solver table's reference; its target is {100 * TARGET:g} %), unless the "
        "column says otherwise. 'x0 moved' is the change of the speed at h/10 when the "
        f"first link angle of the initial state moves by {PERTURBATION:g} rad. The "
        "stiffness columns are the error at h against h/10 with the contacts 0.1 and 10 "
        "times as stiff.",
        "",
    ]
    headers = ["case", "h (ms)", "rollout", "speed at h/10 (m/s)", "h", "h/2", "h/4"]
    headers += ["h/10 against h/20", "x0 moved", "stiffness x0.1", "stiffness x10"]
    rows = []
    for case in out["cases"]:
        for b, v in enumerate(case["reference_speed"]):
            e = case["errors"]
            rows.append(
                [
                    f"{case['friction']}, {case['controller']}" if b == 0 else "",
                    f"{1e3 * case['default_step']:g}" if b == 0 else "",
                    b,
                    f"{v:.5f}",
                    *(f"{100 * e[k][b]:.3g} %" for k in ("h", "h/2", "h/4", "h/10 against h/20")),
                    f"{case['sensitivity'][b]:.1e}",
                    *(f"{100 * case['stiffness_errors'][k][b]:.3g} %" for k in ("0.1", "10")),
                ]
            )
    lines.append(markdown_table(headers, rows))
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1-s rollouts")
    args = parser.parse_args(argv)
    batch, t1 = 4, (1.0 if args.quick else 3.0)
    pegs = len(make_robot("pegs", "viscous").environment.pegs)
    out = {"machine": machine_info(), "batch": batch, "t1": t1, "pegs": pegs, "cases": []}
    for friction, label, controller in CASES:
        out["cases"].append(measure_case(friction, label, controller(), batch, t1))
    name = "peg-convergence-quick" if args.quick else "peg-convergence"
    atomic_write_json(os.path.join(RESULTS, f"{name}.json"), out)
    atomic_write_text(os.path.join(RESULTS, f"{name}.md"), report(out))
    log(report(out))


if __name__ == "__main__":
    main()
