r"""Torque-controlled joints in the implicit step: what `MoreauTimeStepping` costs and how
accurate it is under `TorquePD`, side by side with W.

Parts (``--part``):

- ``cost``: on W's drawn gaits (B rollouts, 10 s, through `jaxsnake.sweep`):
  - W itself (viscous, `LinearisingPD(20, 5)`, its default solver), and WC (W on exact
    `CoulombFriction(0.1, 1.0)`, the three-unknown step), for scale;
  - **WR**: W's robot on exact `CoulombFriction(0.1, 1.0)` under
    `TorquePD(50, 5, max_torque=3)`, the step over all N + 2 velocities, at several
    constant steps; its average forward velocity over [5, 10] s against the smoothed law
    at tight tolerance (`ClosedLoopRosenbrock`, rtol 1e-8) for a decreasing sequence of
    smoothings, extrapolated to zero by Aitken's process, on the first rollouts. The
    spread between the limit and the smallest smoothing is the reference's own
    uncertainty;
  - **WT**: W's viscous robot under `TorquePD(5, 0.5)`, by its default solver and by the
    scheme at several steps, against `ClosedLoopRosenbrock` at rtol 1e-10;
- ``obstacles``: what obstacles add to WR's cost, at WR's default step, B rollouts over
  the peg field's 3 s (after which the head has left the field), side by side in one
  run: WR on open ground; among the 24 pegs of `docs/examples/peg-field.toml`, with each
  link resolving its 3 nearest (the default) or its nearest one; with contacts that
  have friction (`contact_friction = 0`: the same motion, with each contact's tangential
  component in the step); and among the same 24 pegs, or 4 of them, moved 100 m away,
  where no contact ever presses, so that what is left is the cost of carrying the
  contacts through every step. The contacts are frictionless (the default) in every other
  row.
- ``pegs``: `docs/examples/peg-field.toml` (amplitude 0.5 rad) under its linearising
  controller and under `TorquePD(50, 5, max_torque=3)`: the largest contact force and
  penetration, and how far the joints leave their reference.
- ``mujoco``: WR against its MuJoCo peer, the chain on a plane of
  `baselines/mujoco_contact.py` with one clipped PD servo per joint (kp 50, kv 5,
  forcerange ±3 N m) commanded with the gait's reference, rolled out with
  `mujoco.rollout` on 2 threads at its largest step within 1 % of its own 0.25 ms
  solution (final CM positions, on probe rollouts), beside WR at 1 ms on the same gaits.

Writes `benchmarks/results/torque-stepping.{json,md}` (``--quick``: small batches and
short horizons, ``*-quick.*``), atomically.
"""

from __future__ import annotations

import argparse
import os
import time
import tomllib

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
    per_rollout,
)
from benchmarks.workload import (  # noqa: E402
    controller,
    draw_parameters,
    make_gait,
    make_robot,
    timed_sweep,
    wc_friction,
)
from jaxsnake._solver_rules import default_step  # noqa: E402
from jaxsnake.control import joint_state  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
PEG_FIELD = os.path.join(os.path.dirname(HERE), "docs", "examples", "peg-field.toml")
FULL = dict(
    batch=256, reference=8, t1=10.0, steps_ms=(0.5, 1.0, 2.0, 4.0), repeats=1, peg_t1=3.0,
    mujoco_batch=64, mujoco_probe=8, obstacle_batch=64,
)  # fmt: skip
QUICK = dict(
    batch=8, reference=2, t1=2.0, steps_ms=(1.0, 2.0), repeats=1, peg_t1=0.5,
    mujoco_batch=4, mujoco_probe=2, obstacle_batch=4,
)  # fmt: skip
MUJOCO_REFERENCE_DT = 0.00025
MUJOCO_CANDIDATE_DTS = (0.004, 0.003, 0.002, 0.0015, 0.001, 0.00075, 0.0005)
MUJOCO_TARGET = 10.0  # jaxsnake at least 10x faster (CPU)
# A reference rollout is judged only where the smoothed sequence has settled: its limit
# within this of the smallest smoothing (relative).
SETTLED = 1e-3
SMOOTHING = (2e-3, 1e-3, 5e-4)  # m/s, the reference's sequence
ACCURACY = 3e-3  # relative, on the average forward velocity
TARGETS = {"WR": 20.0, "WT": 10.0, "WR_pegs": 3.0}  # x W (x WR for the pegs)
WR_CONTROLLER = dict(kp=50.0, kd=5.0, max_torque=3.0)
WT_CONTROLLER = dict(kp=5.0, kd=0.5)


