"""Section `exact_friction`: WC and WD, W with exact Coulomb and exact directional Coulomb
friction, through `jaxsnake.sweep` with its default solver (`MoreauTimeStepping`), side by
side with W (viscous) on the same rollouts.

Each rollout's average forward velocity (2.5) over the second half of the horizon is
checked against the exact-friction limit computed independently of the scheme: the
smoothed law (sgn v replaced by tanh(v / eps)) at a tight tolerance for a decreasing
sequence of eps, extrapolated to eps = 0 by Aitken's delta-squared process (eps falls by
the same factor from one member to the next). The spread between the extrapolated limit
and the smallest eps is reported as the reference's own uncertainty.

Also the reverse-mode gradient of the batch's mean forward velocity with respect to every
gait parameter, through the public batched `jaxsnake.simulate`, against its forward pass.
"""

from __future__ import annotations

import time

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxsnake
from benchmarks._util import log, measure, per_rollout
from benchmarks.workload import (
    T1,
    controller,
    draw_parameters,
    make_gait,
    make_robot,
    timed_sweep,
    wc_friction,
    wd_friction,
)

# The accuracy targets on the average forward velocity over [t1/2, t1].
RELATIVE_TARGET = 3e-3
ABSOLUTE_TARGET = {"WC": 0.0, "WD": 1e-4}  # m/s
COST_TARGET = 10.0  # x W per rollout
REFERENCE_SMOOTHING = (1e-3, 3e-4, 9e-5)


def _smoothed(friction, eps):
    return eqx.tree_at(
        lambda f: f.smoothing, friction, jnp.asarray(eps), is_leaf=lambda x: x is None
    )


def average_forward_velocity(trajectory, robot) -> np.ndarray:
    """Mean of (2.5) over the save times, per rollout: shape `(B,)`."""
    velocity = jax.vmap(jax.vmap(lambda x: jaxsnake.forward_velocity(robot, x)))(trajectory.x)
    return np.asarray(jnp.mean(velocity, axis=1))


def _aitken(v1, v2, v3):
    """The limit of a sequence whose error falls geometrically, from three members."""
    d1, d2 = v2 - v1, v3 - v2
    denominator = d2 - d1
    safe = np.where(np.abs(denominator) > 1e-300, denominator, 1.0)
    return np.where(np.abs(denominator) > 1e-300, v3 - d2**2 / safe, v3)


def _reference(friction, params, t1, ts, robot):
    """The eps -> 0 limit of the smoothed law's average forward velocity, with the
    smoothed values and the time they took."""
    values = []
    started = time.perf_counter()
    for eps in REFERENCE_SMOOTHING:
        smooth = make_robot(friction=_smoothed(friction, eps))
        trajectory = jaxsnake.sweep(
            smooth, make_gait(params), controller(), t1, ts=ts,
            solver=diffrax.Tsit5(), rtol=1e-8, atol=1e-10, max_steps=2**23,
        )  # fmt: skip
        values.append(average_forward_velocity(trajectory, robot))
        log(f"      eps = {eps:g}: done ({time.perf_counter() - started:.0f} s)")
    limit = _aitken(*values)
    return limit, values, time.perf_counter() - started


def _gradient_ratio(robot, params, t1, repeats):
    """Reverse-mode gradient of the batch's mean forward velocity over [t1/2, t1] with
    respect to every gait parameter, against the forward pass, through `simulate`."""
    ts = jnp.linspace(t1 / 2, t1, 26)
    ctrl = controller()

    def mean_velocity(p):
        gait = jaxsnake.LateralUndulation(p[:, 0], p[:, 1], p[:, 2])
        trajectory = jaxsnake.simulate(robot, gait, ctrl, t1, ts=ts)
        velocity = jax.vmap(jax.vmap(lambda x: jaxsnake.forward_velocity(robot, x)))(trajectory.x)
        return jnp.mean(velocity)

    p = jnp.asarray(params)
    forward = jax.jit(mean_velocity)
    gradient = jax.jit(jax.value_and_grad(mean_velocity))
    t_forward, value = measure(lambda: forward(p), repeats=repeats)
    t_gradient, (value_g, grad) = measure(lambda: gradient(p), repeats=repeats)
    # A central difference along one random direction checks the gradient.
    direction = jnp.asarray(np.random.default_rng(0).normal(size=p.shape))
    step = 1e-6
    fd = (forward(p + step * direction) - forward(p - step * direction)) / (2 * step)
    directional = float(jnp.sum(grad * direction))
    return {
        "batch": int(p.shape[0]),
        "forward": per_rollout(t_forward, p.shape[0]),
        "gradient": per_rollout(t_gradient, p.shape[0]),
        "ratio_cpu": t_gradient.cpu_median / t_forward.cpu_median,
        "ratio_wall": t_gradient.wall_median / t_forward.wall_median,
        "finite": bool(jnp.all(jnp.isfinite(grad))),
        "fd_relative_error": abs(directional - float(fd)) / max(abs(float(fd)), 1e-300),
        "value_agrees": bool(np.isclose(float(value), float(value_g), rtol=1e-12)),
    }


