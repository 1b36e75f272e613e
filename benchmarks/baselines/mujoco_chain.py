r"""The same planar snake as a MuJoCo model, rolled out in parallel with `mujoco.rollout`.

What a user would pick instead of `jaxsnake`: a chain of N capsule links on a planar free
base (slide x, slide y and a hinge about z at the tail link, link 1), then N − 1 hinges about
z, with the masses and the moment of inertia $J = ml^2/3$ of the book's links and gravity
off (the motion is planar by construction, there is no ground contact).

**Friction.** MuJoCo has no anisotropic viscous ground friction; its closest built-in
forces are the fluid models. This model uses the inertia-box model (`density`,
`viscosity` in `<option>`), which acts per axis of each body's equivalent inertia box:

- a linear, isotropic Stokes term $-6\pi\beta r_{eq}\mathbf v$; $\beta$ is set so that
  this is exactly $c_t\mathbf v$;
- a quadratic term $-2\rho r_j r_k |v_i| v_i$ on each box axis $i$. The link's inertia
  about its own axis is set so the box is $2l$ long and $2\delta$ wide and deep with
  $\delta = l/1000$, so the tangential quadratic term is $l/\delta = 1000$ times weaker
  than the normal one, and $\rho$ is set so that the normal force equals $c_n v_n$ at the
  normal link speed $v^*$ (by default the RMS link-frame normal speed of a `jaxsnake`
  rollout of the benchmark's gait).

So the normal friction is $c_t v_n + (c_n - c_t) v_n |v_n| / v^*$ instead of $c_n v_n$:
equal at $|v_n| = v^*$, weaker below and stronger above; the tangential friction is
$c_t v_t + (c_n - c_t)(\delta/l) v_t |v_t| / v^*$, within 1 % of $c_t v_t$ for
$|v_t| \le v^*$ and 4 % at the RMS tangential speed, about $4 v^*$. The model adds an angular drag
torque about each link's CM that (2.33) does not have. The figures are comparable in
throughput (same N, horizon and kind of gait), and qualitatively in motion (direction
and rough speed), not to solver tolerance.

**Control.** Each joint has a position servo and a velocity servo (`<position kp>` and
`<velocity kv>`), driven open loop with the joint reference of lateral undulation and its
rate, $u = k_p(q_{ref} - q) + k_v(\dot q_{ref} - \dot q)$: a PD servo, not the
linearising controller (2.44). MuJoCo's hinge angle from link i to link i + 1 is
$\theta_{i+1} - \theta_i = -\phi_i$ (2.1), so the references enter with a minus sign.
"""

from __future__ import annotations

import dataclasses

import mujoco
import mujoco.rollout
import numpy as np

__all__ = ["ChainSpec", "build_model", "controls", "initial_states", "run", "cm_positions"]


@dataclasses.dataclass(frozen=True)
class ChainSpec:
    """The MuJoCo chain: geometry, fluid parameters, servo gains and time step."""

    n_links: int = 10
    half_length: float = 0.07
    mass: float = 1.0
    ct: float = 1.0
    cn: float = 10.0
    normal_speed: float = 0.1  # v*, m/s, where the normal drag equals cn * v
    kp: float = 20.0  # N m / rad
    kv: float = 0.4  # N m s / rad
    timestep: float = 0.005
    integrator: str = "implicitfast"
    capsule_radius: float = 0.01

    @property
    def box_half_width(self) -> float:
        return self.half_length / 1000

    @property
    def inertia(self) -> float:
        return self.mass * self.half_length**2 / 3

    def fluid_parameters(self) -> tuple[float, float]:
        """(density, viscosity) of the medium, from ct, cn and v* as in the module docstring."""
        l, d = self.half_length, self.box_half_width
        r_eq = (l + 2 * d) / 3
        viscosity = self.ct / (6 * np.pi * r_eq)
        density = (self.cn - self.ct) / (2 * l * d * self.normal_speed)
        return density, viscosity