def wr_controller():
    return jaxsnake.TorquePD(**WR_CONTROLLER)


def speed(trajectory, t_start):
    return np.asarray(jax.vmap(lambda tr: tr.average_forward_velocity(t_start=t_start))(trajectory))


def _aitken(v1, v2, v3):
    d1, d2 = v2 - v1, v3 - v2
    denominator = d2 - d1
    safe = np.where(np.abs(denominator) > 1e-300, denominator, 1.0)
    return np.where(np.abs(denominator) > 1e-300, v3 - d2**2 / safe, v3)


def peg_environment():
    with open(PEG_FIELD, "rb") as file:
        table = tomllib.load(file)["environment"]
    return jaxsnake.Environment(pegs=table["pegs"], link_half_width=table["link_half_width"])


def run_cost(cfg):
    batch, t1, refs = cfg["batch"], cfg["t1"], cfg["reference"]
    params = draw_parameters(batch)
    # The average forward velocity over [t1/2, t1] needs only the two ends.
    ts = jnp.asarray([t1 / 2, t1])
    out = {"batch": batch, "t1": t1}

    def timed(name, robot, ctrl, **kwargs):
        timing, trajectory = timed_sweep(
            robot, make_gait(params), ctrl, t1, ts=ts, repeats=cfg["repeats"], **kwargs
        )
        entry = {
            **per_rollout(timing, batch),
            "steps_max": int(np.max(np.asarray(trajectory.num_steps))),
            "all_succeeded": bool(np.asarray(trajectory.success).all()),
        }
        log(f"  {name}: {entry['cpu_ms']:.3g} ms CPU / rollout, {entry['steps_max']} steps")
        return entry, trajectory

    out["W"], _ = timed("W", make_robot(), controller())
    out["WC"], _ = timed("WC", make_robot(friction=wc_friction()), controller())

    # WR and its reference.
    exact = make_robot(friction=wc_friction())
    log(f"  WR reference: smoothed law, eps = {SMOOTHING}, on {refs} rollouts")
    started = time.perf_counter()
    smoothed = []
    for eps in SMOOTHING:
        robot = make_robot(friction=jaxsnake.CoulombFriction(0.1, 1.0, smoothing=eps))
        trajectory = jaxsnake.sweep(
            robot, make_gait(params[:refs]), wr_controller(), t1, ts=ts,
            solver=jaxsnake.ClosedLoopRosenbrock(), rtol=1e-8, atol=1e-10, max_steps=2**22,
        )  # fmt: skip
        smoothed.append(speed(trajectory, t1 / 2))
    limit = _aitken(*smoothed)
    spread = np.abs(limit - smoothed[-1]) / np.abs(limit)
    settled = spread <= SETTLED
    out["WR_reference"] = {
        "smoothing": list(SMOOTHING),
        "gaits": params[:refs].tolist(),
        "speeds": [v.tolist() for v in smoothed],
        "limit": limit.tolist(),
        "spread_relative": spread.tolist(),
        "settled": settled.tolist(),
        "seconds": time.perf_counter() - started,
    }
    out["WR"] = []
    for h in cfg["steps_ms"]:
        entry, trajectory = timed(
            f"WR, h = {h} ms", exact, wr_controller(), dt0=jnp.asarray(h * 1e-3)
        )
        velocity = speed(trajectory, t1 / 2)[:refs]
        errors = np.abs(velocity - limit) / np.abs(limit)
        entry.update(
            step_ms=h,
            speeds=velocity.tolist(),
            relative_errors=errors.tolist(),
            max_relative_error=float(np.max(errors[settled])) if settled.any() else None,
            largest_torque=float(np.max(np.abs(np.asarray(trajectory.u)))),
            cost_ratio_to_W_cpu=entry["cpu_ms"] / out["W"]["cpu_ms"],
        )
        out["WR"].append(entry)

    # WT.
    viscous = make_robot()
    wt = jaxsnake.TorquePD(**WT_CONTROLLER)
    reference = jaxsnake.sweep(
        viscous, make_gait(params[:refs]), wt, t1, ts=ts, solver=jaxsnake.ClosedLoopRosenbrock(),
        rtol=1e-10, atol=1e-12, max_steps=2**20,
    )  # fmt: skip
    wt_limit = speed(reference, t1 / 2)
    out["WT"] = []
    rows = [("default", {})] + [
        (f"{h} ms", dict(solver=jaxsnake.MoreauTimeStepping(), dt0=jnp.asarray(h * 1e-3)))
        for h in cfg["steps_ms"]
    ]
    for label, kwargs in rows:
        entry, trajectory = timed(f"WT, {label}", viscous, wt, **kwargs)
        velocity = speed(trajectory, t1 / 2)[:refs]
        solver = kwargs.get("solver") or jaxsnake.default_solver(viscous, wt)
        entry.update(
            solver=type(solver).__name__,
            step_ms=None if label == "default" else float(label.split()[0]),
            max_relative_error=float(np.max(np.abs(velocity - wt_limit) / np.abs(wt_limit))),
            cost_ratio_to_W_cpu=entry["cpu_ms"] / out["W"]["cpu_ms"],
        )
        out["WT"].append(entry)

    return out