def run(cfg, results, cache):
    batch, n_ref, t1 = cfg["exact_batch"], cfg["exact_ref"], cfg["exact_t1"]
    params = draw_parameters(batch)
    ts = jnp.linspace(t1 / 2, t1, 251)
    out = {"batch": batch, "t1": t1, "reference_checked_on": n_ref}

    log(f"  W (viscous) on the same {batch} rollouts, t1 = {t1} s")
    t_visc, _ = timed_sweep(
        make_robot(), make_gait(params), controller(), t1, repeats=cfg["repeats"]
    )
    out["viscous"] = per_rollout(t_visc, batch)

    workloads = (
        ("WC", wc_friction(), "CoulombFriction(mu_t=0.1, mu_n=1.0)"),
        ("WD", wd_friction(), "DirectionalCoulombFriction(0.11, 0.14, 0.20)"),
    )
    for name, friction, law in workloads:
        robot = make_robot(friction=friction)
        solver = jaxsnake.default_solver(robot, controller())
        log(f"  {name}: {law} with {type(solver).__name__}, B = {batch}")
        timing, trajectory = timed_sweep(
            robot, make_gait(params), controller(), t1, ts=ts, repeats=cfg["repeats"]
        )
        entry = {
            "friction": law,
            "solver": type(solver).__name__,
            **per_rollout(timing, batch),
            "steps_max": int(np.max(np.asarray(trajectory.num_steps))),
            "all_succeeded": bool(np.asarray(trajectory.success).all()),
        }
        entry["cost_ratio_to_W_cpu"] = entry["cpu_ms"] / out["viscous"]["cpu_ms"]
        entry["cost_ratio_to_W_wall"] = entry["wall_ms"] / out["viscous"]["wall_ms"]
        velocity = average_forward_velocity(trajectory, robot)

        log(f"    reference: smoothed law, eps -> 0, on {n_ref} rollouts")
        limit, smoothed, seconds = _reference(friction, params[:n_ref], t1, ts, robot)
        error = np.abs(velocity[:n_ref] - limit)
        allowed = ABSOLUTE_TARGET[name] + RELATIVE_TARGET * np.abs(limit)
        uncertainty = np.abs(limit - smoothed[-1])
        entry.update(
            reference_s=seconds,
            reference_smoothing=list(REFERENCE_SMOOTHING),
            average_forward_velocity=velocity[:n_ref].tolist(),
            reference_limit=limit.tolist(),
            reference_smallest_eps=smoothed[-1].tolist(),
            max_relative_error=float(np.max(error / np.abs(limit))),
            max_error_over_allowed=float(np.max(error / allowed)),
            max_reference_uncertainty_relative=float(np.max(uncertainty / np.abs(limit))),
            accuracy_met=bool(np.all(error <= allowed)),
        )
        entry["cost_met"] = bool(entry["cost_ratio_to_W_cpu"] <= COST_TARGET)
        log(
            f"    {entry['wall_ms']:.2f} ms/rollout wall, {entry['cpu_ms']:.2f} ms CPU "
            f"({entry['cost_ratio_to_W_cpu']:.1f}x W), {entry['steps_max']} steps; "
            f"max velocity error {entry['max_relative_error']:.2%} of the limit "
            f"(reference uncertainty {entry['max_reference_uncertainty_relative']:.2%})"
        )
        out[name] = entry

    if cfg.get("exact_gradient_batch"):
        rows = cfg["exact_gradient_batch"]
        log(f"  WC gradient against its forward pass, B = {rows}, through simulate")
        gradient = _gradient_ratio(
            make_robot(friction=wc_friction()), params[:rows], t1, cfg["repeats"]
        )
        log(
            f"    gradient / forward = {gradient['ratio_cpu']:.2f} CPU, "
            f"{gradient['ratio_wall']:.2f} wall; finite difference agrees to "
            f"{gradient['fd_relative_error']:.1e}"
        )
        out["WC_gradient"] = gradient
    if "jaxsnake" in results and t1 == T1:
        out["W_sweep_cpu_ms"] = results["jaxsnake"]["cpu_ms"]
    results["exact_friction"] = out