def build_model(spec: ChainSpec) -> mujoco.MjModel:
    """The MJCF chain compiled to an `MjModel`; link 1 (the tail) carries the planar base."""
    n, l, m, d = spec.n_links, spec.half_length, spec.mass, spec.box_half_width
    # Inertia about the link's own axis chosen so the equivalent inertia box is d wide and
    # deep; about z (and y) the book's J = m l^2 / 3. The box is then sqrt(l^2 - d^2)
    # long instead of l, a 5e-5 relative difference.
    inertial = (
        f'<inertial pos="0 0 0" mass="{m}" '
        f'diaginertia="{2 * m * d**2 / 3} {spec.inertia} {spec.inertia}"/>'
    )
    # The capsule is for looks only: no mass, no contacts.
    geom = (
        f'<geom type="capsule" fromto="{-l} 0 0 {l} 0 0" size="{spec.capsule_radius}" '
        'mass="0" contype="0" conaffinity="0"/>'
    )
    density, viscosity = spec.fluid_parameters()
    # The straight chain has its CM at the origin: link 1's CM at x = -(N - 1) l.
    body = (
        f'<body name="link1" pos="{-(n - 1) * l} 0 0">{inertial}{geom}'
        '<joint name="x" type="slide" axis="1 0 0"/>'
        '<joint name="y" type="slide" axis="0 1 0"/>'
        '<joint name="rz" type="hinge" axis="0 0 1"/>'
    )
    for i in range(2, n + 1):
        body += (
            f'<body name="link{i}" pos="{2 * l} 0 0">{inertial}{geom}'
            f'<joint name="j{i - 1}" type="hinge" axis="0 0 1" pos="{-l} 0 0"/>'
        )
    body += "</body>" * n
    actuators = "".join(
        f'<position joint="j{i}" kp="{spec.kp}"/><velocity joint="j{i}" kv="{spec.kv}"/>'
        for i in range(1, n)
    )
    xml = f"""<mujoco model="snake">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{spec.timestep}" gravity="0 0 0" density="{density}"
          viscosity="{viscosity}" integrator="{spec.integrator}"/>
  <worldbody>{body}</worldbody>
  <actuator>{actuators}</actuator>
</mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def controls(spec: ChainSpec, amplitude, angular_frequency, phase_shift, nstep: int):
    """Open-loop controls, shape `(B, nstep, 2(N-1))`: per joint, [-phi_ref, -phi_ref_dot].

    Step k applies the reference at its midpoint, t = (k + 1/2) dt.
    """
    a = np.asarray(amplitude, dtype=np.float64)[:, None, None]
    w = np.asarray(angular_frequency, dtype=np.float64)[:, None, None]
    delta = np.asarray(phase_shift, dtype=np.float64)[:, None, None]
    t = ((np.arange(nstep) + 0.5) * spec.timestep)[None, :, None]
    i = np.arange(spec.n_links - 1)[None, None, :]
    arg = w * t + i * delta
    out = np.empty((a.shape[0], nstep, 2 * (spec.n_links - 1)))
    out[..., 0::2] = -a * np.sin(arg)
    out[..., 1::2] = -a * w * np.cos(arg)
    return out


def initial_states(model: mujoco.MjModel, batch: int) -> np.ndarray:
    """The chain at rest and straight, as `mjSTATE_FULLPHYSICS` vectors, shape `(B, nstate)`."""
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, state, spec)
    return np.tile(state, (batch, 1))


def cm_positions(model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """CM positions (the mean of the link CMs, (2.4)) for qpos of shape `(..., nq)`.

    **Returns:** shape `(..., 2)`.
    """
    l = float(model.body_pos[2, 0]) / 2
    x_tail = float(model.body_pos[1, 0])
    theta = qpos[..., 2:3] + np.concatenate(
        [np.zeros(qpos.shape[:-1] + (1,)), np.cumsum(qpos[..., 3:], axis=-1)], axis=-1
    )
    # Link CMs by walking the joint constraints (2.6) from the tail link.
    walk = lambda f: np.concatenate(
        [
            np.zeros(qpos.shape[:-1] + (1,)),
            np.cumsum(l * (f(theta[..., :-1]) + f(theta[..., 1:])), axis=-1),
        ],
        axis=-1,
    )
    return np.stack(
        [qpos[..., 0] + x_tail + walk(np.cos).mean(-1), qpos[..., 1] + walk(np.sin).mean(-1)],
        axis=-1,
    )


def run(
    spec: ChainSpec,
    amplitude,
    angular_frequency,
    phase_shift,
    t1: float,
    *,
    times=(),
    nthread: int = 2,
    chunk: int = 128,
    model: mujoco.MjModel | None = None,
) -> dict:
    """Roll out B chains for `t1` seconds with `mujoco.rollout`, `chunk` rollouts per call.

    Each call gets `nthread` threads, each with its own `MjData`.

    **Arguments:** the chain `spec`; the per-rollout gait parameters (sequences of length
    B); the horizon `t1` (s); `times`, extra times at which to report the CM position.

    **Returns:** a dict with `qpos` and `qvel` at `t1` (shapes `(B, nq)`, `(B, nv)`), the
    CM `position` at `t1`, `positions` at `times` (shape `(B, len(times), 2)`),
    `max_speed` (the largest |qvel| entry over the rollout, shape `(B,)`), `finite`, the
    seconds spent building controls (`control_s`) and in `mujoco.rollout`
    (`rollout_s`, wall and `rollout_cpu_s`), and `nstep`.
    """
    import time

    model = build_model(spec) if model is None else model
    nstep = int(round(t1 / spec.timestep))
    steps_at = [min(max(int(round(t / spec.timestep)) - 1, 0), nstep - 1) for t in times]
    amplitude, angular_frequency, phase_shift = (
        np.asarray(v, dtype=np.float64) for v in (amplitude, angular_frequency, phase_shift)
    )
    batch = amplitude.shape[0]
    datas = [mujoco.MjData(model) for _ in range(max(nthread, 1))]
    nq, nv = model.nq, model.nv
    qpos, qvel = np.empty((batch, nq)), np.empty((batch, nv))
    positions = np.empty((batch, len(steps_at), 2))
    max_speed = np.empty(batch)
    control_s = rollout_s = rollout_cpu_s = 0.0
    with mujoco.rollout.Rollout(nthread=nthread) as pool:
        for start in range(0, batch, chunk):
            sl = slice(start, min(start + chunk, batch))
            t = time.perf_counter()
            ctrl = controls(spec, amplitude[sl], angular_frequency[sl], phase_shift[sl], nstep)
            x0 = initial_states(model, ctrl.shape[0])
            control_s += time.perf_counter() - t
            t, c = time.perf_counter(), time.process_time()
            state, _ = pool.rollout(model, datas, x0, ctrl)
            rollout_s += time.perf_counter() - t
            rollout_cpu_s += time.process_time() - c
            # mjSTATE_FULLPHYSICS = [time, qpos, qvel, act, ...]; state[:, k] is after step k.
            qpos[sl] = state[:, -1, 1 : 1 + nq]
            qvel[sl] = state[:, -1, 1 + nq : 1 + nq + nv]
            if steps_at:
                positions[sl] = cm_positions(model, state[:, steps_at, 1 : 1 + nq])
            max_speed[sl] = np.max(np.abs(state[:, :, 1 + nq : 1 + nq + nv]), axis=(1, 2))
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
    }