def run_obstacles(cfg):
    """WR's cost on open ground and among pegs near and far, at WR's default step."""
    batch, t1 = cfg["obstacle_batch"], cfg["peg_t1"]
    params = draw_parameters(batch)
    ts = jnp.asarray([t1 / 2, t1])
    open_ground = make_robot(friction=wc_friction())
    field = peg_environment()
    away = np.asarray([0.0, 100.0, 0.0])  # (x, y, radius): 100 m off, the same radii

    def among(pegs, **contact):
        environment = jaxsnake.Environment(
            pegs=pegs, link_half_width=field.link_half_width, **contact
        )
        return jaxsnake.SnakeRobot(
            open_ground.n_links, open_ground.half_length, open_ground.mass,
            open_ground.friction, environment=environment,
        )  # fmt: skip

    nearest_one = dict(solver=jaxsnake.MoreauTimeStepping(contacts_per_link=1))
    pegs = np.asarray(field.pegs)
    cases = [
        ("open ground", open_ground, {}),
        ("24 pegs, 3 nearest per link (default)", among(pegs), {}),
        ("24 pegs, the nearest per link", among(pegs), nearest_one),
        (
            "24 pegs, contacts with friction (contact_friction = 0)",
            among(pegs, contact_friction=0.0),
            {},
        ),
        ("24 pegs 100 m away", among(pegs + away), {}),
        ("4 pegs 100 m away", among(pegs[:4] + away), {}),
    ]
    # Every row at open ground's default step, given: a comparison at one step.
    step = default_step(open_ground, wr_controller(), jaxsnake.MoreauTimeStepping())
    out = {"batch": batch, "t1": t1, "step_ms": float(step) * 1e3, "rows": []}
    for label, robot, kwargs in cases:
        timing, trajectory = timed_sweep(
            robot, make_gait(params), wr_controller(), t1, ts=ts, repeats=cfg["repeats"],
            dt0=jnp.asarray(step), **kwargs,
        )  # fmt: skip
        entry = {
            "what": label,
            **per_rollout(timing, batch),
            "all_succeeded": bool(np.asarray(trajectory.success).all()),
        }
        open_cpu = out["rows"][0]["cpu_ms"] if out["rows"] else entry["cpu_ms"]
        entry["cost_ratio_to_open_cpu"] = entry["cpu_ms"] / open_cpu
        log(f"  WR, {label}: {entry['cpu_ms']:.3g} ms CPU / rollout")
        out["rows"].append(entry)
    return out


