r"""What the MuJoCo chains of the benchmarks share.

`mujoco_chain` (the viscous workload W, fluid drag, no ground) and `mujoco_contact` (the
Coulomb workload WC, capsules on a ground plane) differ in their base joints, geoms and
options, and share:

- the chain in MJCF: N links of half length $l$, mass $m$ and moment of inertia
  $J = ml^2/3$ about z, 2l apart along x with the CM of the straight chain at the origin,
  link 1 (the tail) carrying the base joints, then N − 1 hinges about z (`chain_xml`);
- a position and a velocity servo per joint (`servo_xml`) and their open-loop commands
  from the lateral-undulation reference (`controls`);
- the initial states, the CM of the chain (2.4) from `qpos`, and the batched rollout with
  `mujoco.rollout` (`initial_states`, `cm_positions`, `rollout`);
- the search for the largest time step whose final CM positions are within a tolerance of
  a fine-step run (`search_timestep`), and the qualitative comparison of the motion with
  jaxsnake's (`compare_motion`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import mujoco
import mujoco.rollout
import numpy as np

__all__ = [
    "chain_xml",
    "servo_xml",
    "controls",
    "initial_states",
    "cm_positions",
    "rollout",
    "search_timestep",
    "compare_motion",
]


def chain_xml(
    n_links: int,
    half_length: float,
    inertial: str,
    geoms: Callable[[int], str],
    base_joints: str,
    height: float = 0.0,
) -> str:
    """The nested `<body>` elements of the chain, link 1 (the tail) outermost.

    **Arguments:** the link count and half length $l$; the `<inertial>` element of every
    link; `geoms(i)`, the geoms of link i (1-based); `base_joints`, the joints of link 1
    (the base); `height`, the z of the chain's axis.

    Link 1's CM is at $x = -(N-1)l$, so the straight chain has its CM at the origin (2.4);
    link i + 1 is $2l$ along link i, joined to it by the hinge `j{i}` about z at their
    common end, (2.6).
    """
    n, l = n_links, half_length
    body = f'<body name="link1" pos="{-(n - 1) * l} 0 {height}">{inertial}{geoms(1)}{base_joints}'
    for i in range(2, n + 1):
        body += (
            f'<body name="link{i}" pos="{2 * l} 0 0">{inertial}{geoms(i)}'
            f'<joint name="j{i - 1}" type="hinge" axis="0 0 1" pos="{-l} 0 0"/>'
        )
    return body + "</body>" * n


def servo_xml(n_links: int, kp: float, kv: float) -> str:
    """Per joint, a `<position kp>` and a `<velocity kv>` servo: together the PD servo
    $u = k_p(q_{cmd} - q) + k_v(\\dot q_{cmd} - \\dot q)$ on controls `[q_cmd, q̇_cmd]`."""
    return "".join(
        f'<position joint="j{i}" kp="{kp}"/><velocity joint="j{i}" kv="{kv}"/>'
        for i in range(1, n_links)
    )


def controls(
    spec,
    amplitude,
    angular_frequency,
    phase_shift,
    nstep: int,
    *,
    error_gains: tuple[float, float] | None = None,
):
    r"""Open-loop controls, shape `(B, nstep, 2(N-1))`: per joint, [-φ_cmd, -φ̇_cmd].

    `spec` gives `n_links` and `timestep`; step k applies the command at its midpoint,
    $t = (k + 1/2)\,\Delta t$. MuJoCo's hinge angle from link i to link i + 1 is
    $\theta_{i+1} - \theta_i = -\phi_i$ (2.1), hence the minus signs.

    With `error_gains=None` the command is the lateral-undulation reference itself,
    $\phi_{ref,i} = \alpha\sin(\omega t + (i-1)\delta)$. With `error_gains=(k_p, k_d)` it
    is the joint motion that the linearising controller (2.44) with those gains gives the
    robot from rest, straight: $\phi_{ref} - e(t)$, where the tracking error obeys
    $\ddot e + k_d\dot e + k_p e = 0$ from $e(0) = \phi_{ref}(0)$,
    $\dot e(0) = \dot\phi_{ref}(0)$. It starts where the joints are, so the servos see no
    step at t = 0.
    """
    a = np.asarray(amplitude, dtype=np.float64)[:, None, None]
    w = np.asarray(angular_frequency, dtype=np.float64)[:, None, None]
    delta = np.asarray(phase_shift, dtype=np.float64)[:, None, None]
    t = ((np.arange(nstep) + 0.5) * spec.timestep)[None, :, None]
    i = np.arange(spec.n_links - 1)[None, None, :]
    phi = a * np.sin(w * t + i * delta)
    phi_dot = a * w * np.cos(w * t + i * delta)
    if error_gains is not None:
        e, e_dot = _tracking_error(
            *error_gains, a * np.sin(i * delta), a * w * np.cos(i * delta), t
        )
        phi, phi_dot = phi - e, phi_dot - e_dot
    out = np.empty((a.shape[0], nstep, 2 * (spec.n_links - 1)))
    out[..., 0::2] = -phi
    out[..., 1::2] = -phi_dot
    return out


def _tracking_error(kp, kd, e0, e0_dot, t):
    """$e(t), \\dot e(t)$ of $\\ddot e + k_d\\dot e + k_p e = 0$ from $e_0, \\dot e_0$."""
    # The roots of s^2 + kd s + kp, complex for an underdamped loop; the real part of the
    # complex solution is the solution for real initial values.
    disc = np.sqrt(complex(kd * kd - 4 * kp))
    s1, s2 = (-kd + disc) / 2, (-kd - disc) / 2
    if abs(s1 - s2) < 1e-9 * max(1.0, abs(s1)):  # critically damped
        s = s1.real
        c2 = e0_dot - s * e0
        return (e0 + c2 * t) * np.exp(s * t), (s * e0 + c2 + s * c2 * t) * np.exp(s * t)
    c1 = (e0_dot - s2 * e0) / (s1 - s2)
    c2 = e0 - c1
    e = c1 * np.exp(s1 * t) + c2 * np.exp(s2 * t)
    e_dot = c1 * s1 * np.exp(s1 * t) + c2 * s2 * np.exp(s2 * t)
    return e.real, e_dot.real


def initial_states(model: mujoco.MjModel, batch: int) -> np.ndarray:
    """The model at `qpos0` and at rest, as `mjSTATE_FULLPHYSICS` vectors, shape `(B, nstate)`."""
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, state, spec)
    return np.tile(state, (batch, 1))


def _qpos_address(model: mujoco.MjModel, name: str) -> int:
    return int(model.joint(name).qposadr[0])


def cm_positions(model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """CM positions in the plane (the mean of the link CMs, (2.4)) for qpos of shape `(..., nq)`.

    The joints are found by name (`x`, `y`, `rz` at the base, `j1` … `j{N-1}`), so any other
    base joint (a slide along z) may sit among them. **Returns:** shape `(..., 2)`.
    """
    n = model.nbody - 1
    l = float(model.body_pos[2, 0]) / 2
    x_tail = float(model.body_pos[1, 0])
    hinges = [_qpos_address(model, f"j{i}") for i in range(1, n)]
    theta = qpos[..., _qpos_address(model, "rz"), None] + np.concatenate(
        [np.zeros(qpos.shape[:-1] + (1,)), np.cumsum(qpos[..., hinges], axis=-1)], axis=-1
    )
    # Link CMs by walking the joint constraints (2.6) from the tail link.
    walk = lambda f: np.concatenate(
        [
            np.zeros(qpos.shape[:-1] + (1,)),
            np.cumsum(l * (f(theta[..., :-1]) + f(theta[..., 1:])), axis=-1),
        ],
        axis=-1,
    )
    x, y = qpos[..., _qpos_address(model, "x")], qpos[..., _qpos_address(model, "y")]
    return np.stack([x + x_tail + walk(np.cos).mean(-1), y + walk(np.sin).mean(-1)], axis=-1)


def rollout(
    model: mujoco.MjModel,
    make_controls: Callable[[slice], np.ndarray],
    batch: int,
    nstep: int,
    timestep: float,
    *,
    times: Sequence[float] = (),
    nthread: int = 2,
    chunk: int = 128,
    summaries: Callable[[np.ndarray, np.ndarray], dict[str, np.ndarray]] | None = None,
) -> dict:
    """Roll out `batch` chains for `nstep` steps with `mujoco.rollout`, `chunk` per call.

    Each call gets `nthread` threads, each with its own `MjData`. `make_controls(sl)` gives
    the controls of the rollouts `sl`, shape `(len, nstep, nu)`. `summaries(qpos, qvel)`,
    given a chunk's states over the rollout (shapes `(b, nstep, nq)`, `(b, nstep, nv)`),
    returns further per-rollout arrays (leading axis b) to report.

    **Returns:** a dict with `qpos` and `qvel` at the end (shapes `(B, nq)`, `(B, nv)`),
    the CM `position` at the end, `positions` at `times` (shape `(B, len(times), 2)`),
    `max_speed` (the largest |qvel| entry over the rollout, shape `(B,)`), `finite`, the
    seconds spent building controls (`control_s`) and in `mujoco.rollout` (`rollout_s`,
    wall and `rollout_cpu_s`), `nstep`, and whatever `summaries` returned.
    """
    steps_at = [min(max(int(round(t / timestep)) - 1, 0), nstep - 1) for t in times]
    datas = [mujoco.MjData(model) for _ in range(max(nthread, 1))]
    nq, nv = model.nq, model.nv
    qpos, qvel = np.empty((batch, nq)), np.empty((batch, nv))
    positions = np.empty((batch, len(steps_at), 2))
    max_speed = np.empty(batch)
    extra: dict[str, list] = {}
    control_s = rollout_s = rollout_cpu_s = 0.0
    with mujoco.rollout.Rollout(nthread=nthread) as pool:
        for start in range(0, batch, chunk):
            sl = slice(start, min(start + chunk, batch))
            t = time.perf_counter()
            ctrl = make_controls(sl)
            x0 = initial_states(model, ctrl.shape[0])
            control_s += time.perf_counter() - t
            t, c = time.perf_counter(), time.process_time()
            state, _ = pool.rollout(model, datas, x0, ctrl)
            rollout_s += time.perf_counter() - t
            rollout_cpu_s += time.process_time() - c
            # mjSTATE_FULLPHYSICS = [time, qpos, qvel, act, ...]; state[:, k] is after step k.
            q, v = state[:, :, 1 : 1 + nq], state[:, :, 1 + nq : 1 + nq + nv]
            qpos[sl], qvel[sl] = q[:, -1], v[:, -1]
            if steps_at:
                positions[sl] = cm_positions(model, q[:, steps_at])
            max_speed[sl] = np.max(np.abs(v), axis=(1, 2))
            if summaries is not None:
                for key, value in summaries(q, v).items():
                    extra.setdefault(key, []).append(value)
    finite = np.all(np.isfinite(qpos), axis=1) & np.all(np.isfinite(qvel), axis=1)
    return {
        "qpos": qpos,
        "qvel": qvel,
        "position": cm_positions(model, qpos),
        "positions": positions,
        "max_speed": np.where(np.isfinite(max_speed), max_speed, np.inf),
        "finite": finite,
        "control_s": control_s,
        "rollout_s": rollout_s,
        "rollout_cpu_s": rollout_cpu_s,
        "nstep": nstep,
        **{key: np.concatenate(values) for key, values in extra.items()},
    }


def search_timestep(
    run: Callable[[float], dict],
    candidates: Sequence[float],
    reference: dict,
    *,
    tolerance: float = 0.01,
    log: Callable[[str], None] = print,
) -> tuple[list[dict], float | None, float | None]:
    """The time-step search against a fine-step run, on the same rollouts.

    `run(dt)` rolls the probe rollouts out at step `dt` (a dict as `rollout` returns);
    `reference` is their run at the fine step. A step is *stable* when every rollout is
    finite, its largest |qvel| entry is at most 3 times the reference rollout's, and its
    final CM position is within half of the reference's displacement of the reference's; it is *accurate* when
    it is stable and every final CM position is within `tolerance` of the reference's
    displacement: $\\max_b |p_b - p_{ref,b}| / |p_{ref,b}| \\le$ `tolerance`.

    **Returns:** the table (one dict per candidate: `dt`, `stable`,
    `max_relative_error`), the largest stable step and the largest accurate one (None
    where none is).
    """
    ref_disp = np.linalg.norm(reference["position"], axis=1)
    table = []
    for dt in candidates:
        out = run(dt)
        err = np.linalg.norm(out["position"] - reference["position"], axis=1)
        stable = bool(
            out["finite"].all()
            and np.all(out["max_speed"] <= 3 * reference["max_speed"])
            and np.all(err <= 0.5 * ref_disp)
        )
        rel = float(np.max(err / ref_disp)) if out["finite"].all() else float("inf")
        table.append({"dt": dt, "stable": stable, "max_relative_error": rel})
        log(f"    dt {dt:<7g} stable {stable!s:5}  max |p - p_ref| / |p_ref| = {rel:.3g}")
    stable_dts = [row["dt"] for row in table if row["stable"]]
    accurate_dts = [
        row["dt"] for row in table if row["stable"] and row["max_relative_error"] <= tolerance
    ]
    return (
        table,
        max(stable_dts) if stable_dts else None,
        max(accurate_dts) if accurate_dts else None,
    )


def compare_motion(p_jax: np.ndarray, p_mujoco: np.ndarray, horizon: float) -> dict:
    """MuJoCo's motion against jaxsnake's on the same gaits, qualitatively.

    `p_jax`, `p_mujoco`: CM positions at `horizon / 2` and `horizon`, shape `(B, 2, 2)`.
    The forward speed is the mean x velocity over the second half; the displacements are
    from the origin to the final positions.

    **Returns:** the ratios of the forward speeds (median, min, max), whether every
    rollout moves the same way along x, the smallest cosine of the angle between the two
    final displacements, and whether every speed ratio is within a factor of 2.
    """
    speed = lambda p: (p[:, 1, 0] - p[:, 0, 0]) / (horizon / 2)
    v_jax, v_mj = speed(p_jax), speed(p_mujoco)
    r = v_mj / v_jax
    d_jax, d_mj = p_jax[:, -1], p_mujoco[:, -1]
    cos = np.sum(d_jax * d_mj, axis=1) / (
        np.linalg.norm(d_jax, axis=1) * np.linalg.norm(d_mj, axis=1)
    )
    return {
        "speed_ratio_median": float(np.median(r)),
        "speed_ratio_min": float(np.min(r)),
        "speed_ratio_max": float(np.max(r)),
        "same_direction_all": bool(np.all(np.sign(v_mj) == np.sign(v_jax))),
        "min_cos_angle_between_displacements": float(np.min(cos)),
        "within_factor_2_all": bool(np.all((r > 0.5) & (r < 2.0))),
    }