def run_pegs(cfg):
    with open(PEG_FIELD, "rb") as file:
        table = tomllib.load(file)
    robot_t = table["robot"]
    friction = jaxsnake.ViscousFriction(table["friction"]["ct"], table["friction"]["cn"])
    gait_t = table["gait"]
    environment = jaxsnake.Environment(**table["environment"])
    robot = jaxsnake.SnakeRobot(
        robot_t["n_links"], robot_t["half_length"], robot_t["mass"], friction,
        environment=environment,
    )  # fmt: skip
    # The configuration's initial state: at rest, straight along the x axis.
    gait = jaxsnake.LateralUndulation(
        gait_t["amplitude"], gait_t["angular_frequency"], gait_t["phase_shift"], gait_t["offset"]
    )
    t1 = cfg["peg_t1"]
    h = 1e-3
    ts = jnp.linspace(0.0, t1, int(round(t1 / h)) + 1)
    controllers = {
        "LinearisingPD(20, 5)": jaxsnake.LinearisingPD(
            table["controller"]["kp"], table["controller"]["kd"]
        ),
        "TorquePD(50, 5, max_torque=3)": wr_controller(),
    }
    out = {"t1": t1, "amplitude": gait_t["amplitude"]}
    for label, ctrl in controllers.items():
        started = time.perf_counter()
        trajectory = jaxsnake.simulate(robot, gait, ctrl, t1, ts=ts)
        seconds = time.perf_counter() - started
        impulse = np.asarray(trajectory.contact_impulse)  # (T, N, K, 2), accumulated
        force = np.linalg.norm(np.diff(impulse, axis=0), axis=-1) / h  # per step, per contact
        gaps = np.asarray(
            jax.vmap(lambda x: jaxsnake.kinematics.contact_gaps(robot, x))(trajectory.x)
        )
        phi, _ = jax.vmap(lambda x: joint_state(robot, x))(trajectory.x)
        reference = jax.vmap(lambda t, x: gait.reference(t, robot, x)[0])(
            trajectory.ts, trajectory.x
        )
        # After the tracking transient from the straight start (1 s).
        settled = np.asarray(trajectory.ts) >= min(1.0, t1 / 2)
        deviation = np.abs(np.asarray(phi) - np.asarray(reference))[settled]
        pressed = force.sum(axis=-1)  # (T-1, N): every peg's force on each link
        # The sustained press: each contact's force averaged over 0.1 s windows (an
        # impact's peak is the body's momentum, not what the torques hold).
        window = max(1, int(round(0.1 / h)))
        usable = (force.shape[0] // window) * window
        sustained = force[:usable].reshape((-1, window) + force.shape[1:]).mean(axis=1)
        out[label] = {
            "success": bool(trajectory.success),
            "seconds": seconds,
            "largest_contact_force_N": float(force.max()),
            "largest_sustained_force_N": float(sustained.max()),
            "largest_penetration_mm": float(max(0.0, -gaps.min()) * 1e3),
            "largest_torque_Nm": float(np.max(np.abs(np.asarray(trajectory.u)))),
            "largest_joint_deviation_rad": float(deviation.max()),
            "median_joint_deviation_rad": float(np.median(deviation)),
            "links_pressed_fraction": float(np.mean(pressed > 1e-6)),
            "distance_m": float(np.linalg.norm(np.asarray(trajectory.position[-1]))),
        }
        log(f"  {label}: {out[label]}")
    return out


def run_mujoco(cfg):
    import dataclasses

    import mujoco

    from benchmarks.baselines import mujoco_contact
    from benchmarks.baselines._mujoco_snake import search_timestep

    batch, probe, t1 = cfg["mujoco_batch"], cfg["mujoco_probe"], cfg["t1"]
    params = draw_parameters(batch)
    times = (t1 / 2, t1)
    timing, trajectory = timed_sweep(
        make_robot(friction=wc_friction()), make_gait(params), wr_controller(), t1,
        ts=jnp.asarray(times), repeats=cfg["repeats"],
    )  # fmt: skip
    jx = per_rollout(timing, batch)
    jax_speed = speed(trajectory, t1 / 2)
    log(f"  WR, B = {batch}: {jx['cpu_ms']:.3g} ms CPU / rollout")
    friction = wc_friction()
    base = mujoco_contact.ContactSpec(
        mu_t=float(friction.mu_t), mu_n=float(friction.mu_n), g=float(friction.g),
        kp=WR_CONTROLLER["kp"], kv=WR_CONTROLLER["kd"], max_torque=WR_CONTROLLER["max_torque"],
        error_gains=None,
    )  # fmt: skip

    def run(dt, rows):
        spec = dataclasses.replace(base, timestep=dt)
        return mujoco_contact.run(spec, *rows.T, t1, times=times, nthread=2)

    reference = run(MUJOCO_REFERENCE_DT, params[:probe])
    table, _, accurate = search_timestep(
        lambda dt: run(dt, params[:probe]), MUJOCO_CANDIDATE_DTS, reference, log=log
    )
    dt = MUJOCO_REFERENCE_DT if accurate is None else accurate
    run(dt, params[: min(4, batch)])  # warm-up
    w0, c0 = time.perf_counter(), time.process_time()
    last = run(dt, params)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    mujoco_speed = (last["positions"][:, 1, 0] - last["positions"][:, 0, 0]) / (t1 / 2)
    out = {
        "mujoco": mujoco.__version__,
        "batch": batch,
        "probe": probe,
        "dt": dt,
        "step_search": table,
        "mujoco_cpu_ms": 1e3 * cpu / batch,
        "mujoco_wall_ms": 1e3 * wall / batch,
        "jaxsnake_cpu_ms": jx["cpu_ms"],
        "jaxsnake_wall_ms": jx["wall_ms"],
        "speedup_cpu": 1e3 * cpu / batch / jx["cpu_ms"],
        "speedup_wall": 1e3 * wall / batch / jx["wall_ms"],
        "all_finite": bool(np.all(last["finite"])),
        "forward_speed_ratio_median": float(np.median(mujoco_speed / jax_speed)),
    }
    out["target_met"] = bool(out["speedup_cpu"] >= MUJOCO_TARGET)
    log(
        f"  MuJoCo at dt = {dt} s: {out['mujoco_cpu_ms']:.3g} ms CPU / rollout; jaxsnake "
        f"faster by {out['speedup_cpu']:.2f}x (CPU)"
    )
    return out


def report(results, quick) -> str:
    lines = [
        "# Torque-controlled joints in the implicit step" + (" (quick)" if quick else ""),
        "",
        f"Machine: {results['machine']['cpu_model']}, {results['machine']['cpu_count']} cores, "
        f"JAX {results['machine']['jax']}, float64. Written by `benchmarks/torque_stepping.py`. "
        "CPU time is the process's (all threads), per rollout, measured in one run.",
        "",
    ]
    cost = results.get("cost")
    if cost:
        w = cost["W"]["cpu_ms"]
        ref = cost["WR_reference"]
        lines += [
            f"## Cost and accuracy (B = {cost['batch']}, t1 = {cost['t1']} s, "
            "average forward velocity over the second half)",
            "",
        ]
        rows = [
            ["W (viscous, LinearisingPD, default solver)", f"{w:.3g}", "1", "–", "–", "–"],
            [
                "WC (exact Coulomb, LinearisingPD, 1 ms)",
                f"{cost['WC']['cpu_ms']:.3g}",
                f"{cost['WC']['cpu_ms'] / w:.1f}",
                "–",
                "–",
                "–",
            ],
        ]
        for entry in cost["WR"]:
            rows.append(
                [
                    f"WR, MoreauTimeStepping, h = {entry['step_ms']:g} ms",
                    f"{entry['cpu_ms']:.3g}",
                    f"{entry['cost_ratio_to_W_cpu']:.1f}",
                    "no settled reference"
                    if entry["max_relative_error"] is None
                    else f"{entry['max_relative_error']:.2%} (settled references)",
                    f"≤ {TARGETS['WR']:g}x W: {'met' if entry['cost_ratio_to_W_cpu'] <= TARGETS['WR'] else 'not met'}; "
                    "within 0.3 %: "
                    + (
                        "not judged"
                        if entry["max_relative_error"] is None
                        else ("met" if entry["max_relative_error"] <= ACCURACY else "not met")
                    ),
                    f"largest torque {entry['largest_torque']:.4g} N m",
                ]
            )
        for entry in cost["WT"]:
            label = (
                f"WT, default ({entry['solver']})"
                if entry["step_ms"] is None
                else f"WT, MoreauTimeStepping, h = {entry['step_ms']:g} ms"
            )
            rows.append(
                [
                    label,
                    f"{entry['cpu_ms']:.3g}",
                    f"{entry['cost_ratio_to_W_cpu']:.1f}",
                    f"{entry['max_relative_error']:.2%}",
                    f"≤ {TARGETS['WT']:g}x W: {'met' if entry['cost_ratio_to_W_cpu'] <= TARGETS['WT'] else 'not met'}; "
                    f"within 0.3 %: {'met' if entry['max_relative_error'] <= ACCURACY else 'not met'}",
                    f"{entry['steps_max']} steps",
                ]
            )
        lines += [
            markdown_table(
                ["what", "CPU ms / rollout", "x W", "speed error", "target", "notes"], rows
            ),
            "",
            f"WR's reference: the smoothed law at eps = {', '.join(f'{e:g}' for e in ref['smoothing'])} "
            f"m/s (ClosedLoopRosenbrock, rtol 1e-8) on the first {len(ref['limit'])} rollouts, "
            "extrapolated by Aitken's process. Its spread (the limit against the smallest eps) "
            f"says how far it has settled; a rollout is judged where it is within {SETTLED:.1%}. "
            "WT's reference: ClosedLoopRosenbrock at rtol 1e-10. W is timed with the same two "
            "save times as every row.",
            "",
            "Per rollout (WR):",
            "",
            markdown_table(
                ["gait (amplitude, ω, δ)", "reference (m/s)", "spread", "settled"]
                + [f"error, h = {e['step_ms']:g} ms" for e in cost["WR"]],
                [
                    [
                        ", ".join(f"{v:.3g}" for v in gait),
                        f"{limit:.5g}",
                        f"{spread:.2%}",
                        "yes" if settled else "no",
                    ]
                    + [f"{e['relative_errors'][k]:.2%}" for e in cost["WR"]]
                    for k, (gait, limit, spread, settled) in enumerate(
                        zip(
                            ref["gaits"],
                            ref["limit"],
                            ref["spread_relative"],
                            ref["settled"],
                            strict=True,
                        )
                    )
                ],
            ),
            "",
        ]
    peer = results.get("mujoco")
    if peer:
        lines += [
            f"## WR against MuJoCo {peer['mujoco']}'s position-servoed chain on a plane",
            "",
            markdown_table(
                [
                    "what",
                    "step",
                    "CPU ms / rollout",
                    "wall ms / rollout",
                    "jaxsnake faster (CPU)",
                    "target",
                ],
                [
                    [
                        f"jaxsnake WR, MoreauTimeStepping (B = {peer['batch']})",
                        "1 ms",
                        f"{peer['jaxsnake_cpu_ms']:.3g}",
                        f"{peer['jaxsnake_wall_ms']:.3g}",
                        "1",
                        "–",
                    ],
                    [
                        "MuJoCo, clipped PD servos (kp 50, kv 5, ±3 N m), elliptic cone, Newton",
                        f"{peer['dt'] * 1e3:g} ms "
                        + (
                            "(its reference: no larger step within 1 % of it)"
                            if peer["dt"] == MUJOCO_REFERENCE_DT
                            else f"(largest within 1 % of its {MUJOCO_REFERENCE_DT * 1e3:g} ms run)"
                        ),
                        f"{peer['mujoco_cpu_ms']:.3g}",
                        f"{peer['mujoco_wall_ms']:.3g}",
                        f"{peer['speedup_cpu']:.2f}",
                        f"≥ {MUJOCO_TARGET:g}x: {'met' if peer['target_met'] else 'not met'}",
                    ],
                ],
            ),
            "",
            "MuJoCo's step search (largest error of the final CM positions against its "
            "reference step, on the probe rollouts): "
            + ", ".join(
                f"{row['dt'] * 1e3:g} ms {row['max_relative_error']:.1%}"
                for row in peer["step_search"]
            )
            + ".",
            "",
            f"MuJoCo's forward speed over the second half is {peer['forward_speed_ratio_median']:.2f}x "
            "jaxsnake's (median over the batch): its contacts are soft, its cone elliptic and "
            "its weight shared unevenly (see `baselines/mujoco_contact.py`), so the motions "
            "agree in kind, not to tolerance.",
            "",
        ]
    obstacles = results.get("obstacles")
    if obstacles:
        lines += [
            f"## What obstacles cost (WR, B = {obstacles['batch']}, {obstacles['t1']:g} s at "
            f"its default step, {obstacles['step_ms']:g} ms)",
            "",
            markdown_table(
                ["WR", "CPU ms / rollout", "x WR on open ground", "target", "notes"],
                [
                    [
                        row["what"],
                        f"{row['cpu_ms']:.3g}",
                        f"{row['cost_ratio_to_open_cpu']:.2f}",
                        (
                            f"≤ {TARGETS['WR_pegs']:g}x: "
                            f"{'met' if row['cost_ratio_to_open_cpu'] <= TARGETS['WR_pegs'] else 'not met'}"
                        )
                        if k == 1
                        else "–",
                        "all succeeded" if row["all_succeeded"] else "some failed",
                    ]
                    for k, row in enumerate(obstacles["rows"])
                ],
            ),
            "",
            "The pegs moved 100 m away press nowhere: what they cost is that of carrying "
            "every contact through every step (its gap to each peg, the nearest ones' rows "
            "in the step's convex problem, and each peg's impulse on each link in the "
            "state).",
            "",
        ]
    pegs = results.get("pegs")
    if pegs:
        lines += [
            f"## The peg field, amplitude {pegs['amplitude']} rad, {pegs['t1']} s at 1 ms",
            "",
            markdown_table(
                [
                    "controller",
                    "largest contact force (N)",
                    "largest over 0.1 s (N)",
                    "largest penetration (mm)",
                    "largest torque (N m)",
                    "joint deviation after 1 s, largest / median (rad)",
                    "distance (m)",
                ],
                [
                    [
                        label,
                        f"{entry['largest_contact_force_N']:.4g}",
                        f"{entry['largest_sustained_force_N']:.4g}",
                        f"{entry['largest_penetration_mm']:.3g}",
                        f"{entry['largest_torque_Nm']:.4g}",
                        f"{entry['largest_joint_deviation_rad']:.3g} / "
                        f"{entry['median_joint_deviation_rad']:.2g}",
                        f"{entry['distance_m']:.3g}",
                    ]
                    for label, entry in pegs.items()
                    if isinstance(entry, dict)
                ],
            ),
            "",
        ]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument(
        "--part", choices=("cost", "obstacles", "pegs", "mujoco", "all"), default="all"
    )
    args = parser.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    suffix = "-quick" if args.quick else ""
    path = os.path.join(RESULTS, f"torque-stepping{suffix}")
    results = {"machine": machine_info()}
    if os.path.exists(path + ".json") and args.part != "all":
        import json

        with open(path + ".json") as file:
            results = {**json.load(file), "machine": results["machine"]}
    if args.part in ("pegs", "all"):
        log("The peg field")
        results["pegs"] = run_pegs(cfg)
    if args.part in ("cost", "all"):
        log("Cost and accuracy")
        results["cost"] = run_cost(cfg)
    if args.part in ("obstacles", "all"):
        log("What obstacles cost")
        results["obstacles"] = run_obstacles(cfg)
    if args.part in ("mujoco", "all"):
        log("Against MuJoCo")
        results["mujoco"] = run_mujoco(cfg)
    atomic_write_json(path + ".json", results)
    atomic_write_text(path + ".md", report(results, args.quick))
    log(f"wrote {path}.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
